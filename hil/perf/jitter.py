"""The machine's own scheduling jitter, measured the way cyclictest does: a process at a SCHED_FIFO
priority above the firmware's that does nothing but sleep to absolute 100 Hz deadlines and note
how late it wakes. Run beside a realtime fleet (`fleet bench` does), a stall it sees too cannot be
the fleet's doing — nothing of ours outranks it — but the platform's (a hypervisor taking the
vCPU: the steal time says how much).

    python -m hil.perf.jitter --duration S --out FILE [--period S] [--priority P]
"""

from __future__ import annotations

import argparse
import bisect
import json
import signal
import time
from pathlib import Path
from typing import Any

from firmware.runtime.realtime import set_realtime_priority
from robot_sim.loop_health import steal_s

STALL_S = 0.005  # a wake-up this late is recorded (the firmware's threshold too)


def steal_ms() -> float | None:
    """Time the hypervisor ran something else on our vCPUs, all CPUs summed [ms]."""
    s = steal_s()
    return None if s is None else 1000.0 * s


def measure(duration_s: float, period_s: float, stop: Any = None) -> dict[str, Any]:
    s0 = steal_ms()
    t0 = time.monotonic()
    wall0 = time.time()
    k = wakeups = overruns = 0
    late_max = 0.0
    stalls: list[tuple[float, float]] = []
    while time.monotonic() - t0 < duration_s and not (stop and stop()):
        k += 1
        deadline = t0 + k * period_s
        now = time.monotonic()
        if now < deadline:
            time.sleep(deadline - now)
        late = time.monotonic() - deadline
        wakeups += 1
        late_max = max(late_max, late)
        if late > STALL_S:
            stalls.append((round(wall0 + (deadline - t0), 4), round(1e3 * late, 2)))
        if late > period_s:  # as the firmware counts: whole periods missed, not caught up
            skipped = int(late // period_s)
            overruns += skipped
            k += skipped
    s1 = steal_ms()
    return {
        "period_s": period_s,
        "wakeups": wakeups,
        "overruns": overruns,
        "overrun_pct": 100.0 * overruns / max(1, wakeups + overruns),
        "late_max_ms": round(1e3 * late_max, 3),
        "stalls": stalls,  # (wall time of the deadline [s], lateness [ms])
        "steal_ms": None if s0 is None or s1 is None else s1 - s0,
    }


def coincident(stalls_a: list[float], stalls_b: list[float], window_s: float = 0.05) -> int:
    """How many of the times in a have one in b within window_s."""
    b = sorted(stalls_b)
    n = 0
    for t in stalls_a:
        i = bisect.bisect_left(b, t - window_s)
        n += i < len(b) and b[i] <= t + window_s
    return n


def main() -> int:
    p = argparse.ArgumentParser(prog="python -m hil.perf.jitter")
    p.add_argument("--duration", type=float, required=True)
    p.add_argument("--out", required=True)
    p.add_argument("--period", type=float, default=0.01)
    p.add_argument("--priority", type=int, default=30, help="SCHED_FIFO priority (0: normal scheduling)")
    a = p.parse_args()
    fifo = set_realtime_priority(a.priority)
    stopped = False

    def on_term(*_: object) -> None:
        nonlocal stopped
        stopped = True

    signal.signal(signal.SIGTERM, on_term)
    res = measure(a.duration, a.period, lambda: stopped)
    res["sched_fifo_priority"] = a.priority if fifo else 0
    Path(a.out).write_text(json.dumps(res))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
