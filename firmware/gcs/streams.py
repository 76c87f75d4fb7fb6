"""Which telemetry messages go out when: the vehicle side of SET_MESSAGE_INTERVAL /
GET_MESSAGE_INTERVAL (https://mavlink.io/en/services/message_interval.html). Time comes in as an
argument; the link asks ``due(now)`` once per tick."""

from __future__ import annotations

import math
from collections.abc import Mapping

DISABLED_US = -1  # MESSAGE_INTERVAL's "not sent" (and SET_MESSAGE_INTERVAL's "stop")
DEFAULT_US = 0  # SET_MESSAGE_INTERVAL's "back to the default rate"
MIN_INTERVAL_S = 0.01  # at most once a tick of the 100 Hz loop
_EPS_S = 1e-6  # tick times are sums of floats: 0.1 * 3 must count as due at t = 0.3


class Streams:
    def __init__(self, defaults_s: Mapping[int, float]) -> None:
        """defaults_s: message id -> default interval [s], 0 = sent only on request."""
        self.defaults = dict(defaults_s)
        self.interval = dict(defaults_s)
        self._next: dict[int, float] = {}
        # The earliest next due time of any stream: the loop asks every tick and the fastest
        # default stream is 10 Hz, so nine asks in ten are answered by one comparison.
        self._soonest = -math.inf

    def known(self, msg_id: int) -> bool:
        return msg_id in self.defaults

    def set_interval(self, msg_id: int, interval_us: float) -> bool:
        """False for a message this vehicle does not send (the command is then refused)."""
        if msg_id not in self.defaults or interval_us != interval_us:  # NaN
            return False
        if interval_us == DEFAULT_US:
            self.interval[msg_id] = self.defaults[msg_id]
        elif interval_us < 0:
            self.interval[msg_id] = 0.0
        else:
            self.interval[msg_id] = max(MIN_INTERVAL_S, interval_us * 1e-6)
        self._next.pop(msg_id, None)  # the new rate starts now
        self._soonest = -math.inf
        return True

    def interval_us(self, msg_id: int) -> int:
        s = self.interval.get(msg_id, 0.0)
        return DISABLED_US if s <= 0 else int(round(s * 1e6))

    def due(self, now: float) -> list[int]:
        if now + _EPS_S < self._soonest:
            return []
        out = []
        soonest = math.inf
        for msg_id, s in self.interval.items():
            if s <= 0:
                continue
            nxt = self._next.get(msg_id)
            if nxt is None or now + _EPS_S >= nxt:
                # from the due time, not from now: a 10 Hz stream stays 10 Hz on a 100 Hz loop
                nxt = self._next[msg_id] = now + s if nxt is None or now - nxt > s else nxt + s
                out.append(msg_id)
            soonest = min(soonest, nxt)
        self._soonest = soonest
        return out
