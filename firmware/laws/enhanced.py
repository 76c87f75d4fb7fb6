"""Enhanced following with the leader's dynamics (paper Section 3.4, Eq. 10-15).

The desired place of follower i is a fixed offset in leader j's body frame. The paper writes it as
(d_ref, phi_ref): d_ref > 0 the distance, phi_ref in (-pi/2, pi/2) the bearing measured from the
leader's right-hand axis, positive towards the leader's heading; (2 m, 0 deg) is 2 m to the
leader's right.
"""

from __future__ import annotations

import math

from firmware.laws.geometry import Pose, from_body, to_body
from firmware.laws.tracking import Reference, TrackingGains, track_reference


def offset_from_polar(d_ref: float, phi_ref: float) -> tuple[float, float]:
    """(d_ref [m], phi_ref [rad]) -> follow offset (forward, left) in the leader's frame [m]."""
    if d_ref <= 0 or not -math.pi / 2 < phi_ref < math.pi / 2:
        raise ValueError("need d_ref > 0 and phi_ref in (-pi/2, pi/2)")
    return d_ref * math.sin(phi_ref), -d_ref * math.cos(phi_ref)


def follow_point(leader: Pose, offset: tuple[float, float]) -> tuple[float, float]:
    """World position of the follow point [m]."""
    return from_body(leader, offset[0], offset[1])


def follow_point_reference(leader: Pose, v_leader: float, omega_leader: float, offset: tuple[float, float]) -> Reference:
    """The follow point as a moving reference: the feed-forward of the leader's motion.

    A point rigidly attached to the leader at body offset (f, l) moves with velocity
    v_j * t + omega_j * (-l, f) in the leader frame; its speed and direction are the reference.
    """
    px, py = follow_point(leader, offset)
    fwd, left = offset
    vx_body, vy_body = v_leader - omega_leader * left, omega_leader * fwd
    speed = math.hypot(vx_body, vy_body)
    # A reversing leader makes this point the opposite way: the follower then turns round, which
    # is what a rigid formation asks of it.
    heading = leader.heading + (math.atan2(vy_body, vx_body) if speed > 1e-9 else 0.0)
    return Reference(px, py, heading, speed, omega_leader)


def enhanced_follow(
    follower: Pose,
    leader: Pose,
    v_leader: float,
    omega_leader: float,
    offset: tuple[float, float],
    gains: TrackingGains,
) -> tuple[float, float]:
    """(v, omega) for the follower: leader feed-forward plus K_v E_tau / K_omega E_v corrections."""
    return track_reference(follower, follow_point_reference(leader, v_leader, omega_leader, offset), gains)


def formation_errors(follower: Pose, leader: Pose, offset: tuple[float, float]) -> tuple[float, float]:
    """Eq. 14-15 in the leader's frame: (E_tau, E_v) [m], the follower's deviation from its place.

    E_tau is the cross (right-hand axis) component, E_v the along-heading component, so that for
    an offset given as (d_ref, phi_ref) they equal d cos(phi) - d_ref cos(phi_ref) and
    d sin(phi) - d_ref sin(phi_ref). E_k = hypot(E_tau, E_v) is the distance to the follow point.
    """
    fwd, left = to_body(leader, follower.x, follower.y)
    return -(left - offset[1]), fwd - offset[0]
