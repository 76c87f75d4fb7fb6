"""Entry points of the bench's child processes, built from the scenario: the robot_sim process
(``fleet robot-sim --spec FILE``) and one firmware (``fleet firmware ...``, also the command a
real robot runs). hil is the only package that knows the scenario schema; it hands firmware and
robot_sim their own plain configuration types."""

from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path
from typing import Any

from firmware.gcs.datum import DEFAULT_DATUM, Datum
from firmware.laws.geometry import Pose
from firmware.runtime.process import LoopOptions, Wiring, run_firmware
from hil.build import robot_config, world
from hil.scenario import Scenario, load
from robot_sim.drive import EDS_PATH
from robot_sim.server import RobotWiring, SimOptions, serve


def scan_every(sc: Scenario) -> int:
    return max(1, round(1.0 / (sc.sensors.range_rate_hz * sc.dt_s)))


def run_robot_sim(spec_path: Path) -> int:
    spec: dict[str, Any] = json.loads(spec_path.read_text())
    sc = load(spec["scenario"])
    wiring = [RobotWiring(**w) for w in spec["robots"]]
    opt = SimOptions(
        clock=spec["clock"],
        dt_s=sc.dt_s,
        ticks=sc.ticks,
        range_sectors=sc.sensors.range_sectors,
        range_max_m=sc.sensors.range_max_m,
        scan_every=scan_every(sc),
        pose_noise_m=spec.get("pose_noise_m", 0.0),
        heading_noise_rad=spec.get("heading_noise_rad", 0.0),
        lockstep_timeout_s=spec.get("lockstep_timeout_s", 10.0),
        wait_for_go=spec["clock"] == "realtime",
        rt_priority=spec.get("rt_priority", 0),
    )
    return serve(world(sc), wiring, opt, Path(spec["truth"]))


def run_firmware_for(
    scenario: str,
    robot_id: int,
    can_interface: str,
    can_channel: str,
    clock: str,
    sensor_port: int,
    zenoh_listen: list[str],
    zenoh_connect: list[str],
    fleet: str,
    stats: Path | None,
    eds: Path | None = None,
    lockstep_timeout_s: float = 10.0,
    rt_priority: int = 0,
    gcs: tuple[str, int] | None = None,
    tlog: Path | None = None,
    datum: Datum = Datum(*DEFAULT_DATUM),
    signing_key: bytes | None = None,
) -> int:
    sc = load(scenario)
    spec = sc.robot(robot_id)
    cfg = robot_config(sc, spec)
    if clock == "realtime":
        # Real clocks jitter by milliseconds; give a neighbour a few periods before calling it stale.
        cfg = replace(cfg, neighbour_timeout_s=max(cfg.neighbour_timeout_s, 0.3))
    wiring = Wiring(
        can_interface=can_interface,
        can_channel=can_channel,
        eds=eds or EDS_PATH,
        sensor_host="127.0.0.1",
        sensor_port=sensor_port,
        fleet=fleet,
        zenoh_listen=tuple(zenoh_listen),
        zenoh_connect=tuple(zenoh_connect),
        gcs=gcs,
        tlog=tlog,
        datum=datum,
        signing_key=signing_key,
    )
    opt = LoopOptions(
        clock=clock,
        dt_s=sc.dt_s,
        # Realtime: run on until the bench stops it after the world's last tick (start-up skew
        # must not leave the world's last ticks without RPDOs); lockstep: exactly the world's ticks.
        ticks=sc.ticks if clock == "lockstep" else sc.ticks + round(30.0 / sc.dt_s),
        scan_every=scan_every(sc),
        fleet_ids=tuple(r.id for r in sc.robots),
        lockstep_timeout_s=lockstep_timeout_s,
        rt_priority=rt_priority,
        accel_counts_s2=_accel_counts(spec.physical.max_wheel_accel_mps2, cfg.geometry.beta),
    )
    return run_firmware(cfg, Pose(*spec.pose), wiring, opt, stats)


def _accel_counts(accel_mps2: float, beta: float) -> int:
    """Profile acceleration for the drive [counts/s^2]; unlimited -> the object's maximum."""
    if not math.isfinite(accel_mps2):
        return 0xFFFFFFFF
    return min(0xFFFFFFFF, int(accel_mps2 / beta))
