"""Controller parameters, declared once: type, default, unit and bounds for each.

The scenario loader fills these, and later the ground-station PARAM protocol edits them, so both
go through the same bounds. A value outside its bounds is an error, never clamped silently.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any


@dataclass(frozen=True)
class Bound:
    low: float
    high: float
    unit: str
    doc: str


def bounded(default: float, low: float, high: float, unit: str, doc: str) -> Any:
    from dataclasses import field

    return field(default=default, metadata={"bound": Bound(low, high, unit, doc)})


def validate(obj: Any) -> list[tuple[str, str]]:
    """(field, reason) for every field out of its declared bounds (empty list: valid)."""
    problems = []
    for f in fields(obj):
        b: Bound | None = f.metadata.get("bound")
        if b is None:
            continue
        val = getattr(obj, f.name)
        if not isinstance(val, (int, float)) or isinstance(val, bool) or not math.isfinite(val):
            problems.append((f.name, f"must be a finite number, got {val!r}"))
        elif not b.low <= val <= b.high:
            problems.append((f.name, f"{val} outside [{b.low}, {b.high}] {b.unit} ({b.doc})"))
    return problems


@dataclass(frozen=True)
class ConstantGains:
    """A leader that drives a fixed (v, omega): the paper's Experiments 1-3."""

    speed_mps: float = bounded(1.0, -100.0, 100.0, "m/s", "leader speed")
    omega_rps: float = bounded(0.0, -10.0, 10.0, "rad/s", "leader turn rate")


@dataclass(frozen=True)
class ApfGains:
    """A leader that plans its path with the potential field and tracks its plan point."""

    speed_mps: float = bounded(1.0, 0.01, 10.0, "m/s", "cruise speed along the plan")
    w_a: float = bounded(1.0, 1e-3, 1e3, "1/m^2", "attraction weight")
    w_2: float = bounded(60.0, 0.0, 1e5, "-", "barrier height")
    sigma_m: float = bounded(1.5, 0.05, 20.0, "m", "barrier width")
    influence_m: float = bounded(6.0, 0.1, 50.0, "m", "avoidance threshold from an obstacle's surface")
    k_x: float = bounded(2.0, 0.0, 100.0, "1/s", "plan tracking along-track gain")
    k_y: float = bounded(4.0, 0.0, 1000.0, "1/m^2", "plan tracking cross-track gain")
    k_theta: float = bounded(3.0, 0.0, 100.0, "1/m", "plan tracking heading gain")
    goal_tolerance_m: float = bounded(0.05, 0.001, 5.0, "m", "the plan stops this close to a waypoint")


@dataclass(frozen=True)
class BasicGains:
    """Eq. 4-5."""

    k1: float = bounded(4.0, 0.0, 100.0, "1/s", "angular gain on the bearing")
    k2: float = bounded(0.5, 0.0, 100.0, "1/s", "linear gain on the distance")


@dataclass(frozen=True)
class PidGains:
    """Eq. 7-9, with the basic law's bearing term for steering."""

    kp: float = bounded(2.0, 0.0, 100.0, "1/s", "proportional gain")
    ki: float = bounded(1.0, 0.0, 100.0, "1/s^2", "integral gain")
    kd: float = bounded(0.2, 0.0, 100.0, "-", "derivative gain")
    epsilon_m: float = bounded(3.0, 0.0, 1000.0, "m", "integral separation band")
    k1: float = bounded(4.0, 0.0, 100.0, "1/s", "angular gain on the bearing")
    arrive_m: float = bounded(0.01, 0.0, 1.0, "m", "closer than this to a still follow point: stop")


@dataclass(frozen=True)
class EnhancedGains:
    """Eq. 10-15 in the tracking form of firmware.laws.tracking."""

    k_v: float = bounded(10.0, 0.0, 1000.0, "1/s", "along-track gain (paper K_v)")
    k_omega: float = bounded(1.117, 0.0, 1000.0, "1/m^2", "cross-track gain (paper K_omega)")
    k_theta: float = bounded(1.0, 0.0, 1000.0, "1/m", "heading gain")
    min_speed_mps: float = bounded(0.3, 0.0, 10.0, "m/s", "speed floor of the steering terms")


@dataclass(frozen=True)
class ConsensusGains:
    """Second-order consensus (paper 4.1.2) plus the tracking layer that follows its point."""

    alpha: float = bounded(1.0, 0.0, 100.0, "1/s^2", "position coupling")
    gamma: float = bounded(2.0, 0.0, 100.0, "s", "velocity coupling relative to position")
    max_speed_mps: float = bounded(2.0, 0.01, 50.0, "m/s", "speed cap on the consensus point")
    k_x: float = bounded(3.0, 0.0, 1000.0, "1/s", "tracking along-track gain")
    k_y: float = bounded(4.0, 0.0, 1000.0, "1/m^2", "tracking cross-track gain")
    k_theta: float = bounded(3.0, 0.0, 1000.0, "1/m", "tracking heading gain")
    min_speed_mps: float = bounded(0.3, 0.0, 10.0, "m/s", "speed floor of the steering terms")


GAINS_BY_CONTROLLER: dict[str, type] = {
    "constant": ConstantGains,
    "apf": ApfGains,
    "basic": BasicGains,
    "pid": PidGains,
    "enhanced": EnhancedGains,
    "consensus": ConsensusGains,
}
LEADER_CONTROLLERS = frozenset({"constant", "apf"})
