"""The scenario loader's checks: each refuses a value by raising ScenarioError with the field's
path first (``robots[2].gains.kp: ...``), so the first problem of a file is named wherever it is."""

from __future__ import annotations

import math
from collections.abc import Set as AbstractSet
from dataclasses import fields
from typing import Any

from firmware.control.params import bound_of, check


class ScenarioError(ValueError):
    """An invalid scenario; the message starts with the offending field's path."""


# -- parsing helpers -------------------------------------------------------------------------
def fail(path: str, why: str) -> ScenarioError:
    return ScenarioError(f"{path}: {why}")


def table(d: Any, path: str, allowed: AbstractSet[str], required: AbstractSet[str] = frozenset()) -> dict[str, Any]:
    if not isinstance(d, dict):
        raise fail(path, f"must be a table, got {type(d).__name__}")
    for k in d:
        if k not in allowed:
            raise fail(f"{path}.{k}" if path else k, f"unknown field (allowed: {', '.join(sorted(allowed))})")
    for k in required:
        if k not in d:
            raise fail(f"{path}.{k}" if path else k, "missing (required)")
    return d


def num(v: Any, path: str, low: float = -math.inf, high: float = math.inf, *, strict_low: bool = False) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise fail(path, f"must be a number, got {v!r}")
    v = float(v)
    if math.isnan(v):
        raise fail(path, "must not be NaN")
    if (v <= low if strict_low else v < low) or v > high:
        lo = f"> {low}" if strict_low else f">= {low}"
        raise fail(path, f"must be {lo} and <= {high}, got {v}")
    return v


def integer(v: Any, path: str, low: int = 0) -> int:
    if isinstance(v, bool) or not isinstance(v, int):
        raise fail(path, f"must be an integer, got {v!r}")
    if v < low:
        raise fail(path, f"must be >= {low}, got {v}")
    return v


def vec(v: Any, path: str, n: int) -> tuple[float, ...]:
    if not isinstance(v, list) or len(v) != n:
        raise fail(path, f"must be a list of {n} numbers, got {v!r}")
    out = tuple(num(x, f"{path}[{k}]") for k, x in enumerate(v))
    if not all(math.isfinite(x) for x in out):
        raise fail(path, "must be finite")
    return out


def array(v: Any, path: str) -> list[Any]:
    """A TOML array."""
    if not isinstance(v, list):
        raise fail(path, f"must be an array, got {type(v).__name__}")
    return v


def dataclass_from(cls: type, d: Any, path: str, base: Any = None) -> Any:
    """A settings dataclass from a TOML table: unknown fields refused, each value checked
    against the bounds its field declares (firmware.control.params), the first problem named."""
    names = {f.name for f in fields(cls)}
    d = table(d, path, names)
    values = {} if base is None else {f.name: getattr(base, f.name) for f in fields(cls)}
    for f in fields(cls):
        if f.name not in d:
            continue
        raw, b = d[f.name], bound_of(cls, f.name)
        why = check(b, raw) if b is not None else None
        if why is not None:
            raise fail(f"{path}.{f.name}", why)
        values[f.name] = int(raw) if b is not None and b.integer else float(raw)
    return cls(**values)
