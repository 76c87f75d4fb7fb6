"""The recording's own schemas (its JSON channels', each named) and the small Foxglove values every
message is built from: a timestamp, a yaw, the world's origin."""

from __future__ import annotations

import json
import math
from typing import Any

import foxglove
from foxglove import Channel, Context
from foxglove.messages import LogLevel, Pose, Quaternion, Timestamp, Vector3


def json_channel(topic: str, name: str, schema: dict[str, Any], ctx: Context) -> Channel:
    """A JSON channel with a named schema (the SDK would name a bare dict schema-<hash>)."""
    sch = foxglove.Schema(name=name, encoding="jsonschema", data=json.dumps(schema, sort_keys=True).encode())
    return Channel(topic, message_encoding="json", schema=sch, context=ctx)


FORMATION_SCHEMA = {
    "type": "object",
    "properties": {
        "max_m": {"type": "number"},
        "rms_m": {"type": "number"},
        "deviation_m": {"type": "object", "additionalProperties": {"type": "number"}},
    },
}


CAN_SCHEMA = {
    "type": "object",
    "properties": {"id": {"type": "integer"}, "data": {"type": "string"}, "service": {"type": "string"}},
}


MAVLINK_SCHEMA = {"type": "object", "properties": {"direction": {"type": "string"}, "msg": {"type": "string"}}}


LOG_LEVEL = {"info": LogLevel.Info, "warning": LogLevel.Warning, "error": LogLevel.Error}


def stamp(ns: int) -> Timestamp:
    return Timestamp(ns // 10**9, ns % 10**9)


def yaw(h: float) -> Quaternion:  # about z: the fleet's world is flat
    return Quaternion(x=0.0, y=0.0, z=math.sin(h / 2), w=math.cos(h / 2))


UP = yaw(0.0)


ORIGIN = Pose(position=Vector3(x=0.0, y=0.0, z=0.0), orientation=UP)
