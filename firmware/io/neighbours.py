"""The zenoh neighbour exchange: publish own state, hear the fleet, know who is alive.

Keys: ``fleet/<fleet>/robot/<id>/state`` (every tick's state, firmware.wire.neighbour_state wire
format), ``fleet/<fleet>/robot/<id>/fleet`` (the same states at the fleet rate: every
``fleet_every``-th tick and the last) and liveliness tokens ``fleet/<fleet>/alive/<id>``. A robot
whose token disappears (process gone, or its session lease expired) is dropped at once, so nobody
steers by a dead robot's last message.

Who hears what (docs/architecture.md §6.4): a robot subscribes to the ``state`` key of its
in-neighbours only (its law needs every tick of those) and to every robot's ``fleet`` key (its
perception and safety layer need where the others are, at the range sensor's rate). zenoh sends a
put only to sessions that declared a matching subscriber, so the fleet's traffic grows with its
edges plus N^2 / fleet_every, not N^2 per tick. Without ``in_neighbours`` it hears every state.

Loopback by default: peer mode, multicast scouting off, listening on 127.0.0.1 only; the
endpoints are parameters so robots on several hosts can be connected (or routed) explicitly.
"""

from __future__ import annotations

import json
import os
import threading
import time
from collections import deque
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import zenoh

from firmware.io.plausibility import StateGuard
from firmware.io.radio import Inbox, NetworkModel
from firmware.io.zenoh_security import TlsFiles, access_control, apply_access_control, apply_tls, robot_name, robot_publishers
from firmware.laws.geometry import Pose
from firmware.wire.neighbour_state import MessageError, RobotState, decode, encode

QUEUE = 256  # states buffered between two drains of the loop
PUMP_MAX = 2 * QUEUE  # states taken per drain at most: a flood must not hold the tick
POLL_S = 0.001  # a realtime link asked to wait (tests only) re-checks this often
HISTORY = 8  # states kept per robot for at_seq
LEASE_MS = 1000  # session lease: a hung peer is declared gone after this
# Lockstep: a peer that is merely slow (a loaded machine, a stopped process) must not be declared
# gone, or the others would go on without its state and the run would no longer reproduce; a
# peer that dies closes its connections and is gone at once whatever the lease.
LOCKSTEP_LEASE_MS = 10_000


MODES = ("peer", "client")
# zenoh's own runtimes (receive, transmit, accept, network) handed over to its application one,
# a single worker thread: the realtime loop's states then cost a fifth less of zenoh's thread CPU
# (4 firmwares on the square here: 16-17 % of a core in all against 21-22 %), its wake-ups and
# thread hand-overs between them gone. Realtime only: there nothing of ours blocks a zenoh thread;
# lockstep's callbacks may hold theirs while the loop catches up, and must not hold the only one.
ONE_RUNTIME = "(rx: (handover: app), tx: (handover: app), acc: (handover: app), net: (handover: app))"


def prefer_one_runtime() -> None:
    """Use ONE_RUNTIME unless the environment already says how (ZENOH_RUNTIME is zenoh's own
    setting, read once when the process's first session opens)."""
    os.environ.setdefault("ZENOH_RUNTIME", ONE_RUNTIME)


def base_config(mode: str, listen: Sequence[str], connect: Sequence[str], lease_ms: int) -> zenoh.Config:
    """What every session and router of the project overrides in zenoh's defaults: its endpoints
    only (no multicast scouting, no listening on every interface), its lease, no admin space, and
    no shared-memory transport (on by default, each session then leaves a segment in /dev/shm
    until the next zenoh process on the machine sweeps it; a state is 88 bytes, far below its
    3 kB threshold, so nothing here would travel by it)."""
    c = zenoh.Config()
    c.insert_json5("mode", json.dumps(mode))
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("listen/endpoints", json.dumps(list(listen)))
    c.insert_json5("connect/endpoints", json.dumps(list(connect)))
    c.insert_json5("transport/link/tx/lease", str(lease_ms))
    c.insert_json5("transport/link/tx/keep_alive", "4")
    c.insert_json5("adminspace/enabled", "false")
    c.insert_json5("transport/shared_memory/enabled", "false")
    return c


def loopback_config(listen: Sequence[str], connect: Sequence[str], mode: str = "peer", lease_ms: int = LEASE_MS) -> zenoh.Config:
    """A zenoh config that never leaves the given endpoints: no multicast scouting, no default
    listen on all interfaces. ``client``: talk only to the router(s) in ``connect`` (a host of
    several robots, or a real fleet with a router per robot computer)."""
    if mode not in MODES:
        raise ValueError(f"zenoh mode {mode!r}: one of {', '.join(MODES)}")
    c = base_config(mode, listen, connect, lease_ms)
    if mode == "peer":
        c.insert_json5("scouting/gossip/enabled", "true")
    return c


@dataclass
class LinkStats:
    published: int = 0
    received: int = 0
    rejected: int = 0  # undecodable or wrong schema version
    refused: dict[str, int] = field(default_factory=dict)  # decodable but implausible, by reason (firmware.io.plausibility)
    lost_events: int = 0  # a neighbour's liveliness went away
    stale_events: int = 0  # a neighbour was not heard in time (counted by the loop)


@dataclass
class NeighbourLink:
    fleet: str
    robot_id: int
    listen: Sequence[str]
    connect: Sequence[str]
    reliable: bool = False  # lockstep: never drop a state
    radio: NetworkModel | None = None  # the bench's simulated radio (firmware.io.radio); None: off
    dt_s: float = 0.0  # lockstep: a state is usable from its stamp + dt (the next tick) on
    mode: str = "peer"  # zenoh session mode: peer, or client of a router
    max_speed_mps: float = 100.0  # no neighbour is faster: a state farther than this allows is refused
    tls: TlsFiles | None = None  # mutual TLS and access control (firmware.io.zenoh_security); None: plain zenoh
    fleet_ids: Sequence[int] = ()  # peers: the robots whose certificates may bring in their own keys
    routers: Sequence[str] = ()  # clients: the routers trusted to bring in every robot's keys
    in_neighbours: Sequence[int] | None = None  # whose every state this robot needs; None: everyone's
    starts: Mapping[int, tuple[float, float]] = field(default_factory=dict)  # where the others start (x, y) [m]
    stats: LinkStats = field(default_factory=LinkStats)

    def __post_init__(self) -> None:
        self._lock = threading.Condition()
        self._latest: dict[int, RobotState] = {}
        # A few recent states per robot by sequence: in lockstep a faster neighbour may already
        # have published tick k while this robot still needs its tick k-1.
        self._recent: dict[int, deque[RobotState]] = {}
        self.alive: set[int] = set()
        known = frozenset(self.fleet_ids) if self.fleet_ids else None
        tick = self.dt_s if self.reliable and self.dt_s > 0 else None  # lockstep: states are stamped k * dt
        self.guard = StateGuard(max_speed_mps=self.max_speed_mps, known=known, tick_s=tick)
        self.stats.refused = self.guard.rejected
        # No robot has moved from its start before this instant: lockstep's clock is the fleet's
        # control time, 0 at tick 0; realtime's the wall clock, and no robot ticks before every
        # one, this one too, is on zenoh (firmware.runtime.process.Firmware.start).
        since = 0.0 if self.reliable else time.time()
        for rid, (x, y) in self.starts.items():
            self.guard.anchor(rid, x, y, since)
        self.now_s: float | None = None  # lockstep: the firmware's control time; None: the wall clock
        self.inbox = None if self.radio is None or self.radio.ideal else Inbox(self.radio, self.robot_id)
        self.session = zenoh.open(self._config())
        prefix = f"fleet/{self.fleet}"
        # Lockstep: BLOCK, since a neighbour waits for every single state and a dropped one costs
        # a whole wait timeout. Realtime: DROP (zenoh's default): a control loop must never wait
        # on the network, and a late state is worthless anyway.
        cc = zenoh.CongestionControl.BLOCK if self.reliable else zenoh.CongestionControl.DROP
        self._pub = self.session.declare_publisher(f"{prefix}/robot/{self.robot_id}/state", congestion_control=cc)
        self._fleet_pub = self.session.declare_publisher(f"{prefix}/robot/{self.robot_id}/fleet", congestion_control=cc)

        # Realtime: a ring channel per subscription, drained by the control loop (no thread of
        # ours, no interpreter lock taken on zenoh's threads); it drops the oldest, so a flood
        # costs old states, never memory or the loop's time. Lockstep: the loop must *wait* for
        # its neighbours' states, and zenoh's channels block without a time-out, so a direct
        # callback (run on zenoh's receive thread, indirect=False: no thread hop) queues the
        # payload and wakes the waiting loop; a full queue holds zenoh back as a FIFO channel
        # would (no state may be lost). The loop decodes and checks every state itself either way.
        if self.in_neighbours is None:
            keyed: list[tuple[str, int | None]] = [(f"{prefix}/robot/*/state", None)]
            self.control: frozenset[int] | None = None
        else:
            self.control = frozenset(self.in_neighbours) - {self.robot_id}
            keyed = [(f"{prefix}/robot/{j}/state", j) for j in sorted(self.control)] + [(f"{prefix}/robot/*/fleet", None)]
        self._arrived = threading.Condition()  # lockstep: a payload was queued, or a robot left
        self._queue: deque[tuple[int | str, bytes]] = deque()
        if self.reliable:
            self._subs: list[tuple[Any, int | None]] = []
            for key, j in keyed:
                cb = zenoh.handlers.Callback(self._queued(j), indirect=False)
                self._subs.append((self.session.declare_subscriber(key, cb), j))
        else:
            self._subs = [(self.session.declare_subscriber(key, zenoh.handlers.RingChannel(QUEUE)), j) for key, j in keyed]
        self._alive_sub = self.session.liveliness().declare_subscriber(f"{prefix}/alive/*", self._on_alive, history=True)
        self._token = self.session.liveliness().declare_token(f"{prefix}/alive/{self.robot_id}")

    def _queued(self, key_id: int | None) -> Callable[[zenoh.Sample], None]:
        """Lockstep's callback for one subscription (zenoh's receive thread): queue, wake."""

        def on_sample(sample: zenoh.Sample) -> None:
            item = (key_id if key_id is not None else str(sample.key_expr), sample.payload.to_bytes())
            with self._arrived:
                while len(self._queue) >= QUEUE:  # the loop is behind: hold zenoh back, lose nothing
                    self._arrived.wait(0.1)
                self._queue.append(item)
                self._arrived.notify_all()

        return on_sample

    def _config(self) -> zenoh.Config:
        c = loopback_config(self.listen, self.connect, self.mode, LOCKSTEP_LEASE_MS if self.reliable else LEASE_MS)
        if self.tls is not None:
            apply_tls(c, self.tls)
            who = robot_publishers(self.robot_id, self.fleet_ids, self.routers)
            apply_access_control(c, access_control(self.fleet, robot_name(self.robot_id), [self.robot_id], who))
        return c

    def _pump(self) -> None:
        """Take in what has arrived (at most PUMP_MAX per subscription, or from the queue)."""
        taken: list[tuple[int | str, bytes]] = []
        if self.reliable:
            with self._arrived:
                for _ in range(min(len(self._queue), PUMP_MAX * len(self._subs))):
                    taken.append(self._queue.popleft())
                self._arrived.notify_all()  # room again for a held-back zenoh thread
        else:
            for sub, j in self._subs:
                for _ in range(PUMP_MAX):
                    sample = sub.try_recv()
                    if sample is None:
                        break
                    taken.append((j if j is not None else str(sample.key_expr), sample.payload.to_bytes()))
        if not taken:
            return
        now = time.time() if self.now_s is None else self.now_s
        with self._lock:
            for key, payload in taken:
                self._on_state(key, payload, now)

    def _on_state(self, key: int | str, payload: bytes, now: float) -> None:
        """One payload, with the robot id its key names (or the key itself, for a wildcard
        subscription). Lock held."""
        if isinstance(key, str):
            _, key_robot, kind = key.rsplit("/", 2)
            key_id = int(key_robot) if key_robot.isdigit() else -1
            if kind == "fleet" and self.control is not None and key_id in self.control:
                # An in-neighbour's fleet-rate copy: its every state comes on its state key, in order.
                # Taking copies from both keys would let routers, which may reorder across keys,
                # hand a robot a state older than one it already took (refused as "older").
                return
        else:
            key_id = key
        try:
            s = decode(payload)
        except MessageError:
            self.stats.rejected += 1
            return
        if s.robot_id == self.robot_id:
            return
        if self.guard.check(s, key_id, now) is not None:
            return
        self.stats.received += 1
        self._latest[s.robot_id] = s  # the guard takes only states stamped after the last it took
        recent = self._recent.get(s.robot_id)
        if recent is None:
            recent = self._recent[s.robot_id] = deque(maxlen=HISTORY)
        recent.append(s)
        if self.inbox is not None:
            self.inbox.offer(s, s.stamp_s + self.dt_s if self.reliable else time.time())

    def _on_alive(self, sample: zenoh.Sample) -> None:
        try:
            rid = int(str(sample.key_expr).rsplit("/", 1)[1])
        except ValueError:
            return  # not a robot's token (fleet/<f>/alive/<id>)
        if self.fleet_ids and rid not in self.fleet_ids:
            return  # a robot of no fleet we know: nothing to hold for it
        with self._lock:
            if sample.kind == zenoh.SampleKind.DELETE:
                self.alive.discard(rid)
                self.stats.lost_events += rid in self._latest
                # Realtime: a robot that is gone is forgotten at once, so nobody steers by its
                # last state. Lockstep: states are asked for by exact tick, so the ones it sent
                # before leaving stay good — a neighbour that finished its last tick a moment
                # earlier must not change what this robot computes for its own last tick.
                if not self.reliable:
                    self._recent.pop(rid, None)
                    self._latest.pop(rid, None)
                    if self.inbox is not None:
                        self.inbox.forget(rid)
            else:
                self.alive.add(rid)
            self._lock.notify_all()
        with self._arrived:
            self._arrived.notify_all()  # a lockstep wait for a robot that left ends now

    def publish(self, s: RobotState, to_fleet: bool = True) -> None:
        """Every tick to the in-neighbours' key; with ``to_fleet`` also to the fleet-rate key."""
        raw = encode(s)
        self._pub.put(raw)
        if to_fleet:
            self._fleet_pub.put(raw)
        self.stats.published += 1

    def latest(self) -> dict[int, RobotState]:
        self._pump()
        with self._lock:
            return dict(self._latest)

    def delivered(self, t: float, own: Pose | None) -> dict[int, RobotState]:
        """Through the simulated radio: each robot's newest state that has arrived by t."""
        assert self.inbox is not None
        self._pump()
        with self._lock:
            return self.inbox.deliver(t, own)

    def at_seq(self, seq: int) -> dict[int, RobotState]:
        """Each in-neighbour's state with exactly this sequence number, where still held, and
        every other robot's newest fleet-rate state up to it. Searched from the newest back: the
        guard keeps a robot's states in stamp order, and in lockstep a state of tick k is
        stamped k * dt, so the first match is the answer (a fleet of 32 asked every state of
        every robot's history each tick before)."""
        self._pump()
        with self._lock:
            out = {}
            for j, recent in self._recent.items():
                exact = self.control is None or j in self.control
                for st in reversed(recent):
                    if st.seq == seq or (not exact and st.seq < seq):
                        out[j] = st
                        break
            return out

    def wait_for(self, ids: Sequence[int], seq: int, timeout_s: float) -> bool:
        """Block until every robot in ids that is still alive has published seq (or a later one).
        Lockstep uses it (a reliable link): woken by each arrival and by each robot leaving, it
        never polls; a robot whose liveliness goes while we wait is not waited for."""
        deadline = time.monotonic() + timeout_s
        while True:
            self._pump()
            with self._lock:
                if all(j in self._latest and self._latest[j].seq >= seq for j in ids if j in self.alive):
                    return True
            left = deadline - time.monotonic()
            if left <= 0:
                return False
            if not self.reliable:
                time.sleep(min(left, POLL_S))  # a realtime link has no queue to wait on
                continue
            with self._arrived:
                if not self._queue:
                    self._arrived.wait(left)

    def wait_alive(self, ids: Sequence[int], timeout_s: float) -> bool:
        with self._lock:
            return self._lock.wait_for(lambda: all(j in self.alive for j in ids), timeout=timeout_s)

    def close(self) -> None:
        self._token.undeclare()
        self.session.close()
