"""One robot's control for one tick, whatever its law: the robot's configuration, its obstacle
belief, and the registered law (firmware.control.registry) it runs. No clock and no I/O: time and
dt come in, (v, omega) goes out."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

from firmware.control.controllers._base import Command, Law, LawInput
from firmware.control.registry import FOLLOW_POINT, LawSpec, law
from firmware.control.safety import SafetyParams, hazards
from firmware.laws.dwa import DwaParams
from firmware.laws.enhanced import follow_point
from firmware.laws.geometry import Pose
from firmware.laws.kinematics import WheelGeometry
from firmware.laws.obstacles import Circle, RangeScan, circles_from_scan
from firmware.laws.safety import barrier_filter
from firmware.wire.neighbour_state import RobotState

__all__ = ["Command", "RobotConfig", "RobotController"]

_FLEET_MARGIN_M = 0.25  # a return this far outside a fleet member's footprint is still that robot


@dataclass(frozen=True)
class RobotConfig:
    id: int  # its zenoh key; MAVLink system id - 1
    role: str  # "leader" | "follower"
    controller: str  # a law's name in firmware.control.registry
    gains: Any  # that law's gains dataclass
    geometry: WheelGeometry
    radius_m: float = 0.3  # footprint [m]
    leader: int | None = None  # leader-follower laws: whom to follow
    follow_offset: tuple[float, float] = (0.0, 0.0)  # [m] (forward, left) in the leader's frame
    formation_offset: tuple[float, float] = (0.0, 0.0)  # [m] h_i, world frame
    neighbours: Mapping[int, tuple[float, tuple[float, float]]] = field(default_factory=dict)  # j -> (a_ij, h_j)
    waypoints: Sequence[tuple[float, float]] = ()  # [m] the leader's goal(s), in order
    dwa: DwaParams | None = None  # local obstacle avoidance on/off
    neighbour_timeout_s: float = 0.3  # older neighbour data is dropped, never steered by
    fleet_leader: int | None = None  # the fleet's leader; a formation follower holds when it loses it
    safety: SafetyParams | None = None  # the barrier filter after the law and DWA; None = off

    @property
    def spec(self) -> LawSpec:
        return law(self.controller)


class RobotController:
    """Holds the law's state (PID integrator, plan point, consensus point) between ticks."""

    def __init__(self, cfg: RobotConfig, initial_pose: Pose) -> None:
        self.cfg = cfg
        self.obstacles: list[Circle] = []
        self.law: Law = cfg.spec.factory(cfg, initial_pose)
        self._fresh_key: tuple[object, ...] | None = None
        self._fresh: dict[int, RobotState] = {}
        self._fresh_held: tuple[RobotState, ...] = ()  # keeps the keyed states alive: their ids stay theirs

    def set_gains(self, gains: Any) -> None:
        """New gains of the same law, live (the ground station's PARAM_SET); state is kept."""
        if type(gains) is not type(self.cfg.gains):
            raise TypeError(f"gains of {type(self.cfg.gains).__name__} expected, got {type(gains).__name__}")
        self.cfg = replace(self.cfg, gains=gains)
        self.law.set_gains(gains)

    # -- the leader's route (the ground station's mission, guided goal) ------------------------
    @property
    def drives_route(self) -> bool:
        """True for a planning leader: it can be given waypoints to drive."""
        return self.law.drives_route

    def set_route(self, waypoints: Sequence[tuple[float, float]]) -> None:
        if not self.law.drives_route:
            raise ValueError(f"robot {self.cfg.id} ({self.cfg.controller}) has no planner to drive a route")
        self.cfg = replace(self.cfg, waypoints=tuple((float(x), float(y)) for x, y in waypoints))
        self.law.set_route(self.cfg.waypoints)

    def formation_error(self, t: float, pose: Pose, heard: Mapping[int, RobotState]) -> float | None:
        """How far this robot is from its place in the formation [m], judged from what it heard
        (its slot behind the leader, or relative to its consensus neighbours); None for a robot
        without a formation reference (the leader) or with no fresh neighbour."""
        cfg = self.cfg
        reference = cfg.spec.reference
        if reference is None:
            return None
        nbrs = self.fresh_neighbours(t, heard)
        if reference == FOLLOW_POINT:
            leader = nbrs.get(cfg.leader)  # type: ignore[arg-type]
            if leader is None:
                return None
            tx, ty = follow_point(leader.pose, cfg.follow_offset)
            return math.hypot(tx - pose.x, ty - pose.y)
        hx, hy = cfg.formation_offset
        slots = [
            (s.pose.x - h_j[0] + hx, s.pose.y - h_j[1] + hy, s.role == "leader")
            for j, (_, h_j) in cfg.neighbours.items()
            if (s := nbrs.get(j)) is not None
        ]
        lead = [sl for sl in slots if sl[2]]
        use = lead or slots  # the leader's word is the formation's anchor; else the neighbours' mean
        if not use:
            return None
        return math.fsum(math.hypot(x - pose.x, y - pose.y) for x, y, _ in use) / len(use)

    # -- inputs ------------------------------------------------------------------------------
    def observe(self, t: float, pose: Pose, scan: RangeScan, fleet: Mapping[int, RobotState] | None = None) -> None:
        """A new range scan (10 Hz): refresh the obstacle belief used until the next one.

        Returns from fleet members (known from the state exchange, every robot's state, not only
        the control neighbours') are not obstacles: keeping the formation apart is the
        formation's job, and a follower 1.4 m behind its leader must not make the leader's
        planner swerve or its own DWA brake on every tick.
        """
        others = [
            (s.pose.x, s.pose.y, self.cfg.radius_m + _FLEET_MARGIN_M)
            for j, s in self.fresh_neighbours(t, fleet or {}).items()
            if j != self.cfg.id
        ]
        self.obstacles = circles_from_scan(pose, scan, others)

    def fresh_neighbours(self, t: float, heard: Mapping[int, RobotState]) -> dict[int, RobotState]:
        """Neighbour states young enough to use, dead-reckoned to t. A tick asks this of the same
        states up to three times (perception, the law, telemetry's formation error): the answer
        is kept for the tick's t (a pure function of t and the states, so keeping it changes
        nothing but the cost)."""
        key = (t, tuple((j, id(s)) for j, s in heard.items()))
        if self._fresh_key == key:
            return dict(self._fresh)
        fresh = {j: s.predicted(t) for j, s in heard.items() if t - s.stamp_s <= self.cfg.neighbour_timeout_s and s.is_finite()}
        self._fresh_key, self._fresh, self._fresh_held = key, fresh, tuple(heard.values())
        return dict(fresh)

    # -- the law -----------------------------------------------------------------------------
    def step(
        self,
        t: float,
        pose: Pose,
        measured: tuple[float, float],
        heard: Mapping[int, RobotState],
        dt: float,
    ) -> Command:
        if dt <= 0:
            raise ValueError("dt must be > 0")
        return self.law.step(LawInput(t, dt, pose, measured, self.fresh_neighbours(t, heard), self.obstacles))

    def guard(self, t: float, pose: Pose, cmd: Command, fleet: Mapping[int, RobotState]) -> Command:
        """The safety layer: the law's (and DWA's) command, or the closest one that keeps the
        robot clear of its neighbours and obstacles (firmware.control.safety). Untouched when
        nothing is within reach or the command already keeps every barrier condition."""
        p = self.cfg.safety
        if p is None:
            return cmd
        near = hazards(t, pose, self.cfg.id, self.cfg.radius_m, fleet, self.obstacles, p)
        v, w, changed = barrier_filter(
            pose.x, pose.y, pose.heading, cmd.v, cmd.omega, near,
            gain=p.barrier_gain, projection_m=p.projection_m, max_speed_mps=p.max_speed_mps, max_omega_rps=p.max_omega_rps,
        )  # fmt: skip
        return replace(cmd, v=v, omega=w, guarded=True) if changed else cmd

    def state(self, t: float, seq: int, pose: Pose, measured: tuple[float, float]) -> RobotState:
        """What this robot publishes to its neighbours after the tick."""
        v, w = measured
        if self.cfg.role == "leader":
            rp, rv = (pose.x, pose.y), (v * math.cos(pose.heading), v * math.sin(pose.heading))
        else:
            rp, rv = self.law.point.position, self.law.point.velocity
        return RobotState(self.cfg.id, seq, t, pose, v, w, self.cfg.role, rp, rv)
