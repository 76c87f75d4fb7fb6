"""Planned faults ([[faults]]) in the reference engine, and the schema that declares them; the
HIL fleet under the same faults is in test_fleet.py."""

from __future__ import annotations

import copy
import re
import tomllib
from importlib import resources

import numpy as np
import pytest

from hil import scenario
from hil.engine import metrics, reference
from hil.scenario.schema import ScenarioError, parse


def _doc(name: str) -> dict:
    return tomllib.loads(resources.files("hil.scenario.builtins").joinpath(f"{name}.toml").read_text())


def _with_faults(name: str, faults: list[dict], **top: object) -> scenario.Scenario:
    doc = copy.deepcopy(_doc(name)) | {"faults": faults} | top
    return parse(doc, name)


@pytest.mark.parametrize(
    "fault, field",
    [
        ({"robot": 9, "at_s": 1, "kind": "kill"}, "faults[0].robot"),
        ({"robot": 1, "at_s": 1, "kind": "explode"}, "faults[0].kind"),
        ({"robot": 1, "at_s": 0, "kind": "kill"}, "faults[0].at_s"),
        ({"robot": 1, "at_s": 500, "kind": "kill"}, "faults[0].at_s"),
        ({"robot": 1, "at_s": 1, "kind": "sensor_dropout"}, "faults[0].duration_s"),
        ({"robot": 1, "at_s": 1, "kind": "drive_fault", "drive": "middle"}, "faults[0].drive"),
        ({"robot": 1, "at_s": 1, "kind": "kill", "when": 3}, "faults[0].when"),
    ],
)
def test_bad_faults_name_their_field(fault: dict, field: str) -> None:
    with pytest.raises(ScenarioError, match="^" + re.escape(field) + ":"):
        _with_faults("square", [fault])


def test_a_killed_follower_stops_and_the_others_go_on() -> None:
    sc = _with_faults("square", [{"robot": 2, "at_s": 8.0, "kind": "kill"}], duration_s=30.0)
    rec = reference.run(sc)
    k = round(8.0 / sc.dt_s)
    pose2 = np.asarray(rec.pose[2])
    assert np.allclose(pose2[k + 60 :], pose2[-1])  # it stopped (decelerating within 0.6 s) and stayed
    assert np.linalg.norm(np.diff(np.asarray(rec.pose[4])[k:, :2], axis=0), axis=1).sum() > 5.0  # the leader went on
    m = metrics.compute(sc, rec)
    assert m["collisions"] == 0
    from hil.engine import fates

    f = fates.fates(sc, rec, rec.deaths)
    assert f["robots"]["2"]["fate"] == "killed (planned)" and 0 < f["robots"]["2"]["wheels_stopped_after_s"] <= 0.6
    assert f["after_losses"] == [{"lost": [2], "t_s": 8.0, "spanning_tree": True, "leader_lost": False}]


def test_losing_the_leader_holds_the_formation_followers() -> None:
    sc = _with_faults("square", [{"robot": 4, "at_s": 8.0, "kind": "kill"}], duration_s=12.0)
    rec = reference.run(sc)
    k_hold = round((8.0 + 0.3 + 0.5) / sc.dt_s)  # stale after 0.3 s, stopped within a further 0.5 s
    for rid in (1, 2, 3):
        assert abs(rec.v[rid][-1]) < 1e-3 and np.allclose(np.asarray(rec.pose[rid])[k_hold:], rec.pose[rid][-1], atol=1e-3)
    from hil.engine import fates

    assert fates.fates(sc, rec, rec.deaths)["after_losses"][0]["leader_lost"]


def test_a_sensor_dropout_is_ridden_out_on_odometry() -> None:
    base = scenario.load("exp3-enhanced")
    sc = _with_faults("exp3-enhanced", [{"robot": 1, "at_s": 3.0, "kind": "sensor_dropout", "duration_s": 1.0}])
    ideal, cut = metrics.compute(base, reference.run(base)), metrics.compute(sc, reference.run(sc))
    # Dead reckoning on exact encoders over 1 s: hardly any worse than the fix every tick.
    assert cut["formation_error_rms_m"] == pytest.approx(ideal["formation_error_rms_m"], rel=0.05)


def test_a_drive_fault_stops_the_robot_for_good() -> None:
    sc = _with_faults("exp3-enhanced", [{"robot": 1, "at_s": 4.0, "kind": "drive_fault", "drive": "right"}])
    rec = reference.run(sc)
    assert all(abs(v) < 1e-9 for v in rec.v[1][round(4.0 / sc.dt_s) + 1 :])


def test_a_fault_gets_its_sim_time_from_the_worlds_first_progress_line_on() -> None:
    """robot_sim's clock (hil.engine.fates.SimClock) maps a realtime firmware's wall-clock fault
    to sim time; with one line of the world's so far (tick 0) it is carried at real time's rate,
    and an instant before the world's start is its start, 0."""
    from hil.engine import fates

    clock = fates.SimClock()
    assert clock.sim_time_at(1000.0) is None  # the world has said nothing yet
    clock.note({"tick": 0, "t": 0.0, "wall_s": 1000.0})
    assert clock.sim_time_at(1000.25) == pytest.approx(0.25)
    assert clock.sim_time_at(999.0) == 0.0
    clock.note({"tick": 50, "t": 0.5, "wall_s": 1000.6})  # a world running late: interpolated
    assert clock.sim_time_at(1000.3) == pytest.approx(0.25)
