"""Differential-drive kinematics and the encoder conversion v = beta * N (paper Eq. 1-3)."""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class WheelGeometry:
    """What the firmware knows about its wheels; one instance per robot."""

    wheel_base_m: float  # b: distance between the wheel contact points [m]
    wheel_radius_m: float  # [m]
    counts_per_rev: int  # encoder counts per wheel revolution (after gearing)
    max_wheel_counts_per_s: int | None = None  # drive limit on |target velocity|; None = unlimited

    def __post_init__(self) -> None:
        if self.wheel_base_m <= 0 or self.wheel_radius_m <= 0 or self.counts_per_rev <= 0:
            raise ValueError("wheel base, wheel radius and counts per revolution must be > 0")

    @property
    def beta(self) -> float:
        """Speed conversion coefficient beta [m/count]: wheel circumference / counts per rev."""
        return 2.0 * math.pi * self.wheel_radius_m / self.counts_per_rev


def twist_from_wheels(v_r: float, v_l: float, wheel_base_m: float) -> tuple[float, float]:
    """Paper Eq. 2: wheel surface speeds [m/s] -> (v [m/s], omega [rad/s])."""
    return 0.5 * (v_r + v_l), (v_r - v_l) / wheel_base_m


def wheels_from_twist(v: float, omega: float, wheel_base_m: float) -> tuple[float, float]:
    """Inverse of Eq. 2: (v, omega) -> (v_r, v_l) [m/s]."""
    half = 0.5 * omega * wheel_base_m
    return v + half, v - half


def turning_radius(v_r: float, v_l: float, wheel_base_m: float) -> float:
    """Paper Eq. 3: R = (b/2)(v_r + v_l)/(v_r - v_l) [m]; inf on a straight line."""
    if v_r == v_l:
        return math.inf
    return 0.5 * wheel_base_m * (v_r + v_l) / (v_r - v_l)


def twist_from_encoder_rates(n_r: float, n_l: float, geom: WheelGeometry) -> tuple[float, float]:
    """Encoder pulse rates N [counts/s] -> (v, omega), with v_wheel = beta * N."""
    return twist_from_wheels(geom.beta * n_r, geom.beta * n_l, geom.wheel_base_m)


def encoder_rates_from_twist(v: float, omega: float, geom: WheelGeometry) -> tuple[int, int]:
    """(v, omega) -> target pulse rates (N_r, N_l) [counts/s] as the drive takes them (integers).

    When a wheel would exceed the drive limit both wheels are scaled by the same factor, which
    keeps the commanded curvature (the path) and gives up speed, rather than clipping one wheel
    and turning the robot off its path.
    """
    v_r, v_l = wheels_from_twist(v, omega, geom.wheel_base_m)
    n_r, n_l = v_r / geom.beta, v_l / geom.beta
    limit = geom.max_wheel_counts_per_s
    if limit is not None:
        peak = max(abs(n_r), abs(n_l))
        if peak > limit:
            n_r, n_l = n_r * limit / peak, n_l * limit / peak
    return round(n_r), round(n_l)
