"""The paper's experiments, run through the reference engine: the issue's acceptance figures."""

import json
from pathlib import Path

import pytest
from artifacts import assert_a_plot, assert_csv_rows, assert_mcap_messages
from fleet_cli import FleetRun

from hil import scenario
from hil.engine import metrics, reference
from hil.engine.report import OPTIONAL_KEYS, REPORT_KEYS
from hil.engine.reproduce import TABLE1, reproduce


@pytest.fixture(scope="module")
def reproduction(tmp_path_factory: pytest.TempPathFactory) -> dict:
    return reproduce(tmp_path_factory.mktemp("rep"))


@pytest.mark.parametrize("row", range(len(TABLE1)))
def test_table1_row(reproduction: dict, row: int) -> None:
    r = reproduction["table1"][row]
    assert r["settling_distance_m"] == pytest.approx(r["paper_settling_distance_m"], rel=1e-3)
    assert r["settling_time_s"] == pytest.approx(r["paper_settling_time_s"], rel=0.05)


def test_experiment2_integral_never_engages(reproduction: dict) -> None:
    """With eps = 3 m and V = 30 m/s the proportional gap V/Kp = 15 m stays outside the band, so
    the integral never acts: the steady-state error is V/Kp, as the README explains."""
    e2 = reproduction["exp2"]
    assert e2["steady_state_error_m"] == pytest.approx(30.0 / 2.0, rel=1e-3)
    assert 4.0 < e2["settling_time_s"] < 6.0


def test_experiment3_enhanced_beats_pid(reproduction: dict) -> None:
    e3 = reproduction["exp3"]
    assert e3["E_pid_m"] == pytest.approx(0.7863, rel=0.05)
    assert e3["E_enhanced_m"] <= 0.17  # the paper's 0.3334 m, beaten
    assert e3["improvement_pct"] >= 57.6


def test_fig6_and_square(reproduction: dict) -> None:
    f6, sq = reproduction["fig6"], reproduction["square"]
    assert f6["goal_reached"] and f6["collisions"] == 0 and f6["final_formation_error_m"] < 0.1
    assert sq["goal_reached"] and sq["collisions"] == 0
    assert all(d < 0.1 for d in sq["final_deviation_m"]) and len(sq["final_deviation_m"]) == 3
    assert sq["min_obstacle_clearance_m"] > 0


def test_square_followers_actually_avoided_something() -> None:
    """The square's obstacles are in the robots' way: DWA must have engaged for each follower,
    else the test above would pass on an empty course."""
    sc = scenario.load("square")
    rec = reference.run(sc)
    for r in sc.robots:
        if r.role == "follower":
            assert any(rec.avoiding[r.id]), f"robot {r.id} never avoided"
    dev = metrics.deviations(sc, rec)
    assert max(d.max() for d in dev.values()) > 0.2  # avoidance really pulled them out of place


def test_sim_is_deterministic() -> None:
    sc = scenario.load("fig6")
    a, b = reference.run(sc), reference.run(sc)
    assert a.pose == b.pose


def test_fleet_sim_writes_report_contract(fleet: FleetRun, tmp_path: Path) -> None:
    r = fleet("sim", "exp3-enhanced", "--out", tmp_path)
    assert r.returncode == 0, r.stderr
    rep = json.loads((tmp_path / "report.json").read_text())
    assert tuple(rep) == (*REPORT_KEYS, "safety", "recording", "checks") and rep["engine"] == "sim" and rep["ticks"] == 1000
    assert "checks" in OPTIONAL_KEYS and rep["checks"]["passed"]  # exp3-enhanced's own
    assert "recording" in OPTIONAL_KEYS and rep["recording"]["messages"]["/tf"] == 1001  # both robots in each
    assert (
        "safety" in OPTIONAL_KEYS
        and set(rep["safety"]) == {"0", "1"}
        and all(s["active_ticks"] == 0 for s in rep["safety"].values())
    )
    assert set(rep["metrics"]) == {
        "goal_reached", "goal_reached_time_s", "final_deviation_m", "deviation_rms_m", "formation_error_rms_m",
        "formation_settling_time_s",
        "min_obstacle_clearance_m", "min_interrobot_distance_m", "collisions", "E_m",
        "settling_time_s", "settling_distance_m",
    }  # fmt: skip
    assert rep["metrics"]["E_m"] < 0.17
    assert [x["role"] for x in rep["robots"]] == ["leader", "follower"]
    assert_a_plot(tmp_path / "trajectories.png")
    assert_a_plot(tmp_path / "deviation.png")
    rows = assert_csv_rows(tmp_path / "trajectories.csv", 2 * 100, {"t_s", "robot_id", "x_m", "y_m", "heading_rad"})
    assert {r["robot_id"] for r in rows} == {"0", "1"}
    assert_mcap_messages(tmp_path / "run.mcap", 1000)


@pytest.mark.parametrize("dy", [0.3, 0.6, 0.9])
def test_square_is_robust_to_where_the_obstacle_sits(dy: float) -> None:
    """The leader's obstacle moved across robot 3's line: dead ahead is the case where a DWA
    freezes in front of the obstacle (it did, at dy = 0.6, before the orbit sub-goal)."""
    import dataclasses

    from hil.scenario.schema import ObstacleSpec

    sc = scenario.load("square")
    obs = list(sc.obstacles)
    obs[0] = ObstacleSpec((obs[0].center[0], 50.0 + dy), obs[0].radius)
    sc = dataclasses.replace(sc, obstacles=tuple(obs))
    m = metrics.compute(sc, reference.run(sc))
    assert m["goal_reached"] and m["collisions"] == 0
    assert all(d < 0.1 for d in m["final_deviation_m"].values())
