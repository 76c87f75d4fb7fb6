"""The vehicle's MAVLink commands as one table (COMMAND_LONG and COMMAND_INT alike): for each
MAV_CMD, ``check`` says whether it is accepted (the COMMAND_ACK result, and nothing changes), and
``apply`` carries it out after the ACK has gone (so a requested message follows its ACK). A
command not in the table is acknowledged MAV_RESULT_UNSUPPORTED; one with bad parameters DENIED.
Dispatch by table, as canopen's p402 does its transitions: a check cannot drift from its action."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from pymavlink.dialects.v20 import common as M

from firmware.gcs.modes import MODE_FORMATION, MODE_GUIDED, MODES

if TYPE_CHECKING:
    from firmware.gcs.link import GroundStationLink

ACCEPTED, DENIED, UNSUPPORTED = M.MAV_RESULT_ACCEPTED, M.MAV_RESULT_DENIED, M.MAV_RESULT_UNSUPPORTED


@dataclass(frozen=True)
class CommandSpec:
    check: Callable[[GroundStationLink, Any], bool]  # True: ACCEPTED, False: DENIED
    apply: Callable[[GroundStationLink, Any], None] = lambda link, m: None


def _int(x: float, default: int = -1) -> int:
    return int(x) if math.isfinite(x) else default


def _reposition_target(link: GroundStationLink, m: Any) -> tuple[float, float] | None:
    """DO_REPOSITION's lat/lon (QGroundControl's "go to here"), local ENU, or None if invalid."""
    lat, lon = (m.x / 1e7, m.y / 1e7) if m.get_type() == "COMMAND_INT" else (m.param5, m.param6)
    if not (math.isfinite(lat) and math.isfinite(lon) and -90 < lat < 90 and -180 <= lon <= 180):
        return None
    return link.datum.to_local(lat, lon)


def _arm_check(link: GroundStationLink, m: Any) -> bool:
    return m.param1 in (0.0, 1.0)


def _arm(link: GroundStationLink, m: Any) -> None:
    link.vehicle.armed = m.param1 == 1.0


def _mode_check(link: GroundStationLink, m: Any) -> bool:
    if not _int(m.param1, 0) & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED or _int(m.param2) not in MODES:
        return False
    return _int(m.param2) != MODE_GUIDED or link.drives_route  # a follower's path is the formation's


def _mission_item_check(link: GroundStationLink, m: Any) -> bool:
    return link.drives_route and 0 <= _int(m.param1) < len(link.missions.items)


def _mission_start(link: GroundStationLink, m: Any) -> None:
    link.set_current(int(m.param1))
    link.set_mode(MODE_FORMATION)


def _reposition(link: GroundStationLink, m: Any) -> None:
    link.vehicle.goal = _reposition_target(link, m)
    link.set_mode(MODE_GUIDED)


COMMANDS: dict[int, CommandSpec] = {
    M.MAV_CMD_COMPONENT_ARM_DISARM: CommandSpec(_arm_check, _arm),
    M.MAV_CMD_DO_SET_MODE: CommandSpec(_mode_check, lambda link, m: link.set_mode(int(m.param2))),
    M.MAV_CMD_MISSION_START: CommandSpec(_mission_item_check, _mission_start),
    M.MAV_CMD_DO_SET_MISSION_CURRENT: CommandSpec(_mission_item_check, lambda link, m: link.set_current(int(m.param1))),
    M.MAV_CMD_DO_REPOSITION: CommandSpec(
        lambda link, m: link.drives_route and _reposition_target(link, m) is not None, _reposition
    ),
    M.MAV_CMD_SET_MESSAGE_INTERVAL: CommandSpec(lambda link, m: link.streams.set_interval(_int(m.param1), m.param2)),
    M.MAV_CMD_GET_MESSAGE_INTERVAL: CommandSpec(
        lambda link, m: link.streams.known(_int(m.param1)),
        lambda link, m: link.send(link.mav.message_interval_encode(int(m.param1), link.streams.interval_us(int(m.param1)))),
    ),
    M.MAV_CMD_REQUEST_MESSAGE: CommandSpec(
        lambda link, m: link.can_send(_int(m.param1)), lambda link, m: link.send_now(int(m.param1))
    ),
    M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: CommandSpec(
        lambda link, m: True, lambda link, m: link.send_now(M.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    ),
}


def result_of(link: GroundStationLink, m: Any) -> int:
    spec = COMMANDS.get(m.command)
    if spec is None:
        return UNSUPPORTED
    return ACCEPTED if spec.check(link, m) else DENIED


def apply(link: GroundStationLink, m: Any) -> None:
    COMMANDS[m.command].apply(link, m)
