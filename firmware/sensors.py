"""The firmware's end of the MAVLink HIL link: pose fix (ODOMETRY) and range sectors
(OBSTACLE_DISTANCE) from the robot's sensors, converted from NED / body FRD to the firmware's
ENU world and body FLU frames here, at the boundary."""

from __future__ import annotations

import math
import socket
import threading
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink

from firmware.geometry import Pose, wrap_angle
from firmware.obstacles import RangeScan


@dataclass(frozen=True)
class PoseFix:
    stamp_s: float
    pose: Pose


@dataclass(frozen=True)
class Scan:
    stamp_s: float
    scan: RangeScan


def pose_from_odometry(m: mavlink.MAVLink_odometry_message) -> Pose:
    w, _, _, z = m.q
    yaw_ned = 2.0 * math.atan2(z, w)
    return Pose(m.y, m.x, wrap_angle(math.pi / 2 - yaw_ned))


def scan_from_obstacle_distance(m: mavlink.MAVLink_obstacle_distance_message) -> RangeScan:
    inc_deg = m.increment_f if m.increment_f > 0 else float(m.increment)
    used = [d for d in m.distances if d != 65535]
    n = len(used)
    ranges = []
    # FRD sector j at angle_offset + j*inc clockwise; FLU sector k at -(angle_offset + k*inc)
    for k in range(n):
        d = used[(-k) % n]
        ranges.append(math.inf if d > m.max_distance else d / 100.0)
    return RangeScan(ranges, -math.radians(m.angle_offset), math.radians(inc_deg), m.max_distance / 100.0)


class SensorLink:
    """Listens on a UDP port for the sensor computer's MAVLink stream."""

    def __init__(self, host: str, port: int) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((host, port))
        self.sock.settimeout(0.2)
        self.mav = mavlink.MAVLink(None)
        self._cv = threading.Condition()
        self.pose: PoseFix | None = None
        self.scan: Scan | None = None
        self.received = 0
        self._stop = False
        self._thread = threading.Thread(target=self._run, name="sensor-link", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop:
            try:
                data = self.sock.recv(4096)
            except (TimeoutError, socket.timeout):
                continue
            except OSError:
                return
            try:
                msgs = self.mav.parse_buffer(data) or []
            except mavlink.MAVError:
                continue
            for m in msgs:
                self._handle(m)

    def _handle(self, m: object) -> None:
        with self._cv:
            if isinstance(m, mavlink.MAVLink_odometry_message):
                self.pose = PoseFix(m.time_usec / 1e6, pose_from_odometry(m))
            elif isinstance(m, mavlink.MAVLink_obstacle_distance_message):
                self.scan = Scan(m.time_usec / 1e6, scan_from_obstacle_distance(m))
            else:
                return
            self.received += 1
            self._cv.notify_all()

    def wait_pose(self, stamp_s: float, timeout_s: float) -> bool:
        """Lockstep: block until the pose fix for this sim time has arrived."""
        with self._cv:
            return self._cv.wait_for(lambda: self.pose is not None and self.pose.stamp_s >= stamp_s - 1e-7, timeout_s)

    def wait_scan(self, stamp_s: float, timeout_s: float) -> bool:
        with self._cv:
            return self._cv.wait_for(lambda: self.scan is not None and self.scan.stamp_s >= stamp_s - 1e-7, timeout_s)

    def close(self) -> None:
        self._stop = True
        self.sock.close()
        self._thread.join(timeout=1.0)
