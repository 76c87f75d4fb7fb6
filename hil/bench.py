"""`fleet bench`: the HIL fleet's timing figures, measured rather than asserted.

Runs the four-robot square twice on the HIL fleet: realtime (loop health at 100 Hz: overruns,
period error, compute time) and lockstep (how much faster than real time), and reports the CAN
bus load per robot bus. Results go to DIR/bench.json and the terminal.
"""

from __future__ import annotations

import json
import platform
from pathlib import Path
from typing import Any

from hil import fleet_run, scenario


def _loop_figures(rep: dict[str, Any]) -> dict[str, Any]:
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
    result: dict[str, Any] = {"scenario": name, "machine": {"cpus": _cpus(), "python": platform.python_version()}}
    for clock in ("realtime", "lockstep"):
        if progress:
            progress(f"{name} on the HIL fleet, {clock}")
        res = fleet_run.run(sc, name, out / clock, clock, "auto")
        rep = res.report
        entry: dict[str, Any] = {"failure": res.failure, "transport": rep.get("transport")}
        if "loop" in rep:
            entry["loop"] = _loop_figures(rep)
            entry["realtime_factor"] = rep.get("realtime_factor")
            entry["can_bus_load_pct"] = {rid: c["bus_load_pct"] for rid, c in rep["can"].items()}
            entry["formation_error_rms_m"] = rep["metrics"]["formation_error_rms_m"]
            entry["sim_faults"] = rep.get("sim_faults")
        result[clock] = entry
    (out / "bench.json").write_text(json.dumps(result, indent=2) + "\n")
    return result


def _cpus() -> int:
    import os

    return len(os.sched_getaffinity(0))
