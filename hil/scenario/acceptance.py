"""A scenario's acceptance checks, the ``[checks]`` table: bounds on what report.json measures,
fleet-wide or per robot. This module is the checks' contract: the metrics a check may name, what
each measures and where, and the loader that refuses an unknown metric or a malformed bound.
hil/engine/acceptance.py reads each metric out of a report and gives the verdicts.

    [checks]
    formation_error_rms_m = { max = 0.5 }
    collisions = { max = 0 }
    goal_reached_s = { max = 90.0 }

    [checks.robots.1]
    final_deviation_m = { max = 0.05 }
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from hil.scenario.checks import fail, num, table

FLEET, ROBOT = "fleet", "robot"
# Which engines measure a metric. "hil": the firmware processes' own figures (the reference engine
# has no firmware loop and no CAN bus); "realtime": a wall-clock period (lockstep has none);
# "compare": `fleet run --compare` (the reference engine beside the HIL run).
ANY, HIL, REALTIME, COMPARE = "any", "hil", "realtime", "compare"


@dataclass(frozen=True)
class Metric:
    unit: str
    what: str
    scopes: tuple[str, ...]  # FLEET, ROBOT: where a check of it may stand
    needs: str = ANY  # ANY, HIL, REALTIME or COMPARE
    fleet_is: str = ""  # how the fleet-wide value comes from the robots' ("the largest", "the sum")
    floor: float | None = 0.0  # the lowest value it can have (None: any; a clearance is negative in contact)


METRICS: dict[str, Metric] = {
    "formation_error_rms_m": Metric(
        "m",
        "RMS of the followers' deviations over the run (a robot: its own)",
        (FLEET, ROBOT),
        fleet_is="the RMS over every follower",
    ),  # fmt: skip
    "final_deviation_m": Metric("m", "a follower's deviation at the end", (FLEET, ROBOT), fleet_is="the largest"),
    "formation_settling_time_s": Metric(
        "s", "when every deviation came below formation_tolerance_m for formation_hold_s (never: fails a max bound)", (FLEET,)
    ),  # fmt: skip
    "E_m": Metric("m", "the paper's E (Eq. 16) of the one leader-follower follower", (FLEET,)),
    "settling_time_s": Metric("s", "Table 1's settling time (one basic or pid follower)", (FLEET,)),
    "settling_distance_m": Metric("m", "Table 1's settling distance (one basic or pid follower)", (FLEET,)),
    "min_interrobot_distance_m": Metric("m", "the closest two robots came (centre to centre)", (FLEET,)),
    "min_obstacle_clearance_m": Metric(
        "m", "the closest a footprint came to an obstacle's surface (negative: overlap)", (FLEET,), floor=None
    ),  # fmt: skip
    "collisions": Metric("", "contact events, robot-obstacle or robot-robot", (FLEET,)),
    "goal_reached_s": Metric("s", "when the leader first came within goal_tolerance_m of its goal (never: fails)", (FLEET,)),
    "unplanned_faults": Metric(
        "", "robots that died or ended in fault when the scenario did not plan it", (FLEET, ROBOT), fleet_is="the count"
    ),  # fmt: skip
    "overrun_pct": Metric("%", "ticks that overran their period, of all ticks", (FLEET, ROBOT), HIL, "the largest"),
    "period_error_p99_ms": Metric("ms", "99th percentile of the tick period's error", (FLEET, ROBOT), REALTIME, "the largest"),
    "can_errors": Metric("", "CAN error frames and bus errors the listener counted", (FLEET, ROBOT), HIL, "the sum"),
    "fidelity_difference_max_m": Metric(
        "m", "the largest distance between the HIL and the reference engine's positions", (FLEET, ROBOT), COMPARE, "the largest"
    ),  # fmt: skip
    "fidelity_difference_rms_m": Metric(
        "m", "RMS distance between the HIL and the reference engine's positions", (FLEET, ROBOT), COMPARE, "the largest"
    ),  # fmt: skip
}


@dataclass(frozen=True)
class Check:
    metric: str
    robot: int | None  # None: fleet-wide
    min: float | None
    max: float | None

    @property
    def name(self) -> str:
        """As a person and a JUnit report read it: ``collisions`` or ``robot 1 final_deviation_m``."""
        return self.metric if self.robot is None else f"robot {self.robot} {self.metric}"

    @property
    def bound(self) -> str:
        """``<= 0.5``, ``>= 1``, or ``in [1, 2]``."""
        if self.min is not None and self.max is not None:
            return f"in [{self.min:g}, {self.max:g}]"
        return f"<= {self.max:g}" if self.max is not None else f">= {self.min:g}"


def _bounds(d: Any, path: str, metric: str, robot: int | None) -> Check:
    d = table(d, path, {"min", "max"})
    if not d:
        raise fail(path, "give a bound: { max = X }, { min = X } or both")
    lo = None if "min" not in d else num(d["min"], f"{path}.min")
    hi = None if "max" not in d else num(d["max"], f"{path}.max")
    for v, k in ((lo, "min"), (hi, "max")):
        if v is not None and not math.isfinite(v):
            raise fail(f"{path}.{k}", "must be finite")
    if lo is not None and hi is not None and lo > hi:
        raise fail(path, f"min {lo:g} is above max {hi:g}: no value can pass")
    floor = METRICS[metric].floor
    if hi is not None and floor is not None and hi < floor:
        raise fail(f"{path}.max", f"{metric} is never below {floor:g}: no value can pass max = {hi:g}")
    return Check(metric, robot, lo, hi)


def _metric_checks(d: dict[str, Any], path: str, robot: int | None) -> list[Check]:
    scope = FLEET if robot is None else ROBOT
    out = []
    for name, bound in d.items():
        where = f"{path}.{name}"
        m = METRICS.get(name)
        if m is None:
            raise fail(where, f"unknown metric (known: {', '.join(METRICS)})")
        if scope not in m.scopes:
            raise fail(where, f"{name} is measured for the fleet only, not per robot: put it under [checks]")
        out.append(_bounds(bound, where, name, robot))
    return out


def checks(d: Any, ids: set[int]) -> tuple[Check, ...]:
    """The ``[checks]`` table validated: fleet-wide bounds, then ``[checks.robots.<id>]``'s."""
    d = dict(_any_table(d, "checks"))
    per_robot = _any_table(d.pop("robots", {}), "checks.robots")
    out = _metric_checks(d, "checks", None)
    for key, sub in per_robot.items():
        path = f"checks.robots.{key}"
        if not key.isdigit() or str(int(key)) != key:  # "01", "+1", " 1 " would name robot 1 twice
            raise fail(path, "a robot's checks go under its id as written in [[robots]]: [checks.robots.<id>]")
        rid = int(key)
        if rid not in ids:
            raise fail(path, f"no robot with id {rid} (ids: {', '.join(str(i) for i in sorted(ids))})")
        robot_checks = _metric_checks(_any_table(sub, path), path, rid)
        if not robot_checks:
            raise fail(path, "an empty table: give a bound, or leave the table out")
        out += robot_checks
    return tuple(out)


def _any_table(d: Any, path: str) -> dict[str, Any]:
    """A table whatever its keys: _metric_checks names an unknown metric with the known ones."""
    return table(d, path, set(d) if isinstance(d, dict) else set())
