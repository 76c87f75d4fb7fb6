"""What a run's processes cost the machine, read from /proc (Linux): CPU time of every process
the bench started (all threads, user + system), its major page faults, and each process's peak
resident set (VmHWM) and locked memory (VmLck).

The bench snapshots CPU when the world's clock starts and when it ends, so ``cpu_s`` is the
fleet's loop alone (start-up and teardown excluded); divided by robots x ticks it is the CPU one
robot-tick costs over all processes (issue 11's figure).
"""

from __future__ import annotations

import os
import resource
import time
from collections.abc import Iterable

_TICK_S = 1.0 / os.sysconf("SC_CLK_TCK")


def _stat(pid: int) -> list[str] | None:
    """/proc/<pid>/stat's fields after the command name (fields[0] is proc(5)'s field 3), None once
    the process is gone."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()
    except (OSError, IndexError):
        return None


def _cpu(fields: list[str]) -> float:
    return (int(fields[11]) + int(fields[12])) * _TICK_S  # utime + stime, fields 14 and 15 of proc(5)


def _majflt(fields: list[str]) -> int:
    return int(fields[9])  # major page faults (a page read back from the disk), field 12 of proc(5)


def _realtime(fields: list[str]) -> bool:
    return int(fields[38]) in (os.SCHED_FIFO, os.SCHED_RR)  # policy, field 41


def cpu_s(pid: int) -> float | None:
    """utime + stime of a live process [s], None once it is gone."""
    fields = _stat(pid)
    return None if fields is None else _cpu(fields)


def realtime(pid: int) -> bool | None:
    """Whether a live process's main thread runs at a real-time policy (SCHED_FIFO or SCHED_RR),
    None once it is gone."""
    fields = _stat(pid)
    return None if fields is None else _realtime(fields)


RT_RUNTIME_FILES = ("/proc/sys/kernel/sched_rt_runtime_us", "/sys/fs/cgroup/cpu/cpu.rt_runtime_us")
RT_PERIOD_FILES = ("/proc/sys/kernel/sched_rt_period_us", "/sys/fs/cgroup/cpu/cpu.rt_period_us")


def rt_budget(cpus: int) -> dict[str, float] | None:
    """What the kernel lets real-time tasks have before it throttles them (every one stopped for
    the rest of the period): the system's setting and, under cgroup v1's real-time group
    scheduling, the root group's, the smaller; None when unlimited or unreadable. Over it, every
    SCHED_FIFO process of the fleet stops at once, each second, for period - runtime."""
    best: tuple[float, float] | None = None
    for runtime_file, period_file in zip(RT_RUNTIME_FILES, RT_PERIOD_FILES, strict=True):
        try:
            with open(runtime_file) as f, open(period_file) as g:
                runtime, period = int(f.read()), int(g.read())
        except (OSError, ValueError):
            continue
        if runtime >= 0 and period > 0 and (best is None or runtime / period < best[0] / best[1]):
            best = (runtime, period)
    if best is None:
        return None
    return {"runtime_us": best[0], "period_us": best[1], "pct": round(100.0 * cpus * best[0] / best[1], 1)}


def status_mib(pid: int, field: str) -> float | None:
    """A memory field of /proc/<pid>/status (VmHWM: peak resident, VmRSS: resident now) [MiB],
    None once the process is gone."""
    return statuses_mib(pid, (field,)).get(field)


def statuses_mib(pid: int, fields: tuple[str, ...]) -> dict[str, float]:
    """Several memory fields of /proc/<pid>/status in one read [MiB]; {} once the process is gone
    (VmLck: locked by mlock, which every real-time process of the fleet does)."""
    out: dict[str, float] = {}
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                name, _, rest = line.partition(":")
                if name in fields:
                    out[name] = int(rest.split()[0]) / 1024.0
    except (OSError, ValueError, IndexError):
        return {}
    return out


def own_cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


class CpuMeter:
    """CPU spent by this process and a set of children between ``start`` and ``stop``, in all and
    per process. A child that exits in between is counted up to its last reading (read them often
    enough: the bench reads at each supervision step)."""

    def __init__(self) -> None:
        self._first: dict[int, float] = {}
        self._last: dict[int, float] = {}
        self._majflt: dict[int, tuple[int, int]] = {}  # major page faults: first and last reading
        self._names: dict[int, str] = {}
        self._rt: set[int] = set()  # the processes seen at a real-time policy
        self._own0 = self._own1 = 0.0
        self._t0 = self._t1 = 0.0

    def start(self, pids: Iterable[int], names: dict[int, str] | None = None) -> None:
        self._own0 = self._own1 = own_cpu_s()
        self._t0 = self._t1 = time.monotonic()
        for p in pids:
            self._first_reading(p)
        self._names = dict(names or {})

    def add(self, pid: int, name: str) -> None:
        """Also count a process started later (from its first reading on)."""
        if self._first_reading(pid):
            self._names[pid] = name

    def _first_reading(self, pid: int) -> bool:
        fields = _stat(pid)
        if fields is None:
            return False
        self._first[pid] = self._last[pid] = _cpu(fields)
        self._majflt[pid] = (_majflt(fields), _majflt(fields))
        return True

    def sample(self) -> None:
        for p in self._first:
            fields = _stat(p)  # one read for both figures
            if fields is not None:
                self._last[p] = _cpu(fields)
                self._majflt[p] = (self._majflt[p][0], _majflt(fields))
                if p not in self._rt and _realtime(fields):  # a firmware takes its priority after start-up
                    self._rt.add(p)
        self._own1 = own_cpu_s()
        self._t1 = time.monotonic()

    @property
    def total_s(self) -> float:
        return self.total_without(())

    def total_without(self, names: tuple[str, ...]) -> float:
        """As total_s, leaving out the processes of these names."""
        own = self._own1 - self._own0
        return own + sum(self._last[p] - self._first[p] for p in self._first if self._names.get(p) not in names)

    def shares(self) -> dict[str, float]:
        """Each process's CPU over the span as a percentage of one core (the bench itself too)."""
        span = max(self._t1 - self._t0, 1e-9)
        out = {"bench": 100.0 * (self._own1 - self._own0) / span}
        for p in self._first:
            name = self._names.get(p, str(p))
            out[name] = out.get(name, 0.0) + 100.0 * (self._last[p] - self._first[p]) / span
        return {k: round(v, 2) for k, v in sorted(out.items())}

    def major_faults(self) -> dict[str, int]:
        """Each process's major page faults over the span: pages its code or data had to wait
        for the disk to bring back (a real-time process locks its memory so that it has none)."""
        out: dict[str, int] = {}
        for p, (first, last) in self._majflt.items():
            name = self._names.get(p, str(p))
            out[name] = out.get(name, 0) + last - first
        return dict(sorted(out.items()))

    def rt_share_pct(self) -> float:
        """The CPU of the processes seen at a real-time policy, as a percentage of one core."""
        span = max(self._t1 - self._t0, 1e-9)
        return round(sum(100.0 * (self._last[p] - self._first[p]) / span for p in self._rt), 2)
