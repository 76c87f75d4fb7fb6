"""The firmware process's tick with fake links (no CAN, no zenoh, no sockets), as ros2_controllers
test a controller against fake interfaces: what it reads from each link, what it writes, and drive
supervision. Between the pure tick's tests (test_tick.py) and the whole-fleet tests."""

from __future__ import annotations

import json
import math
from types import SimpleNamespace

import pytest
from fake_links import Links, follower_firmware, leader_state

from firmware.io.drive_master import Feedback
from firmware.io.sensors import PoseFix
from firmware.laws.geometry import Pose
from firmware.runtime.drive_hold import HOLD_S, RELEASES_MAX
from firmware.runtime.process import Firmware
from hil import scenario


def test_a_tick_reads_every_link_and_writes_both_drives_and_the_fleet() -> None:
    fw, links, syncs = follower_firmware("realtime")
    links.sensors.pose = PoseFix(0.0, Pose(4.0, 0.0, math.pi / 2))
    links.neighbours.states = [leader_state(0, 0.0)]
    fw.run_tick(1, 0.01, 0.01)
    # One SYNC per tick (realtime: at its start, for the next tick to read the answer)
    assert syncs == [1]
    (state,) = links.neighbours.published
    assert state.robot_id == 1 and state.seq == 1 and state.pose == Pose(4.0, 0.0, math.pi / 2)
    n_l, n_r = links.left.commands[-1], links.right.commands[-1]
    assert n_l > 0 and n_r > 0  # the follower drives off after its leader
    assert fw.stats.ticks == 1 and fw.stats.fault is None


def test_lockstep_uses_exactly_the_previous_ticks_states() -> None:
    fw, links, _ = follower_firmware("lockstep")
    links.sensors.pose = PoseFix(0.05, Pose(4.0, 0.0, math.pi / 2))
    links.neighbours.states = [leader_state(4, 0.04), leader_state(5, 0.05)]  # a faster leader already sent tick 5
    fw.run_tick(5, 0.05, 0.01)
    assert links.neighbours.waited_for == [([0], 4)] and links.sensors.waited == [0.05]
    assert fw.tick._neighbours[0].seq == 4  # tick k steers by tick k-1, whatever else has arrived


def test_a_faulted_drive_stops_both_wheels_for_good() -> None:
    fw, links, _ = follower_firmware("realtime")
    links.neighbours.states = [leader_state(0, 0.0)]
    links.sensors.pose = PoseFix(0.0, Pose(4.0, -3.0, math.pi / 2))
    fw.run_tick(1, 0.01, 0.01)
    assert links.left.commands[-1] != 0
    links.right.emcy_codes.append(0x8250)
    fw.run_tick(2, 0.02, 0.01)
    assert fw.stats.fault == "right drive EMCY 0x8250"
    assert links.left.commands[-1] == 0 and links.right.commands[-1] == 0
    links.right.emcy_codes.clear()  # the fault stays until restart
    fw.run_tick(3, 0.03, 0.01)
    assert links.left.commands[-1] == 0 and fw.stats.fault == "right drive EMCY 0x8250"


def test_a_silent_drive_and_a_missing_tpdo_are_seen() -> None:
    fw, links, _ = follower_firmware("realtime")
    links.left.answers = False
    fw.run_tick(0, 0.0, 0.01)
    assert fw.stats.tpdo_timeouts == 0  # the first tick: no SYNC out yet whose answer could be missing
    fw.run_tick(1, 0.01, 0.01)
    assert fw.stats.tpdo_timeouts == 1 and fw.stats.fault is None
    links.left.heartbeat_age_s = 0.5
    fw.run_tick(2, 0.02, 0.01)
    assert fw.stats.fault is None and fw.holds.holding is not None  # realtime: held first (below)
    fw.run_tick(102, 0.02 + HOLD_S, 0.01)
    assert fw.stats.fault is not None and fw.stats.fault.startswith("left drive silent")
    links.right.feedback.statusword = 0x0218  # and a drive in FAULT would have been caught too
    assert not links.right.operation_enabled


def _held_follower() -> tuple[Firmware, Links]:
    """A realtime follower driving, whose left drive then falls silent for 0.36 s at t = 0.02."""
    fw, links, _ = follower_firmware("realtime")
    links.neighbours.states = [leader_state(0, 0.0)]
    links.sensors.pose = PoseFix(0.0, Pose(4.0, -3.0, math.pi / 2))
    fw.run_tick(1, 0.01, 0.01)
    assert links.left.commands[-1] != 0
    links.left.heartbeat_age_s = 0.36
    fw.run_tick(2, 0.02, 0.01)
    assert fw.stats.fault is None and fw.holds.holding == "left drive silent, held: no heartbeat for 0.36 s"
    assert links.left.commands[-1] == 0 and links.right.commands[-1] == 0  # held: both wheels at zero
    return fw, links


def _back(links: Links, tpdo_count: int, statusword: int = 0x0637) -> None:
    links.left.heartbeat_age_s = 0.01
    links.left.feedback = Feedback(statusword=statusword, tpdo_count=tpdo_count)


def test_a_silent_drive_that_comes_back_in_control_is_released_and_the_robot_goes_on() -> None:
    """Its emulator's vCPU frozen by the host: the heartbeats stop, the drive keeps every RPDO.
    Back, it is held until a TPDO newer than the silence shows it still in operation enabled."""
    fw, links = _held_follower()
    fw.run_tick(3, 0.03, 0.01)  # still silent: still held
    _back(links, tpdo_count=1)  # a heartbeat, but no TPDO since the silence: the old statusword vouches for nothing
    fw.run_tick(4, 0.04, 0.01)
    assert fw.holds.holding is not None and links.left.commands[-1] == 0
    _back(links, tpdo_count=2)
    fw.run_tick(5, 0.05, 0.01)
    assert fw.stats.fault is None and fw.holds.holding is None
    assert links.left.commands[-1] != 0 and links.right.commands[-1] != 0  # driving again
    (rec,) = fw.holds.summary()["last"]
    assert rec == {"drive": "left", "t_s": 0.02, "silent_s": 0.36, "held_s": 0.03, "outcome": "released"}
    assert fw._stats_doc()["loop"]["drive_holds"]["released"] == 1


def test_a_hold_and_its_release_are_each_said_once_for_the_bench(capsys: pytest.CaptureFixture[str]) -> None:
    """One line when the hold begins and one when it ends (the bench prints them on its progress
    line), none on the ticks between."""
    fw, links = _held_follower()
    fw.run_tick(3, 0.03, 0.01)
    _back(links, tpdo_count=2)
    fw.run_tick(4, 0.04, 0.01)
    fw.run_tick(5, 0.05, 0.01)
    lines = [json.loads(ln) for ln in capsys.readouterr().out.splitlines() if '"hold"' in ln]
    assert [(ln["robot"], ln["tick"]) for ln in lines] == [(1, 2), (1, 4)]
    assert lines[0]["hold"] == {"drive": "left", "t_s": 0.02, "silent_s": 0.36, "outcome": "held"}
    assert lines[1]["hold"]["outcome"] == "released" and lines[1]["hold"]["held_s"] == 0.02


def test_a_hold_is_not_released_while_the_drives_frames_are_still_queued(monkeypatch: pytest.MonkeyPatch) -> None:
    """robot_sim back from a stall answers the queued SYNCs before its next heartbeat: a tick that
    finds frames still queued has a TPDO newer than the hold and no heartbeat yet. Released on it,
    the next tick held the drive again, and the report had a second hold of the same silence."""
    fw, links = _held_follower()
    links.left.feedback = Feedback(statusword=0x0637, tpdo_count=2)  # a TPDO since the silence
    monkeypatch.setattr(fw, "_can_backlog", lambda: True)  # and its heartbeat still queued
    links.left.heartbeat_age_s = 0.5
    fw.run_tick(3, 0.03, 0.01)
    assert fw.holds.holding is not None and links.left.commands[-1] == 0
    monkeypatch.setattr(fw, "_can_backlog", lambda: False)
    _back(links, tpdo_count=2)  # read: the heartbeat
    fw.run_tick(4, 0.04, 0.01)
    assert fw.stats.fault is None and fw.holds.holding is None
    (rec,) = fw.holds.summary()["last"]  # one hold, one release
    assert rec["outcome"] == "released" and rec["held_s"] == 0.02


@pytest.mark.parametrize(
    ("comes_back", "fault"),
    [
        ("restarted", "left drive not OPERATIONAL (NMT PRE-OPERATIONAL): it restarted"),
        ("watchdog", "left drive EMCY 0x8250"),
        ("never", "left drive silent: no heartbeat for"),
    ],
)
def test_a_silent_drive_that_did_not_keep_control_is_a_fault(comes_back: str, fault: str) -> None:
    """A drive that rebooted (back PRE-OPERATIONAL), one that missed RPDOs (its own watchdog's
    EMCY), one that never comes back within HOLD_S: each latches, the wheels stay at zero."""
    fw, links = _held_follower()
    if comes_back == "restarted":
        _back(links, tpdo_count=1)
        links.left.nmt_state = "PRE-OPERATIONAL"
    elif comes_back == "watchdog":
        _back(links, tpdo_count=2, statusword=0x0218)
        links.left.emcy_codes.append(0x8250)
    fw.run_tick(3, 0.03, 0.01)
    if comes_back == "never":
        assert fw.stats.fault is None
        fw.run_tick(200, 0.02 + HOLD_S, 0.01)
    assert fw.stats.fault is not None and fw.stats.fault.startswith(fault)
    assert links.left.commands[-1] == 0 and links.right.commands[-1] == 0


def test_realtime_does_not_count_silence_the_loop_itself_was_stalled_through() -> None:
    """A VM whose vCPUs the host took for 0.4 s: the drives' emulator resumes after the firmware,
    so the first tick back sees 0.45 s without a heartbeat. The loop slept 0.4 s of it: no verdict;
    0.36 s of silence it was awake for is one."""
    fw, links, _ = follower_firmware("realtime")
    fw.run_tick(0, 0.0, 0.01)
    fw.stats.own_stall_s = 0.4
    links.left.heartbeat_age_s = 0.45
    fw.run_tick(1, 0.45, 0.01)
    assert fw.stats.fault is None
    links.left.heartbeat_age_s = 0.4 + 0.36
    fw.run_tick(2, 0.76, 0.01)
    assert fw.holds.holding == "left drive silent, held: no heartbeat for 0.36 s"


def test_a_stall_inside_the_tick_is_not_counted_as_a_drives_silence(monkeypatch: pytest.MonkeyPatch) -> None:
    """A machine frozen while the tick waited for its TPDOs: the same tick's supervision, right
    after, sees 0.65 s without a heartbeat, of which the loop was stopped for 0.6 s (the clock
    only counts that at the next tick's start). No verdict then; the same silence in a tick that
    ran on time is one."""
    from firmware.runtime import process

    now = [500.0]
    monkeypatch.setattr(process.time, "perf_counter", lambda: now[0])
    fw, links, _ = follower_firmware("realtime")
    fw.run_tick(0, 0.0, 0.01)

    def frozen(timeout_s: float) -> bool:
        now[0] += 0.6
        return True

    links.left.wait_feedback = frozen  # type: ignore[method-assign]
    links.left.heartbeat_age_s = 0.65
    fw.run_tick(1, 0.01, 0.01)
    assert fw.stats.fault is None
    links.left.wait_feedback = lambda timeout_s: True  # type: ignore[method-assign]
    fw.run_tick(2, 0.02, 0.01)  # own_stall_s still 0 here: this fake tick skips the clock
    assert fw.holds.holding == "left drive silent, held: no heartbeat for 0.65 s"


def test_lockstep_judges_a_drive_silent_in_control_time_not_wall_time() -> None:
    """Lockstep owns time (docs/architecture.md §5): a heartbeat seconds old on the wall clock (a
    loaded machine, a stopped process) is no fault; 0.35 s of control time without one is."""
    fw, links, _ = follower_firmware("lockstep")
    links.left.heartbeat_age_s = links.right.heartbeat_age_s = 30.0  # the wall clock says "silent"
    links.left.heartbeat_t = links.right.heartbeat_t = 0.0
    for k in range(30):
        fw.run_tick(k, k * 0.01, 0.01)
    assert fw.stats.fault is None
    links.right.heartbeat_t = 0.3  # the right drive still beats; the left one fell silent at 0
    fw.run_tick(36, 0.36, 0.01)  # 0.36 s of control time since the left drive's last heartbeat
    assert fw.stats.fault is not None and fw.stats.fault.startswith("left drive silent: no heartbeat for 0.36 s")


def test_the_fleet_hears_a_state_at_the_scan_rate_and_at_the_last_tick() -> None:
    fw, links, _ = follower_firmware("lockstep")
    every, ticks = fw.cfg.loop.scan_every, fw.cfg.loop.ticks
    assert [k for k in range(3 * every) if fw.fleet_tick(k)] == [every - 1, 2 * every - 1, 3 * every - 1]
    assert fw.fleet_tick(ticks - 1)


def test_lockstep_sends_the_next_ticks_sync_after_this_ticks_rpdos_and_the_last_tick_sends_none() -> None:
    """Lockstep's SYNC at the end of the tick before (docs/architecture.md §10.2): in each tick
    the drives' RPDOs first, then the next tick's SYNC; the run's last tick sends no SYNC for a
    tick that will not come."""
    fw, links, syncs = follower_firmware("lockstep")
    order: list[str] = []
    links.network.sync.transmit = lambda: order.append("SYNC")  # type: ignore[attr-defined]
    links.left.command = lambda n: order.append("RPDO left")  # type: ignore[method-assign]
    links.right.command = lambda n: order.append("RPDO right")  # type: ignore[method-assign]
    links.sensors.pose = PoseFix(0.0, Pose(4.0, 0.0, math.pi / 2))
    links.neighbours.states = [leader_state(0, 0.0)]
    fw.run_tick(1, 0.01, 0.01)
    assert order == ["SYNC", "RPDO left", "RPDO right", "SYNC"]  # its own (the first), then the next one's
    order.clear()
    fw.run_tick(2, 0.02, 0.01)
    assert order == ["RPDO left", "RPDO right", "SYNC"]
    order.clear()
    last = fw.cfg.loop.ticks - 1
    fw.run_tick(last, last * 0.01, 0.01)
    assert order == ["RPDO left", "RPDO right"]


def test_realtime_sends_the_next_ticks_sync_at_the_start_of_the_tick_and_the_last_tick_sends_none() -> None:
    fw, links, syncs = follower_firmware("realtime")
    order: list[str] = []
    links.network.sync.transmit = lambda: order.append("SYNC")  # type: ignore[attr-defined]
    links.left.command = lambda n: order.append("RPDO left")  # type: ignore[method-assign]
    links.right.command = lambda n: order.append("RPDO right")  # type: ignore[method-assign]
    links.left.wait_feedback = lambda timeout_s: order.append(f"TPDO left {timeout_s}") or True  # type: ignore[method-assign]
    links.sensors.pose = PoseFix(0.0, Pose(4.0, 0.0, math.pi / 2))
    links.neighbours.states = [leader_state(0, 0.0)]
    fw.run_tick(0, 0.0, 0.01)
    assert order == ["SYNC", "RPDO left", "RPDO right"]  # nothing to read yet
    for k in (1, 2, fw.cfg.loop.ticks - 1):
        order.clear()
        fw.run_tick(k, k * 0.01, 0.01)
        # the last SYNC's answer as it stands (never waited for), then the next SYNC
        assert order == ["TPDO left 0.0", *(["SYNC"] if k < fw.cfg.loop.ticks - 1 else []), "RPDO left", "RPDO right"]


class _WorldAnswers:
    """robot_sim in realtime, on a fake clock: the drives answer a SYNC at the world's first tick
    (k * dt) at or after it came; the firmware's tick computes for 1 ms before its RPDOs."""

    def __init__(self, links: Links, dt: float) -> None:
        self.now, self.dt, self.sync_at, self.waited = 0.0, dt, -1.0, 0.0
        links.network.sync.transmit = lambda: setattr(self, "sync_at", self.now)  # type: ignore[attr-defined]
        for drive in (links.left, links.right):
            drive.wait_feedback = self.wait  # type: ignore[method-assign]
        links.left.command = lambda n: setattr(self, "now", self.now + 1e-3)  # type: ignore[method-assign]

    def wait(self, timeout_s: float) -> bool:
        answered = math.ceil(round(self.sync_at / self.dt, 9)) * self.dt
        if answered <= self.now:
            return True
        waited = min(timeout_s, answered - self.now)
        self.now += waited
        self.waited += waited
        return answered <= self.now


def test_one_late_tick_does_not_lock_the_loop_into_waiting_for_the_worlds_next_tick() -> None:
    """The world answers SYNCs at its own tick, between two of a robot's (hil.scenario.build.phase_of).
    With the SYNC sent at the end of a tick that first waited for the drives, a tick whose SYNC
    missed the world's tick (here the first one, which sent its own SYNC and waited, and one that
    starts 6 ms late) made the next tick wait ~4.5 ms for the world's next tick, which put its SYNC
    after that one too, for the rest of the run (seen in three 40-60 s squares in four, 24 December)."""
    fw, links, _ = follower_firmware("realtime")
    links.sensors.pose = PoseFix(0.0, Pose(4.0, 0.0, math.pi / 2))
    links.neighbours.states = [leader_state(0, 0.0)]
    dt, phase = 0.01, 0.0055  # robot 2 of 4's slot
    world = _WorldAnswers(links, dt)
    for k in range(40):
        world.now = max(world.now, k * dt + phase + (0.006 if k == 10 else 0.0))
        fw.run_tick(k, world.now, dt)
    assert world.waited == 0.0  # realtime never waits for the drives: the SYNC's timing cannot drift
    assert fw.stats.tpdo_timeouts == 1  # the tick after the late one steered on the feedback before


def test_deadlines_sit_on_the_machines_grid_at_the_robots_phase() -> None:
    from firmware.runtime.clocks import first_deadline
    from hil.scenario import build

    assert first_deadline(100.0031, 0.01, 0.002) == pytest.approx(100.012)
    assert first_deadline(100.012, 0.01, 0.002) == pytest.approx(100.022)  # strictly after now
    sc = scenario.load("square")
    phases = [build.phase_of(sc, r.id) for r in sc.robots]
    # robot_sim's world at 0 and its quarter of the period clear, the robots evenly after it
    assert phases == pytest.approx([0.004, 0.0055, 0.007, 0.0085])


def test_a_realtime_fault_is_stamped_when_it_latched_not_when_its_tick_began(monkeypatch: pytest.MonkeyPatch) -> None:
    """A 16-robot firmware was held 1.13 s inside a tick and read its drive's EMCY after it; the
    fault was stamped with the tick's start, before the EMCY came. Held here inside the read of
    the drives' answers, on a fake clock."""
    import time

    clock = [100.0]
    monkeypatch.setattr(time, "perf_counter", lambda: clock[0])
    fw, links, _ = follower_firmware("realtime")
    links.neighbours.states = [leader_state(0, 0.0)]
    fw.run_tick(0, 4999.99, 0.01)  # its SYNC is the one tick 1 reads the answer of

    def held(timeout_s: float) -> bool:
        clock[0] += 1.13  # the loop held, and the EMCY came meanwhile
        links.right.emcy_codes.append(0x8250)
        return True

    links.left.wait_feedback = held  # type: ignore[method-assign]
    fw.run_tick(1, 5000.0, 0.01)  # a realtime tick's t: the wall clock at its start
    assert fw.stats.fault == "right drive EMCY 0x8250"
    assert fw.stats.fault_t_s == pytest.approx(5001.13)


def test_a_lockstep_fault_keeps_its_ticks_control_time(monkeypatch: pytest.MonkeyPatch) -> None:
    import time

    clock = [100.0]
    monkeypatch.setattr(time, "perf_counter", lambda: clock[0])
    fw, links, _ = follower_firmware("lockstep")
    links.right.emcy_codes.append(0x8250)
    clock[0] += 3.0  # however long the machine took: a lockstep run reproduces
    fw.run_tick(1, 0.01, 0.01)
    assert fw.stats.fault == "right drive EMCY 0x8250" and fw.stats.fault_t_s == 0.01


def test_a_fleets_checkpoints_are_spread_over_the_second_and_none_is_in_the_first_tick(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """A fleet starts its loops together: with one delay for all, every firmware's checkpoint
    came in the same few milliseconds of each second (and the first in tick 0)."""
    import time

    from firmware.runtime.process import CHECKPOINT_S, first_checkpoint_after

    for n in range(2, 33):
        at = sorted(first_checkpoint_after(i) for i in range(n))
        assert 0.0 <= at[0] and at[-1] < CHECKPOINT_S
        gaps = [b - a for a, b in zip(at, at[1:])] + [CHECKPOINT_S - at[-1] + at[0]]
        assert min(gaps) >= 0.4 * CHECKPOINT_S / n  # evenly enough, whatever the fleet's size

    clock = [50.0]
    monkeypatch.setattr(time, "monotonic", lambda: clock[0])
    fw, links, _ = follower_firmware("realtime")
    done: list[float] = []
    monkeypatch.setattr(fw, "_checkpoint", lambda: done.append(clock[0]))
    first = first_checkpoint_after(fw.cfg.robot.id)
    for k in range(300):
        fw.run_tick(k, 0.01 * k, 0.01)
        clock[0] += 0.01
    assert done[0] == pytest.approx(50.0 + first, abs=0.011)  # not in tick 0
    assert len(done) == 3 and all(abs(b - a - CHECKPOINT_S) <= 0.011 for a, b in zip(done, done[1:]))
    clock[0] += 5.0  # the loop held five seconds: one checkpoint after it, not five at once
    for k in range(300, 310):
        fw.run_tick(k, 0.01 * k, 0.01)
        clock[0] += 0.01
    assert len(done) == 4


def test_a_drive_that_keeps_falling_silent_is_released_three_times_a_minute_then_faulted() -> None:
    """A loose connector: silent, back in control, silent again. Held and released each time up
    to RELEASES_MAX within a minute; the next silence is the fault, without a hold."""
    fw, links = _held_follower()  # the first silence, at t = 0.02
    t, k = 0.02, 2
    for n in range(1, RELEASES_MAX + 1):
        t, k = t + 0.01, k + 1
        _back(links, tpdo_count=1 + n)
        fw.run_tick(k, t, 0.01)
        assert fw.holds.holding is None and fw.holds.released == n and fw.stats.fault is None
        t, k = t + 5.0, k + 500
        links.left.heartbeat_age_s = 0.36
        fw.run_tick(k, t, 0.01)
        if n < RELEASES_MAX:
            assert fw.holds.holding is not None and fw.stats.fault is None
    assert fw.stats.fault is not None and fw.stats.fault.startswith("left drive silent")
    assert fw.holds.summary()["last"][-1]["outcome"] == "fault: released too often"
    assert links.left.commands[-1] == 0 and links.right.commands[-1] == 0


def test_the_final_statistics_are_written_when_the_bus_is_gone(tmp_path, monkeypatch: pytest.MonkeyPatch) -> None:  # type: ignore[no-untyped-def]
    """close() gives the last SYNC's answers their time to come (an exact tpdo_lost); a bus that
    is gone (a vcan deleted under the firmware) raises there, and the statistics still land."""
    from dataclasses import replace

    fw, links, _ = follower_firmware("realtime")
    fw.cfg = replace(fw.cfg, stats=str(tmp_path / "firmware1.json"))
    links.neighbours.states = [leader_state(0, 0.0)]
    fw.run_tick(0, 0.0, 0.01)
    fw.run_tick(1, 0.01, 0.01)
    monkeypatch.setattr(fw, "pump", SimpleNamespace(frames=0))  # the loop read its bus itself

    def gone(timeout_s: float) -> bool:
        raise OSError(100, "Network is down")

    monkeypatch.setattr(links.left, "wait_feedback", gone)
    fw.close()
    loop = json.loads((tmp_path / "firmware1.json").read_text())["loop"]
    assert loop["ticks"] == 2 and loop["tpdo_lost"] == {"left": 0, "right": 0}
