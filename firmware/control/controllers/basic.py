"""The basic leader-follower law (paper Eq. 4-5)."""

from __future__ import annotations

from dataclasses import dataclass

from firmware.control.controllers._base import Command, Law, LawInput
from firmware.control.params import bounded
from firmware.control.registry import FOLLOW_POINT, NEEDS_LEADER, register
from firmware.laws.following import basic_follow
from firmware.laws.geometry import to_body


@dataclass(frozen=True)
class BasicGains:
    k1: float = bounded(4.0, 0.0, 100.0, "1/s", "angular gain on the bearing")
    k2: float = bounded(0.5, 0.0, 100.0, "1/s", "linear gain on the distance")


@register(
    "basic", role="follower", gains=BasicGains, reference=FOLLOW_POINT, needs=frozenset({NEEDS_LEADER}), speed_settling=True
)
class BasicFollower(Law):
    """Follower: omega = k1 atan2(y, x), v = k2 |(x, y)| to the follow point."""

    def step(self, x: LawInput) -> Command:
        g: BasicGains = self.cfg.gains
        found = self.leader_target(x)
        if found is None:
            return Command(0.0, 0.0, degraded=True)
        _, target = found
        fwd, left = to_body(x.pose, *target)
        return Command(*basic_follow(fwd, left, g.k1, g.k2))
