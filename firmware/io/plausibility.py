"""Defence in depth on the neighbour exchange: a state is refused, and counted by reason, when no
honest neighbour could have sent it — whatever the transport's security (it also holds with
``--insecure``, and against a robot whose own keys were stolen).

Reasons:
- ``wrong_key``: the payload's robot id is not the one in the key it came on;
- ``unknown_robot``: a robot id outside the fleet (what a receiver holds per robot must not grow
  with whatever ids a flood makes up);
- ``non_finite``: a NaN or infinity anywhere;
- ``future``: stamped later than the receiver's clock plus ``future_s``;
- ``wrong_tick``: lockstep only (``tick_s``), a sequence number that is not the tick its stamp is
  at: every robot's state of tick k is stamped k × dt there, so a renumbered copy is no state;
- ``older`` / ``duplicate``: stamped before / at the instant of the last accepted state (a replay
  or a copy: an honest robot's stamps only grow, from tick to tick and across a restart of its
  firmware, and zenoh keeps one publisher's order);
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

A restarted firmware counts its sequence from 0 again, and its stamps go on growing (the wall
clock's, unless the clock is stepped back): it is heard at once, and its position is still
checked against its last state (a robot does not move faster because it was restarted).
Forgetting the position when a robot's liveliness goes would let whichever state came first
after a flood or a lost lease become the reference, a forged one included.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from firmware.wire.neighbour_state import RobotState

REASONS = ("wrong_key", "unknown_robot", "non_finite", "future", "wrong_tick", "older", "duplicate", "jump")


@dataclass
class StateGuard:
    max_speed_mps: float = 100.0  # no fleet member is faster
    slack_m: float = 0.5
    future_s: float = 0.5
    known: frozenset[int] | None = None  # the fleet's other robots; None: any id
    tick_s: float | None = None  # lockstep: the fleet's period, a state of tick k is stamped k * tick_s
    rejected: dict[str, int] = field(default_factory=lambda: dict.fromkeys(REASONS, 0))
    _last: dict[int, RobotState] = field(default_factory=dict)
    _anchors: dict[int, tuple[float, float, float]] = field(default_factory=dict)  # id -> (x, y, stamp)

    def anchor(self, robot_id: int, x: float, y: float, stamp_s: float) -> None:
        """Where ``robot_id`` was at ``stamp_s`` (it starts there): the reference for its first
        state."""
        self._anchors[robot_id] = (x, y, stamp_s)

    def check(self, s: RobotState, key_id: int | None, now: float) -> str | None:
        """Why ``s`` is refused (and counted), or None: accepted, and the new reference."""
        why = self._why(s, key_id, now)
        if why is None:
            self._last[s.robot_id] = s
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
        if self.tick_s is not None and round(s.stamp_s / self.tick_s) != s.seq:
            return "wrong_tick"
        last = self._last.get(s.robot_id)
        if last is None:
            ref = self._anchors.get(s.robot_id)
            return None if ref is None else self._jump(s, *ref)
        # By stamp, not sequence number: a forged copy numbered ahead would otherwise, once taken,
        # have every real state after it refused as going back (a lock-out, for good). The
        # sequence number is the lockstep exchange's index (firmware.io.neighbours), not evidence.
        if s.stamp_s < last.stamp_s:
            return "older"
        if s.stamp_s == last.stamp_s:
            return "duplicate"
        return self._jump(s, last.pose.x, last.pose.y, last.stamp_s)

    def _jump(self, s: RobotState, x: float, y: float, stamp_s: float) -> str | None:
        reach = self.max_speed_mps * max(s.stamp_s - stamp_s, 0.0) + self.slack_m
        return "jump" if math.hypot(s.pose.x - x, s.pose.y - y) > reach else None
