"""What the firmware believes about obstacles: circles estimated from its range sensor.

The firmware never reads obstacles from the scenario; it sees a scan of sectors (the
OBSTACLE_DISTANCE contract) and turns runs of neighbouring hits into circles.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from firmware.laws.frozen import quick_init
from firmware.laws.geometry import Pose, from_body


@quick_init
@dataclass(frozen=True)
class Circle:
    x: float  # [m] world
    y: float  # [m] world
    radius: float  # [m]


@quick_init
@dataclass(frozen=True)
class RangeScan:
    """Sectors in the body frame: sector k points at angle_min + k * increment (CCW, 0 = forward)."""

    ranges_m: Sequence[float]  # inf (or > max_range_m) = nothing seen in that sector
    angle_min_rad: float
    increment_rad: float
    max_range_m: float


# Consecutive hits farther apart than this (and than a few ray spacings at that range) belong to
# different objects. A point distance, not a range difference: near a circle's tangent the range
# of neighbouring rays jumps although they hit the same object.
_GAP_M = 0.6
_MAX_FIT_RADIUS_M = 10.0


def _fit_circle(pts: np.ndarray) -> tuple[float, float, float] | None:
    """Algebraic (Kasa) least-squares circle through >= 3 points; None if degenerate."""
    if len(pts) < 3:
        return None
    a = np.column_stack([2 * pts[:, 0], 2 * pts[:, 1], np.ones(len(pts))])
    b = (pts**2).sum(axis=1)
    sol, *_ = np.linalg.lstsq(a, b, rcond=None)
    cx, cy, c = sol
    r2 = c + cx * cx + cy * cy
    if not np.isfinite(r2) or r2 <= 0:
        return None
    return float(cx), float(cy), float(np.sqrt(r2))


def circles_from_scan(pose: Pose, scan: RangeScan, ignore_near: Sequence[tuple[float, float, float]] = ()) -> list[Circle]:
    """Cluster consecutive hits into circles (centre pushed behind the visible arc).

    ``ignore_near`` lists (x, y, r) discs whose returns are dropped, e.g. the leader's planner
    ignoring its own followers, which it knows from the neighbour exchange.
    """
    n = len(scan.ranges_m)
    hits: list[tuple[int, float, float, float]] = []  # (sector, range, world x, world y)
    for k, r in enumerate(scan.ranges_m):
        if not math.isfinite(r) or r > scan.max_range_m:
            continue
        a = scan.angle_min_rad + k * scan.increment_rad
        wx, wy = from_body(pose, r * math.cos(a), r * math.sin(a))
        if any(math.hypot(wx - ox, wy - oy) <= orad for ox, oy, orad in ignore_near):
            continue
        hits.append((k, r, wx, wy))
    clusters: list[list[tuple[int, float, float, float]]] = []
    for h in hits:
        if clusters:
            pk, pr, px, py = clusters[-1][-1]
            gap = max(_GAP_M, 3.0 * pr * scan.increment_rad)
            if h[0] - pk == 1 and math.hypot(h[2] - px, h[3] - py) < gap:
                clusters[-1].append(h)
                continue
        clusters.append([h])
    full_circle = abs(n * scan.increment_rad - 2 * math.pi) < 1e-6
    if full_circle and len(clusters) > 1:  # the run crossing the last -> first sector is one object
        first, last = clusters[0], clusters[-1]
        if (
            first[0][0] == 0
            and last[-1][0] == n - 1
            and math.hypot(first[0][2] - last[-1][2], first[0][3] - last[-1][3]) < _GAP_M
        ):
            clusters[0] = last + first
            clusters.pop()
    return [_circle(pose, c, scan.increment_rad) for c in clusters]


def _circle(pose: Pose, c: list[tuple[int, float, float, float]], increment: float) -> Circle:
    pts = np.array([(h[2], h[3]) for h in c])
    nearest = min(h[1] for h in c)
    fit = _fit_circle(pts)
    if fit is not None:
        cx, cy, r = fit
        # A sane fit has its centre behind the hits, seen from the robot, and a modest radius;
        # a nearly straight run of hits (a wall) fits a huge circle and falls back below.
        if r < _MAX_FIT_RADIUS_M and math.hypot(cx - pose.x, cy - pose.y) > nearest:
            return Circle(cx, cy, r)
    (x0, y0), (x1, y1) = pts[0], pts[-1]
    # Half the chord underestimates a circle seen by few rays; at least half a sector wide.
    radius = max(0.5 * math.hypot(x1 - x0, y1 - y0), nearest * math.tan(0.5 * increment))
    mx, my = pts.mean(axis=0)
    d = math.hypot(mx - pose.x, my - pose.y)
    if d > 1e-9:
        mx += (mx - pose.x) / d * radius
        my += (my - pose.y) / d * radius
    return Circle(float(mx), float(my), radius)
