"""The firmware's MAVLink 2 ground-station link: each robot is a vehicle (sysid = robot id + 1,
component 1) that QGroundControl or MAVProxy can see, tune and command.

Out: HEARTBEAT (ground rover, generic autopilot, armed flag, mode, system status from the
firmware's real health), SYS_STATUS, ATTITUDE, LOCAL_POSITION_NED, GLOBAL_POSITION_INT (through a
fixed datum, never 0,0), GPS_GLOBAL_ORIGIN, HOME_POSITION, MISSION_CURRENT, the formation error
as NAMED_VALUE_FLOAT "FORM_ERR", each at a rate SET_MESSAGE_INTERVAL can change; AUTOPILOT_VERSION
and any of those on REQUEST_MESSAGE.
In: COMMAND_LONG / COMMAND_INT (every one acknowledged), the PARAM protocol over the controller's
gains (validated against their bounds), SET_POSITION_TARGET_LOCAL_NED in GUIDED, the mission
protocol (firmware.gcs.mission_protocol). With a key, MAVLink 2 signing: everything sent is signed,
anything received unsigned or badly signed is dropped before it is parsed into a command.
Frames: ENU inside, NED on this wire.
"""

from __future__ import annotations

import hashlib
import math
import select
import socket
import struct
import time
from collections.abc import Callable
from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from firmware.gcs.datum import DEFAULT_DATUM, Datum
from firmware.gcs.streams import Streams
from firmware.gcs.telemetry import (
    CAPABILITIES,
    DEFAULT_INTERVALS_S,
    MODE_FORMATION,
    MODE_GUIDED,
    MODE_HOLD,
    MODES,
    Telemetry,
    VehicleState,
)
from firmware.laws.geometry import Pose
from firmware.gcs.mission import MissionProgress, Waypoint
from firmware.gcs.mission_protocol import MissionServer
from firmware.control.params import validate

__all__ = ["CAPABILITIES", "DEFAULT_DATUM", "Datum", "GroundStationLink", "MODES", "MODE_FORMATION", "MODE_GUIDED", "MODE_HOLD",
           "key_from_passphrase"]  # fmt: skip

SIGNING_EPOCH_S = 1_420_070_400  # MAVLink 2 signing timestamps count 10 us from 2015-01-01
M = mavlink  # short name for the many message ids below
_XY_IGNORED = M.POSITION_TARGET_TYPEMASK_X_IGNORE | M.POSITION_TARGET_TYPEMASK_Y_IGNORE

def key_from_passphrase(passphrase: str) -> bytes:
    """The 32-byte signing key, derived as MAVProxy's `signing setup PASSPHRASE` derives it."""
    if not passphrase:
        raise ValueError("an empty signing passphrase is no key")
    return hashlib.sha256(passphrase.encode("ascii")).digest()


def param_id(name: str) -> str:
    """MAVLink param ids are at most 16 characters; the gains' field names fit."""
    pid = name.upper()
    if len(pid) > 16:
        raise ValueError(f"parameter name {name!r} longer than 16 characters")
    return pid


def _ned_to_enu(north: float, east: float) -> tuple[float, float]:
    return east, north


@dataclass
class LinkStats:
    commands: int = 0
    rejected_commands: int = 0  # acknowledged with anything but ACCEPTED
    rejected_params: int = 0
    refused_unsigned: int = 0  # dropped: no or a bad signature on a signed link
    bad_signatures: int = 0
    missions_accepted: int = 0
    items_reached: int = 0


class GroundStationLink(Telemetry):
    def __init__(
        self,
        robot_id: int,
        host: str,
        port: int,
        gains: Any,
        *,
        route: list[Waypoint] | None = None,
        datum: Datum = Datum(*DEFAULT_DATUM),
        tlog: Path | None = None,
        signing_key: bytes | None = None,
    ) -> None:
        """route: the waypoints this robot drives (a planning leader), None for a robot that
        drives no route (followers take their path from the formation)."""
        self.robot_id = robot_id
        self.sysid = robot_id + 1
        # .tlog: each message as sent or received, after an 8-byte big-endian time in
        # microseconds, the format pymavlink's tools (mavlogdump, MAVExplorer) read. Written here
        # because pymavlink's own setup_logfile records nothing on UDP links.
        self._tlog = tlog.open("wb") if tlog is not None else None
        self.dest = (host, port)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1" if host.startswith("127.") else "0.0.0.0", 0))
        self.mav = mavlink.MAVLink(self, srcSystem=self.sysid, srcComponent=M.MAV_COMP_ID_AUTOPILOT1)
        self.mav.robust_parsing = True
        if signing_key is not None:
            if len(signing_key) != 32:
                raise ValueError("a MAVLink 2 signing key is 32 bytes")
            self.mav.signing.secret_key = signing_key
            self.mav.signing.sign_outgoing = True
            self.mav.signing.allow_unsigned_callback = None  # refuse everything unsigned
            self.mav.signing.link_id = 0
        self.gains = gains
        self.datum = datum
        self.vehicle = VehicleState()
        self.stats = LinkStats()
        self.streams = Streams(DEFAULT_INTERVALS_S)
        self.drives_route = route is not None
        self.missions = MissionServer(self.mav, datum, self.drives_route, self._on_mission)
        self.missions.load(route or [])
        self.progress = MissionProgress(self.missions.waypoints)
        self._route_change: list[Waypoint] | None = None
        self._t0: float | None = None
        self._t = 0.0
        self._pose = Pose(0.0, 0.0, 0.0)
        self._twist = (0.0, 0.0)
        self._fault: str | None = None
        self._formation_error: Callable[[], float | None] = lambda: None
        self._senders: dict[int, Callable[[], Any]] = {
            M.MAVLINK_MSG_ID_HEARTBEAT: self._heartbeat,
            M.MAVLINK_MSG_ID_SYS_STATUS: self._sys_status,
            M.MAVLINK_MSG_ID_ATTITUDE: self._attitude,
            M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: self._local_position,
            M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: self._global_position,
            M.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT: self._formation_value,
            M.MAVLINK_MSG_ID_MISSION_CURRENT: self._mission_current,
            M.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED: self._position_target,
            M.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN: self._origin,
            M.MAVLINK_MSG_ID_HOME_POSITION: self._home,
            M.MAVLINK_MSG_ID_AUTOPILOT_VERSION: self._version,
        }

    # pymavlink writes through this
    def write(self, buf: bytes) -> None:
        self.sock.sendto(buf, self.dest)
        self._log(buf)

    def _log(self, buf: bytes) -> None:
        if self._tlog is not None:
            self._tlog.write(struct.pack(">Q", int(time.time() * 1e6)) + buf)

    def _send(self, msg: Any) -> None:
        if msg is None:
            return
        if self.mav.signing.sign_outgoing:
            # Signing timestamps must not fall behind the wall clock, or a station that met us
            # earlier takes every packet for a replay; pymavlink only adds 1 per packet.
            wall = int((time.time() - SIGNING_EPOCH_S) * 1e5)
            self.mav.signing.timestamp = max(self.mav.signing.timestamp, wall)
        self.mav.send(msg)

    # -- what the firmware loop reads --------------------------------------------------------
    def take_route(self) -> list[Waypoint] | None:
        """A new route for the leader's planner since the last call, or None."""
        r, self._route_change = self._route_change, None
        return r

    # -- incoming -----------------------------------------------------------------------------
    def poll(self) -> Any:
        """Handle whatever arrived; returns the (possibly changed) gains."""
        now = time.monotonic()
        while select.select([self.sock], [], [], 0)[0]:
            data, _ = self.sock.recvfrom(4096)
            self._log(data)
            bad = self.mav.signing.badsig_count
            try:
                msgs = self.mav.parse_buffer(data) or []
            except mavlink.MAVError:
                continue
            for m in msgs:
                if m.get_type() == "BAD_DATA":
                    if "signature" in str(getattr(m, "reason", "")):
                        self.stats.refused_unsigned += 1
                    continue
                self._handle(m, now)
            self.stats.bad_signatures += self.mav.signing.badsig_count - bad
        for reply in self.missions.poll(now):
            self._send(reply)
        return self.gains

    def _for_me(self, m: Any) -> bool:
        return getattr(m, "target_system", self.sysid) in (0, self.sysid)

    def _handle(self, m: Any, now: float) -> None:
        if not self._for_me(m):
            return
        kind = m.get_type()
        if kind in ("COMMAND_LONG", "COMMAND_INT"):
            self.stats.commands += 1
            result = self._command(m)
            if result != M.MAV_RESULT_ACCEPTED:
                self.stats.rejected_commands += 1
            self._send(self.mav.command_ack_encode(m.command, result, 0, 0, m.get_srcSystem(), m.get_srcComponent()))
            if result == M.MAV_RESULT_ACCEPTED:
                self._after_command(m)
        elif kind == "PARAM_REQUEST_LIST":
            names = self._names()
            for k, name in enumerate(names):
                self._send_param(name, k, len(names))
        elif kind == "PARAM_REQUEST_READ":
            names = self._names()
            name = names[m.param_index] if 0 <= m.param_index < len(names) else m.param_id.rstrip("\0").lower()
            if name in names:
                self._send_param(name, names.index(name), len(names))
        elif kind == "PARAM_SET":
            self._param_set(m.param_id.rstrip("\0").lower(), float(m.param_value))
        elif kind == "SET_POSITION_TARGET_LOCAL_NED":
            self._position_target_in(m)
        elif kind == "MISSION_SET_CURRENT":
            self._set_current(m.seq)
            self._send(self._mission_current())
        elif kind.startswith("MISSION_"):
            for reply in self.missions.handle(m, now):
                self._send(reply)

    # -- commands -----------------------------------------------------------------------------
    def _command(self, m: Any) -> int:
        c = m.command
        if c == M.MAV_CMD_COMPONENT_ARM_DISARM:
            if m.param1 not in (0.0, 1.0):
                return M.MAV_RESULT_DENIED
            self.vehicle.armed = m.param1 == 1.0
            return M.MAV_RESULT_ACCEPTED
        if c == M.MAV_CMD_DO_SET_MODE:
            mode = int(m.param2) if math.isfinite(m.param2) else -1
            if not int(m.param1 if math.isfinite(m.param1) else 0) & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED or mode not in MODES:
                return M.MAV_RESULT_DENIED
            if mode == MODE_GUIDED and not self.drives_route:
                return M.MAV_RESULT_DENIED  # a follower's path is the formation's, not a goal's
            return M.MAV_RESULT_ACCEPTED
        if c == M.MAV_CMD_MISSION_START:
            first = int(m.param1) if math.isfinite(m.param1) else -1
            ok = self.drives_route and 0 <= first < len(self.missions.items)
            return M.MAV_RESULT_ACCEPTED if ok else M.MAV_RESULT_DENIED
        if c == M.MAV_CMD_DO_SET_MISSION_CURRENT:
            seq = int(m.param1) if math.isfinite(m.param1) else -1
            ok = self.drives_route and 0 <= seq < len(self.missions.items)
            return M.MAV_RESULT_ACCEPTED if ok else M.MAV_RESULT_DENIED
        if c == M.MAV_CMD_DO_REPOSITION:
            if not self.drives_route:
                return M.MAV_RESULT_DENIED
            return M.MAV_RESULT_ACCEPTED if self._reposition_target(m) is not None else M.MAV_RESULT_DENIED
        if c == M.MAV_CMD_SET_MESSAGE_INTERVAL:
            return M.MAV_RESULT_ACCEPTED if self.streams.set_interval(int(m.param1), m.param2) else M.MAV_RESULT_DENIED
        if c == M.MAV_CMD_GET_MESSAGE_INTERVAL:
            return M.MAV_RESULT_ACCEPTED if self.streams.known(int(m.param1)) else M.MAV_RESULT_DENIED
        if c == M.MAV_CMD_REQUEST_MESSAGE:
            return M.MAV_RESULT_ACCEPTED if int(m.param1) in self._senders else M.MAV_RESULT_DENIED
        if c == M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            return M.MAV_RESULT_ACCEPTED
        return M.MAV_RESULT_UNSUPPORTED

    def _after_command(self, m: Any) -> None:
        """The effects of an accepted command, after its ACK (a requested message follows it)."""
        c = m.command
        if c == M.MAV_CMD_DO_SET_MODE:
            self._set_mode(int(m.param2))
        elif c == M.MAV_CMD_MISSION_START:
            self._set_current(int(m.param1))
            self._set_mode(MODE_FORMATION)
        elif c == M.MAV_CMD_DO_SET_MISSION_CURRENT:
            self._set_current(int(m.param1))
        elif c == M.MAV_CMD_DO_REPOSITION:
            self.vehicle.goal = self._reposition_target(m)
            self._set_mode(MODE_GUIDED)
        elif c == M.MAV_CMD_GET_MESSAGE_INTERVAL:
            self._send(self.mav.message_interval_encode(int(m.param1), self.streams.interval_us(int(m.param1))))
        elif c == M.MAV_CMD_REQUEST_MESSAGE:
            self._send(self._senders[int(m.param1)]())
        elif c == M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            self._send(self._version())

    def _reposition_target(self, m: Any) -> tuple[float, float] | None:
        """DO_REPOSITION's lat/lon (QGroundControl's "go to here"), local ENU, or None if invalid."""
        if m.get_type() == "COMMAND_INT":
            lat, lon = m.x / 1e7, m.y / 1e7
        else:
            lat, lon = m.param5, m.param6
        if not (math.isfinite(lat) and math.isfinite(lon) and -90 < lat < 90 and -180 <= lon <= 180):
            return None
        return self.datum.to_local(lat, lon)

    def _set_mode(self, mode: int) -> None:
        if mode == self.vehicle.mode:
            if mode == MODE_GUIDED:
                self._route_change = [Waypoint(*self.vehicle.goal)] if self.vehicle.goal else []
            return
        self.vehicle.mode = mode
        if not self.drives_route:
            return
        if mode == MODE_GUIDED:
            self._route_change = [Waypoint(*self.vehicle.goal)] if self.vehicle.goal else []
        elif mode == MODE_FORMATION:  # back on the mission, from the item it was at
            self.progress.restart(self._pose, min(self.progress.current, len(self.progress.items)))
            self._route_change = list(self.progress.items[self.progress.current :])

    def _set_current(self, seq: int) -> None:
        if not self.drives_route or not 0 <= seq < len(self.progress.items):
            return
        self.progress.restart(self._pose, seq)
        if self.vehicle.mode == MODE_FORMATION:
            self._route_change = list(self.progress.items[seq:])

    def _on_mission(self, waypoints: list[Waypoint]) -> None:
        """A mission uploaded (or cleared): the leader drives it from its first item."""
        self.stats.missions_accepted += bool(waypoints)
        self.progress = MissionProgress(waypoints)
        self.progress.restart(self._pose, 0)
        if self.vehicle.mode == MODE_FORMATION:
            self._route_change = list(waypoints)

    def _position_target_in(self, m: Any) -> None:
        """Honoured in GUIDED only (as ArduPilot does); position targets only; echoed back."""
        if not self.drives_route or self.vehicle.mode != MODE_GUIDED or m.type_mask & _XY_IGNORED:
            return
        if not (math.isfinite(m.x) and math.isfinite(m.y)):
            return
        if m.coordinate_frame == M.MAV_FRAME_LOCAL_NED:
            goal = _ned_to_enu(m.x, m.y)
        elif m.coordinate_frame == M.MAV_FRAME_LOCAL_OFFSET_NED:
            de, dn = _ned_to_enu(m.x, m.y)
            goal = (self._pose.x + de, self._pose.y + dn)
        else:
            return
        self.vehicle.goal = goal
        self._route_change = [Waypoint(*goal)]
        self._send(self._position_target())

    # -- parameters ---------------------------------------------------------------------------
    def _names(self) -> list[str]:
        return [f.name for f in fields(self.gains)]

    def _send_param(self, name: str, index: int, count: int) -> None:
        value = float(getattr(self.gains, name))
        self._send(self.mav.param_value_encode(param_id(name).encode(), value, M.MAV_PARAM_TYPE_REAL32, count, index))

    def _param_set(self, name: str, value: float) -> None:
        names = self._names()
        if name not in names:
            return  # unknown parameter: no PARAM_VALUE, as the protocol says
        candidate = replace(self.gains, **{name: value})
        if not validate(candidate):
            self.gains = candidate
        else:
            self.stats.rejected_params += 1  # the old value is re-sent below: the GCS sees the refusal
        self._send_param(name, names.index(name), len(names))

    # -- outgoing -----------------------------------------------------------------------------
    def telemetry(
        self, t: float, pose: Pose, v: float, omega: float, fault: str | None, formation_error: Callable[[], float | None] | None = None
    ) -> None:
        """Once a tick: mission progress, then whatever stream is due. formation_error is asked
        only when its message is due (it costs a pass over the neighbours)."""
        if self._t0 is None:
            self._t0 = t
            if self.drives_route and not self.progress.started:
                self.progress.restart(pose, 0)
        self._t, self._pose, self._twist = t, pose, (v, omega)
        self._fault, self._formation_error = fault, formation_error or (lambda: None)
        if self.drives_route and self.vehicle.mode == MODE_FORMATION:
            for seq in self.progress.update(pose):
                self.stats.items_reached += 1
                self._send(self.mav.mission_item_reached_encode(seq))
                self._send(self._mission_current())
        for msg_id in self.streams.due(t):
            self._send(self._senders[msg_id]())

    def close(self) -> None:
        self.sock.close()
        if self._tlog is not None:
            self._tlog.close()
