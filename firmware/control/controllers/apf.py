"""A leader that plans its path with the artificial potential field (paper 4.2.3) and tracks its
plan point; the ground station can give it a new route (mission, GUIDED goal)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Any

from firmware.control.controllers._base import Command, Law, LawInput
from firmware.control.params import bounded
from firmware.control.registry import NEEDS_ROUTE, register
from firmware.laws.apf import ApfParams, ApfPlanner
from firmware.laws.geometry import Pose
from firmware.laws.tracking import Reference, TrackingGains, track_reference


@dataclass(frozen=True)
class ApfGains:
    speed_mps: float = bounded(1.0, 0.01, 10.0, "m/s", "cruise speed along the plan")
    w_a: float = bounded(1.0, 1e-3, 1e3, "1/m^2", "attraction weight")
    w_2: float = bounded(60.0, 0.0, 1e5, "-", "barrier height")
    sigma_m: float = bounded(1.5, 0.05, 20.0, "m", "barrier width")
    influence_m: float = bounded(6.0, 0.1, 50.0, "m", "avoidance threshold from an obstacle's surface")
    k_x: float = bounded(2.0, 0.0, 100.0, "1/s", "plan tracking along-track gain")
    k_y: float = bounded(4.0, 0.0, 1000.0, "1/m^2", "plan tracking cross-track gain")
    k_theta: float = bounded(3.0, 0.0, 100.0, "1/m", "plan tracking heading gain")
    goal_tolerance_m: float = bounded(0.05, 0.001, 5.0, "m", "the plan stops this close to a waypoint")


@register("apf", role="leader", gains=ApfGains, needs=frozenset({NEEDS_ROUTE}))
class ApfLeader(Law):
    """Leader: potential-field path planning to its waypoints, plan point tracked."""

    drives_route = True

    def __init__(self, cfg: Any, initial_pose: Pose) -> None:
        super().__init__(cfg, initial_pose)
        self.waypoints: tuple[tuple[float, float], ...] = tuple(cfg.waypoints)
        self.waypoint = 0  # index of the waypoint the plan point is heading for
        self._plan_heading = initial_pose.heading
        self.planner = ApfPlanner(self._params(), (initial_pose.x, initial_pose.y))

    def _params(self) -> ApfParams:
        g: ApfGains = self.cfg.gains
        return ApfParams(
            step_m=0.0,  # set per tick to speed * dt: dt is not known until then
            w_a=g.w_a,
            w_2=g.w_2,
            sigma_m=g.sigma_m,
            radius_m=self.cfg.radius_m,
            influence_m=g.influence_m,
            goal_tolerance_m=g.goal_tolerance_m,
        )

    def set_gains(self, gains: Any) -> None:
        super().set_gains(gains)
        self.planner.params = self._params()

    def set_route(self, waypoints: Sequence[tuple[float, float]]) -> None:
        """Drive these waypoints from the first, from where the plan point is now; [] = stop
        there. The plan point does not jump, so a new route never kicks the robot."""
        self.waypoints = tuple((float(x), float(y)) for x, y in waypoints)
        self.waypoint = 0
        self.planner.history.clear()  # progress towards the old goal says nothing of the new one
        self.planner.escaping = False

    def step(self, x: LawInput) -> Command:
        g: ApfGains = self.cfg.gains
        planner, pose, dt = self.planner, x.pose, x.dt
        wps = self.waypoints
        px, py = planner.position
        moved = False
        # The plan point only runs ahead while the robot keeps up with it, so a leader slowed by
        # a detour is never left chasing a point far away.
        if self.waypoint < len(wps) and math.hypot(px - pose.x, py - pose.y) < max(0.5, 3 * g.speed_mps * dt):
            planner.params = replace(planner.params, step_m=g.speed_mps * dt)
            nx, ny = planner.step(wps[self.waypoint], x.obstacles)
            if (nx, ny) != (px, py):
                self._plan_heading = math.atan2(ny - py, nx - px)
                moved = True
            if (nx, ny) == tuple(wps[self.waypoint]):
                self.waypoint += 1
        ref = Reference(*planner.position, self._plan_heading, g.speed_mps if moved else 0.0, 0.0)
        v, w = track_reference(pose, ref, TrackingGains(g.k_x, g.k_y, g.k_theta, 0.3))
        if not moved and math.hypot(planner.position[0] - pose.x, planner.position[1] - pose.y) < 0.02:
            v, w = 0.0, 0.0
        return Command(v, w)
