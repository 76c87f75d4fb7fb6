"""`fleet network-table`: every built-in scenario and the generated 16-robot one, on an ideal
network and on an impaired one (loss 0.2, delay 50 ms, jitter 10 ms, seed 1 by default), in the
reference engine and, with ``--hil``, on the HIL fleet in lockstep. Formation error RMS, formation
settling, collisions, goal reached and the safety layer's activity per run: DIR/network.json and
the table of docs/networks.md (markdown on stdout)."""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from hil import scenario
from hil.engine import metrics, reference
from hil.run import fleet_run
from hil.run.options import GcsOptions

GENERATED = ("scale-16",)


def _row(rep_metrics: dict[str, Any], safety: dict[Any, Any], wall_s: float) -> dict[str, Any]:
    return {
        "formation_error_rms_m": rep_metrics["formation_error_rms_m"],
        "formation_settling_time_s": rep_metrics["formation_settling_time_s"],
        "collisions": rep_metrics["collisions"],
        "goal_reached": rep_metrics["goal_reached"],
        "min_interrobot_distance_m": rep_metrics["min_interrobot_distance_m"],
        "safety_active_ticks": sum(s["active_ticks"] for s in safety.values()) if safety else None,
        "wall_s": round(wall_s, 1),
    }


def run(
    out: Path,
    loss: float,
    delay_ms: float,
    jitter_ms: float,
    seed: int,
    hil: bool,
    names: list[str] | None = None,
    progress: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    names = names or [*scenario.builtin_names(), *GENERATED]
    rows: dict[str, Any] = {}
    for name in names:
        base = scenario.load(name)
        for label, sc in (("ideal", base), ("impaired", scenario.with_network(base, loss, delay_ms, jitter_ms, seed))):
            if progress:
                progress(f"{name}, {label}, reference engine")
            t0 = time.perf_counter()
            rec = reference.run(sc)
            rows.setdefault(name, {})[f"sim/{label}"] = _row(metrics.compute(sc, rec), rec.safety, time.perf_counter() - t0)
            if hil:
                if progress:
                    progress(f"{name}, {label}, HIL lockstep")
                t0 = time.perf_counter()
                res = fleet_run.run(sc, name, out / f"{name}-{label}", "lockstep", "auto", gcs=GcsOptions("none"))
                rep = res.report
                row = _row(rep["metrics"], rep.get("safety", {}), time.perf_counter() - t0) if "metrics" in rep else {}
                rows[name][f"hil/{label}"] = row | {"failure": res.failure}
    result = {"network": {"loss": loss, "delay_ms": delay_ms, "jitter_ms": jitter_ms, "seed": seed}, "runs": rows}
    out.mkdir(parents=True, exist_ok=True)
    (out / "network.json").write_text(json.dumps(result, indent=2) + "\n")
    return result


def _f(x: float | None, nd: int) -> str:
    return "–" if x is None else f"{x:.{nd}f}"


def markdown(result: dict[str, Any]) -> str:
    """The table of docs/networks.md: per scenario and engine, ideal → impaired."""
    lines = [
        "| scenario | engine | formation error RMS [m] | formation settling [s] | collisions | goal | safety layer [ticks] |",
        "|---|---|---|---|---|---|---|",
    ]
    for name, runs in result["runs"].items():
        for engine in ("sim", "hil"):
            a, b = runs.get(f"{engine}/ideal"), runs.get(f"{engine}/impaired")
            if not a or not b:
                continue

            def pair(key: str, nd: int, a: dict = a, b: dict = b) -> str:
                return f"{_f(a[key], nd)} → {_f(b[key], nd)}"

            goal = "–" if a["goal_reached"] is None else f"{a['goal_reached']} → {b['goal_reached']}".lower()
            lines.append(
                f"| {name} | {'reference' if engine == 'sim' else 'HIL lockstep'} | {pair('formation_error_rms_m', 3)} | "
                f"{pair('formation_settling_time_s', 2)} | {a['collisions']} → {b['collisions']} | {goal} | "
                f"{a['safety_active_ticks']} → {b['safety_active_ticks']} |"
            )
    return "\n".join(lines)
