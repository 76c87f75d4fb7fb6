"""A wheel drive's motor and encoder: what turns a target velocity [counts/s] into wheel motion
and encoder counts."""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class MotorParams:
    counts_per_rev: int  # encoder counts per wheel revolution
    wheel_radius_m: float
    time_constant_s: float = 0.0  # first-order lag of wheel speed; 0 = ideal (speed = target)
    max_speed_mps: float | None = None  # wheel surface speed limit [m/s]; None = unlimited
    max_accel_mps2: float | None = None  # wheel surface acceleration limit [m/s^2]

    @property
    def metres_per_count(self) -> float:
        return 2.0 * math.pi * self.wheel_radius_m / self.counts_per_rev


@dataclass
class Motor:
    """State of one wheel: true surface speed and the encoder's accumulated position."""

    params: MotorParams
    speed_mps: float = 0.0  # true wheel surface speed [m/s]
    travel_m: float = 0.0  # true distance rolled [m]
    target_counts_per_s: int = 0

    def step(self, dt: float) -> float:
        """Advance by dt; returns the mean wheel surface speed over the step [m/s] (what moved the
        robot), so the integration is exact for a held target."""
        p = self.params
        target = self.target_counts_per_s * p.metres_per_count
        if p.max_speed_mps is not None:
            target = max(-p.max_speed_mps, min(p.max_speed_mps, target))
        if p.time_constant_s > 0:
            # Exact solution of tau*s' = target - s over dt (stable for any dt/tau ratio).
            new = target + (self.speed_mps - target) * math.exp(-dt / p.time_constant_s)
        else:
            new = target
        if p.max_accel_mps2 is not None:
            dv = p.max_accel_mps2 * dt
            new = max(self.speed_mps - dv, min(self.speed_mps + dv, new))
        mean = 0.5 * (self.speed_mps + new) if p.time_constant_s > 0 or p.max_accel_mps2 else new
        self.speed_mps = new
        self.travel_m += mean * dt
        return mean

    @property
    def position_counts(self) -> int:
        """Encoder reading: whole counts only (quantisation), as a real incremental encoder."""
        return math.floor(self.travel_m / self.params.metres_per_count)

    @property
    def velocity_counts_per_s(self) -> int:
        """The drive's velocity actual, rounded to whole counts/s."""
        return round(self.speed_mps / self.params.metres_per_count)
