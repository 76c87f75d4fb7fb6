"""A small ground station on pymavlink: what `fleet gcs` is built on, and what the tests drive a
running fleet with. It listens where the fleet's vehicles send (udpin:127.0.0.1:14550 by default,
like QGroundControl), tells them apart by sysid, and speaks the standard protocols: COMMAND_LONG
with COMMAND_ACK, PARAM, the mission upload/download, SET_POSITION_TARGET_LOCAL_NED."""

from __future__ import annotations

import math
import os
import select
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

from pymavlink import mavutil
from pymavlink.dialects.v20 import common as M

from firmware.gcs import signing
from firmware.gcs.datum import Datum
from firmware.gcs.modes import MODE_NUMBERS, MODES
from firmware.runtime.config import GCS_PORT

GCS_SYSID, GCS_COMPID = 255, M.MAV_COMP_ID_MISSIONPLANNER
MODE_NAMES = MODES  # this firmware's custom modes, by number
RESULT_NAMES = {k: v.name for k, v in M.enums["MAV_RESULT"].items()}


class GcsError(RuntimeError):
    pass


@dataclass
class Vehicle:
    sysid: int
    last_heard: float = 0.0
    armed: bool = False
    mode: int = -1
    status: int = 0
    lat: float | None = None
    lon: float | None = None
    north: float | None = None
    east: float | None = None
    speed: float = 0.0
    formation_error: float | None = None
    mission_seq: int | None = None
    mission_total: int | None = None
    reached: list[int] = field(default_factory=list)

    @property
    def robot_id(self) -> int:
        return self.sysid - 1

    @property
    def mode_name(self) -> str:
        return MODE_NAMES.get(self.mode, f"custom {self.mode}")

    @property
    def health(self) -> str:
        return M.enums["MAV_STATE"][self.status].name.removeprefix("MAV_STATE_") if self.status in M.enums["MAV_STATE"] else "?"


class GroundStation:
    def __init__(
        self, connect: str = f"udpin:127.0.0.1:{GCS_PORT}", signing_key: bytes | None = None, fleet_secret: str | None = None
    ) -> None:
        """signing_key: one key for every vehicle (MAVProxy's way); fleet_secret: each vehicle's
        own key, derived from it (firmware.gcs.signing.robot_passphrase)."""
        if os.environ.get("MAVLINK20") != "1":
            # mavutil starts in MAVLink 1 unless told, and on meeting a MAVLink 2 packet swaps
            # in a fresh parser without the signing key: start in MAVLink 2 (pymavlink's own
            # switch does this same thing to the environment).
            os.environ["MAVLINK20"] = "1"
            mavutil.set_dialect("common")
        self.conn = mavutil.mavlink_connection(connect, source_system=GCS_SYSID, source_component=GCS_COMPID)
        self.signatures = signing.SignatureCounts()
        self._key_of: Callable[[int], bytes | None] | None = None
        if fleet_secret is not None:
            self._key_of = signing.fleet_keys(fleet_secret)
        elif signing_key is not None:
            self._key_of = lambda _sysid: signing_key
        if self._key_of is not None:
            self.conn.setup_signing(self._key_of(1), sign_outgoing=True)
            signing.install_verifier(self.conn.mav, self._key_of, self.signatures)
        self.vehicles: dict[int, Vehicle] = {}
        self.messages: list[Any] = []  # everything heard, in order (tests look back through it)
        self._lock = threading.Lock()

    def close(self) -> None:
        self.conn.close()

    # -- receiving ----------------------------------------------------------------------------
    def pump(self, timeout: float) -> None:
        """Read whatever arrives within timeout [s]."""
        end = time.monotonic() + timeout
        while True:
            left = end - time.monotonic()
            if left <= 0 or not select.select([self.conn.fd], [], [], left)[0]:
                return
            while (m := self.conn.recv_msg()) is not None:
                if m.get_type() != "BAD_DATA":
                    self._note(m)

    def _note(self, m: Any) -> None:
        with self._lock:
            self.messages.append(m)
            sysid = m.get_srcSystem()
            kind = m.get_type()
            if kind == "HEARTBEAT" and m.type == M.MAV_TYPE_GCS:
                return  # another ground station
            v = self.vehicles.get(sysid)
            if v is None:
                if kind != "HEARTBEAT":
                    return  # a vehicle is known from its heartbeat
                v = self.vehicles[sysid] = Vehicle(sysid)
            v.last_heard = time.monotonic()
            if kind == "HEARTBEAT":
                v.armed = bool(m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
                v.mode, v.status = m.custom_mode, m.system_status
            elif kind == "GLOBAL_POSITION_INT":
                v.lat, v.lon = m.lat / 1e7, m.lon / 1e7
            elif kind == "LOCAL_POSITION_NED":
                v.north, v.east, v.speed = m.x, m.y, math.hypot(m.vx, m.vy)
            elif kind == "NAMED_VALUE_FLOAT" and m.name == "FORM_ERR":
                v.formation_error = m.value
            elif kind == "MISSION_CURRENT":
                v.mission_seq, v.mission_total = m.seq, m.total
            elif kind == "MISSION_ITEM_REACHED":
                v.reached.append(m.seq)

    def wait(self, pred: Callable[[Any], bool], timeout: float = 10.0, since: int | None = None) -> Any:
        """The first message (after index since, default: from now) satisfying pred."""
        start = len(self.messages) if since is None else since
        end = time.monotonic() + timeout
        while True:
            for k in range(start, len(self.messages)):
                if pred(self.messages[k]):
                    return self.messages[k]
            start = len(self.messages)
            left = end - time.monotonic()
            if left <= 0:
                raise GcsError("timed out waiting for the vehicle")
            self.pump(min(0.1, left))

    def wait_vehicles(self, sysids: Sequence[int], timeout: float = 10.0) -> None:
        end = time.monotonic() + timeout
        while not set(sysids) <= set(self.vehicles):
            if time.monotonic() > end:
                missing = sorted(set(sysids) - set(self.vehicles))
                raise GcsError(f"vehicles {missing} not heard within {timeout} s")
            self.pump(0.1)

    def of(self, sysid: int, kind: str) -> Callable[[Any], bool]:
        return lambda m: m.get_srcSystem() == sysid and m.get_type() == kind

    def _item(self, sysid: int, seq: int) -> Callable[[Any], bool]:
        is_item = self.of(sysid, "MISSION_ITEM_INT")
        return lambda m: is_item(m) and m.seq == seq

    # -- sending ------------------------------------------------------------------------------
    def send(self, msg: Any) -> None:
        if self._key_of is not None:  # signed with the key of the vehicle it is for
            target = getattr(msg, "target_system", 0)
            if target == 0:
                raise ValueError("a signed fleet has a key per vehicle: send to each vehicle, not to all (target 0)")
            self.conn.mav.signing.secret_key = self._key_of(target)
        self.conn.mav.send(msg)

    def command(self, sysid: int, command: int, *params: float, timeout: float = 3.0) -> int:
        """COMMAND_LONG, retried as the protocol has it (confirmation counts up); the ACK's result."""
        p = [float(x) for x in params] + [0.0] * (7 - len(params))
        for confirmation in range(3):
            mark = len(self.messages)
            self.send(self.conn.mav.command_long_encode(sysid, 1, command, confirmation, *p))
            try:
                ack = self.wait(lambda m: self.of(sysid, "COMMAND_ACK")(m) and m.command == command, timeout, since=mark)
            except GcsError:
                continue
            return int(ack.result)
        raise GcsError(f"vehicle {sysid} did not acknowledge command {command}")

    def arm(self, sysid: int, armed: bool = True) -> int:
        return self.command(sysid, M.MAV_CMD_COMPONENT_ARM_DISARM, 1.0 if armed else 0.0)

    def set_mode(self, sysid: int, mode: str | int) -> int:
        number = MODE_NUMBERS[mode.lower()] if isinstance(mode, str) else mode
        return self.command(sysid, M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, number)

    def goal(self, sysid: int, east: float, north: float) -> Any:
        """GUIDED, then the position target; the vehicle's echo (POSITION_TARGET_LOCAL_NED)."""
        result = self.set_mode(sysid, "guided")
        if result != M.MAV_RESULT_ACCEPTED:
            raise GcsError(f"vehicle {sysid} refused GUIDED ({RESULT_NAMES.get(result, result)})")
        ignore = 0b0000_1101_1111_1000  # position only
        for _ in range(3):
            mark = len(self.messages)
            self.send(
                self.conn.mav.set_position_target_local_ned_encode(
                    0, sysid, 1, M.MAV_FRAME_LOCAL_NED, ignore, north, east, 0, 0, 0, 0, 0, 0, 0, 0, 0
                )
            )
            try:
                return self.wait(
                    lambda m: self.of(sysid, "POSITION_TARGET_LOCAL_NED")(m) and abs(m.x - north) < 1e-3, 2.0, since=mark
                )
            except GcsError:
                continue
        raise GcsError(f"vehicle {sysid} did not take the goal")

    def params(self, sysid: int, timeout: float = 3.0) -> dict[str, float]:
        mark = len(self.messages)
        self.send(self.conn.mav.param_request_list_encode(sysid, 1))
        first = self.wait(self.of(sysid, "PARAM_VALUE"), timeout, since=mark)
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            got = {m.param_id: m.param_value for m in self.messages[mark:] if self.of(sysid, "PARAM_VALUE")(m)}
            if len(got) >= first.param_count:
                return got
            self.pump(0.05)
        raise GcsError(f"vehicle {sysid}: only part of the parameter list came")

    def set_param(self, sysid: int, name: str, value: float, timeout: float = 3.0) -> float:
        """PARAM_SET; the value the vehicle now holds (the old one if it refused)."""
        mark = len(self.messages)
        self.send(self.conn.mav.param_set_encode(sysid, 1, name.encode(), value, M.MAV_PARAM_TYPE_REAL32))
        return float(
            self.wait(lambda m: self.of(sysid, "PARAM_VALUE")(m) and m.param_id == name, timeout, since=mark).param_value
        )

    # -- missions -----------------------------------------------------------------------------
    def upload_mission(self, sysid: int, items: Sequence[Any], timeout: float = 3.0) -> int:
        """MISSION_COUNT, then each MISSION_ITEM_INT the vehicle asks for; the MISSION_ACK type."""
        mark = len(self.messages)
        self.send(self.conn.mav.mission_count_encode(sysid, 1, len(items), M.MAV_MISSION_TYPE_MISSION))
        while True:
            m = self.wait(
                lambda m: (
                    m.get_srcSystem() == sysid and m.get_type() in ("MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK")
                ),
                timeout,
                since=mark,
            )
            mark = self.messages.index(m) + 1
            if m.get_type() == "MISSION_ACK":
                return int(m.type)
            self.send(items[m.seq])

    def download_mission(self, sysid: int, timeout: float = 3.0) -> list[Any]:
        mark = len(self.messages)
        self.send(self.conn.mav.mission_request_list_encode(sysid, 1, M.MAV_MISSION_TYPE_MISSION))
        count = self.wait(self.of(sysid, "MISSION_COUNT"), timeout, since=mark).count
        items = []
        for seq in range(count):
            mark = len(self.messages)
            self.send(self.conn.mav.mission_request_int_encode(sysid, 1, seq, M.MAV_MISSION_TYPE_MISSION))
            items.append(self.wait(self._item(sysid, seq), timeout, since=mark))
        self.send(self.conn.mav.mission_ack_encode(sysid, 1, M.MAV_MISSION_ACCEPTED, M.MAV_MISSION_TYPE_MISSION))
        return items

    def waypoint_item(self, sysid: int, seq: int, datum: Datum, east: float, north: float, acceptance_m: float = 0.0) -> Any:
        """A NAV_WAYPOINT at a local point, sent as latitude/longitude like QGroundControl does."""
        lat, lon = datum.to_global(east, north)
        return self.conn.mav.mission_item_int_encode(
            sysid, 1, seq, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, M.MAV_CMD_NAV_WAYPOINT, 0, 1,
            0, acceptance_m, 0, math.nan, round(lat * 1e7), round(lon * 1e7), 0, M.MAV_MISSION_TYPE_MISSION,
        )  # fmt: skip
