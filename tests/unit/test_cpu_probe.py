"""robot_sim's per-CPU probes (robot_sim.cpu_probe): a probe pinned to a CPU above the fleet is
late only when that CPU ran nothing of ours, and its ring says when. A probe stopped by SIGSTOP
is late the same way a probe on a held vCPU is, so the test holds one so."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from robot_sim.cpu_probe import RING, HeldCpus, HeldRing, end_probes, start_probes


def test_the_ring_keeps_the_latest_intervals_and_counts_them_all(tmp_path: Path) -> None:
    w = HeldRing(tmp_path / "cpu0.held", create=True)
    r = HeldCpus([tmp_path / "cpu0.held", tmp_path / "cpu1.held"])  # cpu1's probe never came
    for k in range(RING + 10):
        w.append(float(k), k + 0.5)
    assert r.summary() == {"0": {"count": RING + 10, "total_s": (RING + 10) * 0.5, "max_s": 0.5}}
    # the latest RING - 1 (the oldest slot may be being overwritten), over a window
    assert r.held(RING + 7.0, RING + 9.25) == pytest.approx(0.5 + 0.5 + 0.25)
    assert r.held(0.0, 10.0) == 0.0  # long overwritten
    w.close()
    r.close()


@pytest.mark.skipif(os.geteuid() != 0, reason="the probes run at SCHED_FIFO (root, as in CI)")
def test_a_probe_that_could_not_run_records_when(tmp_path: Path) -> None:
    procs, held = start_probes(tmp_path)
    try:
        assert len(procs) == len(os.sched_getaffinity(0))
        p0 = procs[0]
        time.sleep(0.1)
        assert held.held(0.0, time.monotonic()) == 0.0  # an idle machine holds nothing
        t0 = time.monotonic()
        os.kill(p0.pid, signal.SIGSTOP)
        time.sleep(0.25)
        os.kill(p0.pid, signal.SIGCONT)
        time.sleep(0.05)
        assert 0.2 < held.held(t0, time.monotonic()) < 0.35
        assert held.summary()["0"]["count"] == 1
    finally:
        end_probes(procs)
        held.close()
    assert all(p.poll() is not None for p in procs)


@pytest.mark.skipif(os.geteuid() != 0, reason="the probes run at SCHED_FIFO (root, as in CI)")
def test_the_probes_end_with_a_robot_sim_that_was_killed(tmp_path: Path) -> None:
    code = (
        "import json, os, sys\nfrom pathlib import Path\nfrom robot_sim.cpu_probe import start_probes\n"
        f"procs, _ = start_probes(Path({str(tmp_path)!r}))\nprint(json.dumps([p.pid for p in procs]), flush=True)\n"
        "os.kill(os.getpid(), 9)\n"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    pids = json.loads(r.stdout)
    assert pids
    deadline = time.monotonic() + 5.0
    while any(_alive(p) for p in pids) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not any(_alive(p) for p in pids)


def _alive(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False
