"""The enhanced follower that uses the leader's motion (paper Eq. 10-15), in the tracking form of
firmware.laws.tracking."""

from __future__ import annotations

from dataclasses import dataclass

from firmware.control.controllers._base import Command, Law, LawInput
from firmware.control.params import bounded
from firmware.control.registry import FOLLOW_POINT, NEEDS_LEADER, register
from firmware.laws.enhanced import follow_point_reference
from firmware.laws.tracking import TrackingGains, track_reference


@dataclass(frozen=True)
class EnhancedGains:
    k_v: float = bounded(10.0, 0.0, 1000.0, "1/s", "along-track gain (paper K_v)")
    k_omega: float = bounded(1.117, 0.0, 1000.0, "1/m^2", "cross-track gain (paper K_omega)")
    k_theta: float = bounded(1.0, 0.0, 1000.0, "1/m", "heading gain")
    min_speed_mps: float = bounded(0.3, 0.0, 10.0, "m/s", "speed floor of the steering terms")


@register("enhanced", role="follower", gains=EnhancedGains, reference=FOLLOW_POINT, needs=frozenset({NEEDS_LEADER}))
class EnhancedFollower(Law):
    """Follower: tracks the follow point with the leader's speed and turn rate fed forward."""

    def step(self, x: LawInput) -> Command:
        g: EnhancedGains = self.cfg.gains
        found = self.leader_target(x)
        if found is None:
            return Command(0.0, 0.0, degraded=True)
        leader, target = found
        ref = follow_point_reference(leader.pose, leader.v, leader.omega, self.cfg.follow_offset)
        tg = TrackingGains(g.k_v, g.k_omega, g.k_theta, g.min_speed_mps)
        return self.avoid(x, track_reference(x.pose, ref, tg), target)
