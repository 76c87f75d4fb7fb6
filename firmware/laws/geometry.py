"""Planar frames: world (ENU-like, x east, y north, heading CCW from +x) and robot body
(x forward, y left)."""

from __future__ import annotations

import math
from typing import NamedTuple


class Pose(NamedTuple):
    """Robot pose in the world frame."""

    x: float  # [m]
    y: float  # [m]
    heading: float  # [rad] CCW from +x, wrapped to (-pi, pi]


def wrap_angle(a: float) -> float:
    """Wrap an angle to (-pi, pi]."""
    w = math.fmod(a + math.pi, 2.0 * math.pi)
    if w <= 0.0:
        w += 2.0 * math.pi
    return w - math.pi


def to_body(pose: Pose, px: float, py: float) -> tuple[float, float]:
    """World point -> (forward, left) coordinates in the robot's body frame [m]."""
    dx, dy = px - pose.x, py - pose.y
    c, s = math.cos(pose.heading), math.sin(pose.heading)
    return c * dx + s * dy, -s * dx + c * dy


def from_body(pose: Pose, fwd: float, left: float) -> tuple[float, float]:
    """Body-frame offset (forward, left) [m] -> world point [m]."""
    c, s = math.cos(pose.heading), math.sin(pose.heading)
    return pose.x + c * fwd - s * left, pose.y + s * fwd + c * left


def integrate_unicycle(pose: Pose, v: float, omega: float, dt: float) -> Pose:
    """Exact motion of a unicycle holding (v, omega) for dt (paper Eq. 1 integrated on an arc).

    Exact rather than Euler because a held wheel command really does trace an arc; at small
    |omega*dt| it falls back to the second-order expansion to avoid 0/0.
    """
    dth = omega * dt
    if abs(dth) < 1e-9:
        mid = pose.heading + 0.5 * dth
        dx, dy = v * dt * math.cos(mid), v * dt * math.sin(mid)
    else:
        r = v / omega
        dx = r * (math.sin(pose.heading + dth) - math.sin(pose.heading))
        dy = -r * (math.cos(pose.heading + dth) - math.cos(pose.heading))
    return Pose(pose.x + dx, pose.y + dy, wrap_angle(pose.heading + dth))
