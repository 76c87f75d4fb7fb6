"""What the firmware process measures about itself: loop timing, lockstep waits, stalls, fault;
written to the stats file every second and at exit, and read by the bench's report.

Everything here is a fixed-size structure (docs/architecture.md §8): perf counters
(firmware.runtime.perf) for every per-tick duration, plain counters, and bounded rings for the
events worth listing (stalls, neighbours gone missing). What the loop does per tick, and what a
checkpoint serialises, is the same after a minute and after a week.
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from firmware.runtime.perf import Perf

FIRST_STALLS = 10  # the run's first stalls are kept (start-up, the first minutes) ...
LAST_STALLS = 40  # ... and a ring of the latest: what a long run's report needs of them
# ... and the latest at the moment a fault latched: a faulted firmware ticks on (wheels at zero)
# until the run ends, and on a loaded machine its later stalls pushed the one that explains the
# fault out of the ring before the report could line it up with the drive's watchdog record.
FAULT_STALLS = 10
MAX_STALLS = FIRST_STALLS + LAST_STALLS + FAULT_STALLS
MAX_MISSING = 200  # the latest "an in-neighbour went missing" events
WINDOW_S = 60.0  # the loop's figures are also kept per window of this much wall time (fleet soak)


@dataclass
class Window:
    """The loop's figures over one window of wall time: what a soak plots against uptime. One
    window object lives for the whole run (reset at each roll: nothing allocated per window)."""

    index: int = 0
    start_wall_s: float | None = None  # the first checkpoint's: windows count from there
    ticks: int = 0
    overruns: int = 0
    period_error: Perf = field(default_factory=Perf)
    compute: Perf = field(default_factory=Perf)
    checkpoint: Perf = field(default_factory=Perf)
    checkpoint_cpu: Perf = field(default_factory=Perf)

    def summary(self, end_wall_s: float) -> dict[str, Any]:
        return {
            "index": self.index,
            "start_wall_s": self.start_wall_s,
            "end_wall_s": end_wall_s,
            "ticks": self.ticks,
            "overruns": self.overruns,
            **self.period_error.summary("period_error"),
            **self.compute.summary("compute"),
            **self.checkpoint.summary("checkpoint"),
            **self.checkpoint_cpu.summary("checkpoint_cpu"),
        }

    def restart(self, now_wall_s: float) -> None:
        self.index += 1
        self.start_wall_s = now_wall_s
        self.ticks = self.overruns = 0
        for p in (self.period_error, self.compute, self.checkpoint, self.checkpoint_cpu):
            p.reset()


@dataclass
class LoopStats:
    ticks: int = 0
    overruns: int = 0
    period_error: Perf = field(default_factory=Perf)  # |start - deadline|, realtime
    compute: Perf = field(default_factory=Perf)  # the tick's own work, inputs in to outputs out
    neighbour_age: Perf = field(default_factory=Perf)  # t - stamp of every in-neighbour state used
    checkpoint: Perf = field(default_factory=Perf)  # what writing this file costs the loop (wall time)
    checkpoint_cpu: Perf = field(default_factory=Perf)  # ... and in the loop thread's CPU (no preemption in it)
    dt_clamped: int = 0  # realtime ticks whose measured dt was outside the bounds (firmware.runtime.clocks)
    tpdo_timeouts: int = 0
    # Lockstep inputs that did not come within the timeout (each costs a timeout of wall time and
    # breaks exact reproducibility; 0 in a healthy run).
    lockstep_timeouts: dict[str, int] = field(default_factory=lambda: {"pose": 0, "scan": 0, "neighbours": 0})
    fault: str | None = None
    fault_t_s: float | None = None  # when it latched: lockstep, its tick's control time; realtime, the wall clock
    fault_tick: int | None = None
    missing: deque[dict[str, float]] = field(default_factory=lambda: deque(maxlen=MAX_MISSING))  # {"t_s", "robot"}
    missing_total: int = 0
    # Realtime ticks that started more than STALL_S late: when (wall clock, to line robots up
    # against each other and against robot_sim's and the host's own figures), how late, and where
    # the tick before spent its time — a stall that hits every robot at once is the machine, one
    # inside a phase is that phase.
    first_stalls: list[dict[str, object]] = field(default_factory=list)
    last_stalls: deque[dict[str, object]] = field(default_factory=lambda: deque(maxlen=LAST_STALLS))
    stalls_total: int = 0
    fault_stalls: list[dict[str, object]] = field(default_factory=list)  # the ring's last FAULT_STALLS at the fault
    # Realtime: seconds this loop itself did not run, summed (its ticks' starts more than a period
    # and STALL_S apart). A drive's silence it was not awake to see is no evidence (_check_drives).
    own_stall_s: float = 0.0
    window: Window = field(default_factory=Window)
    last_window: dict[str, Any] | None = None

    def latch_fault(self, why: str, t: float, k: int) -> None:
        if self.fault is None:
            self.fault, self.fault_t_s, self.fault_tick = why, t, k
            self.fault_stalls = list(self.last_stalls)[-FAULT_STALLS:]

    def stall(self, record: dict[str, object]) -> None:
        self.stalls_total += 1
        if len(self.first_stalls) < FIRST_STALLS:
            self.first_stalls.append(record)
        else:
            self.last_stalls.append(record)

    def went_missing(self, t: float, robot: int) -> None:
        self.missing_total += 1
        self.missing.append({"t_s": t, "robot": robot})

    def tick_done(self, compute_s: float) -> None:
        self.ticks += 1
        self.compute.record(compute_s)
        self.window.ticks += 1
        self.window.compute.record(compute_s)

    def started_late(self, seconds: float) -> None:
        """A realtime tick's start minus its deadline."""
        self.period_error.record(abs(seconds))
        self.window.period_error.record(abs(seconds))

    def overran(self, periods: int) -> None:
        self.overruns += periods
        self.window.overruns += periods

    def checkpointed(self, seconds: float, cpu_s: float) -> None:
        self.checkpoint.record(seconds)
        self.window.checkpoint.record(seconds)
        self.checkpoint_cpu.record(cpu_s)
        self.window.checkpoint_cpu.record(cpu_s)

    def roll_window(self, now_wall_s: float) -> None:
        """Close the window if WINDOW_S has passed (called at each checkpoint)."""
        w = self.window
        if w.start_wall_s is None:
            w.start_wall_s = now_wall_s
        if now_wall_s - w.start_wall_s < WINDOW_S:
            return
        self.last_window = w.summary(now_wall_s)
        w.restart(now_wall_s)

    @property
    def stalls(self) -> list[dict[str, object]]:
        """The kept stalls in time order: the first ones, those before the fault, the latest."""
        later = {id(r) for r in self.last_stalls}
        return [*self.first_stalls, *(r for r in self.fault_stalls if id(r) not in later), *self.last_stalls]

    def summary(self) -> dict[str, object]:
        err = self.period_error.summary("period_error")
        comp = self.compute.summary("compute")
        age = self.neighbour_age.summary("neighbour_age")
        return {
            "ticks": self.ticks,
            "overruns": self.overruns,
            **err,
            **comp,
            **{k: v for k, v in age.items() if not k.endswith("_n")},
            **self.checkpoint.summary("checkpoint"),
            **self.checkpoint_cpu.summary("checkpoint_cpu"),
            "dt_clamped": self.dt_clamped,
            "tpdo_timeouts": self.tpdo_timeouts,
            "lockstep_timeouts": self.lockstep_timeouts,
            "fault": self.fault,
            "fault_t_s": self.fault_t_s,
            "fault_tick": self.fault_tick,
            "missing": list(self.missing),
            "missing_total": self.missing_total,
            "stalls": self.stalls,
            "stalls_total": self.stalls_total,
            "own_stall_s": round(self.own_stall_s, 6),
            "window": self.last_window,
        }

    @property
    def footprint(self) -> dict[str, int]:
        """The sizes of everything held: the same after 1 000 ticks and after 100 000 (tested)."""
        return {
            "perf_counts": sum(
                p.footprint for p in (self.period_error, self.compute, self.neighbour_age, self.checkpoint, self.checkpoint_cpu)
            ),
            "missing": len(self.missing),
            "stalls": len(self.stalls),
        }


# Every CPU_EVERY-th tick the phases are also timed on the loop thread's CPU clock: a
# thread_time() costs ~2 us here (a system call, where perf_counter is 0.1 us), 16 us a tick for
# every phase. 7 is prime to the scan's and the fleet states' every-10th ticks, so the sampled
# ticks cover each of their residues alike over a run.
CPU_EVERY = 7


class PhaseTimer:
    """Marks the phases of one tick (perf_counter), kept for the stall record of the next, and
    each phase's running mean and max over the run (constant size: one pair per phase); on
    every CPU_EVERY-th tick the phase's CPU in the loop thread as well (wall time counts whatever
    ran in the loop's place: on two shared cores, robot_sim above it)."""

    def __init__(self, cpu_clock: Callable[[], float] = time.thread_time) -> None:
        self._t0 = 0.0
        self._last = 0.0
        self._now: dict[str, float] = {}
        self.total: dict[str, float] = {}
        self.worst: dict[str, float] = {}
        self.ticks = 0
        self._cpu_clock = cpu_clock
        self._cpu_last: float | None = None  # set on a sampled tick
        self.cpu_total: dict[str, float] = {}
        self.cpu_ticks = 0

    def start(self, now: float) -> None:
        self._t0 = self._last = now
        self._now = {}
        self.ticks += 1
        self._cpu_last = None
        if self.ticks % CPU_EVERY == 1:
            self.cpu_ticks += 1
            self._cpu_last = self._cpu_clock()

    def elapsed(self, now: float) -> float:
        """Since this tick's start."""
        return now - self._t0

    def mark(self, name: str, now: float) -> None:
        d = now - self._last
        self._last = now
        self._now[name] = d
        self.total[name] = self.total.get(name, 0.0) + d
        if d > self.worst.get(name, 0.0):
            self.worst[name] = d
        if self._cpu_last is not None:
            c = self._cpu_clock()
            self.cpu_total[name] = self.cpu_total.get(name, 0.0) + c - self._cpu_last
            self._cpu_last = c

    def ms(self, cpu_s: float) -> dict[str, float]:
        """The phases of the tick just run in ms, and the process CPU time over that whole period
        (all threads: zenoh's receive threads included)."""
        out = {name: round(1e3 * d, 3) for name, d in self._now.items()}
        out["process_cpu"] = round(1e3 * cpu_s, 3)
        return out

    def summary(self) -> dict[str, dict[str, float]]:
        n, nc = max(1, self.ticks), max(1, self.cpu_ticks)
        return {
            name: {
                "mean_ms": round(1e3 * tot / n, 4),
                "max_ms": round(1e3 * self.worst[name], 3),
                "cpu_mean_ms": round(1e3 * self.cpu_total.get(name, 0.0) / nc, 4),
            }
            for name, tot in self.total.items()
        }
