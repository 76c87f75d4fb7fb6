"""Unicycle reference tracking: the layer that makes a differential-drive robot follow a moving
reference (a follow point next to the leader, or its consensus point).

Law (Kanayama et al. 1990, "A stable tracking control method for an autonomous mobile robot"):
with the reference expressed in the robot's frame as (e_x, e_y, e_theta),

    v     = v_r cos(e_theta) + k_x e_x
    omega = omega_r + v_r (k_y e_y + k_theta sin(e_theta))

It is the paper's enhanced law (Eq. 12-15) in a provably stable form: v_r, omega_r carry the
leader's motion (the feed-forward of Eq. 12-13), k_x plays K_v on the along-track error E_tau and
k_y plays K_omega on the cross-track error E_v.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from firmware.laws.frozen import quick_init
from firmware.laws.geometry import Pose, to_body, wrap_angle


@quick_init
@dataclass(frozen=True)
class Reference:
    """A point the robot should be at, moving with the given speed and turn rate."""

    x: float  # [m]
    y: float  # [m]
    heading: float  # [rad] direction the reference moves in
    v: float  # [m/s] reference speed along heading (>= 0)
    omega: float  # [rad/s] reference turn rate


@quick_init
@dataclass(frozen=True)
class TrackingGains:
    k_x: float = 10.0  # [1/s] along-track gain (paper K_v)
    k_y: float = 1.117  # [1/m^2] cross-track gain (paper K_omega)
    k_theta: float = 1.0  # [1/m] heading gain
    # Below this reference speed the cross-track terms would vanish (they scale with v_r); use it
    # as a floor so a robot can still line up behind a slow or stopped reference.
    min_speed_mps: float = 0.0


def track_reference(pose: Pose, ref: Reference, gains: TrackingGains) -> tuple[float, float]:
    """(v, omega) that drives ``pose`` onto ``ref``."""
    e_x, e_y = to_body(pose, ref.x, ref.y)
    e_th = wrap_angle(ref.heading - pose.heading)
    v = ref.v * math.cos(e_th) + gains.k_x * e_x
    v_lat = max(ref.v, gains.min_speed_mps)
    omega = ref.omega + v_lat * (gains.k_y * e_y + gains.k_theta * math.sin(e_th))
    return v, omega
