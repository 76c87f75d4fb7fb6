"""`fleet bench`: the HIL fleet's timing figures, measured rather than asserted.

Runs the four-robot square twice on the HIL fleet: realtime (loop health at 100 Hz: overruns,
period error, compute time) and lockstep (how much faster than real time), and reports the CAN
bus load per robot bus. Results go to DIR/bench.json and the terminal.
"""

from __future__ import annotations

import json
import platform
import subprocess
import sys
from pathlib import Path
from typing import Any

from firmware.runtime.config import CLOCKS
from hil import scenario
from hil.perf import jitter
from hil.run import fleet_run


def loop_figures(rep: dict[str, Any]) -> dict[str, Any]:
    loops = rep["loop"]
    ticks = sum(lp["ticks"] for lp in loops.values())
    overruns = sum(lp["overruns"] for lp in loops.values())
    p99 = [lp["period_error_p99_s"] for lp in loops.values() if lp["period_error_p99_s"] is not None]
    mx = [lp["period_error_max_s"] for lp in loops.values() if lp["period_error_max_s"] is not None]
    c99 = [lp["compute_p99_s"] for lp in loops.values() if lp["compute_p99_s"] is not None]
    return {
        "ticks": ticks,
        "overruns": overruns,
        "overrun_pct": 100.0 * overruns / ticks if ticks else None,
        "period_error_p99_ms_worst_robot": 1e3 * max(p99) if p99 else None,
        "period_error_max_ms": 1e3 * max(mx) if mx else None,
        "compute_p99_ms_worst_robot": 1e3 * max(c99) if c99 else None,
        "per_robot": loops,
    }


def run(out: Path, name: str = "square", progress: Any = None) -> dict[str, Any]:
    sc = scenario.load(name)
    result: dict[str, Any] = {"scenario": name, "machine": {"cpus": cpus(), "python": platform.python_version()}}
    for clock in CLOCKS:
        if progress:
            progress(f"{name} on the HIL fleet, {clock}")
        probe = start_probe(out / "jitter.json", sc.duration_s + 60.0) if clock == "realtime" else None
        try:
            res = fleet_run.run(sc, name, out / clock, clock, "auto")
        finally:
            if probe is not None:
                probe.terminate()
                probe.wait()
        rep = res.report
        entry: dict[str, Any] = {"failure": res.failure, "transport": rep.get("transport")}
        if "loop" in rep:
            entry["loop"] = loop_figures(rep)
            entry["realtime_factor"] = rep.get("realtime_factor")
            entry["can_bus_load_pct"] = {rid: c["bus_load_pct"] for rid, c in rep["can"].items()}
            entry["formation_error_rms_m"] = rep["metrics"]["formation_error_rms_m"]
            entry["sim_faults"] = rep.get("sim_faults")
            rc = rep.get("recording") or {}
            entry["recording_cpu_per_tick_us"] = rc.get("cpu_per_tick_us")  # the recorder process's, not a firmware loop's
        if probe is not None and (out / "jitter.json").exists():
            entry["platform"] = platform_figures(json.loads((out / "jitter.json").read_text()), rep)
        result[clock] = entry
    (out / "bench.json").write_text(json.dumps(result, indent=2) + "\n")
    return result


PROBE_PRIORITY = 30  # above every bench process (firmware 20, robot_sim 10 (lockstep 25), the CAN listener 5)
LATE_S = 0.010  # a firmware tick this late is an overrun


def start_probe(path: Path, duration_s: float) -> subprocess.Popen[bytes]:
    """The platform's jitter, measured beside the fleet (hil/perf/jitter.py)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    cmd = [
        sys.executable,
        "-m",
        "hil.perf.jitter",
        "--duration",
        str(duration_s),
        "--out",
        str(path),
        "--priority",
        str(PROBE_PRIORITY),
    ]
    return subprocess.Popen(cmd)


def platform_figures(probe: dict[str, Any], rep: dict[str, Any]) -> dict[str, Any]:
    """The probe's own lateness, and how many of the fleet's overrun-sized stalls it saw too."""
    fw = [float(s["wall_s"]) for lp in rep.get("loop", {}).values() for s in lp.get("stalls", []) if s["late_ms"] > 1e3 * LATE_S]
    probe_times = [t for t, late_ms in probe["stalls"] if late_ms > 1e3 * LATE_S]
    return {
        "probe_sched_fifo_priority": probe.get("sched_fifo_priority"),
        "probe_wakeups": probe["wakeups"],
        "probe_overruns": probe["overruns"],
        "probe_overrun_pct": probe["overrun_pct"],
        "probe_late_max_ms": probe["late_max_ms"],
        "steal_ms": probe["steal_ms"],
        "firmware_stalls_over_10ms": len(fw),
        "of_which_probe_stalled_too": jitter.coincident(fw, probe_times),
    }


def cpus() -> int:
    import os

    return len(os.sched_getaffinity(0))
