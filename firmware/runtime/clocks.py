"""The two clocks that drive the firmware's tick.

- realtime: absolute deadlines t0 + k*dt on the monotonic clock (no drift); a tick that starts
  late is measured, whole missed periods are counted as overruns and skipped (no catch-up burst);
  the tick gets the measured time since the previous tick as its dt, bounded to
  [DT_MIN_FACTOR, DT_MAX_FACTOR] x nominal, as PX4 constrains its dt: a law integrates over the
  time that really passed, and one absurd gap (a stall, a clock step) cannot kick it.
- lockstep: the simulator owns time; tick k runs at t = k*dt with the nominal dt, once its inputs
  are in (the firmware waits on them, bounded), so a run reproduces exactly.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable

from firmware.runtime.stats import LoopStats

STALL_S = 0.005  # a tick starting this late is recorded with its predecessor's phase times
DT_MIN_FACTOR = 0.5
DT_MAX_FACTOR = 5.0

TickFn = Callable[[int, float, float], None]  # (k, t, dt)


def bounded_dt(measured_s: float, nominal_s: float) -> tuple[float, bool]:
    """(dt to use, whether it had to be clamped)."""
    lo, hi = DT_MIN_FACTOR * nominal_s, DT_MAX_FACTOR * nominal_s
    dt = min(hi, max(lo, measured_s))
    return dt, dt != measured_s


def run_lockstep(tick: TickFn, ticks: int, dt: float, stopped: Callable[[], bool]) -> None:
    for k in range(ticks):
        if stopped():
            return
        tick(k, k * dt, dt)


def first_deadline(now: float, dt: float, phase_s: float) -> float:
    """The first instant after ``now`` on the grid k * dt + phase_s (the monotonic clock is the
    machine's: every process on it shares the grid)."""
    return phase_s + (math.floor((now - phase_s) / dt) + 1) * dt


def stall_record(
    wall_s: float, tick: int, late_s: float, phases: dict[str, float], inside: str | None = None
) -> dict[str, object]:
    """One stall, stamped with the deadline missed, as hil/perf/jitter.py stamps its own: the same
    stall seen by both then has the same time. ``inside="tick"``: the tick itself held it."""
    record: dict[str, object] = {
        "wall_s": wall_s,
        "tick": tick,
        "late_ms": 1e3 * late_s,
        "prev_tick_ms": phases,
    }
    if inside is not None:
        record["in"] = inside
    return record


def run_realtime(
    tick: TickFn,
    ticks: int,
    dt: float,
    stopped: Callable[[], bool],
    stats: LoopStats,
    last_phases: Callable[[float], dict[str, float]],
    phase_s: float = 0.0,
) -> None:
    """``last_phases(cpu_s)``: the phase times of the tick just run, for the stall record (asked
    only when there is a stall to record: the tick's phases are still the last tick's then).
    Deadlines t0 + k * dt with t0 on the grid of ``phase_s`` (first_deadline)."""
    t0 = first_deadline(time.monotonic(), dt, phase_s)
    wall0 = time.time() + (t0 - time.monotonic())
    k = 0
    prev_start: float | None = None
    prev_cpu: float | None = None  # the last tick's process CPU time [s]
    cpu = time.process_time()
    skipped_over = False  # the last tick overran whole periods: its stall is on record already
    while k < ticks and not stopped():
        deadline = t0 + k * dt
        now = time.monotonic()
        if now < deadline:
            time.sleep(deadline - now)
            now = time.monotonic()
        stats.started_late(now - deadline)
        if now - deadline > STALL_S and not skipped_over:
            phases = {} if prev_cpu is None else last_phases(prev_cpu)
            stats.stall(stall_record(wall0 + (deadline - t0), k, now - deadline, phases))
        step, clamped = dt, False
        if prev_start is not None:
            since = now - prev_start
            if since - dt > STALL_S:
                stats.own_stall_s += since - dt  # a stall before the tick or inside the last one
            step, clamped = bounded_dt(since, dt)
        stats.dt_clamped += clamped
        prev_start = now
        tick(k, wall0 + (now - t0), step)
        c = time.process_time()
        prev_cpu = c - cpu
        cpu = c
        k += 1
        end = time.monotonic()
        late = end - (t0 + k * dt)
        skipped_over = late > dt
        if skipped_over:  # missed whole periods: count them, and do not try to catch up in a burst
            skipped = int(late // dt)
            stats.overran(skipped)
            if end - now - dt > STALL_S:
                # The stall was inside this tick (a late start was recorded when it started).
                # The periods it covered are skipped, so the next tick starts nearly on time and
                # its own lateness would hide the stall: recorded here, whole, with the phase
                # times of the tick that held it.
                stats.stall(stall_record(wall0 + k * dt, k, late, last_phases(prev_cpu), "tick"))
            k += skipped
