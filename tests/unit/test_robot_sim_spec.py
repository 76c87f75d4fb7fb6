"""robot_sim as a process of its own: ``python -m robot_sim --spec FILE`` reads the world in its
own terms (robot_sim.spec), imports nothing of the bench, and refuses a bad spec by naming the
field. The bench's spec of a scenario says what the scenario says."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

from hil.run.fault_plan import sim_faults
from hil.scenario.build import sim_spec
from hil.scenario.schema import load as builtin
from robot_sim.server import RobotWiring
from robot_sim.spec import SpecError, parse, to_doc

NOT_IN_ROBOT_SIM = ("hil", "firmware", "matplotlib", "rich", "foxglove", "scipy")


def _doc(name: str = "square", clock: str = "lockstep") -> dict:
    sc = builtin(name)
    wiring = [RobotWiring(r.id, "cfloop", f"t-robot{r.id}", "127.0.0.1", 20000 + r.id, 1, 2) for r in sc.robots]
    return to_doc(sim_spec(sc, clock, wiring, Path("/tmp/truth.npz"), sim_faults(sc)))


def _robot_sim(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, *args], capture_output=True, text=True, timeout=60)


def test_robot_sim_starts_without_the_bench(tmp_path: Path) -> None:
    r = _robot_sim("-X", "importtime", "-m", "robot_sim", "--help")
    assert r.returncode == 0 and "--spec" in r.stdout
    imported = {line.rsplit("|", 1)[-1].strip() for line in r.stderr.splitlines() if line.startswith("import time:")}
    assert not {m for m in imported if m.split(".")[0] in NOT_IN_ROBOT_SIM}
    # Reading and checking a whole spec does not pull them in either.
    path = tmp_path / "sim-spec.json"
    path.write_text(json.dumps(_doc()))
    r = _robot_sim("-X", "importtime", "-m", "robot_sim", "--spec", str(path), "--check")
    assert r.returncode == 0, r.stderr[-2000:]
    assert json.loads(r.stdout) == json.loads(path.read_text())
    imported = {line.rsplit("|", 1)[-1].strip() for line in r.stderr.splitlines() if line.startswith("import time:")}
    assert not {m for m in imported if m.split(".")[0] in NOT_IN_ROBOT_SIM}


def test_the_benchs_spec_is_the_scenarios_world() -> None:
    sc = builtin("square")
    doc = _doc("square", "realtime")
    spec = parse(doc)
    assert to_doc(spec) == doc
    assert spec.options.clock == "realtime" and spec.options.wait_for_go and spec.options.ticks == sc.ticks
    assert [(o.x, o.y, o.radius) for o in spec.world.obstacles] == [(*o.center, o.radius) for o in sc.obstacles]
    for r in sc.robots:
        sim = spec.world.robots[r.id]
        assert (sim.x, sim.y, sim.heading) == tuple(r.pose)
        assert sim.body.wheel_base_m == r.physical.wheel_base_m and sim.body.motor.counts_per_rev == r.physical.counts_per_rev


@pytest.mark.parametrize(
    ("edit", "field"),
    [
        (lambda d: d.update(schema=2), "schema"),
        (lambda d: d.update(clock="fast"), "clock"),
        (lambda d: d.pop("ticks"), "ticks: missing"),
        (lambda d: d.update(dt_s=0), "dt_s"),
        (lambda d: d.update(dt_s=float("nan")), "dt_s"),
        (lambda d: d.update(colour="red"), "colour: unknown field"),
        (lambda d: d["robots"][2]["body"].update(radius_m=-1.0), "robots[2].body.radius_m"),
        (lambda d: d["robots"][1]["body"]["motor"].update(counts_per_rev="many"), "robots[1].body.motor.counts_per_rev"),
        (lambda d: d["robots"][0]["wiring"].update(left_node=200), "robots[0].wiring.left_node"),
        (lambda d: d["robots"][0]["wiring"].update(right_node=1), "robots[0].wiring.right_node"),
        (lambda d: d["robots"][0]["wiring"].update(robot_id=9), "robots[0].wiring.robot_id: unknown field"),
        (lambda d: d["robots"][3].update(pose=[0, 0]), "robots[3].pose"),
        (lambda d: d["robots"][3].update(heading=1.0), "robots[3].heading: unknown field"),
        (lambda d: d.update(obstacles=[{"x": 1.0, "y": 2.0, "radius": 0.5, "h": 1.0}]), "obstacles[0].h: unknown field"),
        (lambda d: d["robots"][3].update(robot_id=1), "robots[3].robot_id: 1 twice"),
        (lambda d: d.update(robots=[]), "robots: at least one"),
        (lambda d: d.update(faults=[[1, 0, 10, "explode", 1, 0]]), "faults[0]"),
        (lambda d: d.update(faults=[[9, 0, 10, "drive_fault", 1, 0]]), "faults[0]: robot 9"),
        (lambda d: d["sensors"].update(range_sectors=0), "range_sectors"),
    ],
)
def test_a_bad_spec_names_its_field(edit, field: str) -> None:  # type: ignore[no-untyped-def]
    doc = _doc()
    edit(doc)
    with pytest.raises(SpecError, match=field.replace("[", r"\[").replace("]", r"\]")):
        parse(doc)


def test_the_process_refuses_a_bad_spec_in_one_line(tmp_path: Path) -> None:
    bad = tmp_path / "bad.json"
    for text, says in (("{not json", "not JSON"), (json.dumps({**_doc(), "dt_s": "fast"}), "dt_s: expected float")):
        bad.write_text(text)
        r = _robot_sim("-m", "robot_sim", "--spec", str(bad))
        assert r.returncode == 2 and says in r.stderr and "Traceback" not in r.stderr
    r = _robot_sim("-m", "robot_sim", "--spec", str(tmp_path / "none.json"))
    assert r.returncode == 2 and "No such file" in r.stderr
