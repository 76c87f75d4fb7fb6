"""The firmware process on its own: its config file (written by the bench and by `fleet firmware`,
validated on load) and `python -m firmware`, which must not import the bench."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest
from fleet_cli import FleetRun

from firmware.runtime.config import ConfigError, load, parse
from hil import scenario
from hil.scenario.build import Wiring, firmware_config, robot_config

BENCH_ONLY = ("hil", "robot_sim", "matplotlib", "rich", "scipy")


def _doc(name: str = "square", rid: int = 1, clock: str = "lockstep") -> dict:
    return json.loads(firmware_config(scenario.load(name), rid, Wiring(zenoh_insecure=True), clock).to_json())


@pytest.mark.parametrize("name", scenario.builtin_names())
def test_every_builtin_robot_round_trips_through_its_config_file(name: str, tmp_path: Path) -> None:
    sc = scenario.load(name)
    for r in sc.robots:
        path = tmp_path / f"robot{r.id}.json"
        path.write_text(firmware_config(sc, r.id, Wiring(zenoh_insecure=True), "lockstep").to_json())
        cfg = load(path)
        assert cfg.robot_config() == robot_config(sc, r)  # the same robot the reference engine runs
        # where every other robot starts: the plausibility check's first reference for it
        assert {p.id: (p.x, p.y) for p in cfg.robot.fleet_start} == {o.id: o.pose[:2] for o in sc.robots if o.id != r.id}


@pytest.mark.parametrize(
    "edit, field",
    [
        (lambda d: d["robot"]["gains"].update(k_v=-1.0), "robot.gains.k_v"),
        (lambda d: d["robot"]["gains"].update(warp=1.0), "robot.gains.warp"),
        (lambda d: d["robot"].update(controller="warp"), "robot.controller"),
        (lambda d: d["robot"].update(role="leader"), "robot.controller"),
        (lambda d: d["robot"].update(pose=[0, 0]), "robot.pose"),
        (lambda d: d["robot"].update(wheel_base_m="wide"), "robot.wheel_base_m"),
        (lambda d: d["robot"].update(wheel_base_m=0.0), "robot.wheel_base_m"),
        (lambda d: d["drives"].update(right_node=1), "drives.right_node"),
        (lambda d: d["drives"].update(left_node=200), "drives.left_node"),
        (lambda d: d["drives"].pop("eds"), "drives.eds"),
        (lambda d: d["loop"].update(clock="sundial"), "loop.clock"),
        (lambda d: d["loop"].update(tick_rate=1), "loop.tick_rate"),
        (lambda d: d["gcs"].update(datum=[95.0, 0.0, 0.0]), "gcs.datum"),
        (lambda d: d["sensors"].update(port=70000), "sensors.port"),
        (lambda d: d.update(schema=2), "schema"),
        (lambda d: d["robot"]["fleet_start"].append(d["robot"]["fleet_start"][0]), "robot.fleet_start[1]"),
        (lambda d: d["robot"]["fleet_start"].append({"id": d["robot"]["id"], "x": 0.0, "y": 0.0}), "robot.fleet_start[1]"),
        (lambda d: d["robot"]["fleet_start"][0].update(x="east"), "robot.fleet_start[0].x"),
    ],
)
def test_a_bad_config_names_its_field(edit, field: str) -> None:  # type: ignore[no-untyped-def]
    doc = _doc("exp3-enhanced")
    edit(doc)
    with pytest.raises(ConfigError, match=re.escape(field)):
        parse(doc)


def test_firmware_process_imports_nothing_of_the_bench(tmp_path: Path) -> None:
    r = subprocess.run(
        [sys.executable, "-X", "importtime", "-m", "firmware", "--help"], capture_output=True, text=True, timeout=60
    )
    assert r.returncode == 0 and "--config" in r.stdout
    imported = {line.rsplit("|", 1)[-1].strip() for line in r.stderr.splitlines() if line.startswith("import time:")}
    assert not {m for m in imported if m.split(".")[0] in BENCH_ONLY}
    # Loading and checking a whole config does not pull them in either.
    path = tmp_path / "robot.json"
    path.write_text(json.dumps(_doc()))
    probe = "import sys, firmware.runtime.process as p, firmware.runtime.config as c; c.load(sys.argv[1]).robot_config(); " \
            "print(sorted({m.split('.')[0] for m in sys.modules} & set(sys.argv[2:])))"  # fmt: skip
    r = subprocess.run([sys.executable, "-c", probe, str(path), *BENCH_ONLY], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and r.stdout.strip() == "[]", r.stdout + r.stderr


def test_cli_checks_a_config_and_refuses_a_bad_one(tmp_path: Path) -> None:
    good, bad = tmp_path / "good.json", tmp_path / "bad.json"
    good.write_text(json.dumps(_doc()))
    r = subprocess.run(
        [sys.executable, "-m", "firmware", "--config", str(good), "--check"], capture_output=True, text=True, timeout=60
    )
    assert r.returncode == 0 and json.loads(r.stdout)["robot"]["id"] == 1
    doc = _doc()
    doc["loop"]["dt_s"] = "fast"
    bad.write_text(json.dumps(doc))
    r = subprocess.run([sys.executable, "-m", "firmware", "--config", str(bad)], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "loop.dt_s" in r.stderr and "Traceback" not in r.stderr
    bad.write_text("{not json")
    r = subprocess.run([sys.executable, "-m", "firmware", "--config", str(bad)], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "not valid JSON" in r.stderr


def test_fleet_firmware_writes_the_config_the_bench_would(fleet: FleetRun, tmp_path: Path) -> None:
    out = tmp_path / "r2.json"
    keys = tmp_path / "keys"
    r = fleet("keys", keys, "--robots", "1-4", "--fleet", "lab", timeout=60)
    assert r.returncode == 0, r.stderr
    args = ["firmware", "--scenario", "square", "--robot-id", "2", "--clock", "lockstep", "--gcs", "none", "--config-out", out,
            "--write-only", "--keys", keys]  # fmt: skip
    r = fleet(*args, timeout=60)
    assert r.returncode == 0, r.stderr
    written = load(out)
    assert written.zenoh.tls is not None and written.zenoh.tls.cert.endswith("robot2.pem") and not written.zenoh.insecure
    assert all(ep.startswith("tls/") for ep in written.zenoh.listen)
    # neither keys nor --insecure; another robot's certificate; a key others can read: exit 2, by name
    bad = fleet(*args[:-2], timeout=60)
    assert bad.returncode == 2 and "--insecure" in bad.stderr
    (keys / "robot2.pem").write_bytes((keys / "robot3.pem").read_bytes())
    bad = fleet(*args, timeout=60)
    assert bad.returncode == 2 and "zenoh.tls.cert" in bad.stderr and "robot3" in bad.stderr
    (keys / "robot4.key").chmod(0o644)
    bad = fleet(*args[:4], "4", *args[5:], timeout=60)
    assert bad.returncode == 2 and "chmod 600" in bad.stderr
    assert (keys / "ca.key").stat().st_mode & 0o777 == 0o600 and (keys / "robot1.mavlink").stat().st_mode & 0o777 == 0o600
    r = fleet(*args[:-2], "--insecure", timeout=60)
    assert r.returncode == 0, r.stderr
    written = load(out)
    assert written.robot_config() == robot_config(scenario.load("square"), scenario.load("square").robot(2))
    assert written.gcs is None and written.drives.can_channel == "can0" and written.drives.eds.endswith(".eds")
    r = fleet(*args[:4], "9", *args[5:-2], "--insecure", timeout=60)
    assert r.returncode == 2 and "--robot-id 9" in r.stderr
