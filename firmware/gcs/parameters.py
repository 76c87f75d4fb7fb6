"""The vehicle side of the MAVLink parameter protocol over a law's gains
(https://mavlink.io/en/services/parameter.html): PARAM_REQUEST_LIST, PARAM_REQUEST_READ,
PARAM_SET. No I/O: each call returns the replies to send. A PARAM_SET outside the gain's declared
bounds (firmware.control.params) is refused by re-sending the value held, as the protocol says."""

from __future__ import annotations

from dataclasses import fields, replace
from typing import Any

from pymavlink.dialects.v20 import common as M

from firmware.control.params import validate


def param_id(name: str) -> str:
    """MAVLink param ids are at most 16 characters; the gains' field names fit."""
    pid = name.upper()
    if len(pid) > 16:
        raise ValueError(f"parameter name {name!r} longer than 16 characters")
    return pid


class ParamServer:
    def __init__(self, mav: Any, gains: Any) -> None:
        self.mav = mav
        self.gains = gains  # a frozen gains dataclass; replaced whole on an accepted PARAM_SET
        self.names = [f.name for f in fields(gains)]
        self.rejected = 0

    def _value(self, name: str) -> Any:
        value = float(getattr(self.gains, name))
        return self.mav.param_value_encode(
            param_id(name).encode(), value, M.MAV_PARAM_TYPE_REAL32, len(self.names), self.names.index(name)
        )

    def request_list(self, m: Any) -> list[Any]:
        return [self._value(n) for n in self.names]

    def request_read(self, m: Any) -> list[Any]:
        n = self.names
        name = n[m.param_index] if 0 <= m.param_index < len(n) else m.param_id.rstrip("\0").lower()
        return [self._value(name)] if name in n else []

    def set(self, m: Any) -> list[Any]:
        name, value = m.param_id.rstrip("\0").lower(), float(m.param_value)
        if name not in self.names:
            return []  # unknown parameter: no PARAM_VALUE, as the protocol says
        candidate = replace(self.gains, **{name: value})
        if validate(candidate):
            self.rejected += 1  # the old value goes back: the station sees the refusal
        else:
            self.gains = candidate
        return [self._value(name)]
