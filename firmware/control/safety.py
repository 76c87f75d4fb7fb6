"""The safety layer's settings and its hazards: what the barrier filter (firmware.laws.safety)
keeps the robot away from, built from what the robot knows — its neighbours' states (every fleet
member heard, not only the law's in-neighbours) and the obstacles its range sensor has seen.

A neighbour's state is old by the time it is used (a tick in lockstep, the network's delay and
jitter in realtime, much more when messages are lost): its distance is inflated by how far that
robot can have moved since, ``neighbour_speed_mps`` times the state's age. A state older than
``max_state_age_s`` is not used: by then the range sensor sees that robot as an obstacle (the
obstacle belief only leaves out fleet members with fresh states).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field

from firmware.control.params import bounded
from firmware.laws.geometry import Pose
from firmware.laws.obstacles import Circle
from firmware.laws.safety import Hazard, projected
from firmware.wire.neighbour_state import RobotState

RECIPROCAL = 0.5  # a fleet member runs the same filter: each takes half of the pair's condition
NO_HAZARDS = 8  # at most this many nearest hazards: the filter's cost stays bounded in a crowd


@dataclass(frozen=True)
class SafetyParams:
    robot_margin_m: float = bounded(0.1, 0.0, 10.0, "m", "clearance kept between two robots' footprints")
    obstacle_margin_m: float = bounded(0.02, 0.0, 10.0, "m", "clearance kept from an obstacle (DWA keeps its own, larger)")
    barrier_gain: float = bounded(32.0, 0.0, 1000.0, "1/s", "gamma: a gap may close at ~ gamma x gap", low_open=True)
    projection_m: float = bounded(0.1, 0.0, 2.0, "m", "the filtered point's distance ahead of the centre", low_open=True)
    activation_m: float = bounded(0.5, 0.0, 100.0, "m", "only what is closer than this to the footprint is a hazard")
    neighbour_speed_mps: float = bounded(2.0, 0.0, 100.0, "m/s", "how fast a neighbour can have moved since its state")
    max_state_age_s: float = bounded(1.0, 0.0, 60.0, "s", "older neighbour states are left to the range sensor")
    max_speed_mps: float = bounded(2.0, 0.0, 100.0, "m/s", "limit on the filtered forward speed", low_open=True)
    max_omega_rps: float = bounded(4.0, 0.0, 100.0, "rad/s", "limit on the filtered turn rate", low_open=True)


def hazards(
    t: float,
    pose: Pose,
    own_id: int,
    radius_m: float,
    fleet: Mapping[int, RobotState],
    obstacles: Iterable[Circle],
    p: SafetyParams,
) -> list[Hazard]:
    """The hazards within reach, nearest first (at most NO_HAZARDS). Neighbours are assumed to
    have this robot's footprint radius (the state does not carry one; fleets are homogeneous)."""
    lam = p.projection_m
    px, py = projected(pose.x, pose.y, pose.heading, lam)
    near: list[tuple[float, Hazard]] = []
    for j, s in sorted(fleet.items()):
        age = t - s.stamp_s
        if j == own_id or age > p.max_state_age_s or not s.is_finite():
            continue
        # Both points sit up to lam off their centres: keep 2 lam more between the points.
        d = 2.0 * radius_m + p.robot_margin_m + 2.0 * lam + p.neighbour_speed_mps * max(age, 0.0)
        # A cheap bound first: dead reckoning moves the state at most |v| x age, its projected
        # point lies lam from its centre; one this far off cannot be within reach, and the
        # prediction (the costly part, once per fleet member per tick) is skipped. The metre of
        # slack keeps the bound clear of rounding: what is kept is computed exactly as before.
        if math.hypot(px - s.pose.x, py - s.pose.y) - abs(s.v) * max(age, 0.0) - lam - d > p.activation_m + 1.0:
            continue
        q = s.predicted(t).pose
        qx, qy = projected(q.x, q.y, q.heading, lam)
        gap = math.hypot(px - qx, py - qy) - d
        if gap < p.activation_m:
            near.append((gap, Hazard(qx, qy, d, RECIPROCAL)))
    for o in obstacles:
        d = o.radius + radius_m + p.obstacle_margin_m + lam
        gap = math.hypot(px - o.x, py - o.y) - d
        if gap < p.activation_m:
            near.append((gap, Hazard(o.x, o.y, d, 1.0)))
    near.sort(key=lambda g: g[0])
    return [h for _, h in near[:NO_HAZARDS]]


MAX_SPANS = 200  # the stats file keeps this many intervals of activity, the first ones


@dataclass
class SafetyActivity:
    """When the safety layer changed the command: the ticks and the time spans [start, end),
    for the firmware's stats file and the reference engine's report (the same bookkeeping)."""

    ticks: int = 0
    spans: list[list[float]] = field(default_factory=list)
    _open: bool = False

    def note(self, t: float, dt: float, guarded: bool) -> None:
        if not guarded:
            self._open = False
            return
        self.ticks += 1
        if self._open:
            self.spans[-1][1] = t + dt
        elif len(self.spans) < MAX_SPANS:
            self.spans.append([t, t + dt])
            self._open = True

    def summary(self, dt: float) -> dict[str, object]:
        spans = [[round(a, 6), round(b, 6)] for a, b in self.spans]
        return {"active_ticks": self.ticks, "active_s": self.ticks * dt, "spans": spans}
