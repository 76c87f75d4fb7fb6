"""One control tick, pure: from the tick's inputs (wheel feedback, pose fix, range scan, the
states heard from the fleet, the ground station's commands, the drives' health, time and dt) to
its outputs (wheel targets, own state to publish, what changed). No clock and no I/O.

The reference engine (hil/engine/reference.py) calls it with ground truth and no buses; the firmware
process (firmware/runtime/process.py) calls it between reading its links and writing them, on
either clock. So both engines run the same tick by construction, not by keeping two copies alike.
Order within a tick (docs/architecture.md, "The tick"): odometry (v = beta N) and the pose fix ->
obstacle belief from a new scan -> the ground station's changes -> the law (unless held or
faulted) -> the safety layer -> wheel targets [counts/s] -> own state.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from firmware.control.registry import FORMATION
from firmware.control.robot import Command, RobotConfig, RobotController
from firmware.laws.frozen import quick_init
from firmware.laws.geometry import Pose, integrate_unicycle
from firmware.laws.kinematics import encoder_rates_from_twist, twist_from_encoder_rates
from firmware.laws.obstacles import RangeScan
from firmware.wire.neighbour_state import RobotState


@quick_init
@dataclass(frozen=True)
class GroundCommands:
    """What the ground station changed since the last tick (firmware/gcs)."""

    gains: Any = None  # new gains of the robot's law (PARAM_SET), or None
    route: Sequence[tuple[float, float]] | None = None  # a new route for a planning leader, or None
    held: bool = False  # disarmed or in HOLD: wheels at zero, the law does not run


NO_COMMANDS = GroundCommands()


@quick_init
@dataclass(frozen=True)
class TickInputs:
    k: int  # tick number (the published state's sequence number)
    t: float  # [s] control time
    dt: float  # [s] since the previous tick (nominal in lockstep, measured and bounded in realtime)
    wheel_counts_per_s: tuple[int, int]  # (left, right) velocity actual from the drives
    pose_fix: Pose | None  # a new localisation fix, None: dead-reckon from the last one on the encoders
    scan: RangeScan | None  # a range scan new this tick, None: keep the obstacle belief
    heard: Mapping[int, RobotState]  # the fleet's states (perception); the law uses its in-neighbours
    ground: GroundCommands = NO_COMMANDS
    fault: str | None = None  # drive supervision's verdict: the wheels get zero


@quick_init
@dataclass(frozen=True)
class TickOutputs:
    wheel_targets: tuple[int, int]  # (left, right) target velocity [counts/s] for the drives
    state: RobotState  # what to publish to the fleet
    pose: Pose  # the pose the tick used
    measured: tuple[float, float]  # (v [m/s], omega [rad/s]) from the encoders
    command: Command | None  # the law's command; None when held or faulted
    newly_stale: tuple[int, ...] = ()  # in-neighbours that went missing or stale this tick
    neighbour_ages: tuple[float, ...] = ()  # [s] t - stamp of each in-neighbour state heard
    events: tuple[str, ...] = field(default_factory=tuple)  # what changed, for logs and reports
    fault: str | None = None  # the tick's own verdict: its state went non-finite (latched, wheels at zero)


class RobotTick:
    """The tick and the little state it carries between ticks (last pose, who is missing)."""

    def __init__(self, cfg: RobotConfig, initial_pose: Pose) -> None:
        self.ctrl = RobotController(cfg, initial_pose)
        self.pose = initial_pose  # until the first fix arrives
        self.missing: set[int] = set()
        self._neighbours: dict[int, RobotState] = {}
        self.fault: str | None = None  # latched: a robot whose own state went non-finite stays stopped
        self._told: str | None = None

    @property
    def cfg(self) -> RobotConfig:
        return self.ctrl.cfg

    def step(self, x: TickInputs) -> TickOutputs:
        cfg = self.ctrl.cfg
        left, right = x.wheel_counts_per_s
        measured = twist_from_encoder_rates(right, left, cfg.geometry)
        # No fix this tick (a sensor dropout, a late message): odometry carries the pose on.
        self.pose = x.pose_fix if x.pose_fix is not None else integrate_unicycle(self.pose, *measured, x.dt)
        pose = self.pose
        if x.scan is not None:
            self.ctrl.observe(x.t, pose, x.scan, x.heard)
        neigh = {j: s for j, s in x.heard.items() if j in cfg.neighbours}
        self._neighbours = neigh
        missing = {j for j in cfg.neighbours if j not in neigh or x.t - neigh[j].stamp_s > cfg.neighbour_timeout_s}
        newly = tuple(sorted(missing - self.missing))
        self.missing = missing
        events = [f"neighbour {j} missing" for j in newly]
        g = x.ground
        if g.gains is not None and g.gains is not cfg.gains:
            self.ctrl.set_gains(g.gains)
            events.append("gains changed")
        if g.route is not None:
            self.ctrl.set_route(g.route)
            events.append(f"route of {len(g.route)} waypoints")
        # A formation follower that has lost the fleet's leader holds where it is: without the
        # formation's anchor it cannot know where its place goes (leader-follower laws stop by themselves).
        leader_lost = cfg.fleet_leader in missing and cfg.fleet_leader in cfg.neighbours and cfg.spec.reference == FORMATION
        if leader_lost and cfg.fleet_leader in newly:
            events.append(f"leader {cfg.fleet_leader} lost: HOLD")
        cmd = None
        n_l = n_r = 0
        # Disarmed, in HOLD or faulted: zero, and the law does not run (no wind-up while held).
        if self.fault is None and not all(map(math.isfinite, (*pose, *measured))):
            self.fault = f"non-finite own state: pose {tuple(pose)}, measured {measured}"
        if x.fault is None and self.fault is None and not g.held and not leader_lost:
            cmd = self.ctrl.guard(x.t, pose, self.ctrl.step(x.t, pose, measured, neigh, x.dt), x.heard)
            if math.isfinite(cmd.v) and math.isfinite(cmd.omega):
                n_r, n_l = encoder_rates_from_twist(cmd.v, cmd.omega, cfg.geometry)
            else:  # never round(nan) into a drive: a fault with its reason, wheels at zero
                self.fault = f"non-finite command v = {cmd.v}, omega = {cmd.omega}"
                cmd = None
        if self.fault is not None and self.fault != self._told:
            self._told = self.fault
            events.append(f"fault: {self.fault}")
        state = self.ctrl.state(x.t, x.k, pose, measured)
        ages = tuple(x.t - s.stamp_s for s in neigh.values())
        return TickOutputs((n_l, n_r), state, pose, measured, cmd, newly, ages, tuple(events), self.fault)

    def formation_error(self, t: float) -> float | None:
        """The follower's distance from its place, from what the last tick heard."""
        return self.ctrl.formation_error(t, self.pose, self._neighbours)
