"""robot_sim's MAVLink HIL link to one firmware: the simulated range sensor (OBSTACLE_DISTANCE)
and pose fix (ODOMETRY, estimator type vision), as a companion sensor computer would send them.

The world is ENU (x east, y north, heading CCW from east); MAVLink is NED with body FRD, so the
conversion happens here, at the boundary, and nowhere else in robot_sim.
"""

from __future__ import annotations

import math
import random
import socket

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

# The sectors OBSTACLE_DISTANCE carries, read from the MAVLink definition (not written here again).
SECTORS = dict(
    zip(mavlink.MAVLink_obstacle_distance_message.ordered_fieldnames, mavlink.MAVLink_obstacle_distance_message.array_lengths)
)["distances"]
SENSOR_COMPONENT = mavlink.MAV_COMP_ID_OBSTACLE_AVOIDANCE


class _UdpWriter:
    def __init__(self, addr: tuple[str, int]) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.addr = addr

    def write(self, buf: bytes) -> None:
        self.sock.sendto(buf, self.addr)


class HilSender:
    """One per robot; sysid = robot id + 1 as the robot's own vehicle, sensor component id."""

    def __init__(
        self, robot_id: int, host: str, port: int, pose_noise_m: float = 0.0, heading_noise_rad: float = 0.0, seed: int = 0
    ) -> None:
        self._out = _UdpWriter((host, port))
        self.mav = mavlink.MAVLink(self._out, srcSystem=robot_id + 1, srcComponent=SENSOR_COMPONENT)
        self.pose_noise_m = pose_noise_m
        self.heading_noise_rad = heading_noise_rad
        self._rng = random.Random(seed * 7919 + robot_id)  # seeded: lockstep runs stay reproducible

    def send_scan(self, t_s: float, ranges_ccw_m: np.ndarray, max_range_m: float) -> None:
        """ranges_ccw_m[k]: range at 360/SECTORS * k degrees CCW from the heading; inf = nothing."""
        r = np.asarray(ranges_ccw_m, dtype=float)
        n = len(r)
        max_cm = min(int(max_range_m * 100), 65534)
        frd = r[(-np.arange(n)) % n]  # FRD sector j is j increments clockwise = CCW sector -j
        cm = np.clip(np.rint(np.where(np.isfinite(frd), frd, 0.0) * 100), 0, max_cm)
        used = np.where(np.isfinite(frd), cm, max_cm + 1).astype(int).tolist()
        dist = used + [65535] * (SECTORS - n)  # UINT16_MAX: sector not used
        inc = 360.0 / n
        self.mav.send(
            self.mav.obstacle_distance_encode(
                int(round(t_s * 1e6)),
                mavlink.MAV_DISTANCE_SENSOR_LASER,
                dist,
                int(inc),
                0,
                max_cm,
                inc,
                0.0,
                mavlink.MAV_FRAME_BODY_FRD,
            )
        )

    def send_pose(self, t_s: float, x: float, y: float, heading: float, v: float, omega: float) -> None:
        if self.pose_noise_m > 0:
            x += self._rng.gauss(0.0, self.pose_noise_m)
            y += self._rng.gauss(0.0, self.pose_noise_m)
        if self.heading_noise_rad > 0:
            heading += self._rng.gauss(0.0, self.heading_noise_rad)
        yaw_ned = math.pi / 2 - heading
        q = [math.cos(yaw_ned / 2), 0.0, 0.0, math.sin(yaw_ned / 2)]
        var_p = max(self.pose_noise_m, 1e-3) ** 2
        cov = [math.nan] * 21
        cov[0] = cov[6] = var_p  # x, y variances; the rest unknown
        self.mav.send(
            self.mav.odometry_encode(
                int(round(t_s * 1e6)),
                mavlink.MAV_FRAME_LOCAL_NED,
                mavlink.MAV_FRAME_BODY_FRD,
                y,  # north
                x,  # east
                0.0,
                q,
                v,  # body forward
                0.0,
                0.0,
                0.0,
                0.0,
                -omega,  # FRD yaw rate is clockwise-positive
                cov,
                [math.nan] * 21,
                0,
                mavlink.MAV_ESTIMATOR_TYPE_VISION,
                100,
            )
        )

    def send_pose_lost(self, t_s: float) -> None:
        """The localisation has failed (a sensor dropout): ODOMETRY with quality -1, as MAVLink
        says an estimator reports failure, and no position."""
        nan = math.nan
        self.mav.send(
            self.mav.odometry_encode(
                int(round(t_s * 1e6)), mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_BODY_FRD, nan, nan, 0.0,
                [nan, nan, nan, nan], nan, nan, nan, nan, nan, nan, [nan] * 21, [nan] * 21, 0,
                mavlink.MAV_ESTIMATOR_TYPE_VISION, -1,
            )
        )  # fmt: skip

    def send_scan_lost(self, t_s: float, max_range_m: float) -> None:
        """The range sensor gives nothing (a dropout): every sector UINT16_MAX, 'unknown'."""
        max_cm = min(int(max_range_m * 100), 65534)
        self.mav.send(
            self.mav.obstacle_distance_encode(
                int(round(t_s * 1e6)), mavlink.MAV_DISTANCE_SENSOR_LASER, [65535] * SECTORS, 5, 0, max_cm, 5.0, 0.0,
                mavlink.MAV_FRAME_BODY_FRD,
            )
        )  # fmt: skip

    def close(self) -> None:
        self._out.sock.close()
