"""robot_sim's per-CPU probes (robot_sim.cpu_probe): a probe pinned to a CPU above the fleet is
late only when that CPU ran nothing of ours, and its ring says when. A probe stopped by SIGSTOP
is late the same way a probe on a held vCPU is, so the test holds one so."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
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


@pytest.mark.skipif(os.geteuid() != 0, reason="the probes run at SCHED_FIFO (root, as in CI)")
def test_a_stopped_probe_ends_as_a_normal_process(tmp_path: Path) -> None:
    """A probe runs above the whole fleet, pinned to its CPU; what it does once told to stop
    (closing its ring, the interpreter's teardown) must not: at its priority that held every CPU
    at once from the firmwares still ticking after the world's end."""
    code = (
        "import os, sys\nimport robot_sim.cpu_probe as p\n"
        f"rc = p.main(['--cpu', '0', '--ring', {str(tmp_path / 'cpu0.held')!r}])\n"
        "print('policy', os.sched_getscheduler(0), 'fifo', os.SCHED_FIFO, flush=True)\nsys.exit(rc)\n"
    )
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    assert proc.stdout is not None
    try:
        assert json.loads(proc.stdout.readline()) == {"ready": True}
        assert os.sched_getscheduler(proc.pid) == os.SCHED_FIFO  # above the fleet while it probes
        proc.terminate()
        out, _ = proc.communicate(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    _, policy, _, fifo = out.split()
    assert proc.returncode == 0 and int(policy) == os.SCHED_OTHER != int(fifo)


@pytest.mark.skipif(os.geteuid() != 0, reason="SCHED_FIFO needs root (as in CI)")
def test_robot_sim_writes_its_truth_below_the_fleet_while_its_bus_reader_keeps_its_priority() -> None:
    """After the world's end robot_sim's main thread writes truth.npz (17 ms for a 130 s square,
    0.3 s for an hour) while the firmwares still tick: it drops to the normal policy for that.
    Its bus reader thread, made before at the same FIFO priority, still answers their SYNCs at it."""
    from robot_sim.memory_lock import leave_real_time

    seen: dict[str, int] = {}

    def main_thread() -> None:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(25))
        reader_ready, lowered = threading.Event(), threading.Event()

        def reader() -> None:  # created at FIFO 25, as the bus reader is at the world's end
            reader_ready.set()
            lowered.wait(5.0)
            seen["reader"] = os.sched_getscheduler(0)

        t = threading.Thread(target=reader)
        t.start()
        reader_ready.wait(5.0)
        leave_real_time()
        seen["main"] = os.sched_getscheduler(0)
        lowered.set()
        t.join(5.0)

    m = threading.Thread(target=main_thread)  # not pytest's own thread: that one stays as it is
    m.start()
    m.join(10.0)
    assert seen == {"main": os.SCHED_OTHER, "reader": os.SCHED_FIFO}
    assert os.sched_getscheduler(0) == os.SCHED_OTHER  # the test's thread was never touched
