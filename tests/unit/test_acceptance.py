"""A scenario's [checks]: the loader refuses what cannot be judged, naming it; the verdicts read
each metric out of a report as both engines write it; `fleet sim` prints them and exits with its
own code when one fails."""

import json
import math
import tomllib
from pathlib import Path

import pytest
import tomli_w

from hil import scenario
from hil.engine import acceptance, metrics, reference
from hil.scenario.acceptance import METRICS
from hil.scenario.schema import BUILTIN_PACKAGE

EXP3 = scenario.document("exp3-enhanced")[0]
SQUARE = scenario.document("square")[0]


def _with_checks(doc: dict, checks: dict) -> dict:
    return {**doc, "checks": checks}


@pytest.mark.parametrize(
    "checks, names, says",
    [
        ({"formation_eror_rms_m": {"max": 1}}, "checks.formation_eror_rms_m", "unknown metric"),
        ({"E_m": 0.3}, "checks.E_m", "must be a table"),
        ({"E_m": {}}, "checks.E_m", "give a bound"),
        ({"E_m": {"max": "low"}}, "checks.E_m.max", "must be a number"),
        ({"E_m": {"below": 1}}, "checks.E_m.below", "unknown field"),
        ({"E_m": {"max": math.inf}}, "checks.E_m.max", "must be finite"),
        ({"E_m": {"min": 2, "max": 1}}, "checks.E_m", "no value can pass"),
        ({"robots": {"1": {"E_m": {"max": 1}}}}, "checks.robots.1.E_m", "fleet only"),
        ({"robots": {"7": {"final_deviation_m": {"max": 1}}}}, "checks.robots.7", "no robot with id 7"),
        ({"robots": {"x": {"final_deviation_m": {"max": 1}}}}, "checks.robots.x", "under its id"),
        ({"robots": {"0": {"final_deviation_m": {"max": 1}}}}, "checks.robots.0.final_deviation_m", "leader"),
        ({"goal_reached_s": {"max": 1}}, "checks.goal_reached_s", "no leader with a goal"),
        ({"collisions": {"max": -1}}, "checks.collisions.max", "never below 0"),
        ({"min_obstacle_clearance_m": {"min": 0}}, "checks.min_obstacle_clearance_m", "no obstacles"),
        ({"settling_time_s": {"max": 5}}, "checks.settling_time_s", "one basic or pid follower"),
        ({"robots": {"01": {"final_deviation_m": {"max": 1}}}}, "checks.robots.01", "as written in [[robots]]"),
        ({"robots": {"-1": {"final_deviation_m": {"max": 1}}}}, "checks.robots.-1", "as written in [[robots]]"),
        ({"robots": {"1": {}}}, "checks.robots.1", "an empty table"),
    ],
)
def test_a_check_the_loader_cannot_take_is_named(checks: dict, names: str, says: str) -> None:
    with pytest.raises(scenario.ScenarioError) as e:
        scenario.parse(_with_checks(EXP3, checks), "t")
    assert str(e.value).startswith(names) and says in str(e.value)


def test_e_is_refused_where_no_single_leader_follower_follower_has_it() -> None:
    with pytest.raises(scenario.ScenarioError, match=r"^checks.E_m: E is the paper's metric .* this scenario has 0"):
        scenario.parse(_with_checks(SQUARE, {"E_m": {"max": 1}}), "sq")


def test_every_metric_in_the_catalogue_is_read_from_a_report() -> None:
    """Each metric a check may name comes out of a real report, HIL-only ones included."""
    one_follower_only = ("E_m", "settling_time_s", "settling_distance_m")
    sc = scenario.parse(_with_checks(SQUARE, {m: {"max": 1e9} for m in METRICS if m not in one_follower_only}), "sq")
    sc = scenario.with_duration(sc, 2.0)
    rep = {"engine": "hil", "clock": "realtime", "robots": [{"id": r.id} for r in sc.robots],
           "metrics": metrics.compute(sc, reference.run(sc)),
           "loop": {str(r.id): {"ticks": 200, "overruns": 2, "period_error_p99_s": 0.0004} for r in sc.robots},
           "can": {str(r.id): {"errors": 1} for r in sc.robots},
           "fidelity": {"robots": {str(r.id): {"difference_max_m": 1e-4, "difference_rms_m": 1e-5}
                                   for r in sc.robots}}}  # fmt: skip
    sec = acceptance.evaluate(sc, rep)
    by = {v["metric"]: v for v in sec["checks"]}
    never = {"goal_reached_s", "formation_settling_time_s"}  # 2 s in: neither has happened yet
    assert {m for m, v in by.items() if v["status"] == "fail"} == never
    assert by["overrun_pct"]["value"] == 1.0 and by["period_error_p99_ms"]["value"] == pytest.approx(0.4)
    assert by["can_errors"]["value"] == 4 and by["fidelity_difference_max_m"]["value"] == 1e-4
    assert by["unplanned_faults"]["value"] == 0 and by["collisions"]["value"] == 0
    assert by["goal_reached_s"]["why"] == "the leader never reached its goal"


def test_the_verdicts_pass_fail_and_not_measured() -> None:
    sc = scenario.parse(_with_checks(EXP3, {
        "E_m": {"max": 0.3334}, "collisions": {"max": 0}, "overrun_pct": {"max": 1}, "period_error_p99_ms": {"max": 1},
        "fidelity_difference_max_m": {"max": 1e-3}, "min_interrobot_distance_m": {"min": 5.0},
        "robots": {"1": {"final_deviation_m": {"max": 0.05}, "formation_error_rms_m": {"min": 0.1, "max": 0.2}}},
    }), "t")  # fmt: skip
    sim = {"engine": "sim", "robots": [{"id": 0}, {"id": 1}], "metrics": metrics.compute(sc, reference.run(sc))}
    sec = acceptance.evaluate(sc, sim)
    got = {v["name"]: v["status"] for v in sec["checks"]}
    assert got == {
        "E_m": "pass", "collisions": "pass", "overrun_pct": "not measured", "period_error_p99_ms": "not measured",
        "fidelity_difference_max_m": "not measured", "min_interrobot_distance_m": "fail",
        "robot 1 final_deviation_m": "pass", "robot 1 formation_error_rms_m": "fail",
    }  # fmt: skip
    assert sec["counts"] == {"pass": 3, "fail": 2, "not measured": 3} and not sec["passed"]
    lockstep = sim | {
        "engine": "hil",
        "clock": "lockstep",
        "loop": {"0": {"ticks": 100, "overruns": 0}, "1": {"ticks": 100, "overruns": 3}},
    }
    v = {v["name"]: v for v in acceptance.evaluate(sc, lockstep)["checks"]}
    assert v["overrun_pct"]["status"] == "fail" and v["overrun_pct"]["value"] == 3.0  # the fleet's: the worst robot's
    assert v["period_error_p99_ms"]["why"] == "no wall-clock period in lockstep"
    assert v["min_interrobot_distance_m"]["why"].endswith("is not >= 5")


def test_the_builtins_carry_checks_and_pass_them_in_the_reference_engine() -> None:
    for name in scenario.builtin_names():
        sc = scenario.load(name)
        assert sc.checks, f"{name} has no [checks]"
        rep = {"engine": "sim", "robots": [{"id": r.id} for r in sc.robots], "metrics": metrics.compute(sc, reference.run(sc))}
        sec = acceptance.evaluate(sc, rep)
        assert sec["passed"], (name, [v for v in sec["checks"] if v["status"] == "fail"])


def test_fleet_sim_prints_the_checks_and_exits_4_when_one_fails(fleet, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    doc = _with_checks(EXP3, {"E_m": {"max": 0.01}, "collisions": {"max": 0}})
    doc["duration_s"] = 2.0
    path = tmp_path / "impossible.toml"
    path.write_text(tomli_w.dumps(doc))
    r = fleet("sim", path, "--out", tmp_path / "run", columns=120)
    assert r.returncode == acceptance.EXIT_CHECKS_FAILED == 4, r.stderr
    assert "checks" in r.stdout and "1 passed, 1 failed" in r.stdout
    row = next(ln for ln in r.stdout.splitlines() if ln.startswith("│ E_m"))
    assert "<= 0.01 m" in row and "0.3623 m" in row and "fail" in row  # measured against bound
    sec = json.loads((tmp_path / "run" / "report.json").read_text())["checks"]
    assert sec["version"] == 1 and [v["status"] for v in sec["checks"]] == ["fail", "pass"]


def test_fleet_sim_with_an_unknown_metric_exits_2_and_runs_nothing(fleet, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    path = tmp_path / "typo.toml"
    path.write_text(tomli_w.dumps(_with_checks(EXP3, {"colisions": {"max": 0}})))
    r = fleet("sim", path, "--out", tmp_path / "run")
    assert r.returncode == 2 and "checks.colisions: unknown metric" in r.stderr
    assert not (tmp_path / "run").exists()


def test_the_builtin_files_parse_as_toml_with_their_checks_last() -> None:
    """Each built-in's [checks] is the file's last table (docs/scenarios.md shows them so)."""
    from importlib import resources

    for p in resources.files(BUILTIN_PACKAGE).iterdir():
        if p.name.endswith(".toml"):
            doc = tomllib.loads(p.read_text())
            assert list(doc)[-1] == "checks", p.name


def test_a_run_cut_short_by_duration_shows_its_checks_as_advisory(fleet, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    """The square's goal-by-90-s cannot hold in 3 s: measured and shown, but the exit code is the run's."""
    r = fleet("sim", "square", "--duration", "3", "--out", tmp_path / "run", columns=160)
    assert r.returncode == 0, r.stderr
    said = " ".join(r.stdout.split())  # the caption wraps at the table's width
    assert "advisory (the exit code ignores them)" in said and "run for 3 s, not the scenario's 130 s" in said
    sec = json.loads((tmp_path / "run" / "report.json").read_text())["checks"]
    assert not sec["passed"] and sec["advisory"].startswith("run for 3 s")
    assert not acceptance.failed(sec) and acceptance.failed(sec | {"advisory": None})
