"""The search space of ``fleet tune`` (docs/experiments.md): a parameter per dotted path, each a
range (``low``, ``high``, optional ``log`` and ``step``; ``int = true`` for integers) or a list of
``choices``.

    [[params]]
    path = "robots.*.gains.alpha"
    low = 0.2
    high = 5.0
    log = true
"""

from __future__ import annotations

import math
from typing import Any

import optuna.distributions as od

from hil.experiment.sweep_file import SweepError, read_toml


def _fail(path: str, why: str) -> SweepError:
    return SweepError(f"{path}: {why}")


def _number(d: dict[str, Any], key: str, where: str) -> float:
    v = d.get(key)
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise _fail(f"{where}.{key}", f"must be a finite number, got {v!r}")
    return float(v)


def _param(d: Any, where: str) -> tuple[str, od.BaseDistribution]:
    if not isinstance(d, dict):
        raise _fail(where, "must be a table ([[params]])")
    unknown = set(d) - {"path", "low", "high", "log", "step", "int", "choices"}
    if unknown:
        raise _fail(f"{where}.{sorted(unknown)[0]}", "unknown field (allowed: choices, high, int, log, low, path, step)")
    path = d.get("path")
    if not isinstance(path, str) or not path:
        raise _fail(f"{where}.path", "a dotted path into the scenario (robots.*.gains.alpha, ...)")
    if "choices" in d:
        if not isinstance(d["choices"], list) or not d["choices"] or set(d) - {"path", "choices"}:
            raise _fail(f"{where}.choices", "a non-empty array, alone (no low/high)")
        return path, od.CategoricalDistribution(d["choices"])
    low, high = _number(d, "low", where), _number(d, "high", where)
    log, step, is_int = d.get("log", False), d.get("step"), d.get("int", False)
    if not isinstance(log, bool) or not isinstance(is_int, bool):
        raise _fail(where, "log and int are true or false")
    if high <= low or (log and low <= 0):
        raise _fail(f"{where}.high", f"must be above low ({low})" + ("; log needs low > 0" if log else ""))
    if step is not None and (log or not isinstance(step, (int, float)) or step <= 0):
        raise _fail(f"{where}.step", "a number > 0, and not with log")
    if is_int:
        return path, od.IntDistribution(int(low), int(high), log=log, step=int(step or 1))
    return path, od.FloatDistribution(low, high, log=log, step=step)


def load(path: str) -> dict[str, od.BaseDistribution]:
    doc = read_toml(path, "search-space")
    if set(doc) - {"params"} or not isinstance(doc.get("params"), list) or not doc["params"]:
        raise _fail("params", "the file is an array of [[params]] tables, at least one")
    space = dict(_param(d, f"params[{k}]") for k, d in enumerate(doc["params"]))
    if len(space) != len(doc["params"]):
        raise _fail("params", "the same path twice")
    return space
