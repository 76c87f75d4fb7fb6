"""Second-order consensus formation control (paper 4.1.2) on a point per follower, which the
robot tracks with the enhanced follower's tracking law."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from firmware.control.controllers._base import SLOW_MPS, Command, Law, LawInput
from firmware.control.params import bounded
from firmware.control.registry import FORMATION, NEEDS_IN_NEIGHBOUR, register
from firmware.laws.consensus import PointState, consensus_input, step_point
from firmware.laws.geometry import Pose
from firmware.laws.tracking import Reference, TrackingGains, track_reference


@dataclass(frozen=True)
class ConsensusGains:
    alpha: float = bounded(1.0, 0.0, 100.0, "1/s^2", "position coupling")
    gamma: float = bounded(2.0, 0.0, 100.0, "s", "velocity coupling relative to position")
    max_speed_mps: float = bounded(2.0, 0.01, 50.0, "m/s", "speed cap on the consensus point")
    k_x: float = bounded(3.0, 0.0, 1000.0, "1/s", "tracking along-track gain")
    k_y: float = bounded(4.0, 0.0, 1000.0, "1/m^2", "tracking cross-track gain")
    k_theta: float = bounded(3.0, 0.0, 1000.0, "1/m", "tracking heading gain")
    min_speed_mps: float = bounded(0.3, 0.0, 10.0, "m/s", "speed floor of the steering terms")


@register("consensus", role="follower", gains=ConsensusGains, reference=FORMATION, needs=frozenset({NEEDS_IN_NEIGHBOUR}))
class ConsensusFollower(Law):
    """Follower: a consensus point on the digraph (exact ZOH, speed-capped), tracked."""

    def step(self, x: LawInput) -> Command:
        g: ConsensusGains = self.cfg.gains
        nbrs = x.neighbours
        used = {
            j: (a_ij, PointState(nbrs[j].ref_position, nbrs[j].ref_velocity), h_j)
            for j, (a_ij, h_j) in self.cfg.neighbours.items()
            if j in nbrs
        }
        degraded = len(used) < len(self.cfg.neighbours)
        u = consensus_input(self.point, self.cfg.formation_offset, used, g.alpha, g.gamma) if used else np.zeros(2)
        self.point = step_point(self.point, u, x.dt, g.max_speed_mps)
        ref = self._reference(x.pose, u)
        v, w = track_reference(x.pose, ref, TrackingGains(g.k_x, g.k_y, g.k_theta, g.min_speed_mps))
        if ref.v < SLOW_MPS and math.hypot(ref.x - x.pose.x, ref.y - x.pose.y) < 0.02:
            v, w = 0.0, 0.0
        cmd = self.avoid(x, (v, w), self.point.position)
        cmd.degraded = degraded
        return cmd

    def _reference(self, pose: Pose, u: np.ndarray) -> Reference:
        (px, py), (vx, vy) = self.point.position, self.point.velocity
        speed = math.hypot(vx, vy)
        if speed >= SLOW_MPS:
            heading = math.atan2(vy, vx)
            omega = (vx * u[1] - vy * u[0]) / (speed * speed)  # rate of turn of the velocity vector
            return Reference(px, py, heading, speed, float(omega))
        far = math.hypot(px - pose.x, py - pose.y) > 0.05
        heading = math.atan2(py - pose.y, px - pose.x) if far else pose.heading
        return Reference(px, py, heading, speed, 0.0)
