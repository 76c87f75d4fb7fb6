"""The firmware process's tick with fake links (no CAN, no zenoh, no sockets), as ros2_controllers
test a controller against fake interfaces: what it reads from each link, what it writes, and drive
supervision. Between the pure tick's tests (test_tick.py) and the whole-fleet tests."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from types import SimpleNamespace

import pytest

from firmware.io.drive_master import Feedback
from firmware.io.neighbours import LinkStats
from firmware.io.sensors import PoseFix
from firmware.laws.geometry import Pose
from firmware.runtime.config import parse
from firmware.runtime.process import Firmware, Links
from firmware.wire.neighbour_state import RobotState
from hil import scenario
from hil.scenario.build import Wiring, firmware_config

ENABLED = 0x0237  # statusword: operation enabled, remote


@dataclass
class FakeDrive:
    velocity: int = 0
    feedback: Feedback = field(default_factory=Feedback)
    commands: list[int] = field(default_factory=list)
    emcy_codes: list[int] = field(default_factory=list)
    heartbeat_age_s: float = 0.01  # wall clock (realtime supervision)
    heartbeat_t: float = 0.0  # control time of the last heartbeat (lockstep supervision)
    answers: bool = True

    def heartbeat_age_at(self, t: float) -> float:
        return t - self.heartbeat_t

    def __post_init__(self) -> None:
        self.feedback = Feedback(statusword=ENABLED, velocity_counts_per_s=self.velocity, tpdo_count=1)

    @property
    def operation_enabled(self) -> bool:
        return self.feedback.statusword & 0x6F == 0x27

    def expect_feedback(self) -> None: ...

    def wait_feedback(self, timeout_s: float) -> bool:
        return self.answers

    def command(self, n: int) -> None:
        self.commands.append(n)

    def stop(self) -> None: ...


@dataclass
class FakeSensors:
    pose: PoseFix | None = None
    scan: object = None
    waited: list[float] = field(default_factory=list)

    def drain(self) -> None: ...

    def wait_pose(self, t: float, timeout_s: float) -> bool:
        self.waited.append(t)
        return True

    def wait_scan(self, t: float, timeout_s: float) -> bool:
        return True

    def close(self) -> None: ...


@dataclass
class FakeNeighbours:
    states: list[RobotState] = field(default_factory=list)
    published: list[RobotState] = field(default_factory=list)
    alive: set[int] = field(default_factory=set)
    waited_for: list[tuple[list[int], int]] = field(default_factory=list)
    to_fleet: list[bool] = field(default_factory=list)
    stats: LinkStats = field(default_factory=LinkStats)
    inbox: None = None  # no simulated radio

    def latest(self) -> dict[int, RobotState]:
        return {s.robot_id: s for s in sorted(self.states, key=lambda s: s.seq)}

    def at_seq(self, seq: int) -> dict[int, RobotState]:
        return {s.robot_id: s for s in self.states if s.seq == seq}

    def wait_for(self, ids: list[int], seq: int, timeout_s: float) -> bool:
        self.waited_for.append((list(ids), seq))
        return True

    def publish(self, s: RobotState, to_fleet: bool = True) -> None:
        self.published.append(s)
        self.to_fleet.append(to_fleet)

    def close(self) -> None: ...


def _firmware(clock: str) -> tuple[Firmware, Links, list[int]]:
    sc = scenario.load("exp3-enhanced")  # robot 0 leads at 4 m/s, robot 1 follows 2 m to its right
    cfg = parse(json.loads(firmware_config(sc, 1, Wiring(gcs=None, zenoh_insecure=True), clock).to_json()))
    syncs: list[int] = []
    net = SimpleNamespace(sync=SimpleNamespace(transmit=lambda: syncs.append(1)), disconnect=lambda: None)
    links = Links(net, FakeDrive(), FakeDrive(), FakeSensors(), FakeNeighbours(alive={0}), None)  # type: ignore[arg-type]
    return Firmware(cfg, links), links, syncs


def _leader(seq: int, t: float) -> RobotState:
    return RobotState(0, seq, t, Pose(0.0, 4.0 * t, math.pi / 2), 4.0, 0.0, "leader", (0.0, 4.0 * t), (0.0, 4.0))


def test_a_tick_reads_every_link_and_writes_both_drives_and_the_fleet() -> None:
    fw, links, syncs = _firmware("realtime")
    links.sensors.pose = PoseFix(0.0, Pose(4.0, 0.0, math.pi / 2))
    links.neighbours.states = [_leader(0, 0.0)]
    fw.run_tick(1, 0.01, 0.01)
    # One SYNC per tick, sent at the end of the tick before it (right after its RPDOs): the first
    # tick sends its own first, then the next tick's.
    assert syncs == [1, 1]
    (state,) = links.neighbours.published
    assert state.robot_id == 1 and state.seq == 1 and state.pose == Pose(4.0, 0.0, math.pi / 2)
    n_l, n_r = links.left.commands[-1], links.right.commands[-1]
    assert n_l > 0 and n_r > 0  # the follower drives off after its leader
    assert fw.stats.ticks == 1 and fw.stats.fault is None


def test_lockstep_uses_exactly_the_previous_ticks_states() -> None:
    fw, links, _ = _firmware("lockstep")
    links.sensors.pose = PoseFix(0.05, Pose(4.0, 0.0, math.pi / 2))
    links.neighbours.states = [_leader(4, 0.04), _leader(5, 0.05)]  # a faster leader already sent tick 5
    fw.run_tick(5, 0.05, 0.01)
    assert links.neighbours.waited_for == [([0], 4)] and links.sensors.waited == [0.05]
    assert fw.tick._neighbours[0].seq == 4  # tick k steers by tick k-1, whatever else has arrived


def test_a_faulted_drive_stops_both_wheels_for_good() -> None:
    fw, links, _ = _firmware("realtime")
    links.neighbours.states = [_leader(0, 0.0)]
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
    fw, links, _ = _firmware("realtime")
    links.left.answers = False
    fw.run_tick(0, 0.0, 0.01)
    assert fw.stats.tpdo_timeouts == 1 and fw.stats.fault is None
    links.left.heartbeat_age_s = 0.5
    fw.run_tick(1, 0.01, 0.01)
    assert fw.stats.fault is not None and fw.stats.fault.startswith("left drive silent")
    links.right.feedback.statusword = 0x0218  # and a drive in FAULT would have been caught too
    assert not links.right.operation_enabled


def test_lockstep_judges_a_drive_silent_in_control_time_not_wall_time() -> None:
    """Lockstep owns time (docs/architecture.md §5): a heartbeat seconds old on the wall clock (a
    loaded machine, a stopped process) is no fault; 0.35 s of control time without one is."""
    fw, links, _ = _firmware("lockstep")
    links.left.heartbeat_age_s = links.right.heartbeat_age_s = 30.0  # the wall clock says "silent"
    links.left.heartbeat_t = links.right.heartbeat_t = 0.0
    for k in range(30):
        fw.run_tick(k, k * 0.01, 0.01)
    assert fw.stats.fault is None
    links.right.heartbeat_t = 0.3  # the right drive still beats; the left one fell silent at 0
    fw.run_tick(36, 0.36, 0.01)  # 0.36 s of control time since the left drive's last heartbeat
    assert fw.stats.fault is not None and fw.stats.fault.startswith("left drive silent: no heartbeat for 0.36 s")


def test_the_fleet_hears_a_state_at_the_scan_rate_and_at_the_last_tick() -> None:
    fw, links, _ = _firmware("lockstep")
    every, ticks = fw.cfg.loop.scan_every, fw.cfg.loop.ticks
    assert [k for k in range(3 * every) if fw.fleet_tick(k)] == [every - 1, 2 * every - 1, 3 * every - 1]
    assert fw.fleet_tick(ticks - 1)


def test_the_next_ticks_sync_follows_this_ticks_rpdos_and_the_last_tick_sends_none() -> None:
    """SYNC at the end of the tick before (docs/architecture.md §10.2): in each tick the drives'
    RPDOs first, then the next tick's SYNC; the run's last tick sends no SYNC for a tick that
    will not come."""
    fw, links, syncs = _firmware("realtime")
    order: list[str] = []
    links.network.sync.transmit = lambda: order.append("SYNC")  # type: ignore[attr-defined]
    links.left.command = lambda n: order.append("RPDO left")  # type: ignore[method-assign]
    links.right.command = lambda n: order.append("RPDO right")  # type: ignore[method-assign]
    links.sensors.pose = PoseFix(0.0, Pose(4.0, 0.0, math.pi / 2))
    links.neighbours.states = [_leader(0, 0.0)]
    fw.run_tick(1, 0.01, 0.01)
    assert order == ["SYNC", "RPDO left", "RPDO right", "SYNC"]  # its own (the first), then the next one's
    order.clear()
    fw.run_tick(2, 0.02, 0.01)
    assert order == ["RPDO left", "RPDO right", "SYNC"]
    order.clear()
    last = fw.cfg.loop.ticks - 1
    fw.run_tick(last, last * 0.01, 0.01)
    assert order == ["RPDO left", "RPDO right"]


def test_deadlines_sit_on_the_machines_grid_at_the_robots_phase() -> None:
    from firmware.runtime.clocks import first_deadline
    from hil import scenario
    from hil.scenario import build

    assert first_deadline(100.0031, 0.01, 0.002) == pytest.approx(100.012)
    assert first_deadline(100.012, 0.01, 0.002) == pytest.approx(100.022)  # strictly after now
    sc = scenario.load("square")
    phases = [build.phase_of(sc, r.id) for r in sc.robots]
    assert phases == pytest.approx([0.002, 0.004, 0.006, 0.008])  # robot_sim's world at 0
