"""Defence in depth on the neighbour exchange: a state is refused, and counted by reason, when no
honest neighbour could have sent it — whatever the transport's security (it also holds with
``--insecure``, and against a robot whose own keys were stolen).

Reasons:
- ``wrong_key``: the payload's robot id is not the one in the key it came on;
- ``unknown_robot``: a robot id outside the fleet (what a receiver holds per robot must not grow
  with whatever ids a flood makes up);
- ``non_finite``: a NaN or infinity anywhere;
- ``future``: stamped later than the receiver's clock plus ``future_s``;
- ``seq_back`` / ``duplicate``: a sequence number below / equal to the last accepted one (a
  replay; zenoh keeps one publisher's order, so an honest sender never goes back);
- ``jump``: farther from the last accepted state than ``max_speed_mps`` times the time between
  their stamps, plus ``slack_m`` (a pose fix's own noise).

Only accepted states are compared against, so a forgery that arrives before the real state it
copies is refused as a jump, and the real one is then accepted. Before a robot's first accepted
state the reference is where it starts (``anchor``: the fleet's start positions, which every
robot of a bench run knows, at the instant the receiver began listening). Without one, whichever
state came first would be the reference: a forgery that beat a robot's first state to a receiver
would be taken, and the real states refused as replays of it or jumps from it. A receiver that
starts long after its fleet (a restarted firmware) refuses a neighbour until the reach from its
anchor, growing at ``max_speed_mps``, covers how far that robot has gone.

A robot whose liveliness goes may come back as a restarted firmware, from sequence 0: its
sequence is then no longer checked against the old one, but its position still is (a robot does
not move faster because it was restarted). Forgetting the position too would let whichever state
came first after a flood or a lost lease become the reference, a forged one included.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from firmware.wire.neighbour_state import RobotState

REASONS = ("wrong_key", "unknown_robot", "non_finite", "future", "seq_back", "duplicate", "jump")


@dataclass
class StateGuard:
    max_speed_mps: float = 100.0  # no fleet member is faster
    slack_m: float = 0.5
    future_s: float = 0.5
    known: frozenset[int] | None = None  # the fleet's other robots; None: any id
    rejected: dict[str, int] = field(default_factory=lambda: dict.fromkeys(REASONS, 0))
    _last: dict[int, RobotState] = field(default_factory=dict)
    _restarted: set[int] = field(default_factory=set)  # may start again from any sequence number
    _anchors: dict[int, tuple[float, float, float]] = field(default_factory=dict)  # id -> (x, y, stamp)

    def anchor(self, robot_id: int, x: float, y: float, stamp_s: float) -> None:
        """Where ``robot_id`` was at ``stamp_s`` (it starts there): the reference for its first
        state, whose sequence number it does not know."""
        self._anchors[robot_id] = (x, y, stamp_s)

    def check(self, s: RobotState, key_id: int | None, now: float) -> str | None:
        """Why ``s`` is refused (and counted), or None: accepted, and the new reference."""
        why = self._why(s, key_id, now)
        if why is None:
            self._last[s.robot_id] = s
            self._restarted.discard(s.robot_id)
        else:
            self.rejected[why] += 1
        return why

    def _why(self, s: RobotState, key_id: int | None, now: float) -> str | None:
        if key_id is not None and key_id != s.robot_id:
            return "wrong_key"
        if self.known is not None and s.robot_id not in self.known:
            return "unknown_robot"
        if not s.is_finite():
            return "non_finite"
        if s.stamp_s > now + self.future_s:
            return "future"
        last = self._last.get(s.robot_id)
        if last is None:
            ref = self._anchors.get(s.robot_id)
            return None if ref is None else self._jump(s, *ref)
        if s.robot_id not in self._restarted:
            if s.seq < last.seq:
                return "seq_back"
            if s.seq == last.seq:
                return "duplicate"
        return self._jump(s, last.pose.x, last.pose.y, last.stamp_s)

    def _jump(self, s: RobotState, x: float, y: float, stamp_s: float) -> str | None:
        reach = self.max_speed_mps * max(s.stamp_s - stamp_s, 0.0) + self.slack_m
        return "jump" if math.hypot(s.pose.x - x, s.pose.y - y) > reach else None

    def forget(self, robot_id: int) -> None:
        """Its liveliness went: a firmware that comes back may count from 0 again."""
        if robot_id in self._last:
            self._restarted.add(robot_id)
