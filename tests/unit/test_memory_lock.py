"""A real-time process locks its memory (mlockall with MCL_ONFAULT), so the kernel cannot reclaim
the code pages its loop runs from (firmware.runtime.realtime, robot_sim.memory_lock). Each case
runs in a process of its own: a lock is the whole process's, and this one must stay unlocked."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.skipif(os.geteuid() != 0, reason="locking without a limit needs CAP_IPC_LOCK (root, as in CI)")

STATUS = """
def status(field):
    for line in open("/proc/self/status"):
        if line.startswith(field + ":"):
            return int(line.split()[1])
"""


def _run(code: str) -> list[str]:
    r = subprocess.run([sys.executable, "-c", STATUS + code], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    return r.stdout.split()


def test_the_firmware_locks_what_it_has_and_what_it_touches_later() -> None:
    locked, before, after, rss_growth_kib = _run("""
from firmware.runtime.realtime import lock_memory
before = status("VmLck")
rss0 = status("VmRSS")
ok = lock_memory()
locked = status("VmLck")
block = bytearray(64 << 20)  # a mapping made after the lock is locked too (MCL_FUTURE)
print(ok, before, status("VmLck") - locked, status("VmRSS") - rss0)
""")
    assert locked == "True" and before == "0"
    assert int(after) >= 64 << 10  # kiB: the new 64 MiB mapping is under the lock
    # MCL_ONFAULT: the lock made nothing resident that was not; the bytearray's zeroed pages are
    assert int(rss_growth_kib) < 80 << 10


def test_robot_sim_locks_only_at_a_real_time_policy() -> None:
    normal, fifo, locked_kib = _run("""
import os
from robot_sim.memory_lock import lock_memory_if_realtime
normal = lock_memory_if_realtime()
os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))  # as the bench sets it, from outside
print(normal, lock_memory_if_realtime(), status("VmLck"))
""")
    assert normal == "False" and fifo == "True" and int(locked_kib) > 0


def _on_a_disk(tmp_path: Path) -> Path:
    """tmp_path, or this checkout when tmp_path is in memory (tmpfs pages are never read back)."""
    mounts = [line.split() for line in Path("/proc/mounts").read_text().splitlines()]
    fs = max((m for m in mounts if str(tmp_path.resolve()).startswith(m[1])), key=lambda m: len(m[1]))[2]
    return Path(__file__).parent if fs in ("tmpfs", "ramfs") else tmp_path


def test_the_bench_counts_the_pages_a_process_waited_on_the_disk_for(tmp_path: Path) -> None:
    """report.json resources.major_faults: a page read back from the disk is a major fault."""
    from hil.run.resources import CpuMeter

    data = _on_a_disk(tmp_path) / f"pages-{os.getpid()}.bin"
    data.write_bytes(os.urandom(64 * 4096))
    child = subprocess.Popen([sys.executable, "-c", """
import mmap, os, sys
sys.stdin.readline()
fd = os.open(sys.argv[1], os.O_RDONLY)
os.fsync(fd)
os.posix_fadvise(fd, 0, 0, os.POSIX_FADV_DONTNEED)  # out of the page cache: the next read waits on the disk
m = mmap.mmap(fd, 0, prot=mmap.PROT_READ)
sum(m[i] for i in range(0, len(m), 4096))
print("done", flush=True)
sys.stdin.readline()
""", str(data)], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)  # fmt: skip
    assert child.stdin is not None and child.stdout is not None
    try:
        meter = CpuMeter()
        meter.start([child.pid], {child.pid: "reader"})
        meter.sample()
        assert meter.major_faults() == {"reader": 0}
        child.stdin.write("go\n")
        child.stdin.flush()
        assert child.stdout.readline().strip() == "done"
        meter.sample()
        assert meter.major_faults()["reader"] >= 1
    finally:
        child.kill()
        child.wait()
        data.unlink()
