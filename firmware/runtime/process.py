"""The firmware process: one robot's fixed-rate control loop against real buses.

Each tick (DESIGN.md §2): SYNC on the robot's CAN bus -> TPDO feedback from both wheel drives ->
odometry (v = beta N) and the pose fix from the HIL link -> neighbour states from zenoh -> the
control law -> RPDO target velocities -> publish own state. If a drive faults or falls silent,
both wheels are commanded to zero and the robot stays in fault (PX4's "else: stop the vehicle").

Clocks: ``realtime`` — absolute deadlines t0 + k*dt on the monotonic clock (no drift), overruns
counted; ``lockstep`` — the simulator owns time: tick k's inputs are awaited (bounded) by their
stamps and sequence numbers, so a run reproduces exactly.
"""

from __future__ import annotations

import gc
import json
import math
import os
import signal
import threading
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import canopen
import numpy as np

from firmware.control.robot import RobotConfig, RobotController
from firmware.io.drive_master import DriveMaster
from firmware.gcs.datum import DEFAULT_DATUM, Datum
from firmware.gcs.link import GroundStationLink
from firmware.gcs.mission import Waypoint
from firmware.laws.geometry import Pose
from firmware.laws.kinematics import encoder_rates_from_twist, twist_from_encoder_rates
from firmware.wire.neighbour_state import RobotState
from firmware.io.neighbours import NeighbourLink
from firmware.io.sensors import SensorLink

LEFT_NODE, RIGHT_NODE = 1, 2
HEARTBEAT_MS = 100
STATUS_PERIOD_S = 0.5  # a progress line on stdout for the bench's live view
HEARTBEAT_TIMEOUT_S = 0.35  # three missed heartbeats and a margin: the drive is gone
STALL_S = 0.005  # a tick starting this late is recorded with its predecessor's phase times
MAX_STALLS = 50


@dataclass(frozen=True)
class Wiring:
    can_interface: str  # python-can interface: socketcan, cfloop, virtual
    can_channel: str  # can0, vcan3, robot3
    eds: Path  # the drives' EDS
    sensor_host: str
    sensor_port: int
    fleet: str
    zenoh_listen: tuple[str, ...]
    zenoh_connect: tuple[str, ...]
    gcs: tuple[str, int] | None = None  # ground station (host, port); None: no GCS link
    tlog: Path | None = None  # record the ground-station traffic here
    datum: Datum = Datum(*DEFAULT_DATUM)  # where the local frame's origin is on Earth
    signing_key: bytes | None = None  # MAVLink 2 signing on the ground-station link


@dataclass(frozen=True)
class LoopOptions:
    clock: str  # realtime | lockstep
    dt_s: float
    ticks: int
    scan_every: int
    fleet_ids: tuple[int, ...]  # every robot of the fleet (perception filters their returns)
    lockstep_timeout_s: float = 10.0
    accel_counts_s2: int = 10_000_000
    startup_timeout_s: float = 20.0
    rt_priority: int = 0  # SCHED_FIFO priority of the process (needs root); 0 = normal


@dataclass
class LoopStats:
    ticks: int = 0
    overruns: int = 0
    period_error_s: list[float] = field(default_factory=list)  # start - deadline, realtime
    compute_s: list[float] = field(default_factory=list)
    tpdo_timeouts: int = 0
    # Lockstep inputs that did not come within the timeout (each costs a timeout of wall time and
    # breaks exact reproducibility; 0 in a healthy run).
    lockstep_timeouts: dict[str, int] = field(default_factory=lambda: {"pose": 0, "scan": 0, "neighbours": 0})
    fault: str | None = None
    # Realtime ticks that started more than STALL_S late: when (wall clock, to line robots up
    # against each other), how late, and where the tick before spent its time — a stall that hits
    # every robot at once is the machine, one inside a phase is that phase.
    stalls: list[dict[str, object]] = field(default_factory=list)

    def summary(self) -> dict[str, object]:
        def pct(x: list[float], q: float) -> float | None:
            return float(np.percentile(x, q)) if x else None

        err = [abs(e) for e in self.period_error_s]
        return {
            "ticks": self.ticks,
            "overruns": self.overruns,
            "period_error_p50_s": pct(err, 50),
            "period_error_p99_s": pct(err, 99),
            "period_error_max_s": max(err) if err else None,
            "compute_p50_s": pct(self.compute_s, 50),
            "compute_p99_s": pct(self.compute_s, 99),
            "tpdo_timeouts": self.tpdo_timeouts,
            "lockstep_timeouts": self.lockstep_timeouts,
            "fault": self.fault,
            "stalls": self.stalls[:MAX_STALLS],
        }


class Firmware:
    def __init__(self, cfg: RobotConfig, initial_pose: Pose, wiring: Wiring, opt: LoopOptions) -> None:
        self.cfg, self.wiring, self.opt = cfg, wiring, opt
        self.ctrl = RobotController(cfg, initial_pose)
        self.stats = LoopStats()
        self._stop = threading.Event()
        self._missing: set[int] = set()
        self._pose = initial_pose  # until the first pose fix arrives
        self._scan_used = -math.inf  # stamp of the last scan given to the controller
        self._last_status = 0.0
        self._phases: list[tuple[str, float]] = []
        self.network = canopen.Network()
        self.network.connect(interface=wiring.can_interface, channel=wiring.can_channel)
        self.left = DriveMaster(self.network, LEFT_NODE, wiring.eds)
        self.right = DriveMaster(self.network, RIGHT_NODE, wiring.eds)
        self.sensors = SensorLink(wiring.sensor_host, wiring.sensor_port)
        self.gcs: GroundStationLink | None = None
        if wiring.gcs is not None:
            route = [Waypoint(x, y) for x, y in cfg.waypoints] if self.ctrl.drives_route else None
            self.gcs = GroundStationLink(
                cfg.robot_id, *wiring.gcs, cfg.gains, route=route, datum=wiring.datum, tlog=wiring.tlog, signing_key=wiring.signing_key
            )
        self.link = NeighbourLink(
            wiring.fleet, cfg.robot_id, wiring.zenoh_listen, wiring.zenoh_connect, reliable=opt.clock == "lockstep"
        )

    def start(self) -> None:
        """Drives configured and enabled; the fleet's other robots alive on zenoh."""
        others = [j for j in self.opt.fleet_ids if j != self.cfg.robot_id]
        if not self.link.wait_alive(others, self.opt.startup_timeout_s):
            missing = sorted(set(others) - self.link.alive)
            raise RuntimeError(f"robots {missing} did not appear on zenoh within {self.opt.startup_timeout_s} s")
        # Drives last: once enabled they expect cyclic RPDOs, so nothing may stand between
        # enabling them and the first tick.
        accel = self.opt.accel_counts_s2
        for d in (self.left, self.right):
            d.configure(accel, accel, HEARTBEAT_MS)
            d.start()

    def _heard(self, k: int) -> dict[int, RobotState]:
        """Lockstep: exactly the states of tick k-1 (deterministic); realtime: the latest."""
        return self.link.at_seq(k - 1) if self.opt.clock == "lockstep" else self.link.latest()

    # -- the tick ------------------------------------------------------------------------------
    def _tick(self, k: int, t: float) -> None:
        lockstep = self.opt.clock == "lockstep"
        mark = self._phases
        mark.clear()
        mark.append(("start", time.perf_counter()))
        wait = self.opt.lockstep_timeout_s if lockstep else 0.5 * self.opt.dt_s
        for d in (self.left, self.right):
            d.expect_feedback()
        self.network.sync.transmit()
        if not (self.left.wait_feedback(wait) and self.right.wait_feedback(wait)):
            self.stats.tpdo_timeouts += 1
        mark.append(("can_feedback", time.perf_counter()))
        if lockstep:
            timeout = self.opt.lockstep_timeout_s
            if not self.sensors.wait_pose(t, timeout):
                self.stats.lockstep_timeouts["pose"] += 1
            if k % self.opt.scan_every == 0 and not self.sensors.wait_scan(t, timeout):
                self.stats.lockstep_timeouts["scan"] += 1
            others = [j for j in self.opt.fleet_ids if j != self.cfg.robot_id and j in self.link.alive]
            if k > 0 and not self.link.wait_for(others, k - 1, timeout):
                self.stats.lockstep_timeouts["neighbours"] += 1
        if not lockstep:
            self.sensors.drain()
        c0 = time.perf_counter()
        mark.append(("sensors", c0))
        fix = self.sensors.pose
        if fix is not None:
            self._pose = fix.pose
        pose = self._pose
        scan = self.sensors.scan
        heard = self._heard(k)
        if scan is not None and scan.stamp_s > self._scan_used:
            self.ctrl.observe(t, pose, scan.scan, heard)
            self._scan_used = scan.stamp_s
        fb_l, fb_r = self.left.feedback, self.right.feedback
        measured = twist_from_encoder_rates(fb_r.velocity_counts_per_s, fb_l.velocity_counts_per_s, self.cfg.geometry)
        self._check_drives()
        neigh = {j: s for j, s in heard.items() if j in self.cfg.neighbours}
        self._count_stale(t, neigh)
        n_r = n_l = 0
        mark.append(("perception", time.perf_counter()))
        if self.gcs is not None:
            gains = self.gcs.poll()
            if gains is not self.ctrl.cfg.gains:
                self.ctrl.set_gains(gains)
            route = self.gcs.take_route()  # a mission, a guided goal, a mode change
            if route is not None:
                self.ctrl.set_route([(w.x, w.y) for w in route])
        # Disarmed or in HOLD: the wheels get zero and the law does not run (no integrator
        # wind-up while held).
        held = self.gcs is not None and self.gcs.held
        if self.stats.fault is None and not held:
            cmd = self.ctrl.step(t, pose, measured, neigh, self.opt.dt_s)
            n_r, n_l = encoder_rates_from_twist(cmd.v, cmd.omega, self.cfg.geometry)
        mark.append(("law", time.perf_counter()))
        # Publish before commanding the wheels: in lockstep the world steps on the last RPDO, and
        # then every neighbour's state for this tick is already on its way.
        self.link.publish(self.ctrl.state(t, k, pose, measured))
        mark.append(("zenoh_publish", time.perf_counter()))
        self.left.command(n_l)
        self.right.command(n_r)
        mark.append(("can_command", time.perf_counter()))
        if self.gcs is not None:
            self.gcs.telemetry(t, pose, measured[0], measured[1], self.stats.fault, lambda: self.ctrl.formation_error(t, pose, neigh))
        mark.append(("gcs", time.perf_counter()))
        self.stats.compute_s.append(time.perf_counter() - c0)
        self.stats.ticks += 1
        now = time.monotonic()
        if now - self._last_status >= STATUS_PERIOD_S:
            self._last_status = now
            line = {"robot": self.cfg.robot_id, "tick": k, "overruns": self.stats.overruns, "fault": self.stats.fault}
            print(json.dumps(line), flush=True)

    def _check_drives(self) -> None:
        if self.stats.fault is not None:
            return
        for name, d in (("left", self.left), ("right", self.right)):
            if d.emcy_codes:
                self.stats.fault = f"{name} drive EMCY 0x{d.emcy_codes[-1]:04X}"
            elif d.heartbeat_age_s > HEARTBEAT_TIMEOUT_S:
                self.stats.fault = f"{name} drive silent: no heartbeat for {d.heartbeat_age_s:.2f} s"
            elif d.feedback.tpdo_count and not d.operation_enabled:
                self.stats.fault = f"{name} drive left operation enabled (statusword 0x{d.feedback.statusword:04X})"

    def _count_stale(self, t: float, neigh: dict[int, RobotState]) -> None:
        missing = {j for j in self.cfg.neighbours if j not in neigh or t - neigh[j].stamp_s > self.cfg.neighbour_timeout_s}
        self.link.stats.stale_events += len(missing - self._missing)
        self._missing = missing

    # -- loops ---------------------------------------------------------------------------------
    def run(self) -> None:
        if self.opt.clock == "lockstep":
            for k in range(self.opt.ticks):
                if self._stop.is_set():
                    break
                self._tick(k, k * self.opt.dt_s)
            return
        dt = self.opt.dt_s
        t0 = time.monotonic()
        wall0 = time.time()
        k = 0
        prev: tuple[list[tuple[str, float]], float] = ([], 0.0)
        cpu = time.process_time()
        while k < self.opt.ticks and not self._stop.is_set():
            deadline = t0 + k * dt
            now = time.monotonic()
            if now < deadline:
                time.sleep(deadline - now)
                now = time.monotonic()
            self.stats.period_error_s.append(now - deadline)
            if now - deadline > STALL_S and len(self.stats.stalls) < MAX_STALLS:
                self.stats.stalls.append(
                    # stamped with the deadline missed, as hil/jitter.py stamps its own: the same
                    # stall seen by both then has the same time
                    {"wall_s": wall0 + (deadline - t0), "tick": k, "late_ms": 1e3 * (now - deadline), "prev_tick_ms": _phase_ms(*prev)}
                )
            self._tick(k, wall0 + (now - t0))
            c = time.process_time()
            prev = (list(self._phases), c - cpu)
            cpu = c
            k += 1
            late = time.monotonic() - (t0 + k * dt)
            if late > dt:  # missed whole periods: count them, and do not try to catch up in a burst
                skipped = int(late // dt)
                self.stats.overruns += skipped
                k += skipped

    def stop(self) -> None:
        self._stop.set()

    def close(self, stats_path: Path | None) -> None:
        for d in (self.left, self.right):
            d.stop()
        if stats_path is not None:
            st = {"loop": self.stats.summary(), "zenoh": asdict(self.link.stats)}
            if self.gcs is not None:
                st["gcs"] = asdict(self.gcs.stats)
            stats_path.write_text(json.dumps(st, indent=1))
        self.link.close()
        self.sensors.close()
        if self.gcs is not None:
            self.gcs.close()
        self.network.disconnect()


def _phase_ms(marks: list[tuple[str, float]], cpu_s: float) -> dict[str, float]:
    """A tick's phases in ms, and the process CPU time over that whole period (all threads:
    zenoh's and python-can's receive threads included)."""
    out = {name: round(1e3 * (t1 - t0), 3) for (_, t0), (name, t1) in zip(marks, marks[1:])}
    out["process_cpu"] = round(1e3 * cpu_s, 3)
    return out


def set_realtime_priority(priority: int) -> bool:
    """SCHED_FIFO for this process, as robot firmware on a Linux controller runs; False if not
    permitted (not root, or a container without the capability): the loop still runs, with more
    jitter, and the report shows it."""
    if priority <= 0:
        return False
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (PermissionError, OSError):
        return False
    return True


def run_firmware(cfg: RobotConfig, pose: Pose, wiring: Wiring, opt: LoopOptions, stats_path: Path | None) -> int:
    set_realtime_priority(opt.rt_priority)  # lockstep too: there wake-up latency sets the speed
    fw = Firmware(cfg, pose, wiring, opt)
    signal.signal(signal.SIGTERM, lambda *_: fw.stop())
    signal.signal(signal.SIGINT, lambda *_: fw.stop())
    try:
        fw.start()
        # Everything allocated so far (modules, numpy, zenoh, canopen) lives for the whole run:
        # freeze it out of the collector, so a full collection in the loop has little to scan
        # and cannot stall a tick for milliseconds.
        gc.collect()
        gc.freeze()
        print(json.dumps({"robot": cfg.robot_id, "ready": True}), flush=True)
        fw.run()
    finally:
        fw.close(stats_path)
    return 0 if fw.stats.fault is None else 3
