"""A simulated radio between the fleet's firmwares: loss, delay, jitter, range and partitions for
the neighbour exchange, applied where a lossy radio acts — between a sender's publish and the
receiving firmware's use of the state (docs/architecture.md §6.5).

The bench turns it on through the firmware config (``network``); on a real robot it is off and
the real network does the impairing. The reference engine (hil/engine/reference.py) runs the same
``Inbox``, so the two engines drop and delay the same messages.

Deterministic: whether a message is lost and how long it takes is a function of (seed, sender,
receiver, seq) alone (a keyed hash, not a stream of random numbers), so it does not depend on
the order messages happen to arrive in, and a lockstep run with impairments reproduces exactly.
"""

from __future__ import annotations

import hashlib
import math
import struct
from collections.abc import Mapping
from dataclasses import dataclass, field

from firmware.laws.geometry import Pose
from firmware.wire.neighbour_state import RobotState

_EPS_S = 1e-9  # tick times are sums of floats
_UNIT = float(1 << 53)


@dataclass(frozen=True)
class LinkQuality:
    loss: float = 0.0  # probability that a message is dropped, [0, 1]
    delay_s: float = 0.0  # fixed latency [s]
    jitter_s: float = 0.0  # extra latency, uniform in [0, jitter_s] per message [s]


@dataclass(frozen=True)
class RadioRange:
    """Loss that grows with distance: the link's own loss up to ``near_m``, rising linearly to 1
    at ``range_m`` and beyond, from the sender's and receiver's positions at the time."""

    range_m: float  # nothing is heard beyond this distance [m]
    near_m: float = 0.0  # up to this distance, only the link's own loss [m]

    def loss(self, base: float, distance_m: float) -> float:
        if distance_m <= self.near_m:
            return base
        if distance_m >= self.range_m:
            return 1.0
        return base + (1.0 - base) * (distance_m - self.near_m) / (self.range_m - self.near_m)


@dataclass(frozen=True)
class Partition:
    """From start_s (inclusive) to end_s (exclusive) nothing crosses between groups. Robots in no
    group form one more group together."""

    start_s: float
    end_s: float
    groups: tuple[frozenset[int], ...]
    # "link": on the HIL fleet with --hosts the bench takes the hosts' radio links down for real
    # instead (and leaves it out of the firmwares' radio); everywhere else it acts like "radio".
    mode: str = "radio"

    def separates(self, a: int, b: int, t: float) -> bool:
        if not self.start_s - _EPS_S <= t < self.end_s - _EPS_S:
            return False
        ga = next((k for k, g in enumerate(self.groups) if a in g), -1)
        gb = next((k for k, g in enumerate(self.groups) if b in g), -1)
        return ga != gb


@dataclass(frozen=True)
class NetworkModel:
    seed: int = 0
    default: LinkQuality = LinkQuality()
    links: Mapping[tuple[int, int], LinkQuality] = field(default_factory=dict)  # (sender, receiver) -> quality
    radio: RadioRange | None = None
    partitions: tuple[Partition, ...] = ()

    @property
    def ideal(self) -> bool:
        perfect = LinkQuality()
        qualities_perfect = self.default == perfect and all(q == perfect for q in self.links.values())
        return qualities_perfect and self.radio is None and not self.partitions

    def max_delay_s(self) -> float:
        return max(q.delay_s + q.jitter_s for q in (self.default, *self.links.values()))

    def partitioned(self, sender: int, receiver: int, t: float) -> bool:
        return any(p.separates(sender, receiver, t) for p in self.partitions)

    def fate(self, sender: int, receiver: int, seq: int, t_sent: float, distance_m: float | None) -> float | None:
        """How long this message takes [s], or None when it is lost."""
        if self.partitioned(sender, receiver, t_sent):
            return None
        q = self.links.get((sender, receiver), self.default)
        loss = q.loss if self.radio is None or distance_m is None else self.radio.loss(q.loss, distance_m)
        u_loss, u_jitter = _uniforms(self.seed, sender, receiver, seq)
        if u_loss < loss:
            return None
        return q.delay_s + q.jitter_s * u_jitter


def _uniforms(seed: int, sender: int, receiver: int, seq: int) -> tuple[float, float]:
    """Two independent uniforms in [0, 1) for one message, from its identity alone."""
    h = hashlib.blake2b(struct.pack("<qIIQ", seed, sender, receiver, seq), digest_size=16).digest()
    a, b = struct.unpack("<QQ", h)
    return (a >> 11) / _UNIT, (b >> 11) / _UNIT


@dataclass
class RadioStats:
    dropped: int = 0  # lost to loss, range or a partition
    partitioned: int = 0  # of which: a partition
    delayed: int = 0  # delivered later than the unimpaired network would have
    cut_off: int = 0  # times a partition hid a sender altogether (as if its liveliness had gone)
    # Per sender (the edge sender -> this receiver): fraction of its states that got through, the
    # edge's up-time as the digraph sees it (with [network.radio] it falls as robots drift apart).
    edge_up: dict[str, float] = field(default_factory=dict)
    _tried: dict[int, int] = field(default_factory=dict, repr=False)
    _through: dict[int, int] = field(default_factory=dict, repr=False)

    def count(self, sender: int, through: bool) -> None:
        self._tried[sender] = self._tried.get(sender, 0) + 1
        self._through[sender] = self._through.get(sender, 0) + through
        self.edge_up[str(sender)] = self._through[sender] / self._tried[sender]

    def summary(self) -> dict[str, object]:
        return {
            "dropped": self.dropped,
            "partitioned": self.partitioned,
            "delayed": self.delayed,
            "cut_off": self.cut_off,
            "edge_up": dict(sorted(self.edge_up.items())),
        }


@dataclass
class _InFlight:
    base_t: float  # when the message could arrive over a perfect network
    state: RobotState
    arrival_t: float | None = None  # decided at the first look once base_t has come


class Inbox:
    """One receiver's side of the radio: states go in as they reach the receiver, and at each
    tick it hands out each sender's newest state that has arrived by then (a late old state never
    replaces a newer one: order is not kept on the air, the receiver keeps the newest)."""

    def __init__(self, model: NetworkModel, receiver: int) -> None:
        self.model = model
        self.receiver = receiver
        self.stats = RadioStats()
        self._flight: list[_InFlight] = []
        self._newest: dict[int, RobotState] = {}
        self._cut: set[int] = set()  # senders a partition hides right now

    def offer(self, state: RobotState, base_t: float) -> None:
        """A state reached the receiver; it could be used from base_t on over a perfect network
        (lockstep: its stamp + dt, the next tick; realtime: now)."""
        self._flight.append(_InFlight(base_t, state))

    def forget(self, robot_id: int) -> None:
        """A robot known to be gone: its states are no longer handed out."""
        self._newest.pop(robot_id, None)
        self._flight = [m for m in self._flight if m.state.robot_id != robot_id]

    def deliver(self, t: float, own: Pose | None) -> dict[int, RobotState]:
        """Each sender's newest state that has arrived by t. A message's fate is decided when t
        first reaches its base time, with the distance between its sender's pose and ``own``."""
        keep: list[_InFlight] = []
        for m in sorted(self._flight, key=lambda m: (m.base_t, m.state.robot_id, m.state.seq)):
            if m.base_t > t + _EPS_S:
                keep.append(m)
                continue
            if m.arrival_t is None:
                s = m.state
                dist = None if own is None else math.hypot(s.pose.x - own.x, s.pose.y - own.y)
                delay = self.model.fate(s.robot_id, self.receiver, s.seq, s.stamp_s, dist)
                self.stats.count(s.robot_id, delay is not None)
                if delay is None:
                    self.stats.dropped += 1
                    self.stats.partitioned += self.model.partitioned(s.robot_id, self.receiver, s.stamp_s)
                    continue
                self.stats.delayed += delay > 0
                m.arrival_t = m.base_t + delay
            if m.arrival_t > t + _EPS_S:
                keep.append(m)
                continue
            old = self._newest.get(m.state.robot_id)
            if old is None or m.state.seq > old.seq:
                self._newest[m.state.robot_id] = m.state
        self._flight = keep
        # Nothing crosses a partition, liveliness included: a sender on the other side is not
        # handed out at all (gone, not merely stale), until the partition ends.
        cut = {j for j in self._newest if self.model.partitioned(j, self.receiver, t)}
        self.stats.cut_off += len(cut - self._cut)
        self._cut = cut
        return {j: s for j, s in self._newest.items() if j not in cut}
