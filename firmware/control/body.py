"""A robot's body, declared once: each physical setting's name, unit, bounds and default
(firmware.control.params). The scenario's ``physical`` tables are read into it, the firmware's
config file carries the fields the firmware needs under the same names (RobotSection), and the
wheel geometry and DWA limits the tick uses are derived from it here. robot_sim's motors take the
rest (time constant, wheel speed and acceleration limits) from the same values."""

from __future__ import annotations

import math
from dataclasses import dataclass

from firmware.control.params import bounded, bounded_int
from firmware.laws.dwa import DwaParams
from firmware.laws.kinematics import WheelGeometry


@dataclass(frozen=True)
class Physical:
    wheel_base_m: float = bounded(0.5, 0.0, 100.0, "m", "distance between the wheels", low_open=True)
    wheel_radius_m: float = bounded(0.1, 0.0, 10.0, "m", "wheel radius", low_open=True)
    counts_per_rev: int = bounded_int(4096, 1, 2**31 - 1, "counts", "encoder counts per wheel revolution")
    radius_m: float = bounded(0.3, 0.0, 100.0, "m", "footprint radius (collisions, range sensor)", low_open=True)
    motor_time_constant_s: float = bounded(0.0, 0.0, 100.0, "s", "first-order lag of the wheel speed; 0 = ideal")
    max_wheel_speed_mps: float = bounded(
        math.inf, 0.0, 1000.0, "m/s", "wheel speed limit; inf = none", low_open=True, allow_inf=True
    )
    max_wheel_accel_mps2: float = bounded(
        math.inf, 0.0, 1e4, "m/s^2", "wheel acceleration limit; inf = none", low_open=True, allow_inf=True
    )


def wheel_geometry(p: Physical) -> WheelGeometry:
    geom = WheelGeometry(p.wheel_base_m, p.wheel_radius_m, p.counts_per_rev)
    if not math.isfinite(p.max_wheel_speed_mps):
        return geom
    return WheelGeometry(p.wheel_base_m, p.wheel_radius_m, p.counts_per_rev, int(p.max_wheel_speed_mps / geom.beta))


def dwa_params(p: Physical) -> DwaParams:
    """DWA limits from the robot's own wheel limits (a DWA that plans arcs the wheels cannot
    drive is worse than none)."""
    vmax = p.max_wheel_speed_mps if math.isfinite(p.max_wheel_speed_mps) else 2.0
    amax = p.max_wheel_accel_mps2 if math.isfinite(p.max_wheel_accel_mps2) else 4.0
    return DwaParams(
        max_speed_mps=vmax,
        max_omega_rps=min(2.0 * vmax / p.wheel_base_m, 4.0),
        max_accel_mps2=amax,
        max_alpha_rps2=2.0 * amax / p.wheel_base_m,
        radius_m=p.radius_m,
    )
