"""The firmware's end of the MAVLink HIL link: pose fix (ODOMETRY) and range sectors
(OBSTACLE_DISTANCE) from the robot's sensors, converted from NED / body FRD to the firmware's
ENU world and body FLU frames here, at the boundary."""

from __future__ import annotations

import math
import select
import socket
import struct
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from firmware.laws.frozen import quick_init
from firmware.laws.geometry import Pose, wrap_angle
from firmware.laws.obstacles import RangeScan
from firmware.wire.mavlink_datagram import parse_datagram

DRAIN_MAX = 64  # datagrams handled per realtime tick at most (SensorLink.drain)
MAX_POSITION_M = 100_000.0  # a pose fix farther from the local origin than this is no fix (out of range)


@quick_init
@dataclass(frozen=True)
class PoseFix:
    stamp_s: float
    pose: Pose | None  # None: the estimator reported failure (quality -1) or sent no finite position


@quick_init
@dataclass(frozen=True)
class Scan:
    stamp_s: float
    scan: RangeScan | None  # None: every sector unknown (the sensor gave nothing)


def pose_from_odometry(m: Any) -> Pose:
    w, _, _, z = m.q
    yaw_ned = 2.0 * math.atan2(z, w)
    return Pose(m.y, m.x, wrap_angle(math.pi / 2 - yaw_ned))


_UNKNOWN = 65535  # OBSTACLE_DISTANCE: no reading in this sector
_KNOWN = _UNKNOWN.__ne__


def scan_from_obstacle_distance(m: Any) -> RangeScan:
    inc_deg = m.increment_f if math.isfinite(m.increment_f) and m.increment_f > 0 else float(m.increment)
    used = list(filter(_KNOWN, m.distances))
    # FRD sector j at angle_offset + j*inc clockwise; FLU sector k at -(angle_offset + k*inc),
    # so FLU sector k is FRD sector -k mod n: the first, then the rest reversed.
    far = m.max_distance
    ranges = [math.inf if d > far else d / 100.0 for d in used[:1] + used[:0:-1]]
    return RangeScan(ranges, -math.radians(m.angle_offset), math.radians(inc_deg), m.max_distance / 100.0)


_CRC = struct.Struct("<H")


class _Fields:
    """A message's fields by name (what _handle reads), without pymavlink's message object. A
    field is cut from the unpacked tuple when it is read: _handle reads 5 of ODOMETRY's 20 and
    setting them all cost more interpreter steps than the rest of the datagram's handling."""

    __slots__ = ("_at", "_flat")

    def __init__(self, at: dict[str, tuple[int, int]], flat: tuple[Any, ...]) -> None:
        self._at = at
        self._flat = flat

    def __getattr__(self, name: str) -> Any:
        try:
            i, count = self._at[name]
        except KeyError:
            raise AttributeError(name) from None
        return list(self._flat[i : i + count]) if count else self._flat[i]


def _layout(cls: Any) -> tuple[Any, dict[str, tuple[int, int]]]:
    """The message class, and each field's (offset in the unpacked tuple, array length or 0)."""
    at, i = {}, 0
    for name, count in zip(cls.ordered_fieldnames, cls.array_lengths):
        at[name] = (i, count)
        i += count or 1
    return cls, at


_FAST = {c.id: _layout(c) for c in (mavlink.MAVLink_odometry_message, mavlink.MAVLink_obstacle_distance_message)}


def _one_unsigned_frame(data: bytes) -> tuple[int, _Fields] | None:
    """The sensor computer's common case, decoded by pymavlink's own message definitions (CRC
    extra, wire layout, field order) without its stream parser: a datagram that is exactly one
    unsigned MAVLink 2 ODOMETRY or OBSTACLE_DISTANCE frame with a good checksum, as (message id,
    its fields). pymavlink's parser costs about 50 us a frame here, most of it in generic
    bookkeeping and building the message object, and the loop gets one every tick. Anything else
    (signed, several frames, other messages, garbage) is None: the parser's."""
    n = len(data)
    if n < 12 or data[0] != 0xFD or data[2] != 0 or n != 12 + data[1]:
        return None
    msg_id = data[7] | data[8] << 8 | data[9] << 16
    fast = _FAST.get(msg_id)
    if fast is None:
        return None
    cls, at = fast
    crc = mavlink.x25crc(data[1 : n - 2])
    crc.accumulate(bytes((cls.crc_extra,)))
    if crc.crc != _CRC.unpack_from(data, n - 2)[0]:
        return None
    size = cls.unpacker.size
    payload = data[10 : n - 2]
    if len(payload) > size:
        return None
    flat = cls.unpacker.unpack(payload + bytes(size - len(payload)))  # MAVLink 2 trims trailing zeros
    return msg_id, _Fields(at, flat)


class SensorLink:
    """Reads the sensor computer's MAVLink stream from a UDP port, in the caller's thread: the
    loop drains it once per tick (realtime) or until the tick's data is in (lockstep), which saves
    a thread and its wake-ups per message."""

    def __init__(self, host: str, port: int) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        self.sock.bind((host, port))
        self.mav = mavlink.MAVLink(None)
        self.pose: PoseFix | None = None
        self.scan: Scan | None = None
        self.received = 0

    def _read(self, timeout_s: float) -> bool:
        """Handle one datagram if one comes within timeout_s (0: only if already queued, and
        then without a select: one system call a datagram, not two)."""
        if timeout_s > 0:
            ready, _, _ = select.select([self.sock], [], [], timeout_s)
            if not ready:
                return False
        try:
            data = self.sock.recv(4096, socket.MSG_DONTWAIT)
        except BlockingIOError:
            return False
        self.feed(data)
        return True

    def feed(self, data: bytes) -> None:
        """One datagram's bytes: whatever parses as ODOMETRY or OBSTACLE_DISTANCE updates the
        fix or the scan; anything else (other messages, garbage, bad CRCs) is ignored."""
        fast = _one_unsigned_frame(data)
        if fast is not None:
            self._handle(*fast)
            return
        for m in parse_datagram(self.mav, data, (mavlink.MAVError,)):
            self._handle(m.get_msgId() if hasattr(m, "get_msgId") else -1, m)

    def drain(self) -> None:
        """What has arrived, up to DRAIN_MAX datagrams: robot_sim sends two or three a tick, and
        a flood must wait in the socket (bounded by the kernel), not stretch the tick."""
        for _ in range(DRAIN_MAX):
            if not self._read(0.0):
                return

    def _handle(self, msg_id: int, m: Any) -> None:
        if msg_id == mavlink.MAVLINK_MSG_ID_ODOMETRY:
            x, y = m.x, m.y
            valid = m.quality != -1 and all(map(math.isfinite, (x, y, *m.q)))
            valid = valid and abs(x) <= MAX_POSITION_M and abs(y) <= MAX_POSITION_M
            self.pose = PoseFix(m.time_usec / 1e6, pose_from_odometry(m) if valid else None)
        elif msg_id == mavlink.MAVLINK_MSG_ID_OBSTACLE_DISTANCE:
            # a scan whose orientation is not a number cannot place any reading: no scan
            d = m.distances
            known = d.count(_UNKNOWN) < len(d) and math.isfinite(m.angle_offset)
            self.scan = Scan(m.time_usec / 1e6, scan_from_obstacle_distance(m) if known else None)
        else:
            return
        self.received += 1

    def _wait(self, have: Callable[[], bool], timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        self.drain()
        while not have():
            left = deadline - time.monotonic()
            if left <= 0:
                return False
            self._read(left)
        return True

    def wait_pose(self, stamp_s: float, timeout_s: float) -> bool:
        """Lockstep: until the pose fix for this sim time has arrived."""
        return self._wait(lambda: self.pose is not None and self.pose.stamp_s >= stamp_s - 1e-7, timeout_s)

    def wait_scan(self, stamp_s: float, timeout_s: float) -> bool:
        return self._wait(lambda: self.scan is not None and self.scan.stamp_s >= stamp_s - 1e-7, timeout_s)

    def close(self) -> None:
        self.sock.close()
