"""The neighbour-exchange contract: what each robot publishes about itself every tick.

Published on zenoh key ``fleet/<fleet>/robot/<id>/state``; versioned so that a robot running older
firmware is recognised instead of misread. Fields are SI, world (ENU) frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

from firmware.geometry import Pose, integrate_unicycle

SCHEMA_VERSION = 1


@dataclass(frozen=True)
class RobotState:
    robot_id: int
    seq: int  # tick counter of the publisher, +1 per publish
    stamp_s: float  # [s] publisher's control time of the measurement
    pose: Pose  # [m, m, rad]
    v: float  # [m/s] forward speed
    omega: float  # [rad/s] turn rate
    role: str  # "leader" | "follower"
    ref_position: tuple[float, float]  # [m] consensus point (= own position for a leader)
    ref_velocity: tuple[float, float]  # [m/s] consensus point velocity

    def predicted(self, t: float) -> RobotState:
        """The state dead-reckoned to time t with the published (v, omega).

        Neighbour data is always a little old (one tick at least); extrapolating it to the
        receiver's time removes the lag that would otherwise show up as a formation offset of
        v * latency along the direction of travel.
        """
        lag = t - self.stamp_s
        if lag <= 0:
            return self
        pose = integrate_unicycle(self.pose, self.v, self.omega, lag)
        rp = (self.ref_position[0] + self.ref_velocity[0] * lag, self.ref_position[1] + self.ref_velocity[1] * lag)
        return replace(self, pose=pose, stamp_s=t, ref_position=rp)

    def is_finite(self) -> bool:
        vals = (*self.pose, self.v, self.omega, *self.ref_position, *self.ref_velocity, self.stamp_s)
        return all(math.isfinite(x) for x in vals)
