"""``python -m robot_sim.cpu_probe --cpu N --ring FILE``: the times this machine's CPU N ran
nothing of ours at all, for the RPDO watchdog's verdict (robot_sim.watchdog_judge).

A host can hold one vCPU of a VM for 0.1-0.5 s while the other runs on. The process on the held
vCPU (a firmware; robot_sim) does not run, and the guest often books none of it as steal: a
sampler at FIFO 50 saw robot_sim's loop thread "running" through such a stall, its phases 20-60
times their length, with /proc/stat's steal counter still. A process pinned to the CPU at a
priority above everything of the fleet, waking every PERIOD_S, is late exactly when that CPU
was held (or the kernel did not let it run, which is the machine's doing too). Its late
wake-ups, over HELD_S, are the CPU's held intervals.

robot_sim starts one per CPU in realtime (when it runs at a real-time policy itself), and ends
them; each also ends with its parent (PR_SET_PDEATHSIG). The ring is a small file both sides map:
a header (intervals ever written, their total and longest [s]) and the last RING intervals as
(start, end) on the monotonic clock, which every process of the machine shares."""

from __future__ import annotations

import argparse
import ctypes
import mmap
import os
import select
import signal
import struct
import subprocess
import sys
import time
from collections.abc import Iterable
from pathlib import Path

from robot_sim.memory_lock import leave_real_time

PERIOD_S = 0.005
HELD_S = 0.02  # a wake-up this late: the CPU was held (a loop's stall threshold is 5 ms; this is well above jitter)
PRIORITY = 90  # above every process of the fleet (robot_sim 25, the bench's planned acts 40)
RING = 64
_HEADER = struct.Struct("<Qdd")  # count, total_s, max_s
_INTERVAL = struct.Struct("<dd")  # start, end (monotonic)
SIZE = _HEADER.size + RING * _INTERVAL.size
PR_SET_PDEATHSIG = 1


def overlap_s(intervals: Iterable[tuple[float, float]], start: float, end: float) -> float:
    """How much of [start, end] the intervals cover, each summed (two that overlap count twice)."""
    return sum(max(0.0, min(b, end) - max(a, start)) for a, b in intervals)


class HeldRing:
    """One CPU's ring, mapped: written by its probe, read by robot_sim."""

    def __init__(self, path: Path, create: bool = False) -> None:
        fd = os.open(path, os.O_RDWR | (os.O_CREAT | os.O_TRUNC if create else 0), 0o644)
        try:
            if create:
                os.ftruncate(fd, SIZE)
            self._m = mmap.mmap(fd, SIZE)
        finally:
            os.close(fd)

    def append(self, start: float, end: float) -> None:
        count, total, longest = _HEADER.unpack_from(self._m, 0)
        # the slot first, then the count: a reader never takes a slot being written (it skips the oldest)
        _INTERVAL.pack_into(self._m, _HEADER.size + (count % RING) * _INTERVAL.size, start, end)
        _HEADER.pack_into(self._m, 0, count + 1, total + end - start, max(longest, end - start))

    def summary(self) -> tuple[int, float, float]:
        count, total, longest = _HEADER.unpack_from(self._m, 0)
        return count, total, longest

    def intervals(self) -> list[tuple[float, float]]:
        count = _HEADER.unpack_from(self._m, 0)[0]
        first = max(0, count - RING + 1)
        return [_INTERVAL.unpack_from(self._m, _HEADER.size + (i % RING) * _INTERVAL.size) for i in range(first, count)]

    def close(self) -> None:
        self._m.close()


class HeldCpus:
    """Every CPU's ring; how much of an interval the host held a CPU for (the most of any one)."""

    def __init__(self, paths: list[Path]) -> None:
        self.paths = paths
        self._rings: dict[Path, HeldRing] = {}

    def _ring(self, path: Path) -> HeldRing | None:
        if path not in self._rings:
            try:
                self._rings[path] = HeldRing(path)
            except (OSError, ValueError):
                return None  # its probe has not made it yet
        return self._rings[path]

    def held(self, start: float, end: float) -> float:
        best = 0.0
        for p in self.paths:
            ring = self._ring(p)
            if ring is not None:
                best = max(best, overlap_s(ring.intervals(), start, end))
        return best

    def summary(self) -> dict[str, dict[str, float]]:
        out = {}
        for p in self.paths:
            ring = self._ring(p)
            if ring is not None:
                count, total, longest = ring.summary()
                # keyed by the CPU's number (the ring's name, cpu<N>.held), not its place in the list
                out[p.stem.removeprefix("cpu")] = {"count": count, "total_s": round(total, 4), "max_s": round(longest, 4)}
        return out

    def close(self) -> None:
        for r in self._rings.values():
            r.close()
        self._rings.clear()


READY_S = 30.0  # a probe's start-up (an interpreter; seconds in a software-emulated VM)


def start_probes(directory: Path) -> tuple[list[subprocess.Popen[str]], HeldCpus]:
    """One probe per CPU this process may run on, started together, each ready (its ring made)
    on return; their rings ``cpu<N>.held`` in ``directory``."""
    cpus = sorted(os.sched_getaffinity(0))
    paths = [directory / f"cpu{cpu}.held" for cpu in cpus]
    procs = [
        subprocess.Popen(
            [sys.executable, "-m", "robot_sim.cpu_probe", "--cpu", str(cpu), "--ring", str(path)],
            stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            text=True,
        )  # fmt: skip
        for cpu, path in zip(cpus, paths, strict=True)
    ]
    for cpu, proc in zip(cpus, procs, strict=True):
        assert proc.stdout is not None
        ready, _, _ = select.select([proc.stdout], [], [], READY_S)
        if not ready or not proc.stdout.readline().strip():
            end_probes(procs)
            raise OSError(f"robot_sim.cpu_probe for CPU {cpu} did not start (exit {proc.poll()})")
    return procs, HeldCpus(paths)


def end_probes(procs: list[subprocess.Popen[str]]) -> None:
    for proc in procs:
        if proc.poll() is None:
            proc.terminate()
    for proc in procs:
        try:
            proc.wait(timeout=5.0)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def probe(ring: HeldRing, stop: list[bool]) -> None:
    nxt = time.monotonic()
    while not stop[0]:
        nxt += PERIOD_S
        left = nxt - time.monotonic()
        if left > 0:
            time.sleep(left)
        now = time.monotonic()
        if now - nxt > HELD_S:
            ring.append(nxt, now)  # from when it should have woken: the CPU ran nothing of ours since
        if now - nxt > PERIOD_S:
            nxt = now  # no burst of catch-up wake-ups after a hold


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m robot_sim.cpu_probe", description=__doc__.split("\n\n")[0])
    p.add_argument("--cpu", type=int, required=True)
    p.add_argument("--ring", type=Path, required=True)
    p.add_argument("--priority", type=int, default=PRIORITY)
    a = p.parse_args(argv)
    parent = os.getppid()
    ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGTERM)
    if os.getppid() != parent:
        return 0  # the parent was gone before the signal was asked for
    os.sched_setaffinity(0, {a.cpu})
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(a.priority))
    except PermissionError:
        print("cpu_probe: needs SCHED_FIFO (root): a probe below the fleet measures the fleet", file=sys.stderr)
        return 1
    ring = HeldRing(a.ring, create=True)
    stop = [False]
    signal.signal(signal.SIGTERM, lambda *_: stop.__setitem__(0, True))
    print('{"ready": true}', flush=True)
    probe(ring, stop)
    # Closing and the interpreter's teardown (several ms) at FIFO 90, pinned to its CPU, held
    # both CPUs at once from the firmwares still ticking after the world's end: nearly every
    # robot stalled 5-18 ms there. Done as a normal process, nothing of the fleet waits for it.
    leave_real_time()
    ring.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
