"""A barrier-certificate safety filter for one unicycle robot (decentralised, as in Wang, Ames and
Egerstedt, "Safety barrier certificates for collisions-free multirobot systems", IEEE T-RO 2017,
and the Robotarium's unicycle barrier certificates).

The unicycle is not controllable at its centre in every direction, so the filter works on a point
``l`` ahead of it, whose velocity u is any 2-D vector (the near-identity diffeomorphism
u = R(theta) diag(1, l) (v, omega)). For every hazard k (a neighbour's point, an obstacle's
centre) within reach, with e = p - p_k and h = |e|^2 - D_k^2, the barrier condition
dh/dt >= -gamma h becomes a half-plane on u:

    -2 e . u <= share_k * gamma * h

``share`` is 1 for a hazard that does not move out of the way (an obstacle) and 1/2 for a
neighbour running the same filter (each of the two takes half of the pair's condition, so
together they meet it without knowing each other's command). The filter returns the u closest to
the law's own that meets every half-plane: a quadratic programme in two variables, solved exactly
by its active sets (the optimum of a 2-D QP has at most two active constraints), deterministic
and without a solver library. The law's command passes through bit for bit when it already meets
every condition.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

_FEAS_TOL = 1e-9


@dataclass(frozen=True)
class Hazard:
    x: float  # [m] world: where the hazard's point is now
    y: float
    distance_m: float  # D: how close the robot's projected point may come to it
    share: float  # the robot's part of the pair's barrier condition (1: all of it)


def projected(x: float, y: float, heading: float, projection_m: float) -> tuple[float, float]:
    """The filtered point, projection_m ahead of a unicycle's centre."""
    return x + projection_m * math.cos(heading), y + projection_m * math.sin(heading)


def _feasible(u: tuple[float, float], rows: Sequence[tuple[float, float, float]]) -> bool:
    return all(ax * u[0] + ay * u[1] <= b + _FEAS_TOL * (1.0 + abs(b)) for ax, ay, b in rows)


def closest_admissible(u_nom: tuple[float, float], rows: Sequence[tuple[float, float, float]]) -> tuple[float, float] | None:
    """argmin |u - u_nom|^2 subject to ax*u_x + ay*u_y <= b for every (ax, ay, b); None if no u
    meets them all. Candidates: u_nom, its projection on each line, each pair of lines' crossing."""
    if _feasible(u_nom, rows):
        return u_nom
    best: tuple[float, tuple[float, float]] | None = None

    def consider(u: tuple[float, float]) -> None:
        nonlocal best
        if _feasible(u, rows):
            cost = (u[0] - u_nom[0]) ** 2 + (u[1] - u_nom[1]) ** 2
            if best is None or cost < best[0]:
                best = (cost, u)

    for ax, ay, b in rows:
        n2 = ax * ax + ay * ay
        if n2 > 0.0:
            s = (ax * u_nom[0] + ay * u_nom[1] - b) / n2
            consider((u_nom[0] - s * ax, u_nom[1] - s * ay))
    for i, (a1, b1, c1) in enumerate(rows):
        for a2, b2, c2 in rows[i + 1 :]:
            det = a1 * b2 - a2 * b1
            if abs(det) > 1e-12:
                consider(((c1 * b2 - c2 * b1) / det, (a1 * c2 - a2 * c1) / det))
    return None if best is None else best[1]


def barrier_filter(
    x: float,
    y: float,
    heading: float,
    v: float,
    omega: float,
    hazards: Sequence[Hazard],
    *,
    gain: float,
    projection_m: float,
    max_speed_mps: float,
    max_omega_rps: float,
) -> tuple[float, float, bool]:
    """(v, omega, changed): the law's command, or the closest one that keeps every barrier
    condition; (0, 0, True) when no command can (boxed in, or already inside a hazard's distance
    with nowhere to back off to)."""
    if not hazards:
        return v, omega, False
    c, s, lam = math.cos(heading), math.sin(heading), projection_m
    px, py = x + lam * c, y + lam * s
    rows = []
    for hz in hazards:
        ex, ey = px - hz.x, py - hz.y
        h = ex * ex + ey * ey - hz.distance_m * hz.distance_m
        rows.append((-2.0 * ex, -2.0 * ey, hz.share * gain * h))
    u_nom = (c * v - lam * s * omega, s * v + lam * c * omega)
    u = closest_admissible(u_nom, rows)
    if u is u_nom:
        return v, omega, False
    if u is None:
        return 0.0, 0.0, True
    v_new = c * u[0] + s * u[1]
    w_new = (-s * u[0] + c * u[1]) / lam
    return max(-max_speed_mps, min(max_speed_mps, v_new)), max(-max_omega_rps, min(max_omega_rps, w_new)), True
