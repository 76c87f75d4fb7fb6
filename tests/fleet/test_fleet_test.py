"""`fleet test`: the built-ins pass their own checks on the HIL fleet in lockstep; an impossible
bound fails with its own exit code, named with measured against bound in the table and in JUnit
XML as a CI's test reporter reads it (junitparser); a run that fails is an error with the end of
its output."""

import shutil
from pathlib import Path

import pytest
import tomli_w
from junitparser import Error, Failure
from junitparser.xunit2 import JUnitXml  # the Jenkins dialect: a test case's own properties
from scenario_files import builtin_file

from hil import scenario

# The built-ins short enough for CI here (the square has its own lockstep test, test_fleet.py, and
# the mission's 300 s run is `fleet test hil/scenario/builtins`'s, docs/benchmarks.md).
SHORT = ["exp1-v15-k0.5", "exp1-v30-k0.25", "exp1-v30-k0.5", "exp1-v30-k1", "exp1-v30-k2", "exp2", "exp3-pid",
         "exp3-enhanced", "tailgate", "fig6"]  # fmt: skip

pytestmark = pytest.mark.fleet


def test_the_builtins_pass_on_the_hil_fleet_and_an_impossible_bound_fails(fleet, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    doc = scenario.document("exp3-enhanced")[0]
    doc["checks"] = {"E_m": {"max": 0.01}, "collisions": {"max": 0}, "robots": {"1": {"final_deviation_m": {"min": 1.0}}}}
    folder = tmp_path / "mine"
    folder.mkdir()
    (folder / "impossible.toml").write_text(tomli_w.dumps(doc))
    junit = tmp_path / "junit.xml"
    r = fleet("test", *SHORT, folder, "--junit", junit, "--out", tmp_path / "runs", timeout=1200, columns=200)
    assert r.returncode == 4, r.stdout + r.stderr[-3000:]  # a check failed; every run ran
    assert f"{len(SHORT)} of {len(SHORT) + 1} passed" in r.stdout
    row = next(ln for ln in r.stdout.splitlines() if "impossible" in ln)
    assert "failed" in row and "E_m 0.1475, <= 0.01" in row and "robot 1 final_deviation_m" in row
    xml = JUnitXml.fromfile(str(junit))
    suites = list(xml)
    assert len(suites) == 1 and suites[0].tests == len(SHORT) + 1 and suites[0].failures == 1 and suites[0].errors == 0
    cases = {c.name: c for c in suites[0]}
    assert set(cases) == {*SHORT, "impossible"}
    for name in SHORT:
        assert cases[name].is_passed, (name, cases[name].system_out)
    bad = cases["impossible"]
    results = [res for res in bad.result if isinstance(res, Failure)]
    assert results[0].message == "E_m: measured 0.147543, bound <= 0.01" and len(results) == 2
    assert results[1].message.startswith("robot 1 final_deviation_m: measured ") and results[1].message.endswith(", bound >= 1")
    assert results[0].text.splitlines() == [results[0].message, results[1].message]  # the first lists them all
    props = {p.name: p.value for p in bad.properties()}
    assert Path(props["run_dir"]) == tmp_path / "runs" / "impossible" and props["exit_code"] == "4"
    assert f"run directory: {tmp_path / 'runs' / 'impossible'}" in bad.system_out


def test_a_run_that_fails_is_an_error_with_the_end_of_its_output(fleet, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    """A freeze (a realtime-only fault) in lockstep: the bench refuses it at start; fleet test
    goes on with the rest and reports the refusal."""
    freeze = '\n[[faults]]\nrobot = 1\nat_s = 0.5\nkind = "freeze"\nduration_s = 0.2\n'
    frozen = builtin_file(tmp_path, "exp3-enhanced", 1.0, freeze, file="frozen.toml")
    ok = builtin_file(tmp_path, "exp3-pid", 1.0, file="ok.toml")
    junit = tmp_path / "j" / "junit.xml"
    r = fleet("test", frozen, ok, "--junit", junit, "--out", tmp_path / "runs", timeout=600, columns=200)
    assert r.returncode == 1, r.stdout + r.stderr[-3000:]  # a run failed: not the checks' 4
    suite = next(iter(JUnitXml.fromfile(str(junit))))
    cases = {c.name: c for c in suite}
    assert suite.errors == 1 and cases["ok"].is_passed
    err = next(res for res in cases["frozen"].result if isinstance(res, Error))
    assert err.message == "the run failed (exit 2)" and "need --clock realtime" in err.text


def test_a_bad_file_among_many_is_exit_2_and_nothing_runs(fleet, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    folder = tmp_path / "set"
    folder.mkdir()
    shutil.copy(builtin_file(tmp_path, "exp3-pid", 1.0), folder / "a.toml")
    doc = scenario.document("exp3-pid")[0] | {"checks": {"E_m": {"max": 1}, "coverage": {"min": 1}}}
    (folder / "b.toml").write_text(tomli_w.dumps(doc))
    r = fleet("test", folder, "--out", tmp_path / "runs", columns=400)
    assert r.returncode == 2 and f"{folder / 'b.toml'}: checks.coverage: unknown metric" in r.stderr, r.stderr
    assert not (tmp_path / "runs").exists()
