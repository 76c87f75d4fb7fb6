"""The metrics a sweep keeps, from the engine's own (hil.engine.metrics.compute), each with the
direction that is better: the summary's "worst" and the tuner's objective read it."""

from __future__ import annotations

import math
from typing import Any

LOWER, HIGHER = "min", "max"

METRICS: dict[str, str] = {
    "formation_error_rms_m": LOWER,
    "formation_settling_time_s": LOWER,  # empty (NaN) where the formation never settled
    "final_deviation_max_m": LOWER,
    "min_interrobot_distance_m": HIGHER,
    "min_obstacle_clearance_m": HIGHER,
    "collisions": LOWER,
    "goal_reached": HIGHER,  # 1 or 0 (empty without a goal)
    "E_m": LOWER,  # the paper's E (Eq. 16): a one-follower scenario's
    "settling_time_s": LOWER,
    "settling_distance_m": LOWER,
}


def _number(v: Any) -> float:
    return math.nan if v is None else float(v)


def from_report(m: dict[str, Any]) -> dict[str, float]:
    """Every sweep metric of one run's metrics (NaN where the engine has none)."""
    finals = m.get("final_deviation_m") or {}
    row = {name: _number(m.get(name)) for name in METRICS if name != "final_deviation_max_m"}
    row["final_deviation_max_m"] = max(finals.values()) if finals else math.nan
    return {name: row[name] for name in METRICS}


def worst(name: str, values: list[float]) -> float:
    vals = [v for v in values if not math.isnan(v)]
    if not vals:
        return math.nan
    return max(vals) if METRICS[name] == LOWER else min(vals)
