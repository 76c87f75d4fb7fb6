"""What the ground-station link sends: one pure builder per telemetry message, from a snapshot of
the vehicle as the last tick left it. The link (firmware.gcs.link) takes the snapshot, the rates
(firmware.gcs.streams) say which builders run."""

from __future__ import annotations

import math
import re
from collections.abc import Callable
from dataclasses import dataclass
from importlib import metadata
from typing import Any

from pymavlink.dialects.v20 import common as M

from firmware.gcs.datum import Datum
from firmware.gcs.mission import MissionProgress
from firmware.gcs.modes import MODE_FORMATION, MODE_GUIDED, MODE_HOLD
from firmware.laws.geometry import Pose


def _package_version() -> tuple[int, int, int]:
    """The installed package's version, as AUTOPILOT_VERSION's flight_sw_version reports it."""
    try:
        nums = [int(re.match(r"\d+", p).group()) for p in metadata.version("consensus-fleet").split(".")[:3]]  # type: ignore[union-attr]
    except (metadata.PackageNotFoundError, AttributeError, ValueError):
        return (0, 0, 0)
    n = (nums + [0, 0, 0])[:3]
    return n[0], n[1], n[2]


FIRMWARE_VERSION = _package_version()

# Honest capability bits: what this link actually implements.
CAPABILITIES = (
    M.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    | M.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
    | M.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT
    | M.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    | M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
)

_POSITION_ONLY = 0b0000_1101_1111_1000  # vx..afz, yaw, yaw rate ignored: a position target


@dataclass
class VehicleState:
    """What the ground station has set: arming, mode, the GUIDED goal."""

    armed: bool = True
    mode: int = MODE_FORMATION
    goal: tuple[float, float] | None = None  # GUIDED target, local ENU [m]

    @property
    def held(self) -> bool:
        """Disarmed or in HOLD: the wheels get zero and the law does not run."""
        return not self.armed or self.mode == MODE_HOLD


@dataclass(frozen=True)
class Snapshot:
    """The vehicle as one tick left it; every builder reads only this."""

    sysid: int
    boot_ms: int
    pose: Pose  # ENU
    twist: tuple[float, float]  # (v [m/s], omega [rad/s])
    fault: str | None
    vehicle: VehicleState
    progress: MissionProgress
    drives_route: bool
    datum: Datum
    formation_error: Callable[[], float | None]  # asked only when its message is due


Builder = Callable[[Any, Snapshot], Any]  # (pymavlink MAVLink, snapshot) -> message or None


def _yaw_ned(pose: Pose) -> float:
    h = math.pi / 2 - pose.heading  # ENU heading from east CCW -> NED yaw from north CW
    return math.atan2(math.sin(h), math.cos(h))


F32_MAX = 3.4028234663852886e38


def _f32(x: float) -> float:
    """A float32 field: clamped, so an estimate gone wild still packs (pymavlink raises otherwise)."""
    return max(-F32_MAX, min(F32_MAX, x))


def _velocity_ne(s: Snapshot) -> tuple[float, float]:
    v, h = s.twist[0], s.pose.heading
    return v * math.sin(h), v * math.cos(h)


def heartbeat(mav: Any, s: Snapshot) -> Any:
    flags = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (M.MAV_MODE_FLAG_SAFETY_ARMED if s.vehicle.armed else 0)
    if s.vehicle.mode == MODE_GUIDED:
        flags |= M.MAV_MODE_FLAG_GUIDED_ENABLED
    elif s.vehicle.mode == MODE_FORMATION and s.drives_route:
        flags |= M.MAV_MODE_FLAG_AUTO_ENABLED
    if s.fault:
        status = M.MAV_STATE_CRITICAL
    else:
        status = M.MAV_STATE_ACTIVE if s.vehicle.armed else M.MAV_STATE_STANDBY
    return mav.heartbeat_encode(M.MAV_TYPE_GROUND_ROVER, M.MAV_AUTOPILOT_GENERIC, flags, s.vehicle.mode, status)


def sys_status(mav: Any, s: Snapshot) -> Any:
    motors = M.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    health = 0 if s.fault else motors
    return mav.sys_status_encode(motors, motors, health, 0, 0, -1, -1, 0, 0, 0, 0, 0, 0)


def attitude(mav: Any, s: Snapshot) -> Any:
    return mav.attitude_encode(s.boot_ms, 0.0, 0.0, _yaw_ned(s.pose), 0.0, 0.0, _f32(-s.twist[1]))


def local_position(mav: Any, s: Snapshot) -> Any:
    vn, ve = _velocity_ne(s)
    return mav.local_position_ned_encode(s.boot_ms, _f32(s.pose.y), _f32(s.pose.x), 0.0, _f32(vn), _f32(ve), 0.0)


def _cm_s(v_mps: float) -> int:
    return int(max(-32768.0, min(32767.0, v_mps * 100)))  # an int16 field


def global_position(mav: Any, s: Snapshot) -> Any:
    """Fields clamped to what the wire can carry: the pose is the firmware's estimate, and an
    estimate gone wild (a bad fix from the localisation) must not make a telemetry message fail."""
    lat, lon = s.datum.to_global(s.pose.x, s.pose.y)
    lat, lon = max(-90.0, min(90.0, lat)), (lon + 180.0) % 360.0 - 180.0
    vn, ve = _velocity_ne(s)
    hdg = int(round(math.degrees(_yaw_ned(s.pose)) % 360 * 100)) % 36000
    alt = int(s.datum.alt_m * 1000)
    return mav.global_position_int_encode(s.boot_ms, round(lat * 1e7), round(lon * 1e7), alt, 0, _cm_s(vn), _cm_s(ve), 0, hdg)


def formation_value(mav: Any, s: Snapshot) -> Any:
    err = s.formation_error()
    if err is None:
        return None  # the leader has no formation error; a follower that heard nobody neither
    return mav.named_value_float_encode(s.boot_ms, b"FORM_ERR", _f32(float(err)))


def mission_current(mav: Any, s: Snapshot) -> Any:
    p = s.progress
    total = len(p.items)
    if not s.drives_route or total == 0:
        return mav.mission_current_encode(0, 0, M.MISSION_STATE_NO_MISSION)
    if p.complete:
        state = M.MISSION_STATE_COMPLETE
    elif s.vehicle.mode == MODE_FORMATION and not s.vehicle.held:
        state = M.MISSION_STATE_ACTIVE
    else:
        state = M.MISSION_STATE_PAUSED
    mission_mode = 1 if s.vehicle.mode == MODE_FORMATION else 0  # 1: the mode that runs missions
    return mav.mission_current_encode(min(p.current, total - 1), total, state, mission_mode)


def position_target(mav: Any, s: Snapshot) -> Any:
    g = s.vehicle.goal
    if g is None:
        return None
    return mav.position_target_local_ned_encode(
        s.boot_ms, M.MAV_FRAME_LOCAL_NED, _POSITION_ONLY, g[1], g[0], 0.0, 0, 0, 0, 0, 0, 0, 0, 0
    )


def origin(mav: Any, s: Snapshot) -> Any:
    d = s.datum
    return mav.gps_global_origin_encode(round(d.lat_deg * 1e7), round(d.lon_deg * 1e7), int(d.alt_m * 1000))


def home(mav: Any, s: Snapshot) -> Any:
    d = s.datum
    q = (1.0, 0.0, 0.0, 0.0)
    # Home is the datum: the local frame's origin, where positions are measured from.
    return mav.home_position_encode(round(d.lat_deg * 1e7), round(d.lon_deg * 1e7), int(d.alt_m * 1000), 0, 0, 0, q, 0, 0, 0)


def version(mav: Any, s: Snapshot) -> Any:
    major, minor, patch = FIRMWARE_VERSION
    sw = (major << 24) | (minor << 16) | (patch << 8) | 255  # 255: FIRMWARE_VERSION_TYPE_OFFICIAL
    zeros = [0] * 8
    return mav.autopilot_version_encode(CAPABILITIES, sw, 0, 0, 0, zeros, zeros, zeros, 0, 0, s.sysid)


# Every message the vehicle can send: its builder and default interval [s] (0 = on request only).
STREAMS: dict[int, tuple[Builder, float]] = {
    M.MAVLINK_MSG_ID_HEARTBEAT: (heartbeat, 1.0),
    M.MAVLINK_MSG_ID_SYS_STATUS: (sys_status, 1.0),
    M.MAVLINK_MSG_ID_ATTITUDE: (attitude, 0.1),
    M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: (local_position, 0.1),
    M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: (global_position, 0.1),
    M.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT: (formation_value, 0.5),
    M.MAVLINK_MSG_ID_MISSION_CURRENT: (mission_current, 1.0),
    M.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED: (position_target, 1.0),  # while a guided goal is set
    M.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN: (origin, 10.0),
    M.MAVLINK_MSG_ID_HOME_POSITION: (home, 10.0),
    M.MAVLINK_MSG_ID_AUTOPILOT_VERSION: (version, 0.0),
}
DEFAULT_INTERVALS_S = {msg_id: interval for msg_id, (_, interval) in STREAMS.items()}
