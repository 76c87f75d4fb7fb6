"""The firmware's configuration file: everything one robot's firmware process needs (the robot
and its law, the drives' wiring, the sensor link, zenoh, the ground station, the loop), in one
JSON document, validated on load. The bench writes one per robot (``DIR/config/robot<id>.json``),
``fleet firmware`` writes one from a scenario for a real robot, and ``python -m firmware --config
FILE`` runs it. docs/reference/firmware-config.md (generated from these dataclasses) documents it field by field.

Errors name the field by its path (``robot.gains.k_v: ...``) and raise ConfigError; nothing
starts on a bad file. Secrets are never in it: the signing key is a path to a key file.
"""

from __future__ import annotations

import json
import math
import types
import typing
from dataclasses import MISSING, asdict, dataclass, fields, is_dataclass
from pathlib import Path
from typing import Any

from firmware.control.body import Physical
from firmware.control.params import validate
from firmware.control.registry import laws
from firmware.control.robot import RobotConfig
from firmware.control.safety import SafetyParams
from firmware.gcs.datum import DEFAULT_DATUM, Datum
from firmware.io.radio import LinkQuality, NetworkModel, Partition, RadioRange
from firmware.laws.dwa import DwaParams
from firmware.laws.geometry import Pose
from firmware.laws.kinematics import WheelGeometry

SCHEMA = 1
_BODY = Physical()  # the body's declared defaults
CLOCKS = ("realtime", "lockstep")
GCS_PORT = 14550  # where a ground station listens by default (QGroundControl, MAVProxy)
SENSOR_PORT = 14600  # where the firmware hears its sensor link by default


class ConfigError(ValueError):
    """An invalid firmware config; the message starts with the offending field's path."""


@dataclass(frozen=True)
class Neighbour:
    id: int  # j: a robot this one receives from
    weight: float  # a_ij > 0
    formation_offset: tuple[float, float]  # h_j [m], world frame


@dataclass(frozen=True)
class StartPosition:
    id: int  # another robot of the fleet
    x: float  # where it starts: x [m]
    y: float  # and y [m]


@dataclass(frozen=True)
class RobotSection:
    id: int  # this robot's id (its zenoh key, its MAVLink system id - 1)
    role: str  # "leader" | "follower"
    controller: str  # a law of firmware.control.registry
    pose: tuple[float, float, float]  # initial x [m], y [m], heading [rad] (CCW from east)
    gains: dict[str, float]  # the law's gains; missing ones take their defaults
    # The body's fields the firmware needs, as firmware.control.body.Physical declares them
    # (name, unit, bounds, default: checked against it on load).
    wheel_base_m: float = _BODY.wheel_base_m
    wheel_radius_m: float = _BODY.wheel_radius_m
    counts_per_rev: int = _BODY.counts_per_rev
    max_wheel_counts_per_s: int | None = None  # the drive's limit on |target velocity| (from the wheel speed limit)
    radius_m: float = _BODY.radius_m
    leader: int | None = None  # whom a basic/pid/enhanced follower follows
    follow_offset: tuple[float, float] = (0.0, 0.0)  # [m] (forward, left) in the leader's frame
    formation_offset: tuple[float, float] = (0.0, 0.0)  # h_i [m]
    neighbours: tuple[Neighbour, ...] = ()  # its in-neighbours on the communication digraph (consensus)
    waypoints: tuple[tuple[float, float], ...] = ()  # a planning leader's route [m], goal last
    dwa: DwaParams | None = None  # local obstacle avoidance; None = off
    neighbour_timeout_s: float = 0.3  # a neighbour state older than this is stale [s]
    fleet_leader: int | None = None  # the fleet's leader: a formation follower holds when it loses it
    safety: SafetyParams | None = None  # the barrier filter after the law and DWA; None = off
    neighbour_max_speed_mps: float = 100.0  # a neighbour state farther than this speed allows is refused
    fleet_start: tuple[StartPosition, ...] = ()  # the others' starts: their first states' reference (empty: none)

    def robot_config(self) -> RobotConfig:
        """What the tick takes (firmware.control.robot): the one way from a robot's settings to its
        control, for the firmware and the bench's reference engine alike."""
        return RobotConfig(
            id=self.id,
            role=self.role,
            controller=self.controller,
            gains=laws()[self.controller].gains(**self.gains),
            geometry=WheelGeometry(self.wheel_base_m, self.wheel_radius_m, self.counts_per_rev, self.max_wheel_counts_per_s),
            radius_m=self.radius_m,
            leader=self.leader,
            follow_offset=self.follow_offset,
            formation_offset=self.formation_offset,
            neighbours={n.id: (n.weight, n.formation_offset) for n in self.neighbours},
            waypoints=self.waypoints,
            dwa=self.dwa,
            neighbour_timeout_s=self.neighbour_timeout_s,
            fleet_leader=self.fleet_leader,
            safety=self.safety,
        )


@dataclass(frozen=True)
class DrivesSection:
    eds: str  # the drives' EDS file (the drive's own object dictionary)
    can_interface: str = "socketcan"  # python-can interface: socketcan, cfloop, virtual
    can_channel: str = "can0"  # the bus: can0 on a robot, vcan<N> or a cfloop name on a bench
    left_node: int = 1  # CANopen node id of the left wheel's drive
    right_node: int = 2  # ... and of the right wheel's
    accel_counts_s2: int = 0xFFFFFFFF  # profile acceleration / deceleration (0x6083 / 0x6084)
    heartbeat_ms: int = 100  # producer heartbeat time asked of each drive (0x1017)


@dataclass(frozen=True)
class SensorSection:
    host: str = "127.0.0.1"  # where the MAVLink sensor link (ODOMETRY, OBSTACLE_DISTANCE) arrives
    port: int = SENSOR_PORT  # UDP port of the sensor link


@dataclass(frozen=True)
class ZenohTlsSection:
    """PEM files for mutual TLS (firmware.io.zenoh_security): paths, never the keys themselves."""

    ca: str  # the fleet CA's certificate: every link's other end must hold one it signed
    cert: str  # this robot's certificate (common name robot<id>)
    key: str  # its private key: mode 0600, or the firmware refuses to start


@dataclass(frozen=True)
class ZenohSection:
    fleet: str = "default"  # key prefix fleet/<fleet>/...
    listen: tuple[str, ...] = ("tls/127.0.0.1:7447",)  # zenoh endpoints this robot listens on (tls/ or tcp/ with insecure)
    connect: tuple[str, ...] = ()  # endpoints it connects to: its peers, or its router(s)
    mode: str = "peer"  # peer (robots connect to each other), or client of the router(s) in connect
    tls: ZenohTlsSection | None = None  # required unless insecure
    insecure: bool = False  # plain, unauthenticated zenoh: anyone who reaches a port can publish
    routers: tuple[str, ...] = ()  # client mode: the routers' certificate names, trusted to forward every robot's keys


@dataclass(frozen=True)
class GcsSection:
    host: str = "127.0.0.1"  # the ground station's address (MAVLink 2 over UDP)
    port: int = GCS_PORT  # its UDP port (QGroundControl and MAVProxy listen on 14550)
    datum: tuple[float, float, float] = DEFAULT_DATUM  # lat [deg], lon [deg], alt [m] of the local origin
    signing_key_file: str | None = None  # a file holding the passphrase; None: unsigned
    tlog: str | None = None  # record the ground-station traffic here
    # Stamp the tlog with this epoch + control time instead of the wall clock: in lockstep the
    # control time is the run's time, and a bench's recording (run.mcap) is stamped the same way.
    tlog_epoch_s: float | None = None


@dataclass(frozen=True)
class LinkSection:
    sender: int  # one link of the digraph, sender → receiver: its own quality
    receiver: int  # (the receiver's side of it)
    loss: float = 0.0  # probability a message is lost, 0..1
    delay_s: float = 0.0  # latency [s]
    jitter_s: float = 0.0  # extra latency, uniform in [0, jitter] [s]


@dataclass(frozen=True)
class PartitionSection:
    start_s: float  # from this control time [s] ...
    end_s: float  # ... until this one, only robots of one group hear each other
    groups: tuple[tuple[int, ...], ...]  # the groups of robot ids


@dataclass(frozen=True)
class NetworkSection:
    """The simulated radio on the neighbour exchange (firmware.io.radio); absent on a real robot."""

    seed: int = 0  # seed of losses and jitter: the same seed loses the same messages
    loss: float = 0.0  # every link's loss probability, 0..1 (a link of links overrides)
    delay_s: float = 0.0  # every link's latency [s]
    jitter_s: float = 0.0  # every link's extra latency, uniform in [0, jitter] [s]
    links: tuple[LinkSection, ...] = ()  # links with a quality of their own
    radio: RadioRange | None = None  # a range beyond which nothing is heard (None: no range)
    partitions: tuple[PartitionSection, ...] = ()  # planned partitions of the fleet

    def model(self) -> NetworkModel:
        return NetworkModel(
            seed=self.seed,
            default=LinkQuality(self.loss, self.delay_s, self.jitter_s),
            links={(k.sender, k.receiver): LinkQuality(k.loss, k.delay_s, k.jitter_s) for k in self.links},
            radio=self.radio,
            partitions=tuple(Partition(p.start_s, p.end_s, tuple(frozenset(g) for g in p.groups)) for p in self.partitions),
        )

    @staticmethod
    def of(m: NetworkModel) -> NetworkSection:
        q = m.default
        return NetworkSection(
            seed=m.seed,
            loss=q.loss,
            delay_s=q.delay_s,
            jitter_s=q.jitter_s,
            links=tuple(LinkSection(a, b, v.loss, v.delay_s, v.jitter_s) for (a, b), v in sorted(m.links.items())),
            radio=m.radio,
            partitions=tuple(
                PartitionSection(p.start_s, p.end_s, tuple(tuple(sorted(g)) for g in p.groups)) for p in m.partitions
            ),
        )


@dataclass(frozen=True)
class LoopSection:
    clock: str  # realtime | lockstep
    dt_s: float  # the loop period [s] (the paper: 0.01)
    ticks: int  # ticks to run (then the firmware stops the drives and exits)
    scan_every: int = 10  # ticks between range scans (lockstep waits for each)
    fleet_ids: tuple[int, ...] = ()  # every robot of the fleet (start-up waits for them on zenoh)
    lockstep_timeout_s: float = 10.0  # lockstep: how long a tick waits for its TPDOs and neighbours [s]
    startup_timeout_s: float = 20.0  # how long start-up waits for the drives and the fleet [s]
    rt_priority: int = 0  # SCHED_FIFO priority (needs root); 0 = normal
    # Realtime: the ticks' deadlines sit on the grid k * dt + phase_s of the machine's monotonic
    # clock. One robot per computer needs nothing else; a bench running several on one machine
    # spreads their phases across the period so their ticks do not all want a core at once.
    phase_s: float = 0.0


@dataclass(frozen=True)
class FirmwareConfig:
    schema: int  # the file's version (1)
    robot: RobotSection  # the robot, its law and gains
    drives: DrivesSection  # its two wheel drives on CAN
    loop: LoopSection  # the control loop
    sensors: SensorSection = SensorSection()  # the MAVLink sensor link (range scan, pose fix)
    zenoh: ZenohSection = ZenohSection()  # the neighbour exchange
    gcs: GcsSection | None = None  # None: no ground-station link
    network: NetworkSection | None = None  # None: the network as it is (no simulated radio)
    stats: str | None = None  # write loop, zenoh and gcs statistics here at exit (JSON)
    kill_at_tick: int | None = None  # failure injection (the bench's planned kill): SIGKILL itself at this tick

    # -- what the firmware's pieces take ---------------------------------------------------
    def robot_config(self) -> RobotConfig:
        return self.robot.robot_config()

    @property
    def initial_pose(self) -> Pose:
        return Pose(*self.robot.pose)

    @property
    def datum(self) -> Datum:
        return Datum(*(self.gcs.datum if self.gcs else DEFAULT_DATUM))

    def to_json(self) -> str:
        return json.dumps(asdict(self), indent=1, allow_nan=False) + "\n"


# -- loading -----------------------------------------------------------------------------------
def load(path: str | Path) -> FirmwareConfig:
    try:
        text = Path(path).read_text()
    except OSError as e:
        raise ConfigError(f"{path}: cannot read: {e.strerror}") from None
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as e:
        raise ConfigError(f"{path}: not valid JSON: {e}") from None
    return parse(doc)


def parse(doc: Any) -> FirmwareConfig:
    cfg: FirmwareConfig = _build(FirmwareConfig, doc, "")
    if cfg.schema != SCHEMA:
        raise ConfigError(f"schema: version {cfg.schema}, this firmware reads {SCHEMA}")
    _check(cfg)
    return cfg


def _fail(path: str, why: str) -> ConfigError:
    return ConfigError(f"{path or '<top>'}: {why}")


def _build(tp: Any, v: Any, path: str) -> Any:
    """A value of type ``tp`` from JSON, or ConfigError naming ``path``."""
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin in (typing.Union, types.UnionType):
        if v is None and type(None) in args:
            return None
        (inner,) = [a for a in args if a is not type(None)]
        return _build(inner, v, path)
    if isinstance(tp, type) and is_dataclass(tp):
        if not isinstance(v, dict):
            raise _fail(path, f"must be an object, got {type(v).__name__}")
        hints = typing.get_type_hints(tp)
        names = {f.name for f in fields(tp)}
        for key in v:
            if key not in names:
                raise _fail(_join(path, key), f"unknown field (allowed: {', '.join(sorted(names))})")
        out = {}
        for f in fields(tp):
            if f.name in v:
                out[f.name] = _build(hints[f.name], v[f.name], _join(path, f.name))
            elif f.default is MISSING and f.default_factory is MISSING:
                raise _fail(_join(path, f.name), "missing (required)")
        return tp(**out)
    if origin is tuple:
        if not isinstance(v, list):
            raise _fail(path, f"must be a list, got {v!r}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_build(args[0], x, f"{path}[{k}]") for k, x in enumerate(v))
        if len(v) != len(args):
            raise _fail(path, f"must be a list of {len(args)}, got {len(v)}")
        return tuple(_build(a, x, f"{path}[{k}]") for k, (a, x) in enumerate(zip(args, v)))
    if origin is dict:
        if not isinstance(v, dict):
            raise _fail(path, f"must be an object, got {type(v).__name__}")
        return {str(k): _build(args[1], x, _join(path, k)) for k, x in v.items()}
    if tp is bool:
        if not isinstance(v, bool):
            raise _fail(path, f"must be true or false, got {v!r}")
        return v
    if tp is int:
        if isinstance(v, bool) or not isinstance(v, int):
            raise _fail(path, f"must be an integer, got {v!r}")
        return v
    if tp is float:
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise _fail(path, f"must be a finite number, got {v!r}")
        return float(v)
    if tp is str:
        if not isinstance(v, str):
            raise _fail(path, f"must be a string, got {v!r}")
        return v
    raise TypeError(f"config type {tp!r} at {path} has no reader")  # a bug here, not in the file


def _join(path: str, key: str) -> str:
    return f"{path}.{key}" if path else key


def _check(cfg: FirmwareConfig) -> None:
    """What types alone do not say."""
    r, d, lp = cfg.robot, cfg.drives, cfg.loop
    known = laws()
    if r.role not in ("leader", "follower"):
        raise _fail("robot.role", f"must be 'leader' or 'follower', got {r.role!r}")
    if r.controller not in known:
        raise _fail("robot.controller", f"unknown controller {r.controller!r} (known: {', '.join(known)})")
    spec = known[r.controller]
    if spec.role != r.role:
        raise _fail("robot.controller", f"{r.controller!r} is a law for a {spec.role}, but role is {r.role!r}")
    names = {f.name for f in fields(spec.gains)}
    for k in r.gains:
        if k not in names:
            raise _fail(f"robot.gains.{k}", f"not a gain of {r.controller!r} (its gains: {', '.join(sorted(names))})")
    for name, why in validate(spec.gains(**r.gains)):
        raise _fail(f"robot.gains.{name}", why)
    if r.safety is not None:
        for name, why in validate(r.safety):
            raise _fail(f"robot.safety.{name}", why)
    body = Physical(wheel_base_m=r.wheel_base_m, wheel_radius_m=r.wheel_radius_m, counts_per_rev=r.counts_per_rev,
                    radius_m=r.radius_m)  # fmt: skip
    for name, why in validate(body):
        raise _fail(f"robot.{name}", why)
    for name in ("neighbour_timeout_s", "neighbour_max_speed_mps"):
        if getattr(r, name) <= 0:
            raise _fail(f"robot.{name}", f"must be > 0, got {getattr(r, name)}")
    if r.max_wheel_counts_per_s is not None and r.max_wheel_counts_per_s < 1:
        raise _fail("robot.max_wheel_counts_per_s", "the wheel limit must be >= 1")
    starts = [p.id for p in r.fleet_start]
    for i, sp in enumerate(r.fleet_start):
        if sp.id == r.id or sp.id in starts[:i]:
            raise _fail(f"robot.fleet_start[{i}]", f"robot {sp.id}: another robot's id, once each")
    for i, n in enumerate(r.neighbours):
        if n.weight <= 0 or n.id == r.id:
            raise _fail(f"robot.neighbours[{i}]", "needs a weight > 0 and another robot's id")
    for name, node in (("left_node", d.left_node), ("right_node", d.right_node)):
        if not 1 <= node <= 127:
            raise _fail(f"drives.{name}", f"a CANopen node id is 1..127, got {node}")
    if d.left_node == d.right_node:
        raise _fail("drives.right_node", "the two drives need different node ids")
    if not 0 <= d.accel_counts_s2 <= 0xFFFFFFFF or not 0 <= d.heartbeat_ms <= 0xFFFF:
        raise _fail("drives", "accel_counts_s2 is u32 and heartbeat_ms u16 on the drive")
    if lp.clock not in CLOCKS:
        raise _fail("loop.clock", f"must be one of {', '.join(CLOCKS)}, got {lp.clock!r}")
    if not 0 < lp.dt_s <= 1 or lp.ticks < 1 or lp.scan_every < 1:
        raise _fail("loop", "dt_s must be in (0, 1] s, ticks and scan_every >= 1")
    if lp.lockstep_timeout_s <= 0 or lp.startup_timeout_s <= 0 or not 0 <= lp.rt_priority <= 99:
        raise _fail("loop", "time-outs must be > 0 s and rt_priority in 0..99")
    if not 0 <= lp.phase_s < lp.dt_s:
        raise _fail("loop.phase_s", f"must be in [0, dt_s) = [0, {lp.dt_s}), got {lp.phase_s}")
    for name, port in (("sensors.port", cfg.sensors.port), ("gcs.port", cfg.gcs.port if cfg.gcs else 1)):
        if not 1 <= port <= 65535:
            raise _fail(name, f"must be a UDP port 1..65535, got {port}")
    z = cfg.zenoh
    if z.mode not in ("peer", "client"):
        raise _fail("zenoh.mode", f"must be 'peer' or 'client', got {z.mode!r}")
    if z.mode == "client" and (z.listen or not z.connect):
        raise _fail("zenoh", "a client listens on nothing and connects to its router(s): listen [] and connect non-empty")
    _check_zenoh_security(z, r.id)
    if cfg.network is not None:
        _check_network(cfg.network)
    if cfg.gcs is not None:
        try:
            Datum(*cfg.gcs.datum)
        except ValueError as e:
            raise _fail("gcs.datum", str(e)) from None


def _check_zenoh_security(z: ZenohSection, robot_id: int) -> None:
    if z.insecure:
        if z.tls is not None:
            raise _fail("zenoh.insecure", "true, yet zenoh.tls is given: choose one")
        return
    if z.tls is None:
        raise _fail("zenoh.tls", "missing: a robot proves who it is with its certificate (ca, cert, key files); "
                    "set zenoh.insecure true for plain, unauthenticated zenoh")  # fmt: skip
    for k, ep in [*(("listen", e) for e in z.listen), *(("connect", e) for e in z.connect)]:
        if not ep.startswith("tls/"):
            raise _fail(f"zenoh.{k}", f"{ep!r}: with zenoh.tls every endpoint is tls/HOST:PORT")
    if z.routers and z.mode != "client":
        raise _fail("zenoh.routers", "only a client trusts routers to forward for the others")
    for name in ("ca", "cert", "key"):
        path = Path(getattr(z.tls, name))
        if not path.is_file():
            raise _fail(f"zenoh.tls.{name}", f"{path}: no such file")
    if (mode := Path(z.tls.key).stat().st_mode) & 0o077:
        raise _fail("zenoh.tls.key", f"{z.tls.key} is readable by others (mode {mode & 0o777:o}): chmod 600 it")
    from firmware.io.zenoh_security import CertificateError, check_certificate

    try:
        check_certificate(Path(z.tls.cert), Path(z.tls.ca), robot_id)
    except CertificateError as e:
        raise _fail("zenoh.tls.cert", str(e)) from None


def _check_network(n: NetworkSection) -> None:
    qualities: list[tuple[str, NetworkSection | LinkSection]] = [("network", n)]
    qualities += [(f"network.links[{k}]", q) for k, q in enumerate(n.links)]
    for path, q in qualities:
        if not 0.0 <= q.loss <= 1.0:
            raise _fail(f"{path}.loss", f"a probability in [0, 1], got {q.loss}")
        if q.delay_s < 0 or q.jitter_s < 0:
            raise _fail(path, "delay_s and jitter_s must be >= 0")
    if n.radio is not None and not 0 <= n.radio.near_m < n.radio.range_m:
        raise _fail("network.radio", "needs 0 <= near_m < range_m")
    for k, p in enumerate(n.partitions):
        members = [r for g in p.groups for r in g]
        if p.end_s <= p.start_s or len(members) != len(set(members)):
            raise _fail(f"network.partitions[{k}]", "needs end_s > start_s and groups that do not overlap")
