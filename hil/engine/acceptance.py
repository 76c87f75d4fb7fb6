"""The verdicts of a scenario's acceptance checks (hil/scenario/acceptance.py) on a finished run:
each metric read out of report.json, against its bound. Both engines' reports go through here,
so ``fleet run`` and ``fleet sim`` judge a scenario the same way.

A check whose metric this run does not measure (a firmware's overruns in the reference engine, a
period in lockstep, fidelity without ``--compare``) is *not measured*: listed with the reason, and
neither passed nor failed. A check whose metric the run should have but has not (a follower's
deviation asked of the leader, a goal never reached, the paper's E of a consensus scenario) fails.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from hil.scenario.acceptance import COMPARE, HIL, METRICS, REALTIME, Check
from hil.scenario.schema import Scenario

PASS, FAIL, NOT_MEASURED = "pass", "fail", "not measured"
# `fleet run`, `fleet sim` and `fleet test`: the run completed, and a check failed (1 is a run whose
# processes failed, 2 bad input, 3 every robot ended in fault: docs/commands.md, "Exit codes").
EXIT_CHECKS_FAILED = 4
# report.json "checks" schema version: a CI job that reads the section can tell what it has.
SECTION_VERSION = 1

Value = float | None  # None: the run has no such value (the reason goes beside it)


def _per_robot(rep: dict[str, Any], fn: Callable[[dict[str, Any], str], Value], rid: int | None,
               fleet: Callable[[list[float]], float]) -> tuple[Value, str | None]:  # fmt: skip
    """A per-robot value of each robot, or of one; fleet-wide, the robots' values combined."""
    ids = [str(r["id"]) for r in rep.get("robots", [])] if rid is None else [str(rid)]
    vals = [fn(rep, i) for i in ids]
    if rid is not None:
        return vals[0], None if vals[0] is not None else f"no figure for robot {rid} in this run"
    have = [v for v in vals if v is not None]
    return (fleet(have), None) if have else (None, "no robot has this figure in this run")


def _deviation(key: str) -> Callable[[dict[str, Any], str], Value]:
    return lambda rep, i: rep["metrics"].get(key, {}).get(i)


def _loop(rep: dict[str, Any], i: str) -> dict[str, Any]:
    lp: dict[str, Any] = rep.get("loop", {}).get(i) or {}
    return lp


def _overrun_pct(rep: dict[str, Any], i: str) -> Value:
    lp = _loop(rep, i)
    return 100.0 * lp["overruns"] / lp["ticks"] if lp.get("ticks") else None


def _period_p99_ms(rep: dict[str, Any], i: str) -> Value:
    p = _loop(rep, i).get("period_error_p99_s")
    return None if p is None else 1e3 * p


def _can_errors(rep: dict[str, Any], i: str) -> Value:
    c = rep.get("can", {}).get(i)
    return None if c is None else float(c["errors"])


def _unplanned(rep: dict[str, Any], i: str) -> Value:
    fate = rep.get("fates", {}).get("robots", {}).get(i, {}).get("fate", "ran to the end")
    return 1.0 if "unplanned" in fate else 0.0


def _fidelity(key: str) -> Callable[[dict[str, Any], str], Value]:
    return lambda rep, i: rep.get("fidelity", {}).get("robots", {}).get(i, {}).get(key)


# Per-robot readers: metric -> (one robot's value, how the fleet's comes from them).
_ROBOT_READERS: dict[str, tuple[Callable[[dict[str, Any], str], Value], Callable[[list[float]], float]]] = {
    "formation_error_rms_m": (_deviation("deviation_rms_m"), max),
    "final_deviation_m": (_deviation("final_deviation_m"), max),
    "unplanned_faults": (_unplanned, sum),
    "overrun_pct": (_overrun_pct, max),
    "period_error_p99_ms": (_period_p99_ms, max),
    "can_errors": (_can_errors, sum),
    "fidelity_difference_max_m": (_fidelity("difference_max_m"), max),
    "fidelity_difference_rms_m": (_fidelity("difference_rms_m"), max),
}
# Per-robot metrics whose fleet-wide figure is report.json's own (an RMS over every follower).
_FLEET_OWN = {"formation_error_rms_m"}
# Fleet-wide metrics report.json "metrics" holds under another name (the rest: their own).
_FLEET_KEYS = {"goal_reached_s": "goal_reached_time_s"}
# Times that are None when the event never came: "never" fails a max bound.
_NEVER = {"goal_reached_s": "the leader never reached its goal", "formation_settling_time_s": "the formation never settled"}


def not_measured_because(check: Check, rep: dict[str, Any]) -> str | None:
    """Why this run cannot measure the check's metric (None: it can)."""
    needs = METRICS[check.metric].needs
    if needs in (HIL, REALTIME) and rep.get("engine") != "hil":
        return "no firmware loop in the reference engine"
    if needs == REALTIME and rep.get("clock") != "realtime":
        return "no wall-clock period in lockstep"
    if needs == COMPARE and "fidelity" not in rep:
        return "needs --compare"
    return None


def measure(check: Check, rep: dict[str, Any]) -> tuple[Value, str | None]:
    """(value, why there is none) of the check's metric in the report."""
    if check.metric in _ROBOT_READERS and (check.robot is not None or check.metric not in _FLEET_OWN):
        fn, fleet = _ROBOT_READERS[check.metric]
        return _per_robot(rep, fn, check.robot, fleet)
    v = rep.get("metrics", {}).get(_FLEET_KEYS.get(check.metric, check.metric))
    if v is None:
        return None, _NEVER.get(check.metric, f"the run has no {check.metric} (docs/scenarios.md says when it has one)")
    return float(v), None


def verdict(check: Check, rep: dict[str, Any]) -> dict[str, Any]:
    """One check's verdict, as report.json "checks" lists it."""
    out: dict[str, Any] = {"name": check.name, "metric": check.metric, "robot": check.robot, "min": check.min,
                           "max": check.max, "bound": check.bound}  # fmt: skip
    why_not = not_measured_because(check, rep)
    if why_not is not None:
        return out | {"status": NOT_MEASURED, "value": None, "why": why_not}
    value, why = measure(check, rep)
    if value is None:
        return out | {"status": FAIL, "value": None, "why": why}
    ok = (check.min is None or value >= check.min) and (check.max is None or value <= check.max)
    return out | {"status": PASS if ok else FAIL, "value": value, "why": None if ok else f"{value:g} is not {check.bound}"}


def advisory(sc: Scenario) -> str | None:
    """Why the checks set no exit code in this run (None: they do): --duration ran the scenario
    for another time than the one its checks were written for."""
    if sc.written_duration_s is None:
        return None
    return f"run for {sc.duration_s:g} s, not the scenario's {sc.written_duration_s:g} s (--duration): advisory"


def evaluate(sc: Scenario, rep: dict[str, Any]) -> dict[str, Any]:
    """report.json "checks": every verdict of the scenario's checks, and the counts."""
    vs = [verdict(c, rep) for c in sc.checks]
    failed = sum(v["status"] == FAIL for v in vs)
    return {
        "version": SECTION_VERSION,
        "passed": failed == 0,
        "advisory": advisory(sc),
        "counts": {s: sum(v["status"] == s for v in vs) for s in (PASS, FAIL, NOT_MEASURED)},
        "checks": vs,
    }


def failed(sec: dict[str, Any] | None) -> bool:
    """Whether a report's checks fail its run (failed, and not advisory)."""
    return sec is not None and not sec["passed"] and sec.get("advisory") is None
