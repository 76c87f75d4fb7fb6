"""The pytest plugin (hil/suite/pytest_plugin.py), as a user's own suite meets it: pytest's own
``pytester`` runs each test file below in a pytest of its own, where the plugin comes from the
package's ``pytest11`` entry point and nothing of this repository's conftest applies."""

import json
from pathlib import Path

import pytest
from leftovers import alive_naming

pytest_plugins = ["pytester"]
pytestmark = pytest.mark.fleet


PASSING = """
import can

def test_exp3_follows(fleet_run):
    run = fleet_run("exp3-enhanced", duration=1.0, overrides={"robots.0.gains.speed_mps": 2.0})
    assert run.exit_code == 0, run.output_tail()
    assert run.report["transport"] in ("loopback", "socketcan") and run.report["clock"] == "lockstep"
    assert run.metrics["collisions"] == 0
    assert run.checks["advisory"].startswith("run for 1 s")  # cut short: the file's checks judge 10 s
    t = run.trajectory(0)
    assert len(t["t_s"]) == 101 and abs(t["v_mps"][-1] - 2.0) < 0.05  # the override took
    frames = list(can.LogReader(str(run.can_logs[1])))
    assert sum(f.arbitration_id == 0x080 for f in frames) == run.report["ticks"]  # a SYNC a tick
"""


def test_a_passing_test_gets_its_run(pytester: pytest.Pytester) -> None:
    pytester.makepyfile(test_mine=PASSING)
    r = pytester.runpytest_subprocess("-p", "no:cacheprovider", timeout=600)
    r.assert_outcomes(passed=1)


def test_a_failing_assertion_names_the_run_directory(pytester: pytest.Pytester) -> None:
    pytester.makepyfile(
        test_mine="""
def test_too_strict(fleet_run):
    run = fleet_run("exp3-pid", duration=1.0)
    assert run.metrics["E_m"] < 0.01
"""
    )
    junit = pytester.path / "junit.xml"
    r = pytester.runpytest_subprocess("-p", "no:cacheprovider", f"--junitxml={junit}", "-o", "junit_family=xunit1", timeout=600)
    r.assert_outcomes(failed=1)
    r.stdout.fnmatch_lines(["*consensus-fleet runs*", f"run directory: {pytester.path.parent}*/run0"])
    assert "fleet_run_dir" in junit.read_text()  # the run directory as the test case's property


def test_two_fleets_at_once_under_xdist(pytester: pytest.Pytester) -> None:
    pytester.makepyfile(
        test_two="""
import json, os

def _one(fleet_run, tmp_path_factory, name):
    run = fleet_run("exp3-enhanced", duration=1.0)
    assert run.exit_code == 0, run.output_tail()
    out = tmp_path_factory.getbasetemp().parent / f"{name}.json"
    out.write_text(json.dumps({"worker": os.environ.get("PYTEST_XDIST_WORKER"), "dir": str(run.run_dir),
                               "tag": run.report["can"]["1"]["bus"]}))

def test_a(fleet_run, tmp_path_factory):
    _one(fleet_run, tmp_path_factory, "a")

def test_b(fleet_run, tmp_path_factory):
    _one(fleet_run, tmp_path_factory, "b")
"""
    )
    r = pytester.runpytest_subprocess("-p", "no:cacheprovider", "-n", "2", timeout=600)
    r.assert_outcomes(passed=2)
    seen = [json.loads(p.read_text()) for p in sorted(pytester.path.parent.rglob("[ab].json"))]
    assert len(seen) == 2 and seen[0]["worker"] != seen[1]["worker"]  # one fleet a worker, side by side
    assert seen[0]["tag"] != seen[1]["tag"] or seen[0]["tag"].startswith("socketcan")  # cfloop: buses of their own


def test_a_test_that_raises_mid_run_leaves_nothing_behind(pytester: pytest.Pytester) -> None:
    marker = pytester.path / "run-dir.txt"
    pytester.makepyfile(
        test_boom=f"""
import json, time
from pathlib import Path

def test_boom(fleet_run):
    run = fleet_run.start("square")  # 130 s: still running when the test raises
    Path({str(marker)!r}).write_text(str(run.run_dir))
    deadline = time.monotonic() + 300
    while not (run.run_dir / "config" / "robot4.json").exists():  # the firmwares are starting
        assert run.exit_code is None and time.monotonic() < deadline, run.output_tail()
        time.sleep(0.2)
    time.sleep(2.0)
    raise RuntimeError("boom, mid-run")
"""
    )
    r = pytester.runpytest_subprocess("-p", "no:cacheprovider", timeout=600)
    r.assert_outcomes(failed=1)
    r.stdout.fnmatch_lines(["*RuntimeError: boom, mid-run*", "*run directory: *run0*"])
    run_dir = marker.read_text()
    assert alive_naming(run_dir) == []  # the bench, robot_sim, the firmwares, listener, recorder, reaper
    rep = json.loads(Path(run_dir, "report.json").read_text())
    assert rep["failure"] == "interrupted (Ctrl-C)"  # stopped as Ctrl-C stops it, and it wrote what it had
