"""The scenario schema: one TOML file describes a run. This module is its only definition;
docs/scenarios.md documents it, docs/reference/scenario.md (generated) every declared field.

Loading validates everything before anything runs. A bad file raises ScenarioError naming the
field and the reason (the CLI turns it into exit code 2).
"""

from __future__ import annotations

import json
import math
import tomllib
from dataclasses import dataclass, fields, replace
from importlib import resources
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20 import common as _mavlink

from firmware.control.params import bound_of, bounded, bounded_int, check, validate
from firmware.control.registry import NEEDS_IN_NEIGHBOUR, NEEDS_LEADER, NEEDS_ROUTE, laws
from firmware.control.safety import SafetyParams
from firmware.io.radio import LinkQuality, NetworkModel, Partition, RadioRange
from firmware.laws.consensus import adjacency, has_spanning_tree
from hil.scenario import generated


class ScenarioError(ValueError):
    """An invalid scenario; the message starts with the offending field's path."""


# The MAVLink sensor link carries at most this many range sectors (OBSTACLE_DISTANCE.distances).
MAX_SECTORS = dict(
    zip(_mavlink.MAVLink_obstacle_distance_message.ordered_fieldnames, _mavlink.MAVLink_obstacle_distance_message.array_lengths)
)["distances"]


@dataclass(frozen=True)
class Physical:
    wheel_base_m: float = bounded(0.5, 0.0, 100.0, "m", "distance between the wheels", low_open=True)
    wheel_radius_m: float = bounded(0.1, 0.0, 10.0, "m", "wheel radius", low_open=True)
    counts_per_rev: int = bounded_int(4096, 1, 2**31 - 1, "counts", "encoder counts per wheel revolution")
    radius_m: float = bounded(0.3, 0.0, 100.0, "m", "footprint radius (collisions, range sensor)", low_open=True)
    motor_time_constant_s: float = bounded(0.0, 0.0, 100.0, "s", "first-order lag of the wheel speed; 0 = ideal")
    max_wheel_speed_mps: float = bounded(
        math.inf, 0.0, 1000.0, "m/s", "wheel speed limit; inf = none", low_open=True, allow_inf=True
    )
    max_wheel_accel_mps2: float = bounded(
        math.inf, 0.0, 1e4, "m/s^2", "wheel acceleration limit; inf = none", low_open=True, allow_inf=True
    )


@dataclass(frozen=True)
class Sensors:
    range_sectors: int = bounded_int(
        MAX_SECTORS, 1, MAX_SECTORS, "sectors", "range sensor sectors (OBSTACLE_DISTANCE carries 72)"
    )
    range_max_m: float = bounded(10.0, 0.0, 655.0, "m", "range sensor reach (uint16 centimetres on the wire)", low_open=True)
    range_rate_hz: float = bounded(10.0, 0.0, 1000.0, "Hz", "range scans per second", low_open=True)


@dataclass(frozen=True)
class MetricsSpec:
    e_window_ticks: int = bounded_int(500, 1, 10**9, "ticks", "N of the paper's E metric")
    formation_tolerance_m: float = bounded(0.5, 0.0, 1e3, "m", "formation settled: every deviation below this ...", low_open=True)
    formation_hold_s: float = bounded(2.0, 0.0, 1e6, "s", "... for this long")
    settle_speed_tolerance_mps: float = bounded(
        0.005, 0.0, 10.0, "m/s", "Table 1 settling: |v_follower - v_leader| below this", low_open=True
    )


@dataclass(frozen=True)
class RobotSpec:
    id: int
    role: str
    controller: str
    gains: Any
    pose: tuple[float, float, float]  # x [m], y [m], heading [rad]
    physical: Physical
    leader: int | None
    follow_offset: tuple[float, float]
    formation_offset: tuple[float, float]
    dwa: bool


@dataclass(frozen=True)
class ObstacleSpec:
    center: tuple[float, float]
    radius: float


FAULT_KINDS = ("kill", "freeze", "drive_fault", "sensor_dropout", "can_loss")
REALTIME_ONLY_FAULTS = ("freeze", "can_loss")  # the HIL fleet in realtime plays them; docs/faults.md
DRIVE_FAULT_EMCY = 0x2310  # CiA 301/402: continuous over-current, device output side
_TIMED_FAULTS = ("freeze", "sensor_dropout", "can_loss")  # these need duration_s


@dataclass(frozen=True)
class FaultSpec:
    """A planned fault: at at_s, robot's firmware is killed (SIGKILL) or frozen (SIGSTOP, for
    duration_s, then SIGCONT), or one of its drives faults (EMCY), or its pose fix and range scan
    stop for duration_s, or its CAN bus loses ``ratio`` of its frames for duration_s."""

    robot: int
    at_s: float
    kind: str
    duration_s: float = 0.0
    drive: str = "left"  # drive_fault: which wheel
    ratio: float = 0.0  # can_loss: fraction of the bus's frames lost

    def tick(self, dt: float) -> int:
        return round(self.at_s / dt)

    def active(self, t: float) -> bool:
        return self.at_s - 1e-9 <= t < self.at_s + self.duration_s - 1e-9


@dataclass(frozen=True)
class Scenario:
    name: str
    description: str
    dt_s: float
    duration_s: float
    robots: tuple[RobotSpec, ...]
    edges: tuple[tuple[int, int, float], ...]  # (receiver, sender, weight)
    obstacles: tuple[ObstacleSpec, ...]
    waypoints: tuple[tuple[float, float], ...]  # the leader's waypoints, goal last
    goal_tolerance_m: float
    sensors: Sensors
    metrics: MetricsSpec
    network: NetworkModel = NetworkModel()  # the neighbour exchange's simulated radio; ideal by default
    faults: tuple[FaultSpec, ...] = ()
    safety: SafetyParams | None = None  # every robot's barrier filter; None = off ([safety] enabled = false)

    @property
    def ticks(self) -> int:
        return round(self.duration_s / self.dt_s)

    @property
    def goal(self) -> tuple[float, float] | None:
        return self.waypoints[-1] if self.waypoints else None

    def robot(self, rid: int) -> RobotSpec:
        return next(r for r in self.robots if r.id == rid)

    @property
    def leader(self) -> RobotSpec | None:
        return next((r for r in self.robots if r.role == "leader"), None)

    def in_neighbours(self, rid: int) -> dict[int, float]:
        return {j: w for i, j, w in self.edges if i == rid}


# -- parsing helpers -------------------------------------------------------------------------
def _fail(path: str, why: str) -> ScenarioError:
    return ScenarioError(f"{path}: {why}")


def _table(d: Any, path: str, allowed: set[str], required: set[str] = frozenset()) -> dict[str, Any]:
    if not isinstance(d, dict):
        raise _fail(path, f"must be a table, got {type(d).__name__}")
    for k in d:
        if k not in allowed:
            raise _fail(f"{path}.{k}" if path else k, f"unknown field (allowed: {', '.join(sorted(allowed))})")
    for k in required:
        if k not in d:
            raise _fail(f"{path}.{k}" if path else k, "missing (required)")
    return d


def _num(v: Any, path: str, low: float = -math.inf, high: float = math.inf, *, strict_low: bool = False) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise _fail(path, f"must be a number, got {v!r}")
    v = float(v)
    if math.isnan(v):
        raise _fail(path, "must not be NaN")
    if (v <= low if strict_low else v < low) or v > high:
        lo = f"> {low}" if strict_low else f">= {low}"
        raise _fail(path, f"must be {lo} and <= {high}, got {v}")
    return v


def _int(v: Any, path: str, low: int = 0) -> int:
    if isinstance(v, bool) or not isinstance(v, int):
        raise _fail(path, f"must be an integer, got {v!r}")
    if v < low:
        raise _fail(path, f"must be >= {low}, got {v}")
    return v


def _vec(v: Any, path: str, n: int) -> tuple[float, ...]:
    if not isinstance(v, list) or len(v) != n:
        raise _fail(path, f"must be a list of {n} numbers, got {v!r}")
    out = tuple(_num(x, f"{path}[{k}]") for k, x in enumerate(v))
    if not all(math.isfinite(x) for x in out):
        raise _fail(path, "must be finite")
    return out


def _dataclass_from(cls: type, d: Any, path: str, base: Any = None) -> Any:
    """A settings dataclass from a TOML table: unknown fields refused, each value checked
    against the bounds its field declares (firmware.control.params), the first problem named."""
    names = {f.name for f in fields(cls)}
    d = _table(d, path, names)
    values = {} if base is None else {f.name: getattr(base, f.name) for f in fields(cls)}
    for f in fields(cls):
        if f.name not in d:
            continue
        raw, b = d[f.name], bound_of(cls, f.name)
        why = check(b, raw) if b is not None else None
        if why is not None:
            raise _fail(f"{path}.{f.name}", why)
        values[f.name] = int(raw) if b is not None and b.integer else float(raw)
    return cls(**values)


def _physical(d: Any, path: str, base: Physical) -> Physical:
    return _dataclass_from(Physical, d, path, base)


_ROBOT_KEYS = {"id", "role", "controller", "gains", "pose", "physical", "leader", "follow_offset", "formation_offset", "dwa"}
_TOP_KEYS = {
    "name", "description", "dt_s", "duration_s", "robots", "graph", "obstacles", "goal", "waypoints",
    "goal_tolerance_m", "physical", "sensors", "metrics", "network", "faults", "safety",
}  # fmt: skip


def _robot(d: Any, path: str, phys: Physical) -> RobotSpec:
    d = _table(d, path, _ROBOT_KEYS, {"id", "role", "controller", "pose"})
    rid = _int(d["id"], f"{path}.id")
    role = d["role"]
    if role not in ("leader", "follower"):
        raise _fail(f"{path}.role", f"must be 'leader' or 'follower', got {role!r}")
    ctrl = d["controller"]
    known = laws()
    if ctrl not in known:
        raise _fail(f"{path}.controller", f"unknown controller {ctrl!r} (known: {', '.join(known)})")
    spec = known[ctrl]
    if spec.role != role:
        raise _fail(f"{path}.controller", f"{ctrl!r} is a law for a {spec.role}, but role is {role!r}")
    gains = _dataclass_from(spec.gains, d.get("gains", {}), f"{path}.gains")
    problems = validate(gains)
    if problems:
        field_name, why = problems[0]
        raise _fail(f"{path}.gains.{field_name}", why)
    x, y, hdg = _vec(d["pose"], f"{path}.pose", 3)
    leader = d.get("leader")
    if leader is not None:
        leader = _int(leader, f"{path}.leader")
    if NEEDS_LEADER in spec.needs and leader is None:
        raise _fail(f"{path}.leader", f"controller {ctrl!r} follows a leader: give its id")
    dwa = d.get("dwa", False)
    if not isinstance(dwa, bool):
        raise _fail(f"{path}.dwa", f"must be true or false, got {dwa!r}")
    return RobotSpec(
        id=rid,
        role=role,
        controller=ctrl,
        gains=gains,
        pose=(x, y, math.radians(hdg)),
        physical=_physical(d.get("physical", {}), f"{path}.physical", phys),
        leader=leader,
        follow_offset=_vec(d.get("follow_offset", [0.0, 0.0]), f"{path}.follow_offset", 2),  # type: ignore[arg-type]
        formation_offset=_vec(d.get("formation_offset", [0.0, 0.0]), f"{path}.formation_offset", 2),  # type: ignore[arg-type]
        dwa=dwa,
    )


def parse(doc: dict[str, Any], name: str) -> Scenario:
    """Validate a parsed TOML document into a Scenario."""
    doc = _table(doc, "", _TOP_KEYS, {"dt_s", "duration_s", "robots"})
    dt = _num(doc["dt_s"], "dt_s", 0.0, 1.0, strict_low=True)
    duration = _num(doc["duration_s"], "duration_s", 0.0, 1e6, strict_low=True)
    if duration < dt:
        raise _fail("duration_s", f"shorter than one tick (dt_s = {dt})")
    phys = _physical(doc.get("physical", {}), "physical", Physical())
    raw_robots = doc["robots"]
    if not isinstance(raw_robots, list) or not raw_robots:
        raise _fail("robots", "must be a non-empty array of tables ([[robots]])")
    robots = tuple(_robot(r, f"robots[{k}]", phys) for k, r in enumerate(raw_robots))
    ids = [r.id for r in robots]
    for k, rid in enumerate(ids):
        if ids.index(rid) != k:
            raise _fail(f"robots[{k}].id", f"duplicate id {rid}")
    if sum(r.role == "leader" for r in robots) > 1:
        raise _fail("robots", "at most one robot may have role 'leader'")
    edges = _edges(doc.get("graph", {}), set(ids))
    for k, r in enumerate(robots):
        if r.leader is not None:
            if r.leader not in ids or r.leader == r.id:
                raise _fail(f"robots[{k}].leader", f"no other robot with id {r.leader}")
            if not any(i == r.id and j == r.leader for i, j, _ in edges):
                edges.append((r.id, r.leader, 1.0))  # following a robot means hearing it
        if NEEDS_IN_NEIGHBOUR in laws()[r.controller].needs and not any(i == r.id for i, _, _ in edges):
            raise _fail(f"robots[{k}]", f"{r.controller} follower {r.id} has no in-neighbour in graph.edges")
    if any(NEEDS_IN_NEIGHBOUR in laws()[r.controller].needs for r in robots):
        index = {rid: k for k, rid in enumerate(ids)}
        a = adjacency(len(ids), [(index[i], index[j], w) for i, j, w in edges])
        if not has_spanning_tree(a):
            raise _fail("graph.edges", "the digraph has no directed spanning tree: consensus cannot converge")
    obstacles = tuple(_obstacle(o, f"obstacles[{k}]") for k, o in enumerate(_list(doc.get("obstacles", []), "obstacles")))
    waypoints = tuple(tuple(_vec(w, f"waypoints[{k}]", 2)) for k, w in enumerate(_list(doc.get("waypoints", []), "waypoints")))
    if "goal" in doc:
        waypoints = waypoints + (tuple(_vec(doc["goal"], "goal", 2)),)
    for k, r in enumerate(robots):
        if NEEDS_ROUTE in laws()[r.controller].needs and not waypoints:
            raise _fail(f"robots[{k}].controller", f"an {r.controller!r} leader needs a goal or waypoints")
    desc = doc.get("description", "")
    if not isinstance(desc, str):
        raise _fail("description", "must be a string")
    nm = doc.get("name", name)
    if not isinstance(nm, str) or not nm:
        raise _fail("name", "must be a non-empty string")
    return Scenario(
        name=nm,
        description=desc,
        dt_s=dt,
        duration_s=duration,
        robots=robots,
        edges=tuple(edges),
        obstacles=obstacles,
        waypoints=waypoints,  # type: ignore[arg-type]
        goal_tolerance_m=_num(doc.get("goal_tolerance_m", 0.5), "goal_tolerance_m", 0.0, strict_low=True),
        sensors=_sensors(doc.get("sensors", {})),
        metrics=_dataclass_from(MetricsSpec, doc.get("metrics", {}), "metrics"),
        network=_network(doc.get("network", {}), set(ids)),
        faults=_faults(doc.get("faults", []), set(ids), duration),
        safety=_safety(doc.get("safety", {}), phys),
    )


def _list(v: Any, path: str) -> list[Any]:
    if not isinstance(v, list):
        raise _fail(path, f"must be an array, got {type(v).__name__}")
    return v


def _edges(d: Any, ids: set[int]) -> list[tuple[int, int, float]]:
    d = _table(d, "graph", {"edges"})
    out = []
    for k, e in enumerate(_list(d.get("edges", []), "graph.edges")):
        p = f"graph.edges[{k}]"
        if not isinstance(e, list) or len(e) not in (2, 3):
            raise _fail(p, f"must be [receiver, sender] or [receiver, sender, weight], got {e!r}")
        i, j = _int(e[0], f"{p}[0]"), _int(e[1], f"{p}[1]")
        w = _num(e[2], f"{p}[2]", 0.0, strict_low=True) if len(e) == 3 else 1.0
        for idx, node in ((0, i), (1, j)):
            if node not in ids:
                raise _fail(f"{p}[{idx}]", f"no robot with id {node}")
        if i == j:
            raise _fail(p, "a robot cannot receive from itself")
        if any(a == i and b == j for a, b, _ in out):
            raise _fail(p, f"duplicate edge {i} <- {j}")
        out.append((i, j, w))
    return out


def _obstacle(d: Any, path: str) -> ObstacleSpec:
    d = _table(d, path, {"center", "radius"}, {"center", "radius"})
    return ObstacleSpec(tuple(_vec(d["center"], f"{path}.center", 2)), _num(d["radius"], f"{path}.radius", 0.0, strict_low=True))  # type: ignore[arg-type]


def _sensors(d: Any) -> Sensors:
    return _dataclass_from(Sensors, d, "sensors")


_LINK_KEYS = {"loss", "delay_ms", "jitter_ms"}


def _quality(d: dict[str, Any], path: str, base: LinkQuality) -> LinkQuality:
    loss = _num(d["loss"], f"{path}.loss", 0.0, 1.0) if "loss" in d else base.loss
    delay = _num(d["delay_ms"], f"{path}.delay_ms", 0.0, 1e6) / 1e3 if "delay_ms" in d else base.delay_s
    jitter = _num(d["jitter_ms"], f"{path}.jitter_ms", 0.0, 1e6) / 1e3 if "jitter_ms" in d else base.jitter_s
    return LinkQuality(loss, delay, jitter)


PARTITION_MODES = ("radio", "link")  # link: a host's radio veth taken down (fleet run --hosts)


def _network(d: Any, ids: set[int]) -> NetworkModel:
    """[network]: the simulated radio between the firmwares (firmware.io.radio)."""
    d = _table(d, "network", _LINK_KEYS | {"seed", "links", "radio", "partitions"})
    seed = _int(d.get("seed", 0), "network.seed")
    default = _quality(d, "network", LinkQuality())
    links: dict[tuple[int, int], LinkQuality] = {}
    for k, raw in enumerate(_list(d.get("links", []), "network.links")):
        p = f"network.links[{k}]"
        e = _table(raw, p, _LINK_KEYS | {"from", "to"}, {"from", "to"})
        a, b = _int(e["from"], f"{p}.from"), _int(e["to"], f"{p}.to")
        for key, node in (("from", a), ("to", b)):
            if node not in ids:
                raise _fail(f"{p}.{key}", f"no robot with id {node}")
        if a == b or (a, b) in links:
            raise _fail(p, f"a link {a} -> {b} between two robots, once")
        links[(a, b)] = _quality(e, p, default)
    radio = None
    if "radio" in d:
        r = _table(d["radio"], "network.radio", {"range_m", "near_m"}, {"range_m"})
        rng = _num(r["range_m"], "network.radio.range_m", 0.0, 1e6, strict_low=True)
        near = _num(r.get("near_m", 0.0), "network.radio.near_m", 0.0, rng)
        if near >= rng:
            raise _fail("network.radio.near_m", f"must be below range_m ({rng})")
        radio = RadioRange(rng, near)
    parts = []
    for k, raw in enumerate(_list(d.get("partitions", []), "network.partitions")):
        p = f"network.partitions[{k}]"
        e = _table(raw, p, {"start_s", "end_s", "groups", "mode"}, {"start_s", "end_s", "groups"})
        mode = e.get("mode", "radio")
        if mode not in PARTITION_MODES:
            raise _fail(f"{p}.mode", f"one of {', '.join(PARTITION_MODES)}, got {mode!r}")
        start, end = _num(e["start_s"], f"{p}.start_s", 0.0), _num(e["end_s"], f"{p}.end_s", 0.0)
        if end <= start:
            raise _fail(f"{p}.end_s", f"must be after start_s ({start})")
        groups, seen = [], set()
        for g_k, g in enumerate(_list(e["groups"], f"{p}.groups")):
            members = [_int(x, f"{p}.groups[{g_k}]") for x in _list(g, f"{p}.groups[{g_k}]")]
            for rid in members:
                if rid not in ids:
                    raise _fail(f"{p}.groups[{g_k}]", f"no robot with id {rid}")
                if rid in seen:
                    raise _fail(f"{p}.groups[{g_k}]", f"robot {rid} is in two groups")
                seen.add(rid)
            groups.append(frozenset(members))
        parts.append(Partition(start, end, tuple(groups), mode))
    return NetworkModel(seed, default, links, radio, tuple(parts))


def _faults(d: Any, ids: set[int], duration: float) -> tuple[FaultSpec, ...]:
    out = []
    for k, raw in enumerate(_list(d, "faults")):
        p = f"faults[{k}]"
        e = _table(raw, p, {"robot", "at_s", "kind", "duration_s", "drive", "ratio"}, {"robot", "at_s", "kind"})
        rid = _int(e["robot"], f"{p}.robot")
        if rid not in ids:
            raise _fail(f"{p}.robot", f"no robot with id {rid}")
        kind = e["kind"]
        if kind not in FAULT_KINDS:
            raise _fail(f"{p}.kind", f"one of {', '.join(FAULT_KINDS)}, got {kind!r}")
        at = _num(e["at_s"], f"{p}.at_s", 0.0, duration, strict_low=True)
        dur = _num(e["duration_s"], f"{p}.duration_s", 0.0, 1e6, strict_low=True) if "duration_s" in e else 0.0
        if kind in _TIMED_FAULTS and dur <= 0:
            raise _fail(f"{p}.duration_s", f"a {kind} needs a duration")
        drive = e.get("drive", "left")
        if drive not in ("left", "right"):
            raise _fail(f"{p}.drive", f"'left' or 'right', got {drive!r}")
        ratio = _num(e["ratio"], f"{p}.ratio", 0.0, 1.0) if "ratio" in e else 0.0
        if kind == "can_loss" and ratio <= 0:
            raise _fail(f"{p}.ratio", "a can_loss needs the fraction of frames lost, in (0, 1]")
        out.append(FaultSpec(rid, at, kind, dur, drive, ratio))
    killed = [f.robot for f in out if f.kind == "kill"]
    if len(killed) != len(set(killed)):
        raise _fail("faults", "a robot can be killed once")
    return tuple(out)


def _safety(d: Any, phys: Physical) -> SafetyParams | None:
    """[safety]: on unless ``enabled = false``; its speed limits default to the wheels' own."""
    names = {f.name for f in fields(SafetyParams)}
    d = dict(_table(d, "safety", names | {"enabled"}))
    enabled = d.pop("enabled", True)
    if not isinstance(enabled, bool):
        raise _fail("safety.enabled", f"must be true or false, got {enabled!r}")
    vmax = phys.max_wheel_speed_mps if math.isfinite(phys.max_wheel_speed_mps) else SafetyParams.max_speed_mps
    base = SafetyParams(max_speed_mps=vmax, max_omega_rps=min(2.0 * vmax / phys.wheel_base_m, SafetyParams.max_omega_rps))
    p = _dataclass_from(SafetyParams, d, "safety", base)
    return p if enabled else None


def without_safety(sc: Scenario) -> Scenario:
    """The command line's --no-safety: the same run with every robot's barrier filter off."""
    return replace(sc, safety=None)


def with_duration(sc: Scenario, duration_s: float | None) -> Scenario:
    """The command line's --duration over the scenario's duration_s (faults after it never come)."""
    if duration_s is None:
        return sc
    d = _num(duration_s, "--duration", 0.0, 1e6, strict_low=True)
    if d < sc.dt_s:
        raise _fail("--duration", f"shorter than one tick (dt_s = {sc.dt_s})")
    return replace(sc, duration_s=d)


def with_network(sc: Scenario, loss: float | None, delay_ms: float | None, jitter_ms: float | None, seed: int | None) -> Scenario:
    """The command line's --loss/--delay-ms/--jitter-ms/--seed over the scenario's [network]
    defaults (per-link settings stay); ScenarioError names the option."""
    n, q = sc.network, sc.network.default
    q = LinkQuality(
        q.loss if loss is None else _num(loss, "--loss", 0.0, 1.0),
        q.delay_s if delay_ms is None else _num(delay_ms, "--delay-ms", 0.0, 1e6) / 1e3,
        q.jitter_s if jitter_ms is None else _num(jitter_ms, "--jitter-ms", 0.0, 1e6) / 1e3,
    )
    return replace(sc, network=replace(n, default=q, seed=n.seed if seed is None else seed))


# -- loading ---------------------------------------------------------------------------------
BUILTIN_PACKAGE = "hil.scenario.builtins"


def builtin_names() -> list[str]:
    return sorted(p.name[:-5] for p in resources.files(BUILTIN_PACKAGE).iterdir() if p.name.endswith(".toml"))


def source(name_or_path: str) -> tuple[str, bytes]:
    """(file name, bytes) of a scenario's source, as a recording attaches it: the TOML, or for a
    generated one the document it was generated as (JSON)."""
    if (m := generated.NAME.match(name_or_path)) and not Path(name_or_path).exists():
        return f"{name_or_path}.json", json.dumps(generated.scale_doc(int(m.group(1))), indent=1).encode()
    if name_or_path in builtin_names():
        return f"{name_or_path}.toml", resources.files(BUILTIN_PACKAGE).joinpath(f"{name_or_path}.toml").read_bytes()
    return Path(name_or_path).name, Path(name_or_path).read_bytes()


def load(name_or_path: str) -> Scenario:
    """A built-in scenario by name, a generated one (``scale-N``, hil/scenario/generated.py), or a TOML
    file by path."""
    if (m := generated.NAME.match(name_or_path)) and not Path(name_or_path).exists():
        try:
            return parse(generated.scale_doc(int(m.group(1))), name_or_path)
        except ValueError as e:
            raise ScenarioError(str(e)) from None
    if name_or_path in builtin_names():
        text = resources.files(BUILTIN_PACKAGE).joinpath(f"{name_or_path}.toml").read_text()
        name = name_or_path
    else:
        path = Path(name_or_path)
        if not path.is_file():
            raise ScenarioError(f"{name_or_path}: no such built-in scenario or file (built-ins: {', '.join(builtin_names())})")
        text, name = path.read_text(), path.stem
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ScenarioError(f"{name_or_path}: not valid TOML: {e}") from e
    return parse(doc, name)
