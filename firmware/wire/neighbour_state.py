"""The neighbour-exchange contract: what each robot publishes about itself every tick.

Published on zenoh key ``fleet/<fleet>/robot/<id>/state``; versioned so that a robot running older
firmware is recognised instead of misread. Fields are SI, world (ENU) frame.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass

from firmware.laws.frozen import quick_init
from firmware.laws.geometry import Pose, integrate_unicycle

SCHEMA_VERSION = 1


@quick_init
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
        # Built directly rather than by dataclasses.replace: this runs for every neighbour every
        # tick, and replace's generic field walk cost more than the dead reckoning itself.
        return RobotState(self.robot_id, self.seq, t, pose, self.v, self.omega, self.role, rp, self.ref_velocity)

    def is_finite(self) -> bool:
        # Asked of every fleet member's state by every check of every tick (plausibility,
        # perception, the safety layer): computed once per state, kept outside the fields (so
        # equality and the wire format do not see it).
        f = self.__dict__.get("_finite")
        if f is None:
            vals = (*self.pose, self.v, self.omega, *self.ref_position, *self.ref_velocity, self.stamp_s)
            f = all(map(math.isfinite, vals))
            object.__setattr__(self, "_finite", f)
        return bool(f)


def fleet_tick(k: int, every: int, ticks: int) -> bool:
    """Whether tick k's state also goes to the whole fleet (the ``fleet`` key, firmware.io.neighbours):
    the tick before each range scan (every ``every``-th), so a scan is judged on the fleet's states
    of the tick before it, and a run's last tick, which every robot waits for before it leaves."""
    return k % every == every - 1 or k == ticks - 1


# Wire layout of RobotState, little-endian: version u8, robot_id u16, seq u32, stamp f64, x, y,
# heading, v, omega f64, role u8 (0 follower, 1 leader), ref_position 2 x f64, ref_velocity 2 x f64.
WIRE = struct.Struct(  # the wire layout, which a reader of the bytes (a fuzzer, a dissector) needs too
    "<BHIdddddd B dddd".replace(" ", "")
)
_ROLES = ("follower", "leader")


class MessageError(ValueError):
    pass


def encode(s: RobotState) -> bytes:
    return WIRE.pack(
        SCHEMA_VERSION,
        s.robot_id,
        s.seq,
        s.stamp_s,
        *s.pose,
        s.v,
        s.omega,
        _ROLES.index(s.role),
        *s.ref_position,
        *s.ref_velocity,
    )


def decode(data: bytes) -> RobotState:
    """Inverse of encode; a message of another schema version or size is refused, not guessed."""
    if len(data) < 1 or data[0] != SCHEMA_VERSION:
        raise MessageError(f"schema version {data[0] if data else None}, expected {SCHEMA_VERSION}")
    if len(data) != WIRE.size:
        raise MessageError(f"{len(data)} bytes, expected {WIRE.size}")
    _, rid, seq, stamp, x, y, h, v, w, role, rpx, rpy, rvx, rvy = WIRE.unpack(data)
    if role >= len(_ROLES):
        raise MessageError(f"role code {role}")
    return RobotState(rid, seq, stamp, Pose(x, y, h), v, w, _ROLES[role], (rpx, rpy), (rvx, rvy))
