"""Scenario -> the pieces both engines are made of: a firmware RobotConfig per robot (and, for
the HIL fleet, each robot's whole firmware config file), and the robot_sim World. The one place
where the scenario's fields meet firmware's and robot_sim's types, and where the facts both sides
must agree on (the drives' node ids, the EDS) are handed to each."""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass
from pathlib import Path

from firmware.control.body import dwa_params, wheel_geometry
from firmware.control.robot import RobotConfig
from firmware.gcs.datum import DEFAULT_DATUM
from firmware.runtime import config as fwcfg
from hil.scenario.schema import RobotSpec, Scenario
from robot_sim.drive import EDS_PATH
from robot_sim.motor import MotorParams
from robot_sim.server import RobotWiring, SimOptions
from robot_sim.spec import SimSpec
from robot_sim.world import BodyParams, Obstacle, SimRobot, World

# CANopen node ids of each robot's two wheel drives: the firmware's config and robot_sim's spec
# both take them from here (a real robot's come from its drives' DIP switches or LSS).
LEFT_NODE, RIGHT_NODE = 1, 2
HEARTBEAT_MS = 100
# Real clocks jitter by milliseconds; a realtime neighbour gets a few periods before it is stale.
REALTIME_NEIGHBOUR_TIMEOUT_S = 0.3
REALTIME_EXTRA_S = 30.0  # realtime firmwares run on until the bench stops them after the world's last tick


def _finite_or_none(x: float) -> float | None:
    return x if math.isfinite(x) else None


def fleet_max_speed_mps(sc: Scenario) -> float:
    """The fastest any robot of the fleet can go, with a margin: what the firmware's plausibility
    check allows a neighbour (100 m/s when some wheel is unlimited, as in the paper's runs)."""
    limits = [r.physical.max_wheel_speed_mps for r in sc.robots]
    return 1.5 * max(limits) if all(math.isfinite(v) for v in limits) else 100.0


def scan_every(sc: Scenario) -> int:
    """Ticks between range scans."""
    return max(1, round(1.0 / (sc.sensors.range_rate_hz * sc.dt_s)))


def neighbour_timeout_s(sc: Scenario) -> float:
    # Two range-sensor periods plus margin: a neighbour is only stale once it has missed several
    # ticks, never because of one late message.
    return max(0.3, 30 * sc.dt_s)


def robot_config(sc: Scenario, spec: RobotSpec) -> RobotConfig:
    """What the reference engine's tick takes: the firmware config's robot section, read as the
    firmware reads it (lockstep's neighbour timeout), so both engines build it one way."""
    return robot_section(sc, spec, "lockstep").robot_config()


@dataclass(frozen=True)
class Wiring:
    """Where one firmware's links go."""

    can_interface: str = "socketcan"
    can_channel: str = "can0"
    eds: Path = EDS_PATH
    sensor_port: int = fwcfg.SENSOR_PORT
    fleet: str = "default"
    zenoh_listen: tuple[str, ...] = ("tcp/127.0.0.1:7447",)
    zenoh_connect: tuple[str, ...] = ()
    zenoh_mode: str = "peer"
    zenoh_tls: fwcfg.ZenohTlsSection | None = None  # the robot's CA, certificate and key files (hil.net.keys)
    zenoh_insecure: bool = False  # without zenoh_tls, the firmware refuses to start unless this says so
    zenoh_routers: tuple[str, ...] = ()  # client mode with TLS: the router certificates' names
    sensor_host: str = "127.0.0.1"  # the address the sensor link arrives at (the robot host's, with --hosts)
    gcs: tuple[str, int] | None = ("127.0.0.1", fwcfg.GCS_PORT)
    datum: tuple[float, float, float] = DEFAULT_DATUM
    signing_key_file: str | None = None
    tlog: str | None = None
    tlog_epoch_s: float | None = None  # lockstep: the recording's epoch (hil.record.run_mcap), the tlog in run time
    stats: str | None = None


def firmware_config(
    sc: Scenario,
    robot_id: int,
    wiring: Wiring,
    clock: str,
    *,
    rt_priority: int = 0,
    lockstep_timeout_s: float = 10.0,
    phase_s: float = 0.0,
) -> fwcfg.FirmwareConfig:
    """The whole config file of one robot's firmware process."""
    spec = sc.robot(robot_id)
    w = wiring
    gcs = None
    if w.gcs is not None:
        gcs = fwcfg.GcsSection(w.gcs[0], w.gcs[1], w.datum, w.signing_key_file, w.tlog, w.tlog_epoch_s)
    loop = fwcfg.LoopSection(
        clock=clock,
        dt_s=sc.dt_s,
        # Realtime: run on until the bench stops it after the world's last tick (start-up skew
        # must not leave the world's last ticks without RPDOs); lockstep: exactly the world's ticks.
        ticks=sc.ticks if clock == "lockstep" else sc.ticks + round(REALTIME_EXTRA_S / sc.dt_s),
        scan_every=scan_every(sc),
        fleet_ids=tuple(r.id for r in sc.robots),
        lockstep_timeout_s=lockstep_timeout_s,
        rt_priority=rt_priority,
        phase_s=phase_s,
    )
    cfg = fwcfg.FirmwareConfig(
        schema=fwcfg.SCHEMA,
        robot=robot_section(sc, spec, clock),
        drives=_drives_section(spec, w),
        loop=loop,
        sensors=fwcfg.SensorSection(w.sensor_host, w.sensor_port),
        zenoh=fwcfg.ZenohSection(
            w.fleet, w.zenoh_listen, w.zenoh_connect, w.zenoh_mode, w.zenoh_tls, w.zenoh_insecure, w.zenoh_routers
        ),
        gcs=gcs,
        network=None if sc.network.ideal else fwcfg.NetworkSection.of(sc.network),
        stats=w.stats,
        kill_at_tick=next((f.tick(sc.dt_s) for f in sc.faults if f.kind == "kill" and f.robot == robot_id), None),
    )
    return fwcfg.parse(json.loads(cfg.to_json()))  # the file as the firmware will read it


def robot_section(sc: Scenario, spec: RobotSpec, clock: str) -> fwcfg.RobotSection:
    """A scenario robot as the firmware config's ``robot`` section, one name per field."""
    timeout = neighbour_timeout_s(sc)
    if clock != "lockstep":
        timeout = max(timeout, REALTIME_NEIGHBOUR_TIMEOUT_S)
    p = spec.physical
    return fwcfg.RobotSection(
        id=spec.id,
        role=spec.role,
        controller=spec.controller,
        pose=spec.pose,
        gains={k: float(v) for k, v in asdict(spec.gains).items()},
        wheel_base_m=p.wheel_base_m,
        wheel_radius_m=p.wheel_radius_m,
        counts_per_rev=p.counts_per_rev,
        max_wheel_counts_per_s=wheel_geometry(p).max_wheel_counts_per_s,
        radius_m=p.radius_m,
        leader=spec.leader,
        follow_offset=spec.follow_offset,
        formation_offset=spec.formation_offset,
        neighbours=tuple(fwcfg.Neighbour(j, w, sc.robot(j).formation_offset) for j, w in sc.in_neighbours(spec.id).items()),
        waypoints=tuple(sc.waypoints) if spec.role == "leader" else (),
        dwa=dwa_params(p) if spec.dwa else None,
        safety=sc.safety,
        neighbour_max_speed_mps=fleet_max_speed_mps(sc),
        fleet_start=tuple(fwcfg.StartPosition(r.id, r.pose[0], r.pose[1]) for r in sc.robots if r.id != spec.id),
        neighbour_timeout_s=timeout,
        fleet_leader=sc.leader.id if sc.leader is not None and spec.role == "follower" else None,
    )


def _drives_section(spec: RobotSpec, w: Wiring) -> fwcfg.DrivesSection:
    return fwcfg.DrivesSection(
        eds=str(w.eds),
        can_interface=w.can_interface,
        can_channel=w.can_channel,
        left_node=LEFT_NODE,
        right_node=RIGHT_NODE,
        accel_counts_s2=_accel_counts(spec.physical.max_wheel_accel_mps2, wheel_geometry(spec.physical).beta),
        heartbeat_ms=HEARTBEAT_MS,
    )


WORLD_SLOT = 0.25  # of the period, from phase 0: robot_sim's world tick, which no robot's wakes into


def phase_of(sc: Scenario, robot_id: int) -> float:
    """The bench's slot for a robot in the period: robot_sim's world tick at 0, the robots spread
    evenly after the first quarter, so that no two processes of one machine wake for the same
    instant. robot_sim runs above the firmwares (hil.run.processes), and its tick grows with the
    fleet (about 1.8 ms at 8 robots): robots spread from 0 woke into it, and at 8 robots the worst
    period-error p99 was 0.85-2.81 ms in three runs, against 0.42-0.69 ms with the quarter kept clear."""
    index = [r.id for r in sc.robots].index(robot_id)
    start = WORLD_SLOT * sc.dt_s
    return round(start + (sc.dt_s - start) * (index + 1) / (len(sc.robots) + 1), 9)


def _accel_counts(accel_mps2: float, beta: float) -> int:
    """Profile acceleration for the drive [counts/s^2]; unlimited -> the object's maximum."""
    if not math.isfinite(accel_mps2):
        return 0xFFFFFFFF
    return min(0xFFFFFFFF, int(accel_mps2 / beta))


def world(sc: Scenario) -> World:
    robots = {}
    for r in sc.robots:
        p = r.physical
        motor = MotorParams(
            counts_per_rev=p.counts_per_rev,
            wheel_radius_m=p.wheel_radius_m,
            time_constant_s=p.motor_time_constant_s,
            max_speed_mps=_finite_or_none(p.max_wheel_speed_mps),
            max_accel_mps2=_finite_or_none(p.max_wheel_accel_mps2),
        )
        robots[r.id] = SimRobot(r.id, BodyParams(p.wheel_base_m, p.radius_m, motor), *r.pose)
    return World(robots, [Obstacle(o.center[0], o.center[1], o.radius) for o in sc.obstacles])


def sim_spec(
    sc: Scenario,
    clock: str,
    wiring: list[RobotWiring],
    truth: Path,
    faults: list[tuple[int, int, int, str, int, float]],
) -> SimSpec:
    """robot_sim's whole input for a run of ``sc`` (robot_sim.spec: the world in its own terms)."""
    opt = SimOptions(
        clock=clock,
        dt_s=sc.dt_s,
        ticks=sc.ticks,
        range_sectors=sc.sensors.range_sectors,
        range_max_m=sc.sensors.range_max_m,
        scan_every=scan_every(sc),
        faults=tuple(faults),
    )
    return SimSpec(world(sc), wiring, opt, truth)
