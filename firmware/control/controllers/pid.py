"""The integral-separation PID follower (paper Eq. 7-9), steering with the basic law's bearing
term, with DWA on top when the scenario asks for it."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from firmware.control.controllers._base import SLOW_MPS, Command, Law, LawInput
from firmware.control.params import bounded
from firmware.control.registry import FOLLOW_POINT, NEEDS_LEADER, register
from firmware.laws.following import IntegralSeparationPID, signed_follow_error
from firmware.laws.geometry import Pose, to_body


@dataclass(frozen=True)
class PidGains:
    kp: float = bounded(2.0, 0.0, 100.0, "1/s", "proportional gain")
    ki: float = bounded(1.0, 0.0, 100.0, "1/s^2", "integral gain")
    kd: float = bounded(0.2, 0.0, 100.0, "-", "derivative gain")
    epsilon_m: float = bounded(3.0, 0.0, 1000.0, "m", "integral separation band")
    k1: float = bounded(4.0, 0.0, 100.0, "1/s", "angular gain on the bearing")
    arrive_m: float = bounded(0.01, 0.0, 1.0, "m", "closer than this to a still follow point: stop")


@register("pid", role="follower", gains=PidGains, reference=FOLLOW_POINT, needs=frozenset({NEEDS_LEADER}), speed_settling=True)
class PidFollower(Law):
    """Follower: integral-separation PID on the distance to the follow point."""

    def __init__(self, cfg: Any, initial_pose: Pose) -> None:
        super().__init__(cfg, initial_pose)
        g: PidGains = cfg.gains
        self.pid = IntegralSeparationPID(g.kp, g.ki, g.kd, g.epsilon_m)

    def set_gains(self, gains: Any) -> None:
        super().set_gains(gains)
        self.pid.kp, self.pid.ki, self.pid.kd, self.pid.epsilon = gains.kp, gains.ki, gains.kd, gains.epsilon_m

    def step(self, x: LawInput) -> Command:
        g: PidGains = self.cfg.gains
        found = self.leader_target(x)
        if found is None:
            self.pid.reset()  # no wind-up on a leader that is not there
            return Command(0.0, 0.0, degraded=True)
        leader, target = found
        e, bearing = signed_follow_error(*to_body(x.pose, *target))
        v = self.pid.step(e, x.dt)
        w = g.k1 * bearing
        if abs(e) < g.arrive_m and abs(leader.v) < SLOW_MPS:
            v, w = 0.0, 0.0  # arrived at a still point: atan2 of a tiny vector is noise
        return self.avoid(x, (v, w), target)
