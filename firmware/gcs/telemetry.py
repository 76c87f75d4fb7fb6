"""What the ground-station link sends: one builder per telemetry message, from the vehicle's
state as the last tick left it. The base of firmware.gcs.GroundStationLink, which owns the
socket, the incoming side and the rates (firmware.gcs.streams)."""

from __future__ import annotations

import math
import re
from collections.abc import Callable
from importlib import metadata
from dataclasses import dataclass
from typing import Any

from pymavlink.dialects.v20 import common as M

from firmware.gcs.datum import Datum
from firmware.laws.geometry import Pose
from firmware.gcs.mission import MissionProgress

# custom_mode values of this firmware
MODE_HOLD = 0  # armed, wheels held at zero
MODE_FORMATION = 1  # the scenario's law runs; the leader drives its mission
MODE_GUIDED = 2  # the leader drives to the ground station's goal (SET_POSITION_TARGET_LOCAL_NED)
MODES = {MODE_HOLD: "HOLD", MODE_FORMATION: "FORMATION", MODE_GUIDED: "GUIDED"}

def _package_version() -> tuple[int, int, int]:
    """The installed package's version, as AUTOPILOT_VERSION's flight_sw_version reports it."""
    try:
        nums = [int(re.match(r"\d+", p).group()) for p in metadata.version("consensus-fleet").split(".")[:3]]  # type: ignore[union-attr]
    except (metadata.PackageNotFoundError, AttributeError, ValueError):
        return (0, 0, 0)
    return (nums + [0, 0, 0])[0], (nums + [0, 0, 0])[1], (nums + [0, 0, 0])[2]


FIRMWARE_VERSION = _package_version()

# What is streamed, and how often by default [s]; 0 = only on REQUEST_MESSAGE.
DEFAULT_INTERVALS_S = {
    M.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
    M.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
    M.MAVLINK_MSG_ID_ATTITUDE: 0.1,
    M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 0.1,
    M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 0.1,
    M.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT: 0.5,
    M.MAVLINK_MSG_ID_MISSION_CURRENT: 1.0,
    M.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED: 1.0,  # while a guided goal is set
    M.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN: 10.0,
    M.MAVLINK_MSG_ID_HOME_POSITION: 10.0,
    M.MAVLINK_MSG_ID_AUTOPILOT_VERSION: 0.0,
}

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
    armed: bool = True
    mode: int = MODE_FORMATION
    goal: tuple[float, float] | None = None  # GUIDED target, local ENU [m]



class Telemetry:
    """The message builders; the attributes are the link's (set each tick by ``telemetry``)."""

    mav: Any
    sysid: int
    datum: Datum
    vehicle: VehicleState
    progress: MissionProgress
    drives_route: bool
    _t: float
    _t0: float | None
    _pose: Pose
    _twist: tuple[float, float]
    _fault: str | None
    _formation_error: Callable[[], float | None]

    @property
    def held(self) -> bool:
        """Disarmed or in HOLD: the wheels get zero and the law does not run."""
        return not self.vehicle.armed or self.vehicle.mode == MODE_HOLD

    def _boot_ms(self) -> int:
        return int((self._t - (self._t0 or 0.0)) * 1000) & 0xFFFFFFFF

    def _yaw_ned(self) -> float:
        h = math.pi / 2 - self._pose.heading  # ENU heading from east CCW -> NED yaw from north CW
        return math.atan2(math.sin(h), math.cos(h))

    def _heartbeat(self) -> Any:
        flags = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (M.MAV_MODE_FLAG_SAFETY_ARMED if self.vehicle.armed else 0)
        if self.vehicle.mode == MODE_GUIDED:
            flags |= M.MAV_MODE_FLAG_GUIDED_ENABLED
        elif self.vehicle.mode == MODE_FORMATION and self.drives_route:
            flags |= M.MAV_MODE_FLAG_AUTO_ENABLED
        if self._fault:
            status = M.MAV_STATE_CRITICAL
        else:
            status = M.MAV_STATE_ACTIVE if self.vehicle.armed else M.MAV_STATE_STANDBY
        return self.mav.heartbeat_encode(M.MAV_TYPE_GROUND_ROVER, M.MAV_AUTOPILOT_GENERIC, flags, self.vehicle.mode, status)

    def _sys_status(self) -> Any:
        motors = M.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
        health = 0 if self._fault else motors
        return self.mav.sys_status_encode(motors, motors, health, 0, 0, -1, -1, 0, 0, 0, 0, 0, 0)

    def _attitude(self) -> Any:
        return self.mav.attitude_encode(self._boot_ms(), 0.0, 0.0, self._yaw_ned(), 0.0, 0.0, -self._twist[1])

    def _velocity_ne(self) -> tuple[float, float]:
        v, h = self._twist[0], self._pose.heading
        return v * math.sin(h), v * math.cos(h)

    def _local_position(self) -> Any:
        vn, ve = self._velocity_ne()
        return self.mav.local_position_ned_encode(self._boot_ms(), self._pose.y, self._pose.x, 0.0, vn, ve, 0.0)

    def _global_position(self) -> Any:
        lat, lon = self.datum.to_global(self._pose.x, self._pose.y)
        vn, ve = self._velocity_ne()
        hdg = int(round(math.degrees(self._yaw_ned()) % 360 * 100)) % 36000
        alt = int(self.datum.alt_m * 1000)
        return self.mav.global_position_int_encode(
            self._boot_ms(), round(lat * 1e7), round(lon * 1e7), alt, 0, int(vn * 100), int(ve * 100), 0, hdg
        )

    def _formation_value(self) -> Any:
        err = self._formation_error()
        if err is None:
            return None  # the leader has no formation error; a follower that heard nobody neither
        return self.mav.named_value_float_encode(self._boot_ms(), b"FORM_ERR", float(err))

    def _mission_current(self) -> Any:
        p = self.progress
        total = len(p.items)
        if not self.drives_route or total == 0:
            return self.mav.mission_current_encode(0, 0, M.MISSION_STATE_NO_MISSION)
        if p.complete:
            state = M.MISSION_STATE_COMPLETE
        elif self.vehicle.mode == MODE_FORMATION and not self.held:
            state = M.MISSION_STATE_ACTIVE
        else:
            state = M.MISSION_STATE_PAUSED
        mission_mode = 1 if self.vehicle.mode == MODE_FORMATION else 0  # 1: the mode that runs missions
        return self.mav.mission_current_encode(min(p.current, total - 1), total, state, mission_mode)

    def _position_target(self) -> Any:
        g = self.vehicle.goal
        if g is None:
            return None
        return self.mav.position_target_local_ned_encode(
            self._boot_ms(), M.MAV_FRAME_LOCAL_NED, _POSITION_ONLY, g[1], g[0], 0.0, 0, 0, 0, 0, 0, 0, 0, 0
        )

    def _origin(self) -> Any:
        d = self.datum
        return self.mav.gps_global_origin_encode(round(d.lat_deg * 1e7), round(d.lon_deg * 1e7), int(d.alt_m * 1000))

    def _home(self) -> Any:
        d = self.datum
        q = (1.0, 0.0, 0.0, 0.0)
        # Home is the datum: the local frame's origin, where positions are measured from.
        return self.mav.home_position_encode(round(d.lat_deg * 1e7), round(d.lon_deg * 1e7), int(d.alt_m * 1000), 0, 0, 0, q, 0, 0, 0)

    def _version(self) -> Any:
        major, minor, patch = FIRMWARE_VERSION
        sw = (major << 24) | (minor << 16) | (patch << 8) | 255  # 255: FIRMWARE_VERSION_TYPE_OFFICIAL
        zeros = [0] * 8
        return self.mav.autopilot_version_encode(CAPABILITIES, sw, 0, 0, 0, zeros, zeros, zeros, 0, 0, self.sysid)
