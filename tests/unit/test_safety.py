"""The safety layer: the barrier filter's QP (exact against brute force), its pass-through, the
hazards it builds (stale states inflated), and the reference engine kept collision-free by it."""

import json
import math
import random

import numpy as np
import pytest

from firmware.control.safety import SafetyActivity, SafetyParams, hazards
from firmware.laws.geometry import Pose
from firmware.laws.obstacles import Circle
from firmware.laws.safety import Hazard, barrier_filter, closest_admissible
from firmware.runtime import config as fwcfg
from firmware.wire.neighbour_state import RobotState
from hil import scenario
from hil.engine import metrics, reference
from hil.scenario import build
from hil.scenario.build import Wiring
from hil.scenario.schema import ScenarioError, parse


def _grid_best(u_nom, rows, n=401, span=4.0):
    g = np.linspace(-span, span, n)
    ux, uy = np.meshgrid(g, g)
    ok = np.ones_like(ux, dtype=bool)
    for ax, ay, b in rows:
        ok &= ax * ux + ay * uy <= b
    if not ok.any():
        return None
    cost = (ux - u_nom[0]) ** 2 + (uy - u_nom[1]) ** 2
    return float(cost[ok].min())


def test_closest_admissible_is_the_qp_optimum() -> None:
    rng = random.Random(7)
    solved = 0
    for _ in range(200):
        u_nom = (rng.uniform(-2, 2), rng.uniform(-2, 2))
        rows = [(rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(-1, 1)) for _ in range(rng.randint(1, 5))]
        u = closest_admissible(u_nom, rows)
        best = _grid_best(u_nom, rows)
        if u is None:
            assert best is None or best > 3.0  # infeasible, or only far outside the grid's reach
            continue
        assert all(ax * u[0] + ay * u[1] <= b + 1e-7 for ax, ay, b in rows)
        cost = (u[0] - u_nom[0]) ** 2 + (u[1] - u_nom[1]) ** 2
        if best is not None:
            assert cost <= best + 1e-9  # never worse than any admissible grid point
            solved += 1
    assert solved > 100


def test_the_command_passes_bit_for_bit_when_it_is_safe() -> None:
    v, w = 0.73, -0.21
    assert barrier_filter(0, 0, 0.3, v, w, [], gain=16, projection_m=0.1, max_speed_mps=2, max_omega_rps=4) == (v, w, False)
    far = [Hazard(10.0, 0.0, 1.0, 1.0)]
    out = barrier_filter(0, 0, math.pi, v, w, far, gain=16, projection_m=0.1, max_speed_mps=2, max_omega_rps=4)
    assert out == (v, w, False)  # moving away from it: the condition holds, nothing changes


def test_heading_into_an_obstacle_slows_to_the_barrier_rate() -> None:
    hz = [Hazard(1.2, 0.0, 1.0, 1.0)]  # the projected point (0.1, 0) is 0.1 m outside D
    v, w, changed = barrier_filter(0, 0, 0.0, 2.0, 0.0, hz, gain=16, projection_m=0.1, max_speed_mps=2, max_omega_rps=4)
    assert changed and 0.0 < v < 2.0
    e = 0.1 - 1.2
    assert -2 * e * v == pytest.approx(16 * (e * e - 1.0), rel=1e-9)  # on the barrier: dh/dt = -gamma h


def test_boxed_in_stops() -> None:
    hz = [Hazard(0.5, 0.0, 1.0, 1.0), Hazard(-0.3, 0.0, 1.0, 1.0)]  # inside both, on opposite sides
    out = barrier_filter(0, 0, 0.0, 1.0, 0.0, hz, gain=16, projection_m=0.1, max_speed_mps=2, max_omega_rps=4)
    assert out == (0.0, 0.0, True)


def _state(rid: int, x: float, y: float, stamp: float) -> RobotState:
    return RobotState(rid, 0, stamp, Pose(x, y, 0.0), 0.0, 0.0, "follower", (x, y), (0.0, 0.0))


def test_hazards_inflate_stale_states_and_leave_old_ones_to_the_range_sensor() -> None:
    p = SafetyParams()
    pose = Pose(0.0, 0.0, 0.0)
    fresh = hazards(10.0, pose, 1, 0.3, {2: _state(2, 1.2, 0.0, 9.99)}, [], p)
    stale = hazards(10.0, pose, 1, 0.3, {2: _state(2, 1.2, 0.0, 9.8)}, [], p)
    assert len(fresh) == len(stale) == 1
    assert stale[0].distance_m - fresh[0].distance_m == pytest.approx(p.neighbour_speed_mps * 0.19)
    assert fresh[0].share == 0.5  # a fleet member takes its own half
    assert hazards(10.0, pose, 1, 0.3, {2: _state(2, 1.2, 0.0, 8.5)}, [], p) == []  # older than max_state_age_s
    assert hazards(10.0, pose, 1, 0.3, {1: _state(1, 0.1, 0.0, 10.0)}, [], p) == []  # not itself
    assert hazards(10.0, pose, 1, 0.3, {2: _state(2, 9.0, 0.0, 10.0)}, [], p) == []  # nothing within reach
    (ob,) = hazards(10.0, pose, 1, 0.3, {}, [Circle(1.2, 0.0, 0.4)], p)
    assert ob.share == 1.0 and ob.distance_m == pytest.approx(0.4 + 0.3 + p.obstacle_margin_m + p.projection_m)


def test_activity_spans() -> None:
    a = SafetyActivity()
    for k, g in enumerate([False, True, True, False, True, False]):
        a.note(k * 0.01, 0.01, g)
    s = a.summary(0.01)
    assert s["active_ticks"] == 3 and s["spans"] == [[0.01, 0.03], [0.04, 0.05]]


def test_tailgating_collides_without_the_safety_layer_and_not_with_it() -> None:
    sc = scenario.load("tailgate")
    rec = reference.run(sc)
    m = metrics.compute(sc, rec)
    assert m["collisions"] == 0 and m["min_interrobot_distance_m"] > 2 * 0.3 + 0.05
    # The follower does the yielding. The leader hears it at the fleet rate only (not its
    # in-neighbour: firmware.io.neighbours), a state up to 0.1 s old that the barrier inflates by
    # 0.2 m: it yields a little too, less than the follower.
    assert rec.safety[1]["active_ticks"] > 100 and rec.safety[0]["active_ticks"] < rec.safety[1]["active_ticks"]
    bare = scenario.without_safety(sc)
    mb = metrics.compute(bare, reference.run(bare))
    assert mb["collisions"] >= 1  # the scenario does need it
    impaired = scenario.with_network(sc, 0.6, 200.0, 50.0, 3)  # stale states: inflated, still apart
    mi = metrics.compute(impaired, reference.run(impaired))
    assert mi["collisions"] == 0 and mi["min_interrobot_distance_m"] > 0.6


@pytest.mark.parametrize("name", ["fig6", "square", "exp3-enhanced"])
def test_the_safety_layer_does_not_move_the_papers_runs(name: str) -> None:
    sc = scenario.load(name)
    rec = reference.run(sc)
    assert all(s["active_ticks"] == 0 for s in rec.safety.values())
    bare = scenario.without_safety(sc)
    assert metrics.compute(sc, rec) == metrics.compute(bare, reference.run(bare))


def test_safety_settings_are_validated_and_reach_the_firmware() -> None:
    base = {"dt_s": 0.01, "duration_s": 1.0, "robots": [{"id": 0, "role": "leader", "controller": "constant", "pose": [0, 0, 0]}]}
    assert parse(base | {"safety": {"enabled": False}}, "x").safety is None
    sc = parse(base | {"safety": {"barrier_gain": 5.0}}, "x")
    assert sc.safety is not None and sc.safety.barrier_gain == 5.0
    with pytest.raises(ScenarioError, match=r"safety\.barrier_gain"):
        parse(base | {"safety": {"barrier_gain": -1.0}}, "x")
    with pytest.raises(ScenarioError, match=r"safety\.radius"):
        parse(base | {"safety": {"radius": 1.0}}, "x")
    cfg = build.firmware_config(sc, 0, Wiring(zenoh_insecure=True), "lockstep")
    back = fwcfg.parse(json.loads(cfg.to_json()))
    assert back.robot_config().safety == sc.safety
    doc = json.loads(cfg.to_json())
    doc["robot"]["safety"]["projection_m"] = 0.0
    with pytest.raises(fwcfg.ConfigError, match=r"robot\.safety\.projection_m"):
        fwcfg.parse(doc)
