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

from firmware.control.body import Physical
from firmware.control.params import bounded, bounded_int, validate
from firmware.control.registry import FOLLOW_POINT, NEEDS_IN_NEIGHBOUR, NEEDS_LEADER, NEEDS_ROUTE, laws
from firmware.control.safety import SafetyParams
from firmware.io.radio import LinkQuality, NetworkModel
from firmware.laws.consensus import adjacency, has_spanning_tree
from hil.scenario import generated
from hil.scenario.acceptance import Check, checks
from hil.scenario.checks import ScenarioError, array, dataclass_from, fail, integer, num, table, vec
from hil.scenario.faults import DRIVE_FAULT_EMCY, FAULT_KINDS, REALTIME_ONLY_FAULTS, FaultSpec, faults
from hil.scenario.network import PARTITION_MODES, network

# Re-exported: the scenario's contract, read through this module (its parts live beside it).
__all__ = [
    "DRIVE_FAULT_EMCY", "FAULT_KINDS", "PARTITION_MODES", "REALTIME_ONLY_FAULTS", "FaultSpec", "MetricsSpec", "ObstacleSpec",
    "Physical", "RobotSpec", "Scenario", "ScenarioError", "Sensors", "builtin_names", "load", "parse", "source",
    "with_duration", "with_network", "without_safety",
]  # fmt: skip


# The MAVLink sensor link carries at most this many range sectors (OBSTACLE_DISTANCE.distances).
MAX_SECTORS = dict(
    zip(_mavlink.MAVLink_obstacle_distance_message.ordered_fieldnames, _mavlink.MAVLink_obstacle_distance_message.array_lengths)
)["distances"]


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
    checks: tuple[Check, ...] = ()  # acceptance checks on the run's report ([checks], hil.scenario.acceptance)
    # The duration_s the file gives, when --duration runs it for another: its checks are then
    # measured and shown, but judge a run they were not written for and set no exit code.
    written_duration_s: float | None = None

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


def _physical(d: Any, path: str, base: Physical) -> Physical:
    return dataclass_from(Physical, d, path, base)


_ROBOT_KEYS = {"id", "role", "controller", "gains", "pose", "physical", "leader", "follow_offset", "formation_offset", "dwa"}
_TOP_KEYS = {
    "name", "description", "dt_s", "duration_s", "robots", "graph", "obstacles", "goal", "waypoints",
    "goal_tolerance_m", "physical", "sensors", "metrics", "network", "faults", "safety", "checks",
}  # fmt: skip


def _robot(d: Any, path: str, phys: Physical) -> RobotSpec:
    d = table(d, path, _ROBOT_KEYS, {"id", "role", "controller", "pose"})
    rid = integer(d["id"], f"{path}.id")
    role = d["role"]
    if role not in ("leader", "follower"):
        raise fail(f"{path}.role", f"must be 'leader' or 'follower', got {role!r}")
    ctrl = d["controller"]
    known = laws()
    if ctrl not in known:
        raise fail(f"{path}.controller", f"unknown controller {ctrl!r} (known: {', '.join(known)})")
    spec = known[ctrl]
    if spec.role != role:
        raise fail(f"{path}.controller", f"{ctrl!r} is a law for a {spec.role}, but role is {role!r}")
    gains = dataclass_from(spec.gains, d.get("gains", {}), f"{path}.gains")
    problems = validate(gains)
    if problems:
        field_name, why = problems[0]
        raise fail(f"{path}.gains.{field_name}", why)
    x, y, hdg = vec(d["pose"], f"{path}.pose", 3)
    leader = d.get("leader")
    if leader is not None:
        leader = integer(leader, f"{path}.leader")
    if NEEDS_LEADER in spec.needs and leader is None:
        raise fail(f"{path}.leader", f"controller {ctrl!r} follows a leader: give its id")
    dwa = d.get("dwa", False)
    if not isinstance(dwa, bool):
        raise fail(f"{path}.dwa", f"must be true or false, got {dwa!r}")
    return RobotSpec(
        id=rid,
        role=role,
        controller=ctrl,
        gains=gains,
        pose=(x, y, math.radians(hdg)),
        physical=_physical(d.get("physical", {}), f"{path}.physical", phys),
        leader=leader,
        follow_offset=vec(d.get("follow_offset", [0.0, 0.0]), f"{path}.follow_offset", 2),  # type: ignore[arg-type]
        formation_offset=vec(d.get("formation_offset", [0.0, 0.0]), f"{path}.formation_offset", 2),  # type: ignore[arg-type]
        dwa=dwa,
    )


def _robots_and_graph(robots: tuple[RobotSpec, ...], graph: Any) -> list[tuple[int, int, float]]:
    """The robots checked against each other and the communication digraph: unique ids, one
    leader at most, every leader a robot, a spanning tree when a law needs in-neighbours. Returns
    the graph's edges, with each follower's edge to its leader added (following means hearing)."""
    ids = [r.id for r in robots]
    for k, rid in enumerate(ids):
        if ids.index(rid) != k:
            raise fail(f"robots[{k}].id", f"duplicate id {rid}")
    if sum(r.role == "leader" for r in robots) > 1:
        raise fail("robots", "at most one robot may have role 'leader'")
    edges = _edges(graph, set(ids))
    for k, r in enumerate(robots):
        if r.leader is not None:
            if r.leader not in ids or r.leader == r.id:
                raise fail(f"robots[{k}].leader", f"no other robot with id {r.leader}")
            if not any(i == r.id and j == r.leader for i, j, _ in edges):
                edges.append((r.id, r.leader, 1.0))  # following a robot means hearing it
        if NEEDS_IN_NEIGHBOUR in laws()[r.controller].needs and not any(i == r.id for i, _, _ in edges):
            raise fail(f"robots[{k}]", f"{r.controller} follower {r.id} has no in-neighbour in graph.edges")
    if any(NEEDS_IN_NEIGHBOUR in laws()[r.controller].needs for r in robots):
        index = {rid: k for k, rid in enumerate(ids)}
        a = adjacency(len(ids), [(index[i], index[j], w) for i, j, w in edges])
        if not has_spanning_tree(a):
            raise fail("graph.edges", "the digraph has no directed spanning tree: consensus cannot converge")
    return edges


def _text(v: Any, where: str, empty: bool = True) -> str:
    if not isinstance(v, str) or (not empty and not v):
        raise fail(where, "must be a string" if empty else "must be a non-empty string")
    return v


def parse(doc: dict[str, Any], name: str) -> Scenario:
    """Validate a parsed TOML document into a Scenario."""
    doc = table(doc, "", _TOP_KEYS, {"dt_s", "duration_s", "robots"})
    dt = num(doc["dt_s"], "dt_s", 0.0, 1.0, strict_low=True)
    duration = num(doc["duration_s"], "duration_s", 0.0, 1e6, strict_low=True)
    if duration < dt:
        raise fail("duration_s", f"shorter than one tick (dt_s = {dt})")
    phys = _physical(doc.get("physical", {}), "physical", Physical())
    raw_robots = doc["robots"]
    if not isinstance(raw_robots, list) or not raw_robots:
        raise fail("robots", "must be a non-empty array of tables ([[robots]])")
    robots = tuple(_robot(r, f"robots[{k}]", phys) for k, r in enumerate(raw_robots))
    ids = [r.id for r in robots]
    edges = _robots_and_graph(robots, doc.get("graph", {}))
    obstacles = tuple(_obstacle(o, f"obstacles[{k}]") for k, o in enumerate(array(doc.get("obstacles", []), "obstacles")))
    waypoints = tuple(tuple(vec(w, f"waypoints[{k}]", 2)) for k, w in enumerate(array(doc.get("waypoints", []), "waypoints")))
    if "goal" in doc:
        waypoints = waypoints + (tuple(vec(doc["goal"], "goal", 2)),)
    for k, r in enumerate(robots):
        if NEEDS_ROUTE in laws()[r.controller].needs and not waypoints:
            raise fail(f"robots[{k}].controller", f"an {r.controller!r} leader needs a goal or waypoints")
    return Scenario(
        name=_text(doc.get("name", name), "name", empty=False),
        description=_text(doc.get("description", ""), "description"),
        dt_s=dt,
        duration_s=duration,
        robots=robots,
        edges=tuple(edges),
        obstacles=obstacles,
        waypoints=waypoints,  # type: ignore[arg-type]
        goal_tolerance_m=num(doc.get("goal_tolerance_m", 0.5), "goal_tolerance_m", 0.0, strict_low=True),
        sensors=_sensors(doc.get("sensors", {})),
        metrics=dataclass_from(MetricsSpec, doc.get("metrics", {}), "metrics"),
        network=network(doc.get("network", {}), set(ids)),
        faults=faults(doc.get("faults", []), set(ids), duration),
        safety=_safety(doc.get("safety", {}), phys),
        checks=_checks_fit(checks(doc.get("checks", {}), set(ids)), robots, waypoints, obstacles),  # type: ignore[arg-type]
    )


def _checks_fit(cs: tuple[Check, ...], robots: tuple[RobotSpec, ...], waypoints: tuple[tuple[float, float], ...],
                obstacles: tuple[ObstacleSpec, ...]) -> tuple[Check, ...]:  # fmt: skip
    """The checks that ask of the scenario what it has (hil.engine.metrics says when each exists):
    a goal for goal_reached_s, obstacles for their clearance, the one leader-follower follower
    for E, the one basic or pid follower for Table 1's settling, a follower for a deviation."""
    followers = [r for r in robots if r.role == "follower"]
    point = [r for r in followers if laws()[r.controller].reference == FOLLOW_POINT]
    led = bool(waypoints) and any(r.role == "leader" for r in robots)
    needs = {
        "goal_reached_s": (led, "the scenario has no leader with a goal or waypoints"),
        "min_obstacle_clearance_m": (bool(obstacles), "the scenario has no obstacles"),
        "E_m": (len(point) == 1, "E is the paper's metric of one leader-follower follower (basic, pid, enhanced): "
                f"this scenario has {len(point)}"),
        "settling_time_s": (len(followers) == 1 and laws()[followers[0].controller].speed_settling,
                            "Table 1's settling is of one basic or pid follower"),
    }  # fmt: skip
    needs["settling_distance_m"] = needs["settling_time_s"]
    for c in cs:
        where = f"checks.{c.metric}" if c.robot is None else f"checks.robots.{c.robot}.{c.metric}"
        ok, why = needs.get(c.metric, (True, ""))
        if not ok:
            raise fail(where, why)
        if c.robot is not None and c.metric.endswith(("deviation_m", "error_rms_m")):
            if next(r for r in robots if r.id == c.robot).role != "follower":
                raise fail(where, f"robot {c.robot} is the leader: only a follower has a deviation")
    return cs


def _edges(d: Any, ids: set[int]) -> list[tuple[int, int, float]]:
    d = table(d, "graph", {"edges"})
    out: list[tuple[int, int, float]] = []
    for k, e in enumerate(array(d.get("edges", []), "graph.edges")):
        p = f"graph.edges[{k}]"
        if not isinstance(e, list) or len(e) not in (2, 3):
            raise fail(p, f"must be [receiver, sender] or [receiver, sender, weight], got {e!r}")
        i, j = integer(e[0], f"{p}[0]"), integer(e[1], f"{p}[1]")
        w = num(e[2], f"{p}[2]", 0.0, strict_low=True) if len(e) == 3 else 1.0
        for idx, node in ((0, i), (1, j)):
            if node not in ids:
                raise fail(f"{p}[{idx}]", f"no robot with id {node}")
        if i == j:
            raise fail(p, "a robot cannot receive from itself")
        if any(a == i and b == j for a, b, _ in out):
            raise fail(p, f"duplicate edge {i} <- {j}")
        out.append((i, j, w))
    return out


def _obstacle(d: Any, path: str) -> ObstacleSpec:
    d = table(d, path, {"center", "radius"}, {"center", "radius"})
    return ObstacleSpec(tuple(vec(d["center"], f"{path}.center", 2)), num(d["radius"], f"{path}.radius", 0.0, strict_low=True))  # type: ignore[arg-type]


def _sensors(d: Any) -> Sensors:
    return dataclass_from(Sensors, d, "sensors")


def _safety(d: Any, phys: Physical) -> SafetyParams | None:
    """[safety]: on unless ``enabled = false``; its speed limits default to the wheels' own."""
    names = {f.name for f in fields(SafetyParams)}
    d = dict(table(d, "safety", names | {"enabled"}))
    enabled = d.pop("enabled", True)
    if not isinstance(enabled, bool):
        raise fail("safety.enabled", f"must be true or false, got {enabled!r}")
    vmax = phys.max_wheel_speed_mps if math.isfinite(phys.max_wheel_speed_mps) else SafetyParams.max_speed_mps
    base = SafetyParams(max_speed_mps=vmax, max_omega_rps=min(2.0 * vmax / phys.wheel_base_m, SafetyParams.max_omega_rps))
    p = dataclass_from(SafetyParams, d, "safety", base)
    return p if enabled else None


def without_safety(sc: Scenario) -> Scenario:
    """The command line's --no-safety: the same run with every robot's barrier filter off."""
    return replace(sc, safety=None)


def with_duration(sc: Scenario, duration_s: float | None) -> Scenario:
    """The command line's --duration over the scenario's duration_s (faults after it never come)."""
    if duration_s is None:
        return sc
    d = num(duration_s, "--duration", 0.0, 1e6, strict_low=True)
    if d < sc.dt_s:
        raise fail("--duration", f"shorter than one tick (dt_s = {sc.dt_s})")
    written = sc.duration_s if sc.written_duration_s is None else sc.written_duration_s
    same = round(d / sc.dt_s) == round(written / sc.dt_s)  # the same ticks: the same run
    return replace(sc, duration_s=d, written_duration_s=None if same else written)


def with_network(sc: Scenario, loss: float | None, delay_ms: float | None, jitter_ms: float | None, seed: int | None) -> Scenario:
    """The command line's --loss/--delay-ms/--jitter-ms/--seed over the scenario's [network]
    defaults (per-link settings stay); ScenarioError names the option."""
    n, q = sc.network, sc.network.default
    q = LinkQuality(
        q.loss if loss is None else num(loss, "--loss", 0.0, 1.0),
        q.delay_s if delay_ms is None else num(delay_ms, "--delay-ms", 0.0, 1e6) / 1e3,
        q.jitter_s if jitter_ms is None else num(jitter_ms, "--jitter-ms", 0.0, 1e6) / 1e3,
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


def document(name_or_path: str) -> tuple[dict[str, Any], str]:
    """(the parsed document, its name) of a built-in scenario, a generated one (``scale-N``,
    hil/scenario/generated.py) or a TOML file: what ``load`` validates, and what a sweep edits."""
    if (m := generated.NAME.match(name_or_path)) and not Path(name_or_path).exists():
        try:
            return generated.scale_doc(int(m.group(1))), name_or_path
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
        return tomllib.loads(text), name
    except tomllib.TOMLDecodeError as e:
        raise ScenarioError(f"{name_or_path}: not valid TOML: {e}") from e


def load(name_or_path: str) -> Scenario:
    """A built-in scenario by name, a generated one (``scale-N``), or a TOML file by path."""
    return parse(*document(name_or_path))


def portable(name_or_path: str) -> str:
    """The scenario argument as another process may read it, from any working directory: a file
    by its absolute path, a name as it is."""
    return str(Path(name_or_path).resolve()) if Path(name_or_path).is_file() else name_or_path
