"""Real fleets: robot_sim and one firmware process per robot, on CAN (loopback bus here, SocketCAN
vcan in the VM), zenoh and MAVLink. Lockstep runs are asserted exactly, realtime ones tolerantly."""

import json
import os
import re
import signal
import time
from pathlib import Path

import can
import numpy as np
import pytest
from artifacts import assert_a_plot, assert_csv_rows
from fleet_cli import FleetRun, fleet_popen
from scenario_files import builtin_file

from hil import scenario
from hil.engine import fates, metrics, reference
from hil.run import fleet_run

pytestmark = pytest.mark.fleet


def _sim_metrics(name: str) -> dict:
    sc = scenario.load(name)
    return metrics.compute(sc, reference.run(sc))


def _run(name: str, out: Path, clock: str, transport: str = "auto") -> dict:
    sc = scenario.load(name)
    res = fleet_run.run(sc, name, out, clock, transport)
    assert res.failure is None, res.failure
    return res.report


def _processes_naming(path: Path) -> list[int]:
    """Pids of the live processes but this one whose command line names path: every process of a
    run names its --out (the bench, the reaper, the listener, the recorder, robot_sim, firmwares)."""
    found = []
    for d in Path("/proc").iterdir():
        try:
            if d.name.isdigit() and d.name != str(os.getpid()) and str(path).encode() in (d / "cmdline").read_bytes():
                found.append(int(d.name))
        except OSError:
            continue  # gone meanwhile
    return found


def _truth(out: Path) -> dict[str, np.ndarray]:
    return dict(np.load(out / "truth.npz"))


def test_cli_lockstep_two_robots_exact_and_faithful(fleet: FleetRun, tmp_path: Path) -> None:
    a, b = tmp_path / "a", tmp_path / "b"
    r = fleet("run", "exp3-enhanced", "--clock", "lockstep", "--out", a, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    rep = json.loads((a / "report.json").read_text())
    rep_b = _run("exp3-enhanced", b, "lockstep")
    # Lockstep is deterministic: the same run twice gives identical trajectories.
    ta, tb = _truth(a), _truth(b)
    for key in ("pose_0", "pose_1", "v_1", "omega_1"):
        np.testing.assert_array_equal(ta[key], tb[key])
    # Fidelity against the in-process reference engine.
    sim = _sim_metrics("exp3-enhanced")
    assert rep["engine"] == "hil" and rep["ticks"] == 1000
    assert rep["checks"]["passed"], rep["checks"]  # exp3-enhanced's own [checks], on the HIL fleet
    assert abs(rep["metrics"]["E_m"] - sim["E_m"]) <= 0.2 * sim["E_m"]
    assert rep["metrics"]["E_m"] == rep_b["metrics"]["E_m"]
    for rid in ("0", "1"):
        loop = rep["loop"][rid]
        assert loop["ticks"] == 1000 and loop["fault"] is None
        assert loop["lockstep_timeouts"] == {"pose": 0, "scan": 0, "neighbours": 0}
        assert rep["zenoh"][rid]["published"] == 1000
        can_rep = rep["can"][rid]
        assert can_rep["errors"] == 0 and can_rep["frames_by_service"]["SYNC"] == 1000
        # One RPDO per drive and tick, plus each drive's "disable" at shutdown; one TPDO1 per drive and SYNC.
        assert can_rep["frames_by_service"]["RPDO1"] == 2002 and can_rep["frames_by_service"]["TPDO1"] == 2000
        # The candump log is readable by python-can (and so by can-utils and cantools).
        frames = list(can.LogReader(str(a / "can" / f"robot{rid}.log")))
        assert sum(f.arbitration_id == 0x080 for f in frames) == 1000
    assert_a_plot(a / "trajectories.png")
    assert_csv_rows(a / "trajectories.csv", 2 * 1000, {"t_s", "robot_id", "x_m", "y_m"})


def test_lockstep_square_matches_reference(tmp_path: Path) -> None:
    rep = _run("square", tmp_path, "lockstep")
    m, sim = rep["metrics"], _sim_metrics("square")
    assert m["goal_reached"] and m["collisions"] == 0
    assert all(d < 0.1 for d in m["final_deviation_m"].values())
    assert rep["checks"]["passed"] and rep["checks"]["counts"]["fail"] == 0, rep["checks"]  # the scenario's own
    assert abs(m["formation_error_rms_m"] - sim["formation_error_rms_m"]) <= 0.2 * sim["formation_error_rms_m"]
    assert all(lp["fault"] is None for lp in rep["loop"].values())
    # Not asserted: its speed (realtime_factor), which `fleet bench` measures; this run shares the
    # cores with the rest of make test's first part, at normal priority.
    # The bench's candump listeners kept up with a fleet running flat out: every SYNC is logged.
    assert all(c["frames_by_service"]["SYNC"] == rep["ticks"] for c in rep["can"].values())


def test_on_shared_cores_a_lockstep_fleet_runs_at_normal_priority_the_same_run_and_a_realtime_one_refuses(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:  # fmt: skip
    """CF_SHARED_CPUS (make test's first part): a lockstep fleet's processes take no real-time
    priority, so they cannot starve the tests beside them, and the run is the same bit for bit;
    a realtime fleet is refused before anything starts."""
    from hil.canbus.buses import BusError

    sc = scenario.with_duration(scenario.load("exp3-enhanced"), 1.0)
    monkeypatch.setenv(fleet_run.SHARED_CPUS_ENV, "1")
    with pytest.raises(BusError, match="cores to itself"):
        fleet_run.Bench(sc, "exp3-enhanced", tmp_path / "rt", "realtime", "auto")
    shared = fleet_run.run(sc, "exp3-enhanced", tmp_path / "shared", "lockstep", "auto")
    monkeypatch.delenv(fleet_run.SHARED_CPUS_ENV)
    alone = fleet_run.run(sc, "exp3-enhanced", tmp_path / "alone", "lockstep", "auto")
    assert shared.failure is None and alone.failure is None, (shared.failure, alone.failure)
    assert shared.report["resources"]["rt_cpu_pct"] == 0
    if os.geteuid() == 0:  # root (CI): the fleet's processes at SCHED_FIFO when the cores are its own
        assert alone.report["resources"]["rt_cpu_pct"] > 0
    a, b = _truth(tmp_path / "shared"), _truth(tmp_path / "alone")
    assert a.keys() == b.keys() and "pose_1" in a
    assert all(np.array_equal(a[k], b[k]) for k in a if k != "wall_s"), [k for k in a if not np.array_equal(a[k], b[k])]


def test_the_start_up_limit_names_the_child_too_slow_for_it_and_a_bad_one_is_refused_before_anything_starts(
    fleet: FleetRun, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:  # fmt: skip
    """CF_READY_TIMEOUT_S (what `fleet run --vm` sets for its software-emulated guest): a child not
    ready within it stops the run with its name and the variable; a value that is not a positive
    number is a usage error, here and before --vm boots anything. The stopped run leaves no process."""
    from hil.run.processes import READY_TIMEOUT_ENV

    monkeypatch.setenv(READY_TIMEOUT_ENV, "0.05")  # no interpreter starts that fast
    r = fleet("run", "exp3-enhanced", "--clock", "lockstep", "--duration", "1", "--gcs", "none", "--out", tmp_path / "a")
    said = " ".join(r.stderr.split())
    assert r.returncode == 1 and re.search(r"not ready within 0\.05 s \(CF_READY_TIMEOUT_S sets the limit\)", said), said
    assert "not ready within 0.05 s" in json.loads((tmp_path / "a" / "report.json").read_text())["failure"]
    assert not _processes_naming(tmp_path / "a")
    for bad in ("-3", "abc", "inf", "0"):
        monkeypatch.setenv(READY_TIMEOUT_ENV, bad)
        for extra in ((), ("--vm",)):
            r = fleet("run", "exp3-enhanced", "--clock", "lockstep", *extra, "--out", tmp_path / "b")
            said = " ".join(r.stderr.split())
            assert r.returncode == 2 and f"CF_READY_TIMEOUT_S={bad!r}: give the start-up limit in seconds" in said, said
            assert "booting" not in said.lower() and not (tmp_path / "b" / "report.json").exists()


@pytest.mark.realtime
def test_realtime_two_robots(tmp_path: Path) -> None:
    rep = _run("exp3-enhanced", tmp_path, "realtime")
    sim = _sim_metrics("exp3-enhanced")
    assert rep["sim_faults"] == {}
    assert abs(rep["metrics"]["E_m"] - sim["E_m"]) <= 0.5 * sim["E_m"]  # timing jitter: tolerant
    for lp in rep["loop"].values():
        # Every period of the world's 10 s is either a tick or a counted overrun.
        assert lp["fault"] is None and lp["ticks"] + lp["overruns"] >= 990
        assert lp["period_error_p50_s"] < 0.005
    if os.geteuid() == 0:  # real-time processes (root, as in CI) lock their memory; the recorder has no deadline
        locked = rep["resources"]["memory_locked"]
        assert locked == {"CAN listener": True, "firmware 0": True, "firmware 1": True, "recorder": False, "robot_sim": True}


@pytest.mark.realtime
def test_realtime_square(tmp_path: Path) -> None:
    """The main job's square in real time, its first 40 s: the formation forms and moves as the
    reference engine's does. The whole 130 s, the goal reached, is `make run`'s (and `fleet soak
    square --runs N`'s, the benchmark that runs it back to back): it took 137 s of CI's 30 minutes."""
    sc = scenario.with_duration(scenario.load("square"), 40.0)
    res = fleet_run.run(sc, "square", tmp_path, "realtime", "auto")
    assert res.failure is None, res.failure
    m, ref = res.report["metrics"], metrics.compute(sc, reference.run(sc))
    assert m["collisions"] == 0 and res.report["sim_faults"] == {}
    assert m["formation_settling_time_s"] is not None and m["formation_settling_time_s"] < 15.0
    for rid, d in m["final_deviation_m"].items():  # the followers in their places on the move, as in the reference
        assert abs(d - ref["final_deviation_m"][rid]) < 0.15, (rid, d, ref["final_deviation_m"][rid])


@pytest.mark.realtime
def test_a_dying_firmware_ends_the_run_and_is_named(tmp_path: Path) -> None:
    sc = scenario.load("exp3-enhanced")
    bench = fleet_run.Bench(sc, "exp3-enhanced", tmp_path, "realtime", "auto", on_robot_failure="stop")
    try:
        bench.start()
        time.sleep(1.0)
        victim = next(c for c in bench.firmwares if c.robot == 1)
        os.kill(victim.proc.pid, signal.SIGKILL)
        t0 = time.monotonic()
        bench.supervise()
        assert time.monotonic() - t0 < 5.0
    finally:
        bench.stop()
    assert bench.failure is not None and "firmware 1" in bench.failure and "-9" in bench.failure
    assert all(c.proc.poll() is not None for c in bench.children)
    rep = bench.collect()
    assert rep["failure"] == bench.failure


@pytest.mark.realtime
def test_a_silent_drive_faults_the_robot(tmp_path: Path) -> None:
    """robot_sim killed: the drives' heartbeats stop; each firmware commands zero and stays in
    fault (it keeps running, as firmware does), and the bench ends the run naming robot_sim."""
    sc = scenario.load("exp3-enhanced")
    bench = fleet_run.Bench(sc, "exp3-enhanced", tmp_path, "realtime", "auto")
    try:
        bench.start()
        time.sleep(1.0)
        assert bench.sim is not None
        os.kill(bench.sim.proc.pid, signal.SIGKILL)
        time.sleep(2.5)  # > the heartbeat timeout and the hold (firmware.runtime.drive_hold)
        assert all(fw.proc.poll() is None for fw in bench.firmwares)
        bench.supervise()
    finally:
        bench.stop()
    assert bench.failure is not None and "robot_sim" in bench.failure
    for rid in ("0", "1"):
        st = json.loads((tmp_path / f"firmware{rid}.json").read_text())
        assert "silent" in st["loop"]["fault"]


@pytest.mark.realtime
def test_vcan_command_reports_a_kernel_without_can(fleet: FleetRun) -> None:
    from hil.canbus.buses import kernel_has_socketcan

    if kernel_has_socketcan():
        pytest.skip("this kernel has SocketCAN; the vcan tests cover it")  # not CI here: no CAN in CI's kernel
    r = fleet("run", "exp3-enhanced", "--transport", "socketcan")
    assert r.returncode == 2 and "SocketCAN" in r.stderr


@pytest.mark.realtime
def test_ctrl_c_stops_everything_and_reports(tmp_path: Path) -> None:
    out = tmp_path / "run"
    proc = fleet_popen("run", "square", "--out", out)
    try:
        deadline = time.monotonic() + 60
        while not (out / "sim-spec.json").exists() and time.monotonic() < deadline:
            time.sleep(0.2)
        time.sleep(4.0)  # firmwares up and running
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 1
    rep = json.loads((out / "report.json").read_text())
    assert rep["failure"] == "interrupted (Ctrl-C)"
    assert _processes_naming(out) == []  # every child's command line names the run's folder


def test_lockstep_under_an_impaired_network_is_exact_and_equals_the_reference(tmp_path: Path) -> None:
    """The simulated radio drops and delays the same messages in the HIL fleet as in the reference
    engine (same seed), and a lockstep run under it reproduces exactly."""
    sc = scenario.with_network(scenario.load("exp3-enhanced"), 0.2, 50.0, 10.0, 4)
    runs = []
    for name in ("a", "b"):
        res = fleet_run.run(sc, "exp3-enhanced", tmp_path / name, "lockstep", "auto")
        assert res.failure is None, res.failure
        runs.append(res.report)
    ta, tb = _truth(tmp_path / "a"), _truth(tmp_path / "b")
    np.testing.assert_array_equal(ta["pose_1"], tb["pose_1"])
    assert runs[0]["network"] == runs[1]["network"] and runs[0]["network"]["1"]["dropped"] > 100
    ref = reference.run(sc)
    np.testing.assert_allclose(ta["pose_1"][:, :2], np.asarray(ref.pose[1])[:, :2], atol=1e-4)
    assert runs[0]["network"]["1"] == ref.network[1]  # the very same messages lost and delayed
    ideal = reference.run(scenario.load("exp3-enhanced"))
    assert np.max(np.abs(np.asarray(ideal.pose[1]) - np.asarray(ref.pose[1]))) > 1e-3  # and it did change the run


FAULTS = """
[[faults]]
robot = 2
at_s = 4.0
kind = "kill"

[[faults]]
robot = 3
at_s = 5.0
kind = "sensor_dropout"
duration_s = 1.0

[[faults]]
robot = 1
at_s = 8.0
kind = "drive_fault"
drive = "right"
"""


def test_planned_faults_in_lockstep_equal_the_reference_and_the_run_goes_on(tmp_path: Path) -> None:

    path = builtin_file(tmp_path, "square", 12.0, FAULTS, file="square-faults.toml")
    sc = scenario.load(str(path))
    res = fleet_run.run(sc, str(path), tmp_path / "run", "lockstep", "auto")
    assert res.failure is None, res.failure  # only planned faults: a clean run
    rep = res.report
    fate = rep["fates"]["robots"]
    assert fate["2"]["fate"] == "killed (planned)" and fate["2"]["t_s"] == 4.0
    assert fate["1"]["fate"] == "ended in fault (planned)" and fate["3"]["fate"] == fate["4"]["fate"] == "ran to the end"
    assert rep["loop"]["1"]["fault"] == "right drive EMCY 0x2310" and rep["loop"]["3"]["fault"] is None
    assert all(lp["lockstep_timeouts"] == {"pose": 0, "scan": 0, "neighbours": 0} for lp in rep["loop"].values())
    ref = reference.run(sc)
    # The survivors that hear robot 2 counted it missing on the next tick, in both engines.
    assert rep["fates"]["noticed_after_s"] == fates.fates(sc, ref, ref.deaths, ref.missing)["noticed_after_s"]
    assert rep["fates"]["noticed_after_s"]["1<-2"] == pytest.approx(sc.dt_s)
    assert rep["loop"]["1"]["neighbour_age_max_s"] == pytest.approx(sc.dt_s)  # lockstep: always last tick's
    truth = _truth(tmp_path / "run")
    for rid in (1, 2, 3, 4):  # the same faults at the same ticks in both engines
        np.testing.assert_allclose(truth[f"pose_{rid}"][:, :2], np.asarray(ref.pose[rid])[:, :2], atol=1e-3)


@pytest.mark.realtime
def test_an_unplanned_death_does_not_end_the_run_but_fails_it(tmp_path: Path) -> None:
    sc = scenario.load("exp3-enhanced")
    bench = fleet_run.Bench(sc, "exp3-enhanced", tmp_path, "realtime", "auto")
    try:
        bench.start()
        time.sleep(2.0)
        os.kill(next(c for c in bench.firmwares if c.robot == 1).proc.pid, signal.SIGKILL)  # unannounced
        bench.supervise()
    finally:
        bench.stop()
    assert bench.failure is None  # the run went on to the world's end
    rep = bench.collect()
    f = rep["fates"]["robots"]["1"]
    assert f["fate"] == "died (unplanned)" and f["exit_code"] == -9
    assert rep["ticks"] == sc.ticks and bench.unplanned_deaths  # -> exit code 1 from `fleet run`
    # Its drives' RPDO watchdog (100 ms) stopped the wheels; unlimited wheels stop at once.
    assert "watchdog" in rep["sim_faults"]["1"]


@pytest.mark.realtime
def test_a_planned_kill_in_realtime_stops_the_wheels_within_the_watchdog(tmp_path: Path) -> None:
    path = tmp_path / "kill.toml"
    from importlib import resources

    path.write_text(
        resources.files("hil.scenario.builtins").joinpath("exp3-enhanced.toml").read_text()
        + '\n[[faults]]\nrobot = 1\nat_s = 5.0\nkind = "kill"\n'
    )
    res = fleet_run.run(scenario.load(str(path)), str(path), tmp_path / "run", "realtime", "auto")
    assert res.failure is None, res.failure
    f = res.report["fates"]["robots"]["1"]
    assert f["fate"] == "killed (planned)" and f["t_s"] is not None
    # The timing figure itself is reported (README); here only that the watchdog, not the end of the run, stopped it.
    assert f["wheels_stopped_after_s"] is not None and f["wheels_stopped_after_s"] < 1.0


def _descendants(pid: int) -> list[int]:
    kids: list[int] = []
    for task in Path(f"/proc/{pid}/task").iterdir():
        try:
            kids += [int(x) for x in (task / "children").read_text().split()]
        except OSError:
            pass
    return kids + [d for k in kids for d in _descendants(k)]


def _argv(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
    except OSError:
        return ""


def _freeze(first: list[int], then: list[int], for_s: float = 0.6, lag_s: float = 0.05) -> None:
    """Every process of ``first`` and ``then`` stopped at once for ``for_s``; ``first`` resumed
    ``lag_s`` before ``then``."""
    for d in [*first, *then]:
        os.kill(d, signal.SIGSTOP)
    time.sleep(for_s)
    for d in first:
        os.kill(d, signal.SIGCONT)
    time.sleep(lag_s)
    for d in then:
        os.kill(d, signal.SIGCONT)


@pytest.mark.realtime
def test_a_frozen_machine_faults_no_robot_in_realtime(tmp_path: Path) -> None:
    """A hypervisor that takes both vCPUs for 0.6 s stops robot_sim and every firmware together
    (as in a CI run, and in two soak runs of twenty: every robot faulted). Played here by SIGSTOP
    of all of them at once, twice: at t = 2 s the firmwares resume 50 ms before robot_sim (their
    first tick sees every drive silent for 0.65 s), at t = 4 s robot_sim resumes first (its
    watchdog sees an RPDO gap of 0.65 s). Neither side counts a silence it did not run through:
    no robot faults, and each side records what it forgave. The single frozen firmware of the
    test below still faults."""
    out = tmp_path / "run"
    p = fleet_popen("run", "exp3-enhanced", "--duration", "6", "--gcs", "none", "--insecure", "--out", out)
    assert p.stderr is not None
    err: list[str] = []
    try:
        for mark in ("t = 2.00 /", "t = 4.00 /"):
            for line in p.stderr:
                err.append(line)
                if mark in line:
                    break
            procs = [d for d in _descendants(p.pid) if "-m robot_sim --spec" in _argv(d) or "firmware" in _argv(d)]
            firmwares = [d for d in procs if "firmware" in _argv(d)]
            sim = [d for d in procs if d not in firmwares]
            assert len(firmwares) == 2 and len(sim) == 1, [_argv(d) for d in procs]
            _freeze(firmwares, sim) if mark.startswith("t = 2") else _freeze(sim, firmwares)
        err += p.stderr.readlines()
    finally:
        if p.poll() is None:
            for d in _descendants(p.pid):
                os.kill(d, signal.SIGCONT)  # never leave a stopped child behind
        p.wait(timeout=120)
    assert p.returncode == 0, "".join(err)[-3000:]
    rep = json.loads((out / "report.json").read_text())
    forgiven = rep["robot_sim"]["watchdog_forgiven"]
    assert rep["robot_sim"]["watchdog"] == [], rep["robot_sim"]["watchdog"]
    assert {(f["robot"], f["node"]) for f in forgiven} == {(0, 1), (0, 2), (1, 1), (1, 2)}, forgiven
    assert all(f["gap_s"] > 0.6 and 0.55 < f["robot_sim_stalled_s"] <= f["gap_s"] for f in forgiven), forgiven
    for rid in ("0", "1"):
        lp = rep["loop"][rid]
        assert lp["fault"] is None and 1.1 < lp["own_stall_s"] < 1.5, lp  # two freezes of 0.6 s (0.65 s for one)


@pytest.mark.realtime
def test_a_frozen_emulator_holds_the_robots_and_faults_none(tmp_path: Path) -> None:
    """robot_sim alone stopped for 0.6 s, the firmwares running (on this machine the host once
    held robot_sim's vCPU so for 0.5 s, and every robot faulted "drive silent"). Each firmware
    holds its robot (both wheels at zero) when the heartbeats stop, and releases it when a drive
    comes back in operation enabled: the run passes, the holds are in the report."""
    out = tmp_path / "run"
    p = fleet_popen("run", "exp3-enhanced", "--duration", "5", "--gcs", "none", "--insecure", "--out", out)
    assert p.stderr is not None
    err: list[str] = []
    try:
        for line in p.stderr:
            err.append(line)
            if "t = 2.00 /" in line:
                break
        sim = [d for d in _descendants(p.pid) if "-m robot_sim --spec" in _argv(d)]  # not its CPU probes
        assert len(sim) == 1
        _freeze(sim, [])
        err += p.stderr.readlines()
    finally:
        if p.poll() is None:
            for d in _descendants(p.pid):
                os.kill(d, signal.SIGCONT)
        p.wait(timeout=120)
    assert p.returncode == 0, "".join(err)[-3000:]
    said = " ".join("".join(err).split())  # the progress lines, as wrapped for the terminal
    for rid in ("0", "1"):  # each hold and release said when it came
        assert re.search(rf"robot {rid} at t = [\d.]+ s: (left|right) drive silent 0\.\d+ s, held \(wheels at zero\)", said), said
        assert re.search(rf"robot {rid} at t = [\d.]+ s: (left|right) drive back, released after 0\.\d+ s", said), said
    rep = json.loads((out / "report.json").read_text())
    assert rep["robot_sim"]["watchdog"] == []  # the RPDOs it did not read were judged by their arrival
    for rid in ("0", "1"):
        holds = rep["loop"][rid]["drive_holds"]
        assert rep["loop"][rid]["fault"] is None and holds["released"] >= 1 and holds["total"] == holds["released"], holds
        assert all(0.35 < h["silent_s"] < 0.7 and h["held_s"] < 0.5 for h in holds["last"]), holds
        assert sorted(h["drive"] for h in holds["last"]) == ["left", "right"], holds  # one hold each for one silence


@pytest.mark.realtime
def test_realtime_faults_freeze_and_a_lossy_bus(tmp_path: Path) -> None:
    from importlib import resources

    from hil.canbus.buses import BusError

    extra = """
[[faults]]
robot = 1
at_s = 3.0
kind = "freeze"
duration_s = 0.5

[[faults]]
robot = 0
at_s = 5.0
kind = "can_loss"
duration_s = 2.0
ratio = 0.3
"""
    path = tmp_path / "rt-faults.toml"
    path.write_text(resources.files("hil.scenario.builtins").joinpath("exp3-enhanced.toml").read_text() + extra)
    sc = scenario.load(str(path))
    with pytest.raises(BusError, match="realtime"):
        fleet_run.Bench(sc, str(path), tmp_path / "ls", "lockstep", "auto")
    res = fleet_run.run(sc, str(path), tmp_path / "run", "realtime", "auto")
    assert res.failure is None, res.failure  # planned faults only
    rep = res.report
    # Frozen for 0.5 s: its drives' watchdog faulted them; thawed, the firmware saw it and held the robot.
    assert "watchdog" in rep["sim_faults"]["1"] and rep["loop"]["1"]["fault"].endswith("EMCY 0x8250")
    assert rep["fates"]["robots"]["1"]["fate"] == "ended in fault (planned)"
    # The stall it lived through: frozen while sleeping to a deadline, that tick starts 0.5 s late;
    # frozen inside a tick, the loop counts the ~50 periods it missed and starts on time again.
    lp1 = rep["loop"]["1"]
    assert lp1["period_error_max_s"] > 0.4 or lp1["overruns"] >= 40, lp1
    # The lossy bus cost the leader TPDOs (30 % for 2 s), not its drives: no fault there.
    assert rep["loop"]["0"]["tpdo_timeouts"] > 20 and rep["loop"]["0"]["fault"] is None
    # Those answers were lost, not late (a lost one is missed by one tick each: at most the timeouts).
    lost = rep["loop"]["0"]["tpdo_lost"]
    assert all(20 < n <= rep["loop"]["0"]["tpdo_timeouts"] for n in lost.values()), lost
    assert "0" not in rep["sim_faults"]
    ref = report_of_reference(sc)
    assert ref["faults_not_played"] == ["freeze of robot 1 at 3 s", "can_loss of robot 0 at 5 s"]


def report_of_reference(sc: scenario.Scenario) -> dict:
    from hil.engine import report

    return report.build(sc, reference.run(sc), "sim")


@pytest.mark.realtime
def test_the_safety_layer_acts_the_same_in_lockstep_and_keeps_a_realtime_fleet_apart(tmp_path: Path) -> None:
    """tailgate: a follower told to drive into its leader. The HIL firmwares' safety layers act on
    the same ticks as the reference engine's, and in realtime under loss they still keep apart."""
    sc = scenario.load("tailgate")
    res = fleet_run.run(sc, "tailgate", tmp_path / "ls", "lockstep", "auto")
    assert res.failure is None, res.failure
    ref = reference.run(sc)
    np.testing.assert_allclose(_truth(tmp_path / "ls")["pose_1"][:, :2], np.asarray(ref.pose[1])[:, :2], atol=1e-4)
    assert res.report["safety"]["1"]["active_ticks"] == ref.safety[1]["active_ticks"] > 100
    assert res.report["metrics"]["collisions"] == 0
    impaired = scenario.with_network(sc, 0.2, 50.0, 10.0, 1)
    rt = fleet_run.run(impaired, "tailgate", tmp_path / "rt", "realtime", "auto")
    assert rt.failure is None, rt.failure
    assert rt.report["metrics"]["collisions"] == 0 and rt.report["metrics"]["min_interrobot_distance_m"] > 0.6
    assert rt.report["safety"]["1"]["active_ticks"] > 100


@pytest.mark.realtime
def test_a_fleet_whose_robots_all_fault_ends_at_once_with_exit_3(tmp_path: Path) -> None:
    """Each robot's left drive reports a fault (an EMCY on its bus, sent from outside with
    python-can, as a real drive's over-current would be): each fault is on the progress output
    as it happens with the robot and the sim time, the report gives each its t_s, and once every
    robot is in fault the run ends at once (not 30 s later) with exit 3."""
    out = tmp_path / "run"
    proc = fleet_popen("run", "exp3-enhanced", "--duration", "30", "--out", out, "--gcs", "none", "--insecure", "--no-record")
    try:
        deadline = time.monotonic() + 120
        # the firmwares' first statistics checkpoint: their loops are running
        while not all((out / f"firmware{rid}.json").exists() for rid in (0, 1)):
            assert proc.poll() is None and time.monotonic() < deadline, (
                proc.stderr.read() if proc.poll() is not None else "slow start"
            )
            time.sleep(0.2)
        time.sleep(1.0)
        t_sent = time.monotonic()
        for b in json.loads((out / "can" / "listener.json").read_text()):
            bus = can.Bus(interface=b["interface"], channel=b["channel"])
            try:  # node 1 (the left drive): EMCY 0x2310 (continuous over-current), error register 0x02
                bus.send(can.Message(arbitration_id=0x081, data=[0x10, 0x23, 0x02, 0, 0, 0, 0, 0], is_extended_id=False))
            finally:
                bus.shutdown()
        stdout, stderr = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    took = time.monotonic() - t_sent
    assert proc.returncode == 3, stderr[-2000:]
    assert took < 25.0  # at once: not the remaining ~28 s of the world
    for rid in (0, 1):
        assert re.search(rf"robot {rid} FAULT at t = \d+\.\d\d s: left drive EMCY 0x2310", stderr), stderr[-2000:]
    rep = json.loads((out / "report.json").read_text())
    assert rep["ended_early"]["t_s"] < 29.0
    for rid in ("0", "1"):
        fate = rep["fates"]["robots"][rid]
        assert fate["fate"] == "ended in fault (unplanned)" and fate["why"] == "left drive EMCY 0x2310"
        assert fate["t_s"] is not None and 0.5 < fate["t_s"] <= rep["ended_early"]["t_s"] + 0.5
        assert rep["loop"][rid]["fault_t_s"] is not None
