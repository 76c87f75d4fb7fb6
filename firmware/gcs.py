"""The firmware's MAVLink 2 ground-station link: each robot is a vehicle (sysid = robot id + 1,
component 1) that QGroundControl or MAVProxy can see, tune and command.

This first part: HEARTBEAT (ground rover, generic autopilot, armed flag, mode, system status from
the firmware's real health) and SYS_STATUS at 1 Hz; ATTITUDE, LOCAL_POSITION_NED and
GLOBAL_POSITION_INT (from a fixed datum, never 0,0) at 10 Hz; COMMAND_ACK for every COMMAND_LONG
(arm/disarm, set mode; anything else UNSUPPORTED); the PARAM protocol over the controller's gains,
validated against their declared bounds. Frames: ENU inside, NED on this wire.
"""

from __future__ import annotations

import math
import select
import socket
import struct
import time
from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from firmware.geometry import Pose
from firmware.params import validate

# custom_mode values of this firmware
MODE_HOLD = 0  # armed, wheels held at zero
MODE_FORMATION = 1  # the scenario's law runs
MODES = {MODE_HOLD: "HOLD", MODE_FORMATION: "FORMATION"}

EARTH_RADIUS_M = 6_378_137.0
DEFAULT_DATUM = (47.397742, 8.545594, 488.0)  # lat [deg], lon [deg], alt [m]: a field, not 0,0


@dataclass(frozen=True)
class Datum:
    lat_deg: float
    lon_deg: float
    alt_m: float

    def to_global(self, east_m: float, north_m: float) -> tuple[float, float]:
        lat = self.lat_deg + math.degrees(north_m / EARTH_RADIUS_M)
        lon = self.lon_deg + math.degrees(east_m / (EARTH_RADIUS_M * math.cos(math.radians(self.lat_deg))))
        return lat, lon


def param_id(name: str) -> str:
    """MAVLink param ids are at most 16 characters; the gains' field names fit."""
    pid = name.upper()
    if len(pid) > 16:
        raise ValueError(f"parameter name {name!r} longer than 16 characters")
    return pid


@dataclass
class VehicleState:
    armed: bool = True
    mode: int = MODE_FORMATION


class GroundStationLink:
    def __init__(
        self, robot_id: int, host: str, port: int, gains: Any, datum: Datum = Datum(*DEFAULT_DATUM), tlog: Path | None = None
    ) -> None:
        self.robot_id = robot_id
        # .tlog: each message as sent or received, after an 8-byte big-endian time in
        # microseconds, the format pymavlink's tools (mavlogdump, MAVExplorer) read. Written here
        # because pymavlink's own setup_logfile records nothing on UDP links.
        self._tlog = tlog.open("wb") if tlog is not None else None
        self.dest = (host, port)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1" if host.startswith("127.") else "0.0.0.0", 0))
        self.mav = mavlink.MAVLink(self, srcSystem=robot_id + 1, srcComponent=mavlink.MAV_COMP_ID_AUTOPILOT1)
        self.mav.robust_parsing = True
        self.gains = gains
        self.datum = datum
        self.vehicle = VehicleState()
        self._next = {"heartbeat": 0.0, "status": 0.0, "fast": 0.0}
        self.commands = 0
        self.rejected_params = 0

    # pymavlink writes through this
    def write(self, buf: bytes) -> None:
        self.sock.sendto(buf, self.dest)
        self._log(buf)

    def _log(self, buf: bytes) -> None:
        if self._tlog is not None:
            self._tlog.write(struct.pack(">Q", int(time.time() * 1e6)) + buf)

    # -- incoming -----------------------------------------------------------------------------
    def poll(self) -> Any:
        """Handle whatever arrived; returns the (possibly changed) gains."""
        while select.select([self.sock], [], [], 0)[0]:
            data, _ = self.sock.recvfrom(4096)
            self._log(data)
            try:
                msgs = self.mav.parse_buffer(data) or []
            except mavlink.MAVError:
                continue
            for m in msgs:
                self._handle(m)
        return self.gains

    def _for_me(self, m: Any) -> bool:
        return getattr(m, "target_system", self.robot_id + 1) in (0, self.robot_id + 1)

    def _handle(self, m: Any) -> None:
        if not self._for_me(m):
            return
        if isinstance(m, mavlink.MAVLink_command_long_message):
            self.commands += 1
            self.mav.send(self.mav.command_ack_encode(m.command, self._command(m)))
        elif isinstance(m, mavlink.MAVLink_param_request_list_message):
            names = self._names()
            for k, name in enumerate(names):
                self._send_param(name, k, len(names))
        elif isinstance(m, mavlink.MAVLink_param_request_read_message):
            names = self._names()
            pid = m.param_id.rstrip("\0") if isinstance(m.param_id, str) else m.param_id
            name = names[m.param_index] if 0 <= m.param_index < len(names) else pid.lower()
            if name in names:
                self._send_param(name, names.index(name), len(names))
        elif isinstance(m, mavlink.MAVLink_param_set_message):
            self._param_set(m.param_id.rstrip("\0").lower(), float(m.param_value))

    def _command(self, m: Any) -> int:
        if m.command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            if m.param1 not in (0.0, 1.0):
                return mavlink.MAV_RESULT_DENIED
            self.vehicle.armed = m.param1 == 1.0
            return mavlink.MAV_RESULT_ACCEPTED
        if m.command == mavlink.MAV_CMD_DO_SET_MODE:
            mode = int(m.param2)
            if not int(m.param1) & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED or mode not in MODES:
                return mavlink.MAV_RESULT_DENIED
            self.vehicle.mode = mode
            return mavlink.MAV_RESULT_ACCEPTED
        return mavlink.MAV_RESULT_UNSUPPORTED

    def _names(self) -> list[str]:
        return [f.name for f in fields(self.gains)]

    def _send_param(self, name: str, index: int, count: int) -> None:
        self.mav.send(
            self.mav.param_value_encode(param_id(name).encode(), float(getattr(self.gains, name)), mavlink.MAV_PARAM_TYPE_REAL32, count, index)
        )

    def _param_set(self, name: str, value: float) -> None:
        names = self._names()
        if name not in names:
            return  # unknown parameter: no PARAM_VALUE, as the protocol says
        candidate = replace(self.gains, **{name: value})
        if not validate(candidate):
            self.gains = candidate
        else:
            self.rejected_params += 1  # the old value is re-sent below: the GCS sees the refusal
        self._send_param(name, names.index(name), len(names))

    # -- outgoing -----------------------------------------------------------------------------
    def telemetry(self, t: float, pose: Pose, v: float, omega: float, fault: str | None) -> None:
        boot_ms = int(t * 1000) & 0xFFFFFFFF
        if t >= self._next["heartbeat"]:
            self._next["heartbeat"] = t + 1.0
            flags = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (mavlink.MAV_MODE_FLAG_SAFETY_ARMED if self.vehicle.armed else 0)
            status = mavlink.MAV_STATE_CRITICAL if fault else (mavlink.MAV_STATE_ACTIVE if self.vehicle.armed else mavlink.MAV_STATE_STANDBY)
            self.mav.send(self.mav.heartbeat_encode(mavlink.MAV_TYPE_GROUND_ROVER, mavlink.MAV_AUTOPILOT_GENERIC, flags, self.vehicle.mode, status))
            motors = mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
            health = 0 if fault else motors
            self.mav.send(self.mav.sys_status_encode(motors, motors, health, 0, 0, -1, -1, 0, 0, 0, 0, 0, 0))
        if t >= self._next["fast"]:
            self._next["fast"] = t + 0.1
            yaw = math.atan2(math.sin(math.pi / 2 - pose.heading), math.cos(math.pi / 2 - pose.heading))
            vn, ve = v * math.sin(pose.heading), v * math.cos(pose.heading)
            self.mav.send(self.mav.attitude_encode(boot_ms, 0.0, 0.0, yaw, 0.0, 0.0, -omega))
            self.mav.send(self.mav.local_position_ned_encode(boot_ms, pose.y, pose.x, 0.0, vn, ve, 0.0))
            lat, lon = self.datum.to_global(pose.x, pose.y)
            hdg = int(round(math.degrees(yaw) % 360 * 100)) % 36000
            self.mav.send(
                self.mav.global_position_int_encode(
                    boot_ms, int(lat * 1e7), int(lon * 1e7), int(self.datum.alt_m * 1000), 0, int(vn * 100), int(ve * 100), 0, hdg
                )
            )

    def close(self) -> None:
        self.sock.close()
        if self._tlog is not None:
            self._tlog.close()
