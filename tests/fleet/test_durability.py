"""Process deaths lose nothing: SIGKILL of a firmware, of the CAN listener, of robot_sim, and of
`fleet run` itself. What each leaves on disk stays readable to at most a second before the
kill, and a killed `fleet run` leaves no process, namespace or link of its own behind."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import time
from pathlib import Path

import can
import pytest
from fleet_cli import fleet_popen
from pymavlink import mavutil
from scenario_files import builtin_file

from hil import scenario
from hil.record import mcap_read
from hil.run import fleet_run

pytestmark = pytest.mark.fleet

# A checkpoint handed to the firmware's writer thread is on disk within this (it runs at the
# loop's priority)
WRITE_S = 0.2


def _square(tmp_path: Path, duration_s: float, extra: str = "") -> Path:
    return builtin_file(tmp_path, "square", duration_s, extra, file="sq.toml")


def _last_can_stamp(log: Path) -> float:
    stamps = [m.timestamp for m in can.LogReader(str(log))]  # every line must parse
    assert stamps
    return stamps[-1]


def _last_tlog_stamp(tlog: Path) -> float:
    mlog = mavutil.mavlink_connection(str(tlog))
    last = None
    while (m := mlog.recv_match()) is not None:
        last = m._timestamp
    assert last is not None
    return last


def _wait(pred, timeout_s: float) -> None:
    end = time.monotonic() + timeout_s
    while not pred():
        assert time.monotonic() < end, "timed out"
        time.sleep(0.05)


@pytest.mark.realtime
def test_sigkill_of_a_firmware_the_can_listener_and_robot_sim(tmp_path: Path) -> None:
    """In one realtime run: robot 2's firmware is SIGKILLed at 3 s (the scenario's planned kill),
    the CAN listener at about 4 s, robot_sim at about 6 s. The fleet goes on after the first two;
    the third ends the run, and the report is built from robot_sim's journal."""
    path = _square(tmp_path, 20.0, '\n[[faults]]\nrobot = 2\nat_s = 3.0\nkind = "kill"\n')
    bench = fleet_run.Bench(scenario.load(str(path)), str(path), tmp_path, "realtime", "auto")
    kills: dict[str, float] = {}
    t_at_kill = 0.0

    def at(t_s: float) -> bool:
        p = bench.sim_progress()
        return p is not None and p["t"] >= t_s

    try:
        bench.start()
        _wait(lambda: at(4.0), 30.0)
        assert bench.listener is not None
        bench.listener.proc.send_signal(signal.SIGKILL)
        kills["listener"] = time.time()
        _wait(lambda: at(6.0), 30.0)
        t_at_kill = bench.sim_progress()["t"]
        assert bench.sim is not None
        bench.sim.proc.send_signal(signal.SIGKILL)
        kills["robot_sim"] = time.time()
        bench.supervise()
    finally:
        bench.stop()
    rep = bench.collect()
    assert bench.failure is not None and "robot_sim exited with code -9" in bench.failure
    # robot_sim's trajectories, to within a second of its death
    assert rep["partial"]["until_s"] >= t_at_kill - 1.0
    rows = (tmp_path / "trajectories.csv").read_text().splitlines()
    assert len(rows) > 100 * (t_at_kill - 1.0)
    # the listener's logs: whole lines to within a second of its death, then nothing more
    assert rep["can_listener"].startswith("died")
    for rid in (1, 2, 3, 4):
        assert kills["listener"] - 1.0 <= _last_can_stamp(tmp_path / "can" / f"robot{rid}.log") <= kills["listener"] + 0.5
    # the killed firmware: its tlog and statistics to within a checkpoint (1 s) of its death, plus
    # the time its writer's thread takes to put a checkpoint on disk (a kill before that loses the
    # checkpoint: the last one may have been handed over a tick before the kill), WRITE_S at most
    # at the loop's priority; the tlog also loses up to the 0.1 s between two records of
    # its fastest stream
    died = next(c.marks["kill"] for c in bench.children if c.robot == 2)
    assert died["wall_s"] - 1.1 - WRITE_S <= _last_tlog_stamp(tmp_path / "mavlink" / "robot2.tlog") <= died["wall_s"] + 0.1
    st = json.loads((tmp_path / "firmware2.json").read_text())
    assert 300 - 100 * (1.0 + WRITE_S) <= st["loop"]["ticks"] <= 300  # the kill is at tick 300
    assert st["loop"]["stats_write_lag_max_ms"] < 1e3 * WRITE_S  # of the checkpoints it did write
    assert rep["fates"]["robots"]["2"]["fate"] == "killed (planned)"
    # the others went on after both deaths and their records reach robot_sim's
    for rid in (1, 3, 4):
        assert _last_tlog_stamp(tmp_path / "mavlink" / f"robot{rid}.tlog") >= kills["robot_sim"] - 1.0


def _zombie(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] == "Z"
    except OSError:
        return True


def _ours(tag: str) -> list[str]:
    ns = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True).stdout
    links = subprocess.run(["ip", "-o", "link", "show"], capture_output=True, text=True).stdout
    return [w for w in re.findall(r"cf\d+[-\w@]*", ns + links) if w.startswith(tag)]


@pytest.mark.skipif(os.geteuid() != 0 and not os.environ.get("CI"), reason="--hosts needs root (CI runs as root)")
@pytest.mark.realtime
def test_sigkill_of_fleet_run_leaves_no_process_namespace_or_link(tmp_path: Path) -> None:
    """`fleet run --hosts 2` killed with SIGKILL mid-run: its reaper ends every child, removes
    its namespaces and bridges, and writes a partial report; the trajectories and CAN logs reach
    to within a second of the kill."""
    path = _square(tmp_path, 60.0)
    out = tmp_path / "run"
    bench = fleet_popen("run", path, "--hosts", "2", "--gcs", "none", "--out", out, stdout=subprocess.DEVNULL)
    tag = f"cf{bench.pid}"
    last_t = 0.0
    try:
        assert bench.stderr is not None
        for line in bench.stderr:  # not a terminal: a progress line a second
            if m := re.search(r"t = ([\d.]+) /", line):
                last_t = float(m.group(1))
                if last_t >= 5.0:
                    break
        assert last_t >= 5.0 and _ours(tag), "the run did not get going"
        bench.send_signal(signal.SIGKILL)
        killed = time.time()
        # The recording as the killed bench left it (or, if its reaper was quick, as it rewrote it:
        # the file is replaced whole, so it is one or the other).
        cut = tmp_path / "cut.mcap"
        cut.write_bytes((out / "run.mcap").read_bytes())
    finally:
        bench.kill()
        bench.wait()
    _wait(lambda: "partial" in json.loads((out / "report.json").read_text() if (out / "report.json").exists() else "{}"), 30.0)
    reaped = json.loads((out / "reaper.log").read_text().splitlines()[-1])
    assert len(reaped["reaped"]) >= 1 + 4 + 1 + 2 * 2  # robot_sim, 4 firmwares, the rig gateway, a gateway and router per host
    assert all(
        not os.path.exists(f"/proc/{pid}") or "Z" in Path(f"/proc/{pid}/stat").read_text().split()[2] for pid in reaped["reaped"]
    )
    assert _ours(tag) == [] and reaped["removed"]["netns"]
    rep = json.loads((out / "report.json").read_text())
    assert "was killed" in rep["failure"] and rep["partial"]["until_s"] >= last_t - 1.0
    assert rep["metrics"]["collisions"] == 0
    for rid in (1, 2, 3, 4):
        assert _last_can_stamp(out / "can" / f"robot{rid}.log") >= killed - 1.0
    # The recording was flushed every sim second: readable (as a stream) to within 2.5 s of the
    # kill (the flush, the 0.5 s its writer stays behind the truth in realtime, its 0.1 s polls).
    counts, last_ns = mcap_read.salvage(cut)
    assert last_ns is not None and last_ns / 1e9 >= killed - 2.5, (counts, last_ns)
    assert counts["/tf"] >= 100 * 3 and all(counts[f"/robot{rid}/can"] > 0 for rid in (1, 2, 3, 4))
    # The reaper then wrote it again from the run's files, whole and indexed, to where the truth ends.
    whole: dict[str, int] = {}
    for m in mcap_read.messages(out / "run.mcap"):
        whole[m.topic] = whole.get(m.topic, 0) + 1
    rows = sum(1 for _ in (out / "trajectories.csv").open()) - 1  # a row per sample and robot
    assert 4 * whole["/tf"] == rows and rep["recording"]["rewritten_by_reaper"]
    assert all(whole[f"/robot{rid}/can"] >= counts[f"/robot{rid}/can"] for rid in (1, 2, 3, 4))
    killed_events = [
        m.value.message for m in mcap_read.messages(out / "run.mcap", {"/events"}) if "was killed" in m.value.message
    ]
    assert killed_events, "the recording does not say the run was killed"
