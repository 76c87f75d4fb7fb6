"""Scenario -> the pieces both engines are made of: a firmware RobotConfig per robot and the
robot_sim World. The one place where the scenario's fields meet firmware's and robot_sim's types."""

from __future__ import annotations

import math

from firmware.control.robot import RobotConfig
from firmware.laws.dwa import DwaParams
from firmware.laws.kinematics import WheelGeometry
from hil.scenario import Physical, RobotSpec, Scenario
from robot_sim.motor import MotorParams
from robot_sim.world import BodyParams, Obstacle, SimRobot, World


def _finite_or_none(x: float) -> float | None:
    return x if math.isfinite(x) else None


def wheel_geometry(p: Physical) -> WheelGeometry:
    beta = 2.0 * math.pi * p.wheel_radius_m / p.counts_per_rev
    limit = None if not math.isfinite(p.max_wheel_speed_mps) else int(p.max_wheel_speed_mps / beta)
    return WheelGeometry(p.wheel_base_m, p.wheel_radius_m, p.counts_per_rev, limit)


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
        robot_radius_m=p.radius_m,
    )


def robot_config(sc: Scenario, spec: RobotSpec) -> RobotConfig:
    nbrs = {j: (w, sc.robot(j).formation_offset) for j, w in sc.in_neighbours(spec.id).items()}
    return RobotConfig(
        robot_id=spec.id,
        role=spec.role,
        controller=spec.controller,
        gains=spec.gains,
        geometry=wheel_geometry(spec.physical),
        robot_radius_m=spec.physical.radius_m,
        leader_id=spec.leader,
        follow_offset=spec.follow_offset,
        formation_offset=spec.formation_offset,
        neighbours=nbrs,
        waypoints=sc.waypoints if spec.role == "leader" else (),
        dwa=dwa_params(spec.physical) if spec.dwa else None,
        # Two range-sensor periods plus margin: a neighbour is only stale once it has missed
        # several ticks, never because of one late message.
        neighbour_timeout_s=max(0.3, 30 * sc.dt_s),
    )


def world(sc: Scenario) -> World:
    robots = {}
    for r in sc.robots:
        p = r.physical
        motor = MotorParams(
            counts_per_rev=p.counts_per_rev,
            wheel_radius_m=p.wheel_radius_m,
            time_constant_s=p.motor_time_constant_s,
            max_speed_mps=_finite_or_none(p.max_wheel_speed_mps),
            max_accel_mps2=_finite_or_none(p.max_wheel_accel_mps2),
        )
        robots[r.id] = SimRobot(r.id, BodyParams(p.wheel_base_m, p.radius_m, motor), *r.pose)
    return World(robots, [Obstacle(o.center[0], o.center[1], o.radius) for o in sc.obstacles])
