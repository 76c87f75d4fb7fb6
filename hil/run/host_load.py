"""What the machine itself did to a run: the hypervisor's steal time (/proc/stat) and the kernel's
CPU pressure stall information (/proc/pressure/cpu), sampled through the run by a thread of the
bench. A firmware's stall that coincides with stolen time or with every runnable task waiting is
the platform's; one that does not is the fleet's own load (or the firmware's own code).

Memory is bounded whatever the run's length: totals, plus the samples of the run's first
FIRST_S seconds and a ring of the last RING_S seconds, kept to line stalls up against. The ring
is one preallocated array, 32 bytes a sample: as Sample objects an hour of them grew the bench
by 5 MiB over a soak's hour, which is a leak to anyone watching its memory.
"""

from __future__ import annotations

import bisect
import os
import threading
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from robot_sim.loop_health import steal_s  # the emulator reads the same counter

SAMPLE_S = 0.5
FIRST_S = 300.0
RING_S = 3600.0


def cpu_pressure_s() -> tuple[float, float] | None:
    """PSI totals for the CPU: (some, full) [s] — time at least one (every) runnable task waited."""
    try:
        with open("/proc/pressure/cpu") as f:
            lines = f.read().split("\n")
        some = int(lines[0].rsplit("total=", 1)[1]) / 1e6
        full = int(lines[1].rsplit("total=", 1)[1]) / 1e6 if len(lines) > 1 and "total=" in lines[1] else 0.0
        return some, full
    except (OSError, IndexError, ValueError):
        return None


@dataclass(frozen=True)
class Sample:
    wall_s: float  # end of the interval
    span_s: float
    steal_s: float  # stolen from all our vCPUs over the interval (2 vCPUs: up to 2 x span)
    pressure_s: float  # PSI "some" over the interval


class _Ring:
    """The latest ``size`` samples in one array (a row each: wall_s, span_s, steal_s, pressure_s)."""

    def __init__(self, size: int) -> None:
        self._a = np.zeros((size, 4))
        self._n = 0  # samples ever added; the next goes to row _n % size

    def append(self, s: Sample) -> None:
        self._a[self._n % len(self._a)] = (s.wall_s, s.span_s, s.steal_s, s.pressure_s)
        self._n += 1

    def ordered(self) -> np.ndarray:
        size = len(self._a)
        if self._n <= size:
            return self._a[: self._n]
        i = self._n % size
        return np.concatenate((self._a[i:], self._a[:i]))

    def __len__(self) -> int:
        return min(self._n, len(self._a))


class HostMonitor:
    def __init__(self) -> None:
        self._first: list[Sample] = []
        self._ring = _Ring(int(RING_S / SAMPLE_S))
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="host load", daemon=True)
        self._t0 = self._wall0 = 0.0
        self._s0: float | None = None
        self._p0: tuple[float, float] | None = None
        self.steal_total_s = 0.0
        self.pressure_total_s = 0.0
        self.full_total_s = 0.0
        self.worst: Sample | None = None
        self.cpus = os.cpu_count() or 1

    def start(self) -> None:
        self._t0, self._wall0 = time.monotonic(), time.time()
        self._s0, self._p0 = steal_s(), cpu_pressure_s()
        self._thread.start()

    def _run(self) -> None:
        last_t, last_s, last_p = self._t0, self._s0, self._p0
        while not self._stop.wait(SAMPLE_S):
            now, s, p = time.monotonic(), steal_s(), cpu_pressure_s()
            stolen = 0.0 if s is None or last_s is None else s - last_s
            waited = 0.0 if p is None or last_p is None else p[0] - last_p[0]
            full = 0.0 if p is None or last_p is None else p[1] - last_p[1]
            self.add(Sample(time.time(), now - last_t, stolen, waited), full)
            last_t, last_s, last_p = now, s, p

    def add(self, sample: Sample, full_s: float = 0.0) -> None:
        """One interval's figures (the sampling thread's; a test's own)."""
        self.steal_total_s += sample.steal_s
        self.pressure_total_s += sample.pressure_s
        self.full_total_s += full_s
        if self.worst is None or sample.steal_s > self.worst.steal_s:
            self.worst = sample
        if sample.wall_s - self._wall0 <= FIRST_S:
            self._first.append(sample)
        else:
            self._ring.append(sample)

    def stolen_share(self, sample: Sample | None) -> float | None:
        """The share of the machine's CPU time the hypervisor took over a sample's interval."""
        return None if sample is None or sample.span_s <= 0 else sample.steal_s / (sample.span_s * self.cpus)

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2 * SAMPLE_S + 1.0)

    def at(self, wall_s: float) -> Sample | None:
        """The sample whose interval holds this instant, if it is still kept."""
        walls = [s.wall_s for s in self._first]
        i = bisect.bisect_left(walls, wall_s)
        if i < len(self._first) and self._first[i].wall_s - self._first[i].span_s <= wall_s:
            return self._first[i]
        ring = self._ring.ordered()
        i = int(np.searchsorted(ring[:, 0], wall_s, side="left"))
        if i < len(ring) and ring[i, 0] - ring[i, 1] <= wall_s:
            return Sample(*(float(x) for x in ring[i]))
        return None

    def summary(self) -> dict[str, Any]:
        span = max(time.monotonic() - self._t0, 1e-9) if self._t0 else 0.0
        cpu_s = span * self.cpus
        return {
            "span_s": round(span, 3),
            "cpus": self.cpus,
            "steal_s": round(self.steal_total_s, 3),
            "steal_pct": round(100.0 * self.steal_total_s / cpu_s, 2) if cpu_s else None,
            "cpu_pressure_some_s": round(self.pressure_total_s, 3),
            "cpu_pressure_some_pct": round(100.0 * self.pressure_total_s / span, 2) if span else None,
            "cpu_pressure_full_s": round(self.full_total_s, 3),
            "worst_steal": None if self.worst is None else {
                "wall_s": self.worst.wall_s, "span_s": round(self.worst.span_s, 3), "steal_s": round(self.worst.steal_s, 3)
            },
        }  # fmt: skip

    def attribute(self, stall: dict[str, Any], coincident: int, robots: int) -> str:
        """Whose a stall (``wall_s``, ``late_ms``) looks like: the platform's (stolen time or
        every robot at once), or the fleet's own load."""
        s = self.at(float(stall["wall_s"]))
        if s is not None and s.steal_s * 1e3 >= 0.5 * float(stall["late_ms"]):
            return "host (steal)"
        if robots > 1 and coincident >= robots:
            return "host (every robot at once)"
        if s is not None and s.pressure_s >= 0.5 * s.span_s:
            return "load (CPU pressure)"
        return "load"
