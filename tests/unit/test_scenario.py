"""Scenario schema: every built-in loads; bad files name the field and exit 2 with nothing run."""

from pathlib import Path

import pytest
from fleet_cli import FleetRun

from hil import scenario
from hil.scenario.schema import ScenarioError, parse

MINIMAL = {
    "dt_s": 0.01,
    "duration_s": 1.0,
    "robots": [
        {"id": 0, "role": "leader", "controller": "constant", "pose": [0, 0, 90]},
        {"id": 1, "role": "follower", "controller": "basic", "leader": 0, "pose": [1, 0, 90]},
    ],
}


def _with(**changes: object) -> dict:
    import copy

    doc = copy.deepcopy(MINIMAL)
    doc.update(changes)
    return doc


@pytest.mark.parametrize("name", scenario.builtin_names())
def test_builtins_load(name: str) -> None:
    sc = scenario.load(name)
    assert sc.ticks > 0 and sc.robots


def test_minimal_document_and_implied_leader_edge() -> None:
    sc = parse(MINIMAL, "x")
    assert sc.edges == ((1, 0, 1.0),)
    assert sc.robot(0).pose[2] == pytest.approx(1.5707963)


@pytest.mark.parametrize(
    "doc,field",
    [
        (_with(dt_s=0), "dt_s"),
        (_with(duration_s="long"), "duration_s"),
        (_with(speed=3), "speed"),  # typo / unknown field
        (_with(robots=[]), "robots"),
        (_with(robots=[{"id": 0, "role": "boss", "controller": "constant", "pose": [0, 0, 0]}]), "robots[0].role"),
        (_with(robots=[{"id": 0, "role": "leader", "controller": "basic", "pose": [0, 0, 0]}]), "robots[0].controller"),
        (_with(robots=[{"id": 0, "role": "leader", "controller": "constant", "pose": [0, 0]}]), "robots[0].pose"),
        (
            _with(robots=[MINIMAL["robots"][0], {**MINIMAL["robots"][1], "gains": {"k2": -1.0}}]),
            "robots[1].gains.k2",
        ),
        (_with(robots=[MINIMAL["robots"][0], {**MINIMAL["robots"][1], "leader": 5}]), "robots[1].leader"),
        (_with(robots=[MINIMAL["robots"][0], {**MINIMAL["robots"][1], "id": 0}]), "robots[1].id"),
        (_with(graph={"edges": [[1, 9]]}), "graph.edges[0][1]"),
        (_with(obstacles=[{"center": [0, 0], "radius": 0}]), "obstacles[0].radius"),
        (_with(physical={"wheel_base_m": -1}), "physical.wheel_base_m"),
        (
            _with(robots=[{"id": 0, "role": "leader", "controller": "apf", "pose": [0, 0, 0]}]),
            "robots[0].controller",
        ),
        (
            _with(
                robots=[
                    {"id": 0, "role": "follower", "controller": "consensus", "pose": [0, 0, 0]},
                    {"id": 1, "role": "follower", "controller": "consensus", "pose": [0, 0, 0]},
                    {"id": 2, "role": "follower", "controller": "consensus", "pose": [0, 0, 0]},
                ],
                graph={"edges": [[0, 1], [1, 0], [2, 0]]},
            ),
            None,  # valid: 0 reaches 1 and 2
        ),
    ],
)
def test_invalid_fields_are_named(doc: dict, field: str | None) -> None:
    if field is None:
        parse(doc, "x")
        return
    with pytest.raises(ScenarioError) as e:
        parse(doc, "x")
    assert str(e.value).startswith(f"{field}:"), str(e.value)


def test_graph_without_spanning_tree_rejected() -> None:
    doc = _with(
        robots=[
            {"id": 0, "role": "follower", "controller": "consensus", "pose": [0, 0, 0]},
            {"id": 1, "role": "follower", "controller": "consensus", "pose": [0, 0, 0]},
            {"id": 2, "role": "follower", "controller": "consensus", "pose": [0, 0, 0]},
            {"id": 3, "role": "follower", "controller": "consensus", "pose": [0, 0, 0]},
        ],
        graph={"edges": [[0, 1], [1, 0], [2, 3], [3, 2]]},
    )
    with pytest.raises(ScenarioError, match="spanning tree"):
        parse(doc, "x")


def test_cli_bad_file_exits_2_and_writes_nothing(fleet: FleetRun, tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text('dt_s = 0.01\nduration_s = 1.0\n[[robots]]\nid = 0\nrole = "leader"\ncontroller = "warp"\npose = [0, 0, 0]\n')
    out = tmp_path / "out"
    r = fleet("sim", bad, "--out", out)
    assert r.returncode == 2
    assert "robots[0].controller" in r.stderr and "warp" in r.stderr
    assert not out.exists()
    r = fleet("sim", "no-such-scenario")
    assert r.returncode == 2 and "no such built-in scenario" in r.stderr
    bad.write_text("dt_s = = 1")
    r = fleet("sim", bad)
    assert r.returncode == 2 and "not valid TOML" in r.stderr


@pytest.mark.parametrize("n", [2, 5, 16, 64])
def test_generated_scale_scenarios_are_valid_fleets(n: int) -> None:
    import itertools
    import math

    sc = scenario.load(f"scale-{n}")
    assert len(sc.robots) == n and sc.leader is not None and sc.leader.controller == "apf"
    assert sc.name == f"scale-{n}" and sc.goal == (45.0, 0.0)
    for a, b in itertools.combinations(sc.robots, 2):  # no one starts touching anyone
        assert math.dist(a.pose[:2], b.pose[:2]) > 2 * a.physical.radius_m
    assert len({r.formation_offset for r in sc.robots}) == n  # every place distinct
    assert all(len(sc.in_neighbours(r.id)) == (1 if r.id == 1 else 2) for r in sc.robots if r.role == "follower")
    assert scenario.load(f"scale-{n}") == sc  # generated the same every time


@pytest.mark.parametrize("name", ["scale-1", "scale-65", "scale-x"])
def test_generated_scale_out_of_range_is_refused(name: str) -> None:
    with pytest.raises(ScenarioError):
        scenario.load(name)
