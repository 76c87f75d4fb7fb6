"""Leader path planning with an artificial potential field (paper 4.2.3).

P(i+1) = P(i) + lambda [cos g, sin g], g the direction of steepest descent of
U = U_a + sum_i U_ob,i with U_a = w_a ||P_g - P||^2 and the Gaussian-like barrier
U_ob,i = w_2 exp(-(||P - c_i||^2 - (R + r_i)^2) / sigma^2).

Two changes from the paper, both standard and both needed in practice:
- the attraction is quadratic only up to ``attraction_range_m`` and conic (constant pull) beyond, so
  a far goal does not drown the barrier and drive the leader through an obstacle;
- local minima (an obstacle straight across the line to the goal, a U-shaped trap) are detected
  as lack of progress, and the planner then follows the barrier boundary (the potential's level
  set, bug-algorithm style) until it is closer to the goal than where it got stuck.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

from firmware.laws.frozen import quick_init
from firmware.laws.obstacles import Circle


@quick_init
@dataclass(frozen=True)
class ApfParams:
    step_m: float  # lambda: plan step per call [m]
    w_a: float = 1.0  # attraction weight [1/m^2]
    w_2: float = 60.0  # barrier height
    sigma_m: float = 1.5  # barrier width [m]
    radius_m: float = 0.3  # R [m]
    influence_m: float = 6.0  # obstacles farther than this (from their surface) are ignored [m]
    attraction_range_m: float = 5.0  # quadratic -> conic switch [m]
    stall_steps: int = 150  # window over which progress is judged [steps]
    stall_progress_m: float = 0.25  # less progress than this over the window = stuck [m]
    goal_tolerance_m: float = 0.05


def gradient(
    p: tuple[float, float], goal: tuple[float, float], obstacles: Sequence[Circle], prm: ApfParams
) -> tuple[tuple[float, float], tuple[float, float]]:
    """(attraction gradient, repulsion gradient) of U at p."""
    gx, gy = goal[0] - p[0], goal[1] - p[1]
    dist = math.hypot(gx, gy)
    scale = 2.0 * prm.w_a * (1.0 if dist <= prm.attraction_range_m else prm.attraction_range_m / dist)
    att = (-scale * gx, -scale * gy)
    rx = ry = 0.0
    for ob in obstacles:
        dx, dy = p[0] - ob.x, p[1] - ob.y
        d2 = dx * dx + dy * dy
        if math.sqrt(d2) - ob.radius - prm.radius_m > prm.influence_m:
            continue
        reach = prm.radius_m + ob.radius
        e = prm.w_2 * math.exp(-(d2 - reach * reach) / prm.sigma_m**2)
        rx += e * (-2.0 * dx / prm.sigma_m**2)
        ry += e * (-2.0 * dy / prm.sigma_m**2)
    return att, (rx, ry)


@dataclass
class ApfPlanner:
    """The leader's plan point; call ``step`` once per plan step."""

    params: ApfParams
    position: tuple[float, float]
    history: list[float] = field(default_factory=list)  # recent distances to goal
    escaping: bool = False
    escape_from_m: float = math.inf  # distance to goal where the planner got stuck
    escape_side: float = 1.0  # +1: boundary on the left (turn CCW), -1: clockwise

    def step(self, goal: tuple[float, float], obstacles: Sequence[Circle]) -> tuple[float, float]:
        prm = self.params
        px, py = self.position
        dist = math.hypot(goal[0] - px, goal[1] - py)
        if dist <= max(prm.step_m, prm.goal_tolerance_m):
            self.position = goal
            self.history.clear()
            return self.position
        (ax, ay), (rx, ry) = gradient(self.position, goal, obstacles, prm)
        self._update_stall(dist, (goal[0] - px, goal[1] - py), (rx, ry))
        if self.escaping and math.hypot(rx, ry) > 1e-9:
            # Walk along the barrier's level set: perpendicular to its gradient, on the chosen
            # side, leaning slightly outwards so the path does not spiral into the obstacle.
            n = math.hypot(rx, ry)
            tx, ty = -self.escape_side * ry / n, self.escape_side * rx / n
            dx, dy = tx - 0.2 * rx / n, ty - 0.2 * ry / n
        else:
            dx, dy = -(ax + rx), -(ay + ry)
        norm = math.hypot(dx, dy)
        if norm < 1e-12:
            return self.position
        self.position = (px + prm.step_m * dx / norm, py + prm.step_m * dy / norm)
        return self.position

    def _update_stall(self, dist: float, to_goal: tuple[float, float], rep: tuple[float, float]) -> None:
        prm = self.params
        if self.escaping:
            if dist < self.escape_from_m - prm.stall_progress_m or math.hypot(*rep) < 1e-6:
                self.escaping = False
                self.history.clear()
            return
        self.history.append(dist)
        if len(self.history) > prm.stall_steps:
            self.history.pop(0)
            if self.history[0] - dist < prm.stall_progress_m:
                self.escaping = True
                self.escape_from_m = dist
                # Go round on the side the goal leans to; straight ahead -> left, deterministically.
                cross = to_goal[0] * rep[1] - to_goal[1] * rep[0]
                self.escape_side = 1.0 if cross >= 0 else -1.0
