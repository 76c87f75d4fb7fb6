"""The MAVLink mission micro-service on the vehicle side (https://mavlink.io/en/services/mission.html):
upload (MISSION_COUNT -> MISSION_REQUEST_INT per item -> MISSION_ITEM_INT ... -> MISSION_ACK),
download (MISSION_REQUEST_LIST -> MISSION_COUNT, MISSION_REQUEST(_INT) -> MISSION_ITEM(_INT)),
clear and set-current. No socket and no clock: each handler takes the message and ``now`` and
returns the replies; the link sends them.

This rover drives NAV_WAYPOINT items only; an upload with anything else is refused whole with
MAV_MISSION_UNSUPPORTED (a half-understood mission is worse than none). Items are stored as they
came, so a download returns exactly what was uploaded; the waypoints the leader drives are
converted through the datum at the end of the upload. Fences and rally points: none, so their
lists download as empty and their uploads are refused.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from firmware.gcs.datum import Datum
from firmware.gcs.mission import DEFAULT_ACCEPTANCE_M, Waypoint

MAX_ITEMS = 256
ITEM_TIMEOUT_S = 1.5  # re-request an item not received within this
ITEM_RETRIES = 5  # then give up the upload (the old mission stays)

GLOBAL_FRAMES = {
    mavlink.MAV_FRAME_GLOBAL,
    mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
    mavlink.MAV_FRAME_GLOBAL_INT,
    mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
}
LOCAL_NED = mavlink.MAV_FRAME_LOCAL_NED


@dataclass(frozen=True)
class Item:
    """One MISSION_ITEM_INT as uploaded (x, y: degE7 in global frames, metres * 1e4 in local)."""

    frame: int
    command: int
    autocontinue: int
    params: tuple[float, float, float, float]
    x: int
    y: int
    z: float


def item_from_message(m: Any) -> Item:
    """MISSION_ITEM_INT as is; the deprecated float MISSION_ITEM scaled to the int encoding."""
    x, y = m.x, m.y
    if m.get_type() == "MISSION_ITEM":
        scale = 1e7 if m.frame in GLOBAL_FRAMES else 1e4
        if not (math.isfinite(x) and math.isfinite(y)):
            x = y = 2**31  # out of range: refused below as an invalid x / y
        else:
            x, y = int(round(x * scale)), int(round(y * scale))
    return Item(m.frame, m.command, m.autocontinue, (m.param1, m.param2, m.param3, m.param4), x, y, m.z)


def check_item(it: Item) -> int:
    """MAV_MISSION_ACCEPTED, or the MAV_MISSION_RESULT that refuses the upload."""
    if it.command != mavlink.MAV_CMD_NAV_WAYPOINT:
        return mavlink.MAV_MISSION_UNSUPPORTED
    if it.frame not in GLOBAL_FRAMES and it.frame != LOCAL_NED:
        return mavlink.MAV_MISSION_UNSUPPORTED_FRAME
    acceptance = it.params[1]
    if not math.isfinite(acceptance) or acceptance < 0:
        return mavlink.MAV_MISSION_INVALID_PARAM2
    if it.frame in GLOBAL_FRAMES:
        if not -900_000_000 <= it.x <= 900_000_000:
            return mavlink.MAV_MISSION_INVALID_PARAM5_X
        if not -1_800_000_000 <= it.y <= 1_800_000_000:
            return mavlink.MAV_MISSION_INVALID_PARAM6_Y
    return mavlink.MAV_MISSION_ACCEPTED


def to_waypoint(it: Item, datum: Datum) -> Waypoint:
    if it.frame in GLOBAL_FRAMES:
        east, north = datum.to_local(it.x / 1e7, it.y / 1e7)
    else:  # local NED about the datum: x north, y east
        north, east = it.x / 1e4, it.y / 1e4
    return Waypoint(east, north, it.params[1] if it.params[1] > 0 else DEFAULT_ACCEPTANCE_M)


def from_waypoint(wp: Waypoint, datum: Datum) -> Item:
    """The scenario's own waypoints, so a ground station downloads the route the leader drives."""
    lat, lon = datum.to_global(wp.x, wp.y)
    params = (0.0, wp.acceptance_m, 0.0, math.nan)  # yaw NaN: the rover's heading is its own
    return Item(
        mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
        mavlink.MAV_CMD_NAV_WAYPOINT,
        1,
        params,
        round(lat * 1e7),
        round(lon * 1e7),
        0.0,
    )


@dataclass
class _Upload:
    partner: tuple[int, int]  # (sysid, compid) of the ground station uploading
    count: int
    items: list[Item] = field(default_factory=list)
    deadline: float = 0.0
    retries: int = 0


class MissionServer:
    """Holds the mission; ``on_mission(waypoints)`` is called when an upload completes or the
    mission is cleared."""

    def __init__(self, mav: Any, datum: Datum, accepts: bool, on_mission: Callable[[list[Waypoint]], None]) -> None:
        self.mav, self.datum, self.accepts, self.on_mission = mav, datum, accepts, on_mission
        self.items: list[Item] = []
        self._upload: _Upload | None = None
        self.refused = 0  # uploads refused or abandoned

    def load(self, waypoints: list[Waypoint]) -> None:
        self.items = [from_waypoint(w, self.datum) for w in waypoints]

    @property
    def waypoints(self) -> list[Waypoint]:
        return [to_waypoint(it, self.datum) for it in self.items]

    # -- messages ------------------------------------------------------------------------------
    def handle(self, m: Any, now: float) -> list[Any]:
        kind = m.get_type()
        src = (m.get_srcSystem(), m.get_srcComponent())
        mtype = getattr(m, "mission_type", mavlink.MAV_MISSION_TYPE_MISSION)
        if kind == "MISSION_REQUEST_LIST":
            count = len(self.items) if mtype == mavlink.MAV_MISSION_TYPE_MISSION else 0
            return [self.mav.mission_count_encode(src[0], src[1], count, mtype)]
        if kind in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
            if mtype != mavlink.MAV_MISSION_TYPE_MISSION or not 0 <= m.seq < len(self.items):
                return [self.mav.mission_ack_encode(src[0], src[1], mavlink.MAV_MISSION_INVALID_SEQUENCE, mtype)]
            return [self._item_message(src, m.seq, float_form=kind == "MISSION_REQUEST")]
        if kind == "MISSION_COUNT":
            return self._start_upload(src, m.count, mtype, now)
        if kind in ("MISSION_ITEM_INT", "MISSION_ITEM"):
            return self._item(src, m, now)
        if kind == "MISSION_CLEAR_ALL":
            if mtype == mavlink.MAV_MISSION_TYPE_MISSION or mtype == mavlink.MAV_MISSION_TYPE_ALL:
                self.items = []
                self._upload = None
                self.on_mission([])
            return [self.mav.mission_ack_encode(src[0], src[1], mavlink.MAV_MISSION_ACCEPTED, mtype)]
        return []

    def poll(self, now: float) -> list[Any]:
        """Re-request an overdue item; abandon the upload after ITEM_RETRIES."""
        up = self._upload
        if up is None or now < up.deadline:
            return []
        if up.retries >= ITEM_RETRIES:
            self._upload = None
            self.refused += 1
            return [
                self.mav.mission_ack_encode(
                    *up.partner, mavlink.MAV_MISSION_OPERATION_CANCELLED, mavlink.MAV_MISSION_TYPE_MISSION
                )
            ]
        up.retries += 1
        up.deadline = now + ITEM_TIMEOUT_S
        return [self.mav.mission_request_int_encode(*up.partner, len(up.items), mavlink.MAV_MISSION_TYPE_MISSION)]

    # -- upload --------------------------------------------------------------------------------
    def _start_upload(self, src: tuple[int, int], count: int, mtype: int, now: float) -> list[Any]:
        def ack(result: int) -> list[Any]:
            self.refused += result != mavlink.MAV_MISSION_ACCEPTED
            return [self.mav.mission_ack_encode(src[0], src[1], result, mtype)]

        if mtype != mavlink.MAV_MISSION_TYPE_MISSION or not self.accepts:
            return ack(mavlink.MAV_MISSION_UNSUPPORTED)
        if self._upload is not None and self._upload.partner != src:
            return ack(mavlink.MAV_MISSION_DENIED)  # another station is mid-upload
        if count > MAX_ITEMS:
            return ack(mavlink.MAV_MISSION_NO_SPACE)
        if count == 0:
            self._upload = None
            self.items = []
            self.on_mission([])
            return ack(mavlink.MAV_MISSION_ACCEPTED)
        self._upload = _Upload(src, count, deadline=now + ITEM_TIMEOUT_S)
        return [self.mav.mission_request_int_encode(src[0], src[1], 0, mtype)]

    def _item(self, src: tuple[int, int], m: Any, now: float) -> list[Any]:
        up = self._upload
        mtype = mavlink.MAV_MISSION_TYPE_MISSION
        if up is None or up.partner != src:
            return []  # not in an upload with this station: the protocol says ignore
        if m.seq != len(up.items):  # a duplicate or one out of order: ask again for the one we need
            return [self.mav.mission_request_int_encode(src[0], src[1], len(up.items), mtype)]
        it = item_from_message(m)
        result = check_item(it)
        if result != mavlink.MAV_MISSION_ACCEPTED:
            self._upload = None
            self.refused += 1
            return [self.mav.mission_ack_encode(src[0], src[1], result, mtype)]
        up.items.append(it)
        up.retries = 0
        up.deadline = now + ITEM_TIMEOUT_S
        if len(up.items) < up.count:
            return [self.mav.mission_request_int_encode(src[0], src[1], len(up.items), mtype)]
        self._upload = None
        self.items = up.items
        self.on_mission(self.waypoints)
        return [self.mav.mission_ack_encode(src[0], src[1], mavlink.MAV_MISSION_ACCEPTED, mtype)]

    def _item_message(self, dst: tuple[int, int], seq: int, float_form: bool) -> Any:
        it = self.items[seq]
        p1, p2, p3, p4 = it.params
        mtype = mavlink.MAV_MISSION_TYPE_MISSION
        if float_form:
            scale = 1e7 if it.frame in GLOBAL_FRAMES else 1e4
            return self.mav.mission_item_encode(
                dst[0],
                dst[1],
                seq,
                it.frame,
                it.command,
                0,
                it.autocontinue,
                p1,
                p2,
                p3,
                p4,
                it.x / scale,
                it.y / scale,
                it.z,
                mtype,
            )
        return self.mav.mission_item_int_encode(
            dst[0], dst[1], seq, it.frame, it.command, 0, it.autocontinue, p1, p2, p3, p4, it.x, it.y, it.z, mtype
        )
