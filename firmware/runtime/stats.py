"""What the firmware process measures about itself: loop timing, lockstep waits, stalls, fault;
written to the stats file at exit and read by the bench's report."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

MAX_STALLS = 50
MAX_MISSING = 200


@dataclass
class LoopStats:
    ticks: int = 0
    overruns: int = 0
    period_error_s: list[float] = field(default_factory=list)  # start - deadline, realtime
    compute_s: list[float] = field(default_factory=list)
    dt_clamped: int = 0  # realtime ticks whose measured dt was outside the bounds (firmware.runtime.clocks)
    tpdo_timeouts: int = 0
    # Lockstep inputs that did not come within the timeout (each costs a timeout of wall time and
    # breaks exact reproducibility; 0 in a healthy run).
    lockstep_timeouts: dict[str, int] = field(default_factory=lambda: {"pose": 0, "scan": 0, "neighbours": 0})
    fault: str | None = None
    neighbour_age_s: list[float] = field(default_factory=list)  # t - stamp of every in-neighbour state used
    missing: list[dict[str, float]] = field(default_factory=list)  # {"t_s", "robot"}: an in-neighbour went missing
    # Realtime ticks that started more than STALL_S late: when (wall clock, to line robots up
    # against each other), how late, and where the tick before spent its time — a stall that hits
    # every robot at once is the machine, one inside a phase is that phase.
    stalls: list[dict[str, object]] = field(default_factory=list)

    def summary(self) -> dict[str, object]:
        def pct(x: list[float], q: float) -> float | None:
            return float(np.percentile(x, q)) if x else None

        err = [abs(e) for e in self.period_error_s]
        return {
            "ticks": self.ticks,
            "overruns": self.overruns,
            "period_error_p50_s": pct(err, 50),
            "period_error_p99_s": pct(err, 99),
            "period_error_max_s": max(err) if err else None,
            "compute_p50_s": pct(self.compute_s, 50),
            "compute_p99_s": pct(self.compute_s, 99),
            "dt_clamped": self.dt_clamped,
            "tpdo_timeouts": self.tpdo_timeouts,
            "lockstep_timeouts": self.lockstep_timeouts,
            "fault": self.fault,
            "neighbour_age_p50_s": pct(self.neighbour_age_s, 50),
            "neighbour_age_p99_s": pct(self.neighbour_age_s, 99),
            "neighbour_age_max_s": max(self.neighbour_age_s) if self.neighbour_age_s else None,
            "missing": self.missing[:MAX_MISSING],
            "stalls": self.stalls[:MAX_STALLS],
        }


class PhaseTimer:
    """Marks the phases of one tick (perf_counter), kept for the stall record of the next."""

    def __init__(self) -> None:
        self.marks: list[tuple[str, float]] = []

    def start(self, now: float) -> None:
        self.marks = [("start", now)]

    def mark(self, name: str, now: float) -> None:
        self.marks.append((name, now))

    def ms(self, cpu_s: float) -> dict[str, float]:
        """The phases in ms, and the process CPU time over that whole period (all threads:
        zenoh's and python-can's receive threads included)."""
        m = self.marks
        out = {name: round(1e3 * (t1 - t0), 3) for (_, t0), (name, t1) in zip(m, m[1:])}
        out["process_cpu"] = round(1e3 * cpu_s, 3)
        return out
