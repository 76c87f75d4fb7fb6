"""`fleet test` on the reference engine (in-process runs, seconds each): what it picks up from a
folder, names it cannot take, a stop signal mid-suite, and JUnit XML that stays XML whatever a
scenario or its output holds. The HIL side: tests/fleet/test_fleet_test.py."""

import signal
import subprocess
import time
from pathlib import Path

import pytest
import tomli_w
from fleet_cli import fleet_popen
from junitparser import JUnitXml
from leftovers import alive_naming
from scenario_files import builtin_file

from hil import scenario
from hil.canbus.buses import kernel_has_socketcan
from hil.suite.junit import clean


def test_a_folder_gives_its_scenarios_and_passes_over_the_rest(fleet, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    folder = tmp_path / "mine"
    (folder / "deeper").mkdir(parents=True)
    builtin_file(folder, "exp3-pid", 1.0, file="a.toml")
    doc = scenario.document("exp3-enhanced")[0] | {"name": "../../escaped", "duration_s": 1.0}
    (folder / "deeper" / "b.toml").write_text(tomli_w.dumps(doc))
    (folder / "loss.sweep.toml").write_text('scenario = "square"\n[axes]\n"network.loss" = [0.1]\n')
    junit = tmp_path / "j.xml"
    r = fleet("test", folder, "scale-3", "--engine", "sim", "--duration", "0.5", "--out", tmp_path / "runs", "--junit", junit,
              columns=200)  # fmt: skip
    assert r.returncode == 0, r.stderr
    assert f"passed over {folder / 'loss.sweep.toml'}: not a scenario" in r.stderr
    runs = sorted(p.name for p in (tmp_path / "runs").iterdir())
    assert runs == ["a", "escaped", "scale-3"]  # a name is a file name under --out, never a path out of it
    assert not (tmp_path / "escaped").exists()
    assert "checks advisory" in r.stderr  # --duration: the exp3 copy's checks judge its 1 s file, not 0.5 s
    suite = next(iter(JUnitXml.fromfile(str(junit))))
    cases = {c.name: c for c in suite}
    assert suite.tests == 3 and "checks advisory: run for 0.5 s, not the scenario's 1 s" in cases["escaped"].system_out


@pytest.mark.parametrize(
    "args, says",
    [
        (["--out", "FILE"], "--out"),
        (["--junit", "DIR"], "a folder; give the XML file's path"),
        (["--timeout", "0"], "--timeout must be > 0"),
        (["--jobs", "0"], "--jobs must be 1 or more"),
        (["--clock", "realtime", "--engine", "sim"], "the reference engine has no wall clock"),
        *(
            [(["--engine", "hil", "--transport", "socketcan"], "this kernel has no SocketCAN")]
            if not kernel_has_socketcan()
            else []
        ),
    ],
)
def test_bad_options_are_exit_2_before_anything_runs(fleet, tmp_path: Path, args: list[str], says: str) -> None:  # type: ignore[no-untyped-def]
    (tmp_path / "FILE").write_text("x")
    (tmp_path / "DIR").mkdir()
    args = [str(tmp_path / a) if a in ("FILE", "DIR") else a for a in args]
    r = fleet("test", "exp3-pid", "--engine", "sim", *args, "--out" if "--out" not in args else "--gcs",
              str(tmp_path / "runs") if "--out" not in args else "none", columns=300)  # fmt: skip
    assert r.returncode == 2 and says in r.stderr, r.stderr
    assert not (tmp_path / "runs").exists()


def test_sigterm_stops_the_suite_its_runs_and_reports_what_it_had(tmp_path: Path) -> None:
    """As a CI job cancelled: the running run stopped as Ctrl-C stops it, the rest not run."""
    long = builtin_file(tmp_path, "mission", 300.0, file="long.toml")
    junit, out = tmp_path / "j.xml", tmp_path / "runs"
    p = fleet_popen("test", long, "exp3-pid", "--engine", "sim", "--jobs", "1", "--out", out, "--junit", junit,
                    stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)  # fmt: skip
    try:
        deadline = time.monotonic() + 120
        while not (out / "long" / "fleet-test.log").exists() and time.monotonic() < deadline:
            time.sleep(0.1)
        time.sleep(1.0)  # the run under way
        p.send_signal(signal.SIGTERM)
        _, stderr = p.communicate(timeout=120)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    assert p.returncode == 130, stderr
    assert alive_naming(str(out)) == []
    suite = next(iter(JUnitXml.fromfile(str(junit))))
    assert suite.tests == 2 and suite.skipped == 1  # exp3-pid never started: "not run", skipped
    assert {c.name: c.is_skipped for c in suite} == {"long": False, "exp3-pid": True}


def test_a_report_left_by_an_earlier_run_is_never_read_as_this_ones(fleet, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    """A run directory holding an earlier run's passing report, and a run there that fails
    before it writes one (the bench refuses a realtime-only fault in lockstep)."""
    freeze = '\n[[faults]]\nrobot = 1\nat_s = 0.5\nkind = "freeze"\nduration_s = 0.2\n'
    frozen = builtin_file(tmp_path, "exp3-enhanced", 1.0, freeze, file="frozen.toml")
    old = tmp_path / "runs" / "frozen"
    old.mkdir(parents=True)
    (old / "report.json").write_text('{"checks": {"passed": true, "advisory": null, "counts": {"pass": 6, "fail": 0, '
                                     '"not measured": 0}, "checks": []}}')  # fmt: skip
    r = fleet("test", frozen, "--out", tmp_path / "runs", columns=200)
    assert r.returncode == 1 and "6/6" not in r.stdout, r.stdout


def test_junit_text_stays_xml_whatever_the_output_holds() -> None:
    assert clean("\x1b[1;31merror:\x1b[0m bad \x01\x07 name\ttab\n") == "error: bad ?? name\ttab\n"
