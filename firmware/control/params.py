"""Parameters declared once: type, default, unit and bounds for each field of a settings
dataclass (a law's gains, a robot's physical or sensor settings, metric windows).

The scenario loader, the firmware's config file and the ground station's PARAM protocol all go
through ``validate``, so a value has one set of bounds wherever it comes from. A value outside its
bounds is an error, never clamped silently.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from typing import Any


@dataclass(frozen=True)
class Bound:
    low: float
    high: float
    unit: str
    doc: str
    low_open: bool = False  # the low bound itself is not allowed (> low rather than >= low)
    allow_inf: bool = False  # +inf is a value ("unlimited"), not an error
    integer: bool = False


def bounded(
    default: float, low: float, high: float, unit: str, doc: str, *, low_open: bool = False, allow_inf: bool = False
) -> Any:
    """A float field with its bounds (``low_open``: must be > low)."""
    return field(default=default, metadata={"bound": Bound(low, high, unit, doc, low_open, allow_inf)})


def bounded_int(default: int, low: int, high: int, unit: str, doc: str) -> Any:
    return field(default=default, metadata={"bound": Bound(low, high, unit, doc, integer=True)})


def bound_of(cls: type, name: str) -> Bound | None:
    return next((f.metadata.get("bound") for f in fields(cls) if f.name == name), None)


def check(b: Bound, val: Any) -> str | None:
    """Why ``val`` breaks bound ``b``, or None."""
    if isinstance(val, bool) or not isinstance(val, (int, float)):
        return f"must be a number, got {val!r}"
    if b.integer and (not isinstance(val, int) and not (math.isfinite(val) and val == int(val))):
        return f"must be an integer, got {val!r}"
    if math.isnan(val) or (math.isinf(val) and not (b.allow_inf and val > 0)):
        return f"must be a finite number, got {val!r}"
    low_ok = val > b.low if b.low_open else val >= b.low
    if not low_ok or (val > b.high and not (b.allow_inf and math.isinf(val))):
        low = f"({b.low}" if b.low_open else f"[{b.low}"
        high = "inf]" if b.allow_inf else f"{b.high}]"
        return f"{val} outside {low}, {high} {b.unit} ({b.doc})"
    return None


def validate(obj: Any) -> list[tuple[str, str]]:
    """(field, reason) for every field out of its declared bounds (empty list: valid)."""
    problems = []
    for f in fields(obj):
        b: Bound | None = f.metadata.get("bound")
        if b is not None and (why := check(b, getattr(obj, f.name))) is not None:
            problems.append((f.name, why))
    return problems


def describe(cls: type) -> list[tuple[str, Any, Bound]]:
    """(name, default, bound) of each bounded field: what the docs' reference tables and PARAM lists show."""
    return [(f.name, f.default, f.metadata["bound"]) for f in fields(cls) if "bound" in f.metadata]
