"""One robot's control law for one tick: what the firmware loop calls between reading its sensors
and commanding its wheels. No clock and no I/O: time and dt come in, (v, omega) goes out."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from firmware.laws.apf import ApfParams, ApfPlanner
from firmware.laws.consensus import PointState, consensus_input, step_point
from firmware.laws.dwa import DwaParams, dwa_command
from firmware.laws.enhanced import follow_point, follow_point_reference
from firmware.laws.following import IntegralSeparationPID, basic_follow, signed_follow_error
from firmware.laws.geometry import Pose, to_body
from firmware.laws.kinematics import WheelGeometry
from firmware.wire.neighbour_state import RobotState
from firmware.laws.obstacles import Circle, RangeScan, circles_from_scan
from firmware.control.params import (
    ApfGains,
    BasicGains,
    ConsensusGains,
    ConstantGains,
    EnhancedGains,
    PidGains,
)
from firmware.laws.tracking import Reference, TrackingGains, track_reference

_SLOW_MPS = 0.05  # below this a point's direction of motion is noise, not a heading
_FLEET_MARGIN_M = 0.25  # a return this far outside a fleet member's footprint is still that robot


@dataclass(frozen=True)
class RobotConfig:
    robot_id: int
    role: str  # "leader" | "follower"
    controller: str  # key of firmware.control.params.GAINS_BY_CONTROLLER
    gains: Any  # the matching *Gains dataclass
    geometry: WheelGeometry
    robot_radius_m: float = 0.3
    leader_id: int | None = None  # leader-follower laws: whom to follow
    follow_offset: tuple[float, float] = (0.0, 0.0)  # [m] (forward, left) in the leader's frame
    formation_offset: tuple[float, float] = (0.0, 0.0)  # [m] h_i, world frame
    neighbours: Mapping[int, tuple[float, tuple[float, float]]] = field(default_factory=dict)  # j -> (a_ij, h_j)
    waypoints: Sequence[tuple[float, float]] = ()  # [m] the leader's goal(s), in order
    dwa: DwaParams | None = None  # local obstacle avoidance on/off
    neighbour_timeout_s: float = 0.3  # older neighbour data is dropped, never steered by


@dataclass
class Command:
    v: float  # [m/s]
    omega: float  # [rad/s]
    avoiding: bool = False  # DWA replaced the law's command this tick
    degraded: bool = False  # a neighbour this law needs is missing


class RobotController:
    """Holds the law's state (PID integrator, plan point, consensus point) between ticks."""

    def __init__(self, cfg: RobotConfig, initial_pose: Pose) -> None:
        self.cfg = cfg
        self.obstacles: list[Circle] = []
        self._pid: IntegralSeparationPID | None = None
        self._planner: ApfPlanner | None = None
        self._plan_heading = initial_pose.heading
        self._waypoint = 0
        self.point = PointState((initial_pose.x, initial_pose.y), (0.0, 0.0))
        self._last_u = np.zeros(2)
        g = cfg.gains
        if isinstance(g, PidGains):
            self._pid = IntegralSeparationPID(g.kp, g.ki, g.kd, g.epsilon_m)
        if isinstance(g, ApfGains):
            self._planner = ApfPlanner(self._apf_params(), (initial_pose.x, initial_pose.y))

    def set_gains(self, gains: Any) -> None:
        """New gains of the same law, live (the ground station's PARAM_SET); state is kept."""
        if type(gains) is not type(self.cfg.gains):
            raise TypeError(f"gains of {type(self.cfg.gains).__name__} expected, got {type(gains).__name__}")
        self.cfg = replace(self.cfg, gains=gains)
        if isinstance(gains, PidGains) and self._pid is not None:
            self._pid.kp, self._pid.ki, self._pid.kd, self._pid.epsilon = gains.kp, gains.ki, gains.kd, gains.epsilon_m
        if isinstance(gains, ApfGains) and self._planner is not None:
            self._planner.params = self._apf_params()

    # -- the leader's route (the ground station's mission, guided goal) ------------------------
    @property
    def drives_route(self) -> bool:
        """True for a planning leader: it can be given waypoints to drive."""
        return self._planner is not None

    @property
    def route_index(self) -> int:
        """Index of the waypoint the plan point is heading for (len(route) when done)."""
        return self._waypoint

    def set_route(self, waypoints: Sequence[tuple[float, float]]) -> None:
        """Drive these waypoints from the first, from where the plan point is now; [] = stop
        there. The plan point does not jump, so a new route never kicks the robot."""
        if self._planner is None:
            raise ValueError(f"robot {self.cfg.robot_id} ({self.cfg.controller}) has no planner to drive a route")
        self.cfg = replace(self.cfg, waypoints=tuple((float(x), float(y)) for x, y in waypoints))
        self._waypoint = 0
        self._planner.history.clear()  # progress towards the old goal says nothing of the new one
        self._planner.escaping = False

    def formation_error(self, t: float, pose: Pose, heard: Mapping[int, RobotState]) -> float | None:
        """How far this robot is from its place in the formation [m], judged from what it heard
        (its slot behind the leader, or relative to its consensus neighbours); None for a robot
        without a formation reference (the leader) or with no fresh neighbour."""
        nbrs = self.fresh_neighbours(t, heard)
        cfg = self.cfg
        if cfg.role == "leader":
            return None
        if cfg.leader_id is not None and not isinstance(cfg.gains, ConsensusGains):
            leader = nbrs.get(cfg.leader_id)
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
            (s.pose.x, s.pose.y, self.cfg.robot_radius_m + _FLEET_MARGIN_M)
            for j, s in self.fresh_neighbours(t, fleet or {}).items()
            if j != self.cfg.robot_id
        ]
        self.obstacles = circles_from_scan(pose, scan, others)

    def fresh_neighbours(self, t: float, heard: Mapping[int, RobotState]) -> dict[int, RobotState]:
        """Neighbour states young enough to use, dead-reckoned to t."""
        return {
            j: s.predicted(t)
            for j, s in heard.items()
            if t - s.stamp_s <= self.cfg.neighbour_timeout_s and s.is_finite()
        }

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
        nbrs = self.fresh_neighbours(t, heard)
        g = self.cfg.gains
        if isinstance(g, ConstantGains):
            return Command(g.speed_mps, g.omega_rps)
        if isinstance(g, ApfGains):
            return self._leader_apf(pose, g, dt)
        if isinstance(g, ConsensusGains):
            return self._consensus(pose, measured, nbrs, g, dt)
        leader = nbrs.get(self.cfg.leader_id) if self.cfg.leader_id is not None else None
        if leader is None:
            if self._pid is not None:
                self._pid.reset()
            return Command(0.0, 0.0, degraded=True)
        target = follow_point(leader.pose, self.cfg.follow_offset)
        if isinstance(g, BasicGains):
            fwd, left = to_body(pose, *target)
            v, w = basic_follow(fwd, left, g.k1, g.k2)
            return Command(v, w)
        if isinstance(g, PidGains):
            assert self._pid is not None
            e, bearing = signed_follow_error(*to_body(pose, *target))
            v = self._pid.step(e, dt)
            w = g.k1 * bearing
            if abs(e) < g.arrive_m and abs(leader.v) < _SLOW_MPS:
                v, w = 0.0, 0.0  # arrived at a still point: atan2 of a tiny vector is noise
            return self._avoid(pose, measured, (v, w), target)
        if isinstance(g, EnhancedGains):
            ref = follow_point_reference(leader.pose, leader.v, leader.omega, self.cfg.follow_offset)
            tg = TrackingGains(g.k_v, g.k_omega, g.k_theta, g.min_speed_mps)
            return self._avoid(pose, measured, track_reference(pose, ref, tg), target)
        raise ValueError(f"unknown gains type {type(g).__name__}")

    def state(self, t: float, seq: int, pose: Pose, measured: tuple[float, float]) -> RobotState:
        """What this robot publishes to its neighbours after the tick."""
        v, w = measured
        if self.cfg.role == "leader":
            rp, rv = (pose.x, pose.y), (v * math.cos(pose.heading), v * math.sin(pose.heading))
        else:
            rp, rv = self.point.position, self.point.velocity
        return RobotState(self.cfg.robot_id, seq, t, pose, v, w, self.cfg.role, rp, rv)

    # -- pieces ------------------------------------------------------------------------------
    def _apf_params(self) -> ApfParams:
        g: ApfGains = self.cfg.gains
        return ApfParams(
            step_m=0.0,  # set per tick to speed * dt: dt is not known until then
            w_a=g.w_a,
            w_2=g.w_2,
            sigma_m=g.sigma_m,
            robot_radius_m=self.cfg.robot_radius_m,
            influence_m=g.influence_m,
            goal_tolerance_m=g.goal_tolerance_m,
        )

    def _leader_apf(self, pose: Pose, g: ApfGains, dt: float) -> Command:
        assert self._planner is not None
        planner = self._planner
        wps = self.cfg.waypoints
        px, py = planner.position
        moved = False
        # The plan point only runs ahead while the robot keeps up with it, so a leader slowed by
        # a detour is never left chasing a point far away.
        if self._waypoint < len(wps) and math.hypot(px - pose.x, py - pose.y) < max(0.5, 3 * g.speed_mps * dt):
            planner.params = replace(planner.params, step_m=g.speed_mps * dt)
            nx, ny = planner.step(wps[self._waypoint], self.obstacles)
            if (nx, ny) != (px, py):
                self._plan_heading = math.atan2(ny - py, nx - px)
                moved = True
            if (nx, ny) == tuple(wps[self._waypoint]):
                self._waypoint += 1
        ref = Reference(*planner.position, self._plan_heading, g.speed_mps if moved else 0.0, 0.0)
        v, w = track_reference(pose, ref, TrackingGains(g.k_x, g.k_y, g.k_theta, 0.3))
        if not moved and math.hypot(planner.position[0] - pose.x, planner.position[1] - pose.y) < 0.02:
            v, w = 0.0, 0.0
        return Command(v, w)

    def _consensus(
        self,
        pose: Pose,
        measured: tuple[float, float],
        nbrs: Mapping[int, RobotState],
        g: ConsensusGains,
        dt: float,
    ) -> Command:
        used = {
            j: (a_ij, PointState(nbrs[j].ref_position, nbrs[j].ref_velocity), h_j)
            for j, (a_ij, h_j) in self.cfg.neighbours.items()
            if j in nbrs
        }
        degraded = len(used) < len(self.cfg.neighbours)
        u = consensus_input(self.point, self.cfg.formation_offset, used, g.alpha, g.gamma) if used else np.zeros(2)
        self.point = step_point(self.point, u, dt, g.max_speed_mps)
        ref = self._point_reference(pose, u)
        v, w = track_reference(pose, ref, TrackingGains(g.k_x, g.k_y, g.k_theta, g.min_speed_mps))
        if ref.v < _SLOW_MPS and math.hypot(ref.x - pose.x, ref.y - pose.y) < 0.02:
            v, w = 0.0, 0.0
        cmd = self._avoid(pose, measured, (v, w), self.point.position)
        cmd.degraded = degraded
        return cmd

    def _point_reference(self, pose: Pose, u: np.ndarray) -> Reference:
        (px, py), (vx, vy) = self.point.position, self.point.velocity
        speed = math.hypot(vx, vy)
        if speed >= _SLOW_MPS:
            heading = math.atan2(vy, vx)
            omega = (vx * u[1] - vy * u[0]) / (speed * speed)  # rate of turn of the velocity vector
            return Reference(px, py, heading, speed, float(omega))
        far = math.hypot(px - pose.x, py - pose.y) > 0.05
        heading = math.atan2(py - pose.y, px - pose.x) if far else pose.heading
        return Reference(px, py, heading, speed, 0.0)

    def _avoid(
        self, pose: Pose, measured: tuple[float, float], desired: tuple[float, float], target: tuple[float, float]
    ) -> Command:
        if self.cfg.dwa is None:
            return Command(*desired)
        v, w, engaged = dwa_command(pose, measured, desired, target, self.obstacles, self.cfg.dwa)
        return Command(v, w, avoiding=engaged)
