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

import math
import os
import select
import socket
import struct
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, BinaryIO

from pymavlink.dialects.v20 import common as mavlink

from firmware.gcs import commands, signing
from firmware.gcs.datum import DEFAULT_DATUM, Datum
from firmware.gcs.mission import MissionProgress, Waypoint
from firmware.gcs.mission_protocol import MissionServer
from firmware.gcs.modes import MODE_FORMATION, MODE_GUIDED
from firmware.gcs.parameters import ParamServer
from firmware.gcs.signing import key_from_passphrase
from firmware.gcs.streams import Streams
from firmware.gcs.telemetry import CAPABILITIES, DEFAULT_INTERVALS_S, STREAMS, Snapshot, VehicleState
from firmware.laws.geometry import Pose
from firmware.wire.mavlink_datagram import parse_datagram

__all__ = ["CAPABILITIES", "GroundStationLink", "key_from_passphrase"]

_DEFAULT_DATUM = Datum(*DEFAULT_DATUM)
POLL_MAX = 32  # datagrams handled per tick at most; a ground station sends a few a second
M = mavlink  # short name for the many message ids below
_XY_IGNORED = M.POSITION_TARGET_TYPEMASK_X_IGNORE | M.POSITION_TARGET_TYPEMASK_Y_IGNORE


def _write_all(f: BinaryIO, data: bytes | bytearray) -> None:
    """All of ``data`` to an unbuffered file (write(2) may take part of it)."""
    view, fd = memoryview(data), f.fileno()
    while view:
        view = view[os.write(fd, view) :]


def _ned_to_enu(north: float, east: float) -> tuple[float, float]:
    return east, north


TLOG_PENDING_MAX = 1 << 16  # bytes of tlog records held between two writes at most


@dataclass
class LinkStats:
    commands: int = 0
    rejected_commands: int = 0  # acknowledged with anything but ACCEPTED
    rejected_params: int = 0
    refused_unsigned: int = 0  # dropped: not signed, on a signed link
    bad_signatures: int = 0  # dropped: signed, but not with this robot's key
    replayed: int = 0  # dropped: correctly signed but not newer than its stream's last (a replay)
    stale_stream: int = 0  # dropped: a new signed stream more than a minute behind the clock
    setup_signing_refused: int = 0  # SETUP_SIGNING is never taken over this link (docs/security.md)
    missions_accepted: int = 0
    items_reached: int = 0


class GroundStationLink:
    def __init__(
        self,
        robot_id: int,
        host: str,
        port: int,
        gains: Any,
        *,
        route: list[Waypoint] | None = None,
        datum: Datum = _DEFAULT_DATUM,
        tlog: Path | None = None,
        signing_key: bytes | None = None,
        tlog_epoch_s: float | None = None,
    ) -> None:
        """route: the waypoints this robot drives (a planning leader), None for a robot that
        drives no route (followers take their path from the formation)."""
        self.robot_id = robot_id
        self.sysid = signing.sysid_of(robot_id)
        # .tlog: each message as sent or received, after an 8-byte big-endian time in
        # microseconds, the format pymavlink's tools (mavlogdump, MAVExplorer) read. Written here
        # because pymavlink's own setup_logfile records nothing on UDP links.
        # Whole records only, gathered and handed once a second by the loop's checkpoint to a
        # sink (tlog_to: the statistics writer's thread, firmware.runtime.stats_file): a SIGKILL
        # loses at most that second and never leaves half a record, and the loop never waits on
        # a file. Without a sink (no statistics file) the link writes them itself.
        self._tlog = tlog.open("wb", buffering=0) if tlog is not None else None
        self._tlog_pending = bytearray()
        self._tlog_sink: Callable[[BinaryIO, bytes], None] | None = None
        # None: wall-clock stamps (a real robot, realtime); else epoch + control time (lockstep,
        # where the control time is the run's time and the wall's is meaningless).
        self._tlog_epoch_s = tlog_epoch_s
        self.dest = (host, port)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1" if host.startswith("127.") else "0.0.0.0", 0))
        # Asked every tick whether anything came, and a ground station sends a few datagrams a
        # second: a poll says "nothing" in a third of the time an empty read takes to raise.
        self._readable = select.poll()
        self._readable.register(self.sock, select.POLLIN)
        self.mav: mavlink.MAVLink = mavlink.MAVLink(self, srcSystem=self.sysid, srcComponent=M.MAV_COMP_ID_AUTOPILOT1)
        self.mav.robust_parsing = True
        self._signatures = signing.enable(self.mav, signing_key) if signing_key is not None else None
        self._sig_refused = 0  # every signature refusal, unsigned ones included
        self.params = ParamServer(self.mav, gains)
        self.datum = datum
        self.vehicle = VehicleState()
        self.stats = LinkStats()
        self.streams: Streams = Streams(DEFAULT_INTERVALS_S)
        self.drives_route: bool = route is not None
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

    # pymavlink writes through this
    def write(self, buf: bytes) -> None:
        self.sock.sendto(buf, self.dest)
        self._log(buf)

    def _log(self, buf: bytes) -> None:
        if self._tlog is not None:
            now = time.time() if self._tlog_epoch_s is None else self._tlog_epoch_s + self._t
            self._tlog_pending += struct.pack(">Q", round(now * 1e6)) + buf
            # Lockstep (control-time stamps) writes through: the recording cuts its batches by
            # sim time, and a record held for a second of wall time would land in a later one.
            if self._tlog_epoch_s is not None or len(self._tlog_pending) > TLOG_PENDING_MAX:
                self.flush_tlog()

    def send(self, msg: Any) -> None:
        if msg is None:
            return
        if self.mav.signing.sign_outgoing:
            signing.keep_timestamp_current(self.mav)
        self.mav.send(msg)

    # -- what the firmware loop reads --------------------------------------------------------
    @property
    def held(self) -> bool:
        """Disarmed or in HOLD: the wheels get zero and the law does not run."""
        return self.vehicle.held

    def take_route(self) -> list[Waypoint] | None:
        """A new route for the leader's planner since the last call, or None."""
        r, self._route_change = self._route_change, None
        return r

    # -- incoming -----------------------------------------------------------------------------
    def poll(self) -> Any:
        """Handle whatever arrived; returns the (possibly changed) gains."""
        now = time.monotonic()
        if self._readable.poll(0):  # most ticks nothing came: no read to fail
            for _ in range(POLL_MAX):  # a flood waits in the socket (the kernel bounds it), not in the tick
                try:
                    data, _ = self.sock.recvfrom(4096, socket.MSG_DONTWAIT)
                except BlockingIOError:
                    break
                self._log(data)
                self.feed(data, now)
        for reply in self.missions.poll(now):
            self.send(reply)
        return self.gains

    def feed(self, data: bytes, now: float) -> None:
        """One datagram as received (the fuzz tests feed this directly)."""
        for m in parse_datagram(self.mav, data, (mavlink.MAVError,)):
            if m.get_type() == "BAD_DATA":
                self._sig_refused += "signature" in str(getattr(m, "reason", ""))
                continue
            self._handle(m, now)
        if self._signatures is not None:
            c = self._signatures
            self.stats.bad_signatures, self.stats.replayed, self.stats.stale_stream = c.bad_signature, c.replayed, c.stale_stream
            self.stats.refused_unsigned = self._sig_refused - c.total()

    def _for_me(self, m: Any) -> bool:
        return getattr(m, "target_system", self.sysid) in (0, self.sysid)

    def _handle(self, m: Any, now: float) -> None:
        if not self._for_me(m):
            return
        kind = m.get_type()
        handler = self._HANDLERS.get(kind)
        if handler is not None:
            handler(self, m)
        elif kind.startswith("MISSION_"):
            for reply in self.missions.handle(m, now):
                self.send(reply)

    def _command(self, m: Any) -> None:
        self.stats.commands += 1
        result = commands.result_of(self, m)
        if result != M.MAV_RESULT_ACCEPTED:
            self.stats.rejected_commands += 1
        self.send(self.mav.command_ack_encode(m.command, result, 0, 0, m.get_srcSystem(), m.get_srcComponent()))
        if result == M.MAV_RESULT_ACCEPTED:
            commands.apply(self, m)

    def _mission_set_current(self, m: Any) -> None:
        self.set_current(m.seq)
        self.send_now(M.MAVLINK_MSG_ID_MISSION_CURRENT)

    # -- what commands change -------------------------------------------------------------------
    def can_send(self, msg_id: int) -> bool:
        return msg_id in STREAMS

    def send_now(self, msg_id: int) -> None:
        """One message, now (REQUEST_MESSAGE, an echo, a change of state)."""
        self.send(STREAMS[msg_id][0](self.mav, self.snapshot()))

    def set_mode(self, mode: int) -> None:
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

    def set_current(self, seq: int) -> None:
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
        self.send_now(M.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED)

    # -- parameters ---------------------------------------------------------------------------
    @property
    def gains(self) -> Any:
        return self.params.gains

    def _param(self, m: Any) -> None:
        handle = {"PARAM_REQUEST_LIST": self.params.request_list, "PARAM_REQUEST_READ": self.params.request_read}
        for reply in handle.get(m.get_type(), self.params.set)(m):
            self.send(reply)
        self.stats.rejected_params = self.params.rejected

    # Incoming messages by type; the mission protocol's MISSION_* go to the mission server.
    def _setup_signing(self, m: Any) -> None:
        """The signing guide lets a vehicle take a new key by SETUP_SIGNING only over a link that
        is secure in itself (a USB cable). This one is UDP over a network, where whoever can
        send can also listen: a key sent in clear would be everyone's, and with no key yet set
        anyone could set one and lock the owner out. So it is refused, always; keys come from
        the robot's key file (`fleet keys`, docs/security.md)."""
        self.stats.setup_signing_refused += 1
        self.send(self.mav.statustext_encode(M.MAV_SEVERITY_WARNING, b"SETUP_SIGNING refused: key comes from key file"))

    _HANDLERS: dict[str, Callable[[GroundStationLink, Any], None]] = {
        "SETUP_SIGNING": _setup_signing,
        "COMMAND_LONG": _command,
        "COMMAND_INT": _command,
        "PARAM_REQUEST_LIST": _param,
        "PARAM_REQUEST_READ": _param,
        "PARAM_SET": _param,
        "SET_POSITION_TARGET_LOCAL_NED": _position_target_in,
        "MISSION_SET_CURRENT": _mission_set_current,
    }

    # -- outgoing -----------------------------------------------------------------------------
    def snapshot(self) -> Snapshot:
        boot_ms = int((self._t - (self._t0 or 0.0)) * 1000) & 0xFFFFFFFF
        return Snapshot(
            self.sysid, boot_ms, self._pose, self._twist, self._fault, self.vehicle, self.progress,
            self.drives_route, self.datum, self._formation_error,
        )  # fmt: skip

    def telemetry(
        self,
        t: float,
        pose: Pose,
        v: float,
        omega: float,
        fault: str | None,
        formation_error: Callable[[], float | None] | None = None,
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
                self.send(self.mav.mission_item_reached_encode(seq))
                self.send_now(M.MAVLINK_MSG_ID_MISSION_CURRENT)
        due = self.streams.due(t)
        if due:
            snap = self.snapshot()
            for msg_id in due:
                self.send(STREAMS[msg_id][0](self.mav, snap))

    def tlog_to(self, sink: Callable[[BinaryIO, bytes], None] | None) -> None:
        """Hand the tlog's records to ``sink(file, data)`` from now on (a writer that is not the
        loop, which must keep them in order); None: write them here again."""
        self._tlog_sink = sink

    def flush_tlog(self) -> None:
        if self._tlog is None or not self._tlog_pending:
            return
        # Lockstep stamps write through (see _log); realtime ones go to the sink if there is one.
        if self._tlog_sink is not None and self._tlog_epoch_s is None:
            self._tlog_sink(self._tlog, bytes(self._tlog_pending))
        else:
            _write_all(self._tlog, self._tlog_pending)
        self._tlog_pending.clear()

    def close(self) -> None:
        self.sock.close()
        self._tlog_sink = None  # the sink's writer is closed before the links are
        if self._tlog is not None:
            self.flush_tlog()
            self._tlog.close()
