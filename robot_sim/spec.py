"""robot_sim's input, the one contract between the bench and the process that plays the hardware:
the world (every robot's body, motors and start pose; the obstacles), each robot's wiring (its
CAN bus, drive node ids, MAVLink HIL port), the clock and the faults robot_sim plays itself.

A JSON document (docs/robot-sim.md), written by whoever builds the world — the bench builds it
from a scenario (hil.scenario.build.sim_spec) — and read here with every field checked: robot_sim knows no
scenario schema and imports nothing of the bench. ``dump(load(doc))`` gives ``doc`` back.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any

from robot_sim.motor import MotorParams
from robot_sim.server import RobotWiring, SimOptions
from robot_sim.world import BodyParams, Obstacle, SimRobot, World

SCHEMA = 1
CLOCKS = ("realtime", "lockstep")
FAULT_KINDS = ("drive_fault", "sensor_dropout", "can_loss")
# Each section's fields, as the spec has them; the writer writes these and the reader takes no others.
SENSOR_FIELDS = ("range_sectors", "range_max_m", "scan_every", "pose_noise_m", "heading_noise_rad")  # of SimOptions
_FIELDS = {
    "body": {f.name for f in fields(BodyParams)},
    "motor": {f.name for f in fields(MotorParams)},
    "wiring": {f.name for f in fields(RobotWiring)} - {"robot_id"},  # the robot's own, not repeated in its wiring
    "sensors": set(SENSOR_FIELDS),
}
_ROBOT = {"robot_id", "body", "pose", "wiring"}
_OBSTACLE = {"x", "y", "radius"}
_TOP = {"schema", "clock", "dt_s", "ticks", "seed", "lockstep_timeout_s", "truth", "sensors", "robots", "obstacles", "faults"}


class SpecError(ValueError):
    """A spec robot_sim cannot play; the message names the field (``robots[2].body.radius_m``)."""


@dataclass(frozen=True)
class SimSpec:
    world: World
    wiring: list[RobotWiring]
    options: SimOptions
    truth: Path  # truth.npz at the end; its journal (truth.journal) beside it during the run


# -- reading ---------------------------------------------------------------------------------------
def _get(doc: dict[str, Any], key: str, where: str, kind: type | tuple[type, ...], default: Any = ...) -> Any:
    if key not in doc:
        if default is ...:
            raise SpecError(f"{where}{key}: missing")
        return default
    v = doc[key]
    if kind is float and isinstance(v, int) and not isinstance(v, bool):
        v = float(v)
    if isinstance(v, bool) and kind is not bool or not isinstance(v, kind):
        name = kind.__name__ if isinstance(kind, type) else " or ".join(k.__name__ for k in kind)
        raise SpecError(f"{where}{key}: expected {name}, got {json.dumps(v)[:40]}")
    if isinstance(v, float) and not math.isfinite(v):
        raise SpecError(f"{where}{key}: must be finite, got {v}")
    return v


def _positive(doc: dict[str, Any], key: str, where: str) -> float:
    v = _get(doc, key, where, float)
    if v <= 0:
        raise SpecError(f"{where}{key}: must be > 0, got {v}")
    return float(v)


def _limit(doc: dict[str, Any], key: str, where: str) -> float | None:
    v = _get(doc, key, where, (float, int, type(None)), None)
    if v is not None and (isinstance(v, bool) or not math.isfinite(v) or v <= 0):
        raise SpecError(f"{where}{key}: must be > 0 or null (no limit), got {v}")
    return None if v is None else float(v)


def _known(doc: dict[str, Any], allowed: set[str], where: str) -> None:
    unknown = set(doc) - allowed
    if unknown:
        raise SpecError(f"{where}{sorted(unknown)[0]}: unknown field")


def _section(doc: dict[str, Any], key: str, where: str) -> dict[str, Any]:
    v = _get(doc, key, where, dict)
    _known(v, _FIELDS[key], f"{where}{key}.")
    return v


def _motor(doc: dict[str, Any], where: str) -> MotorParams:
    cpr = _get(doc, "counts_per_rev", where, int)
    if cpr <= 0:
        raise SpecError(f"{where}counts_per_rev: must be > 0, got {cpr}")
    tau = _get(doc, "time_constant_s", where, float, 0.0)
    if tau < 0:
        raise SpecError(f"{where}time_constant_s: must be >= 0, got {tau}")
    return MotorParams(cpr, _positive(doc, "wheel_radius_m", where), tau, _limit(doc, "max_speed_mps", where),
                       _limit(doc, "max_accel_mps2", where))  # fmt: skip


def _robot(doc: dict[str, Any], where: str) -> tuple[SimRobot, RobotWiring]:
    _known(doc, _ROBOT, where)
    rid = _get(doc, "robot_id", where, int)
    body = _section(doc, "body", where)
    bw = f"{where}body."
    params = BodyParams(_positive(body, "wheel_base_m", bw), _positive(body, "radius_m", bw),
                        _motor(_section(body, "motor", bw), f"{bw}motor."))  # fmt: skip
    pose = _get(doc, "pose", where, list)
    if len(pose) != 3 or not all(isinstance(p, int | float) and not isinstance(p, bool) and math.isfinite(p) for p in pose):
        raise SpecError(f"{where}pose: expected [x_m, y_m, heading_rad], got {json.dumps(pose)[:60]}")
    w = _section(doc, "wiring", where)
    ww = f"{where}wiring."
    wiring = RobotWiring(rid, _get(w, "can_interface", ww, str), _get(w, "can_channel", ww, str), _get(w, "hil_host", ww, str),
                         _port(w, "hil_port", ww), _node(w, "left_node", ww), _node(w, "right_node", ww))  # fmt: skip
    if wiring.left_node == wiring.right_node:
        raise SpecError(f"{ww}right_node: the same node id as left_node ({wiring.left_node})")
    return SimRobot(rid, params, *(float(p) for p in pose)), wiring


def _port(doc: dict[str, Any], key: str, where: str) -> int:
    v = _get(doc, key, where, int)
    if not 0 < v < 65536:
        raise SpecError(f"{where}{key}: a UDP port is 1..65535, got {v}")
    return v


def _node(doc: dict[str, Any], key: str, where: str) -> int:
    v = _get(doc, key, where, int)
    if not 1 <= v <= 127:
        raise SpecError(f"{where}{key}: a CANopen node id is 1..127, got {v}")
    return v


def _fault(f: Any, where: str) -> tuple[int, int, int, str, int, float]:
    ok = (isinstance(f, list) and len(f) == 6 and all(isinstance(x, int) and not isinstance(x, bool) for x in (*f[:3], f[4]))
          and f[3] in FAULT_KINDS and isinstance(f[5], int | float) and not isinstance(f[5], bool))  # fmt: skip
    if not ok:
        raise SpecError(f"{where}: expected [robot, from_tick, until_tick, kind ({'|'.join(FAULT_KINDS)}), node, value], "
                        f"got {json.dumps(f)[:80]}")  # fmt: skip
    return f[0], f[1], f[2], f[3], f[4], float(f[5])


def parse(doc: Any) -> SimSpec:
    if not isinstance(doc, dict):
        raise SpecError("the spec: expected a JSON object")
    _known(doc, _TOP, "")
    if _get(doc, "schema", "", int) != SCHEMA:
        raise SpecError(f"schema: this robot_sim reads schema {SCHEMA}, got {doc['schema']}")
    clock = _get(doc, "clock", "", str)
    if clock not in CLOCKS:
        raise SpecError(f"clock: one of {', '.join(CLOCKS)}, got {clock!r}")
    robots, wiring, seen = {}, [], set()
    for k, r in enumerate(_get(doc, "robots", "", list)):
        if not isinstance(r, dict):
            raise SpecError(f"robots[{k}]: expected an object")
        robot, wire = _robot(r, f"robots[{k}].")
        if robot.robot_id in seen:
            raise SpecError(f"robots[{k}].robot_id: {robot.robot_id} twice")
        seen.add(robot.robot_id)
        robots[robot.robot_id] = robot
        wiring.append(wire)
    if not robots:
        raise SpecError("robots: at least one robot")
    obstacles = []
    for k, o in enumerate(_get(doc, "obstacles", "", list, [])):
        if not isinstance(o, dict):
            raise SpecError(f"obstacles[{k}]: expected an object")
        w = f"obstacles[{k}]."
        _known(o, _OBSTACLE, w)
        obstacles.append(Obstacle(_get(o, "x", w, float), _get(o, "y", w, float), _positive(o, "radius", w)))
    faults = tuple(_fault(f, f"faults[{k}]") for k, f in enumerate(_get(doc, "faults", "", list, [])))
    for k, f in enumerate(faults):
        if f[0] not in seen:
            raise SpecError(f"faults[{k}]: robot {f[0]} is not in robots")
    sensors = _section(doc, "sensors", "")
    ticks = _get(doc, "ticks", "", int)
    scan_every = _get(sensors, "scan_every", "sensors.", int)
    sectors = _get(sensors, "range_sectors", "sensors.", int)
    if ticks < 1 or scan_every < 1 or not 1 <= sectors <= 72:
        raise SpecError("ticks, sensors.scan_every: must be >= 1; sensors.range_sectors: 1..72 (MAVLink OBSTACLE_DISTANCE)")
    options = SimOptions(
        clock=clock,
        dt_s=_positive(doc, "dt_s", ""),
        ticks=ticks,
        range_sectors=sectors,
        range_max_m=_positive(sensors, "range_max_m", "sensors."),
        scan_every=scan_every,
        pose_noise_m=_get(sensors, "pose_noise_m", "sensors.", float, 0.0),
        heading_noise_rad=_get(sensors, "heading_noise_rad", "sensors.", float, 0.0),
        seed=_get(doc, "seed", "", int, 0),
        lockstep_timeout_s=_positive(doc, "lockstep_timeout_s", "") if "lockstep_timeout_s" in doc else 10.0,
        wait_for_go=clock == "realtime",  # the bench starts the realtime clock with a line on stdin
        faults=faults,
    )
    return SimSpec(World(robots, obstacles), wiring, options, Path(_get(doc, "truth", "", str)))


def load(path: str | Path) -> SimSpec:
    try:
        doc = json.loads(Path(path).read_text())
    except OSError as e:
        raise SpecError(f"{path}: {e.strerror}") from None
    except json.JSONDecodeError as e:
        raise SpecError(f"{path}: not JSON ({e})") from None
    return parse(doc)


# -- writing ---------------------------------------------------------------------------------------
def to_doc(spec: SimSpec) -> dict[str, Any]:
    o = spec.options
    wiring = {w.robot_id: w for w in spec.wiring}
    robots = []
    for rid, r in spec.world.robots.items():
        w = asdict(wiring[rid])
        del w["robot_id"]
        robots.append({"robot_id": rid, "pose": [r.x, r.y, r.heading], "body": asdict(r.body), "wiring": w})
    return {
        "schema": SCHEMA,
        "clock": o.clock,
        "dt_s": o.dt_s,
        "ticks": o.ticks,
        "seed": o.seed,
        "lockstep_timeout_s": o.lockstep_timeout_s,
        "truth": str(spec.truth),
        "sensors": {k: getattr(o, k) for k in SENSOR_FIELDS},
        "robots": robots,
        "obstacles": [asdict(ob) for ob in spec.world.obstacles],
        "faults": [list(f) for f in o.faults],
    }


def dump(spec: SimSpec, path: Path) -> None:
    path.write_text(json.dumps(to_doc(spec), indent=1) + "\n")
