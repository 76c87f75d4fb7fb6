"""Whose a fault was (hil.run.attribution), on the records the processes keep of themselves."""

from __future__ import annotations

from pathlib import Path

from firmware.runtime.stats import FIRST_STALLS, LAST_STALLS, MAX_STALLS, LoopStats
from hil.run.attribution import fault_cause
from hil.run.host_load import HostMonitor, Sample

# robot_sim's own late world ticks as robot_sim.json keeps them: one wait of 1.18 s, the ticks
# after it catching up (a one-hour soak, t = 117 s, that lost all four robots)
SIM_STALLS = [{"wall_s": 593.3977 + 0.01 * k, "tick": 11671 + k, "late_ms": 1177.2 - 10.0 * k} for k in range(3)]


def test_a_drive_silent_while_robot_sims_loop_was_stalled_is_the_emulators() -> None:
    why = "left drive silent: no heartbeat for 0.36 s"
    got = fault_cause(why, 593.6698, [], [], None, SIM_STALLS)
    assert got["cause"].startswith("emulator") and got["silent_s"] == 0.36
    assert 0.25 < got["robot_sim_stalled_s"] <= 0.36


def test_a_drive_silent_at_start_up_while_robot_sims_bus_reader_was_not_run_is_the_emulators() -> None:
    """Before the world's clock starts the heartbeats come from robot_sim's bus reader thread;
    its late wake-ups are stall records of robot_sim's (robot_sim.loop_health.reader_late), as
    robot_sim.json keeps them, built here by LoopHealth itself."""
    from robot_sim.loop_health import LoopHealth

    h = LoopHealth(None)
    h.reader_late(200.0, 0.42)  # 16 firmwares above it took both cores for 0.42 s
    why = "right drive silent: no heartbeat for 0.38 s"
    got = fault_cause(why, 200.41, [], [], None, h.summary()["stalls"])
    assert got["cause"].startswith("emulator") and 0.3 < got["robot_sim_stalled_s"] <= 0.38


def test_a_drive_silent_while_robot_sim_ran_behind_for_seconds_is_the_emulators() -> None:
    """16 firmwares above robot_sim on two cores: its world loop ran 0.3-0.8 s behind its clock
    for five seconds, every tick late, and the robots' drives fell silent 3 s in. Kept a record a
    late tick, the rings held only the last 0.6 s and the silence read as the drive's; the late
    ticks of one stall are one record now, however long it lasts. LoopHealth builds them here."""
    from robot_sim.loop_health import FIRST, LAST, LoopHealth

    h = LoopHealth(None)
    t0 = 870.0
    h.tick(0, 0.0, t0)
    for k in range(1, 500):  # five seconds of world ticks, each 0.3 s late and falling further behind
        deadline = t0 + 0.01 * k
        h.tick(k, 0.3 + 0.001 * k, deadline, None, 0.002)
    h.tick(500, 0.0, t0 + 5.0)  # caught up
    stalls = h.summary()["stalls"]
    assert h.stalls_total == 499 > FIRST + LAST and len(stalls) == 1
    assert stalls[0]["ticks"] == 499 and stalls[0]["late_ms"] == 799.0
    why = "left drive silent: no heartbeat for 0.35 s"
    got = fault_cause(why, t0 + 3.44, [], [], None, stalls)
    assert got["cause"].startswith("emulator") and got["robot_sim_stalled_s"] == 0.35


def test_a_drive_silent_while_robot_sim_ran_is_the_drives() -> None:
    why = "left drive silent: no heartbeat for 0.36 s"
    got = fault_cause(why, 500.0, [], [], None, SIM_STALLS)  # robot_sim's stall was a minute later
    assert got["cause"] == "drive (silent)" and got["robot_sim_stalled_s"] == 0.0


def test_an_rpdo_watchdog_expiry_inside_robot_sims_own_stall_is_the_emulators() -> None:
    rec = {"robot": 1, "node": 2, "wall_s": 600.0, "gap_s": 0.3, "robot_sim_stalled_s": 0.25, "host_stolen_s": 0.0}
    got = fault_cause("right drive EMCY 0x8250", 600.01, [rec], [], None)
    assert got["cause"].startswith("emulator")
    rec_quiet = rec | {"robot_sim_stalled_s": 0.0}
    assert fault_cause("right drive EMCY 0x8250", 600.01, [rec_quiet], [], None)["cause"] == "firmware (it sent no RPDO)"


def _host_that_stole(at_wall_s: float, steal_s: float) -> HostMonitor:
    """The host's record of one second around ``at_wall_s``, on this machine's two vCPUs."""
    host = HostMonitor()
    host.cpus = 2
    host.add(Sample(wall_s=at_wall_s + 0.5, span_s=1.0, steal_s=steal_s, pressure_s=0.0))
    return host


def test_a_fault_while_the_hypervisor_took_the_vcpus_is_the_hosts() -> None:
    """A soak's run 10 here: 0.89 s stolen of two vCPUs in 0.77 s, robot_sim stalled with it, every
    drive's RPDO watchdog and heartbeat gone: the host's, not the emulator's it stalled."""
    rec = {"robot": 2, "node": 1, "wall_s": 600.0, "gap_s": 0.545, "robot_sim_stalled_s": 0.5, "host_stolen_s": 0.0}
    stole = _host_that_stole(599.7, steal_s=1.16)  # 58 % of the machine's CPU time
    assert fault_cause("left drive EMCY 0x8250", 600.01, [rec], [], stole)["cause"].startswith("host")
    why = "left drive silent: no heartbeat for 0.36 s"
    got = fault_cause(why, 593.6698, [], [], _host_that_stole(593.5, steal_s=1.16), SIM_STALLS)
    assert got["cause"].startswith("host") and got["host_stolen_share"] == 0.58
    # the usual steal (a few %) leaves the verdict to the processes' own records
    assert fault_cause("left drive EMCY 0x8250", 600.01, [rec], [], _host_that_stole(599.7, 0.1))["cause"].startswith("emulator")
    assert fault_cause(why, 593.6698, [], [], _host_that_stole(593.5, 0.1), SIM_STALLS)["cause"].startswith("emulator")


def test_the_hosts_ring_keeps_the_latest_hour_in_one_array_whatever_the_runs_length() -> None:
    """Two hours of samples past the first five minutes: the ring holds the last hour, finds each
    of its samples by instant (across the ring's wrap), has forgotten the first hour, and is the
    same array it was at its first sample (an hour of Sample objects grew the bench by 5 MiB)."""
    from hil.run import host_load

    host = HostMonitor()
    size = int(host_load.RING_S / host_load.SAMPLE_S)
    t0 = host_load.FIRST_S + 10.0
    host.add(Sample(wall_s=t0, span_s=0.5, steal_s=0.0, pressure_s=0.0))
    array = host._ring._a
    for k in range(1, 2 * size):
        host.add(Sample(wall_s=t0 + 0.5 * k, span_s=0.5, steal_s=k * 1e-6, pressure_s=0.0))
    assert host._ring._a is array and len(host._ring) == size
    newest, oldest_kept = t0 + 0.5 * (2 * size - 1), t0 + 0.5 * size
    found = host.at(newest - 0.2)
    assert found is not None and found.wall_s == newest and abs(found.steal_s - (2 * size - 1) * 1e-6) < 1e-12
    got = host.at(oldest_kept - 0.1)
    assert got is not None and got.wall_s == oldest_kept
    assert host.at(oldest_kept - 0.6) is None  # an hour and more ago: forgotten
    assert host.worst is not None and host.worst.wall_s == newest


def test_the_firmwares_stall_behind_its_fault_is_kept_however_many_come_after() -> None:
    """A 16-robot realtime run: robots faulted on EMCY 0x8250, 'it sent no RPDO' with its loop 0 ms
    late, because the faulted firmware ticked on and its later stalls turned the ring over."""
    stats = LoopStats()
    for k in range(FIRST_STALLS + 5):  # start-up's stalls, then a few
        stats.stall({"wall_s": 100.0 + k, "tick": k, "late_ms": 7.0})
    stats.stall({"wall_s": 600.0 - 0.115, "tick": 50_000, "late_ms": 115.0})  # the loop did not run: no RPDO
    stats.latch_fault("left drive EMCY 0x8250", 600.05, 50_010)
    for k in range(3 * LAST_STALLS):  # wheels at zero, ticking on to the run's end on a loaded machine
        stats.stall({"wall_s": 700.0 + k, "tick": 60_000 + k, "late_ms": 8.0})
    kept = stats.stalls
    assert [s["wall_s"] for s in kept] == sorted(s["wall_s"] for s in kept)  # in time order, none twice
    assert len(kept) == FIRST_STALLS + 6 + LAST_STALLS <= MAX_STALLS  # the 6 in the ring at the fault, bounded
    rec = {"robot": 3, "node": 1, "wall_s": 600.0, "gap_s": 0.12, "robot_sim_stalled_s": 0.0, "host_stolen_s": 0.0}
    got = fault_cause("left drive EMCY 0x8250", 600.05, [rec], kept, None)
    assert got["cause"] == "firmware (its loop ran late: the machine's load)" and got["firmware_late_ms"] == 115.0


def test_drives_faulted_under_a_firmware_held_in_its_first_tick_are_that_robots_fault(tmp_path: Path) -> None:
    """16 robots: a firmware held in its first tick to the run's end (a priority inversion)
    never latched the RPDO-watchdog EMCY robot_sim sent at t = 1.01 s, and its fate read "ran to
    the end". The records are that run's (robot 4): robot_sim's watchdog record and the
    firmware's stall record of the tick that held it."""
    import json
    from types import SimpleNamespace

    from firmware.runtime import clocks
    from hil.run.supervisor import Supervisor

    wall = 1798071936.906988
    sim = {"watchdog": [{"robot": 4, "node": n, "t_s": 1.01, "wall_s": wall, "gap_s": 1.8425,
                         "robot_sim_stalled_s": 0.0195, "host_stolen_s": 0.0, "held_s": 1.01} for n in (1, 2)],
           "stalls": []}  # fmt: skip
    (tmp_path / "robot_sim.json").write_text(json.dumps(sim))
    held = clocks.stall_record(wall - 1.83, 1, 21.142, {"gcs": 0.985, "process_cpu": 453.1}, "tick")
    sup = Supervisor.__new__(Supervisor)
    sup.out, sup.host = tmp_path, None
    sup.firmware_stalls = {4: [held]}
    sup.firmwares = [SimpleNamespace(robot=4, proc=SimpleNamespace(returncode=0))]  # type: ignore[list-item]
    why = "RPDO watchdog on node 1 at t = 1.01 s (no RPDO for 1.843 s)"
    fate = sup.unlatched(4, why, 1, 2000)
    assert fate["fate"] == "ended in fault (unplanned)" and fate["exit_code"] == 0
    assert fate["t_s"] == 1.01  # when the drives faulted, not the end of the run
    assert "never latched" in fate["why"] and "ran 1 of 2000 ticks" in fate["why"]
    assert fate["attribution"]["cause"] == "firmware (its loop ran late: the machine's load)"
    assert fate["attribution"]["firmware_late_ms"] == 21142.0


def test_drives_faulted_under_a_firmware_that_does_not_latch_it_are_said_while_the_run_goes_on() -> None:
    """A held firmware sends no fault line: robot_sim's progress lines carry its drives' fault,
    and once a second of sim time has passed without the firmware latching it, the progress line
    says so, once. A fault the firmware latched, or a planned freeze, is not said this way."""
    from collections import deque
    from types import SimpleNamespace

    from hil.run.supervisor import Supervisor

    sup = Supervisor.__new__(Supervisor)
    sup.sim = SimpleNamespace(marks={})  # type: ignore[assignment]
    sup.events, sup.faults_seen, sup.fates, sup._sim_faulted_at, sup._unlatched_said = deque(), {}, {}, {}, set()
    sup.sc = SimpleNamespace(faults=[SimpleNamespace(robot=9, kind="freeze")])  # type: ignore[assignment]
    why = "RPDO watchdog on node 1 at t = 1.01 s (no RPDO for 1.843 s)"

    def progress(t: float, faults: dict[str, str]) -> None:
        sup.sim.marks["tick"] = {"t": t, "faults": faults}  # type: ignore[union-attr]
        sup._watch_unlatched()

    progress(1.0, {})
    progress(1.1, {"4": why, "7": "EMCY", "9": why})
    sup.faults_seen[7] = {"t_s": 1.11}  # robot 7's firmware latched its fault
    progress(2.0, {"4": why, "7": "EMCY", "9": why})
    assert not sup.events  # not a second yet
    for t in (2.1, 2.5, 9.0):
        progress(t, {"4": why, "7": "EMCY", "9": why})
    assert list(sup.events) == [f"robot 4: robot_sim faulted its drives ({why}); its firmware has not latched it"]


def test_a_fault_latched_long_after_the_drives_faulted_gives_both_times(tmp_path: Path) -> None:
    """A firmware frozen for 28 s and resumed at the run's end latched its drive's EMCY at
    t = 35.16 s of a 20 s run; robot_sim's watchdog had faulted the drives at 8.18 s."""
    import json
    from types import SimpleNamespace

    from hil.run.supervisor import Supervisor

    wd = {"robot": 3, "node": 1, "t_s": 8.18, "wall_s": 1798077880.2, "gap_s": 1.1185, "robot_sim_stalled_s": 0.0}
    (tmp_path / "robot_sim.json").write_text(json.dumps({"watchdog": [wd, wd | {"node": 2, "t_s": 8.19}], "stalls": []}))
    sup = Supervisor.__new__(Supervisor)
    sup.out, sup.host, sup.firmware_stalls = tmp_path, None, {}
    sup.sc = SimpleNamespace(faults=[])  # type: ignore[assignment]
    sup.faults_seen = {3: {"t_s": 35.16, "wall_s": 1798077907.25}}
    fate = sup.in_fault(3, "left drive EMCY 0x8250")
    assert fate["t_s"] == 35.16 and fate["drive_fault_t_s"] == 8.18


def test_a_bus_gone_is_the_buss() -> None:
    got = fault_cause("CAN bus vcan1 down (Network is down): the drives are out of reach", 12.0, [], [], None)
    assert got["cause"] == "bus (the CAN link went down)"
