"""The firmware process: one robot's control loop against real buses (docs/architecture.md).

Each tick: SYNC on the robot's CAN bus -> TPDO feedback from both wheel drives -> the pose fix
and range scan from the sensor link -> the fleet's states from zenoh -> the ground station's
changes -> the pure tick (firmware.control.tick) -> publish own state -> RPDO target velocities
-> telemetry. A drive that faults or falls silent puts the robot in fault: both wheels commanded
to zero until restart (PX4's "else: stop the vehicle").

This module owns the links and hands the tick its inputs; the clocks (firmware.runtime.clocks)
decide when a tick runs and with which dt.
"""

from __future__ import annotations

import gc
import json
import math
import os
import select
import signal
import sys
import threading
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import can
import canopen

from firmware.control.robot import RobotConfig
from firmware.control.safety import SafetyActivity
from firmware.control.tick import GroundCommands, RobotTick, TickInputs, TickOutputs
from firmware.gcs.link import GroundStationLink
from firmware.gcs.mission import Waypoint
from firmware.gcs.signing import key_from_passphrase
from firmware.io.can_guard import BusDown, GuardedNetwork
from firmware.io.drive_master import BusPump, DriveMaster
from firmware.io.neighbours import NeighbourLink, prefer_one_runtime
from firmware.io.sensors import SensorLink
from firmware.io.zenoh_security import TlsFiles
from firmware.laws.geometry import Pose
from firmware.runtime import clocks
from firmware.runtime.config import FirmwareConfig
from firmware.runtime.drive_hold import DriveHolds
from firmware.runtime.exits import EXIT_FAULT
from firmware.runtime.realtime import lock_memory, set_all_threads_realtime
from firmware.runtime.stats import LoopStats, PhaseTimer
from firmware.runtime.stats_file import StatsWriter, write_atomic
from firmware.wire.neighbour_state import RobotState, fleet_tick

STATUS_PERIOD_S = 0.5  # a progress line on stdout for the bench's live view
CHECKPOINT_S = 1.0  # the statistics file is rewritten this often: a kill -9 loses at most this much
HEARTBEAT_TIMEOUT_S = 0.35  # three missed heartbeats and a margin: the drive is gone
KILL_FLUSH_S = 0.05


def first_checkpoint_after(robot_id: int) -> float:
    """Seconds from the first tick to the first checkpoint, spread over one period by robot id
    (the golden-ratio sequence: any number of robots lands evenly). A fleet starts its loops
    together; with the same delay every firmware's checkpoint, about 1 ms of CPU, came in the
    same few milliseconds of each second, sixteen of them on two cores."""
    return CHECKPOINT_S * ((0.5 + 0.6180339887 * robot_id) % 1.0)


@dataclass
class Links:
    """The firmware's links to the world: the CAN bus with both drives' masters, the sensor link,
    the fleet, the ground station. Tests hand the firmware fakes of these."""

    network: canopen.Network  # its SYNC producer; the drives' masters are on it
    left: DriveMaster
    right: DriveMaster
    sensors: SensorLink
    neighbours: NeighbourLink
    gcs: GroundStationLink | None

    def close(self) -> None:
        """Everything but the drives, which the firmware stops first (wheels to zero)."""
        self.neighbours.close()
        self.sensors.close()
        if self.gcs is not None:
            self.gcs.close()
        self.network.disconnect()


def open_links(cfg: FirmwareConfig, robot: RobotConfig, drives_route: bool) -> Links:
    d = cfg.drives
    network = GuardedNetwork()  # a full queue a counted drop, a bus gone BusDown (firmware.io.can_guard)
    network.connect(interface=d.can_interface, channel=d.can_channel)
    left = DriveMaster(network, d.left_node, Path(d.eds))
    right = DriveMaster(network, d.right_node, Path(d.eds))
    sensors = SensorLink(cfg.sensors.host, cfg.sensors.port)
    gcs = None
    if cfg.gcs is not None:
        g = cfg.gcs
        route = [Waypoint(x, y) for x, y in robot.waypoints] if drives_route else None
        key = key_from_passphrase(Path(g.signing_key_file).read_text().strip()) if g.signing_key_file else None
        tlog = Path(g.tlog) if g.tlog else None
        gcs = GroundStationLink(
            robot.id,
            g.host,
            g.port,
            robot.gains,
            route=route,
            datum=cfg.datum,
            tlog=tlog,
            signing_key=key,
            tlog_epoch_s=g.tlog_epoch_s,
        )
    z = cfg.zenoh
    radio = cfg.network.model() if cfg.network is not None else None
    lockstep = cfg.loop.clock == "lockstep"
    if not lockstep:
        prefer_one_runtime()
    neighbours = NeighbourLink(
        z.fleet,
        robot.id,
        z.listen,
        z.connect,
        reliable=lockstep,
        radio=radio,
        dt_s=cfg.loop.dt_s,
        mode=z.mode,
        max_speed_mps=cfg.robot.neighbour_max_speed_mps,
        tls=None if z.tls is None else TlsFiles(z.tls.ca, z.tls.cert, z.tls.key),
        fleet_ids=_known_robots(cfg),
        routers=z.routers,
        in_neighbours=tuple(n.id for n in cfg.robot.neighbours),
        starts={p.id: (p.x, p.y) for p in cfg.robot.fleet_start},
    )
    return Links(network, left, right, sensors, neighbours, gcs)


def _known_robots(cfg: FirmwareConfig) -> tuple[int, ...]:
    """Every robot this one may hear: the fleet, or (a config without one) those its law names."""
    r = cfg.robot
    ids = set(cfg.loop.fleet_ids) | {n.id for n in r.neighbours} | {i for i in (r.leader, r.fleet_leader) if i is not None}
    return tuple(sorted(ids - {r.id}))


class Firmware:
    def __init__(self, cfg: FirmwareConfig, links: Links | None = None) -> None:
        self.cfg = cfg
        self.lockstep = cfg.loop.clock == "lockstep"
        robot = cfg.robot_config()
        self.tick = RobotTick(robot, cfg.initial_pose)
        self.stats = LoopStats()
        self.holds = DriveHolds()  # realtime: silent drives held before they are faults
        self.safety = SafetyActivity()
        self.phases = PhaseTimer()
        self._stop = threading.Event()
        self._scan_used = -math.inf  # stamp of the last scan given to the tick
        self._fix_used = -math.inf  # and of the last pose fix
        self._last_status = 0.0
        self._next_checkpoint: float | None = None  # set by the first tick (_status)
        self.pump: BusPump | None = None
        self._synced = False  # a SYNC is out whose answer the coming tick reads
        self._stalls_json: tuple[int, str] = (-1, "[]")  # (stalls_total it was made at, the JSON)
        self._writer: StatsWriter | None = None
        self.links = links if links is not None else open_links(cfg, robot, self.tick.ctrl.drives_route)
        ln = self.links
        self.network, self.left, self.right, self.sensors, self.link, self.gcs = (
            ln.network, ln.left, ln.right, ln.sensors, ln.neighbours, ln.gcs,
        )  # fmt: skip

    @property
    def others(self) -> list[int]:
        return [j for j in self.cfg.loop.fleet_ids if j != self.cfg.robot.id]

    @property
    def in_neighbours(self) -> list[int]:
        return [n.id for n in self.cfg.robot.neighbours]

    def start(self) -> None:
        """The fleet's other robots alive on zenoh; the drives configured and enabled."""
        timeout = self.cfg.loop.startup_timeout_s
        if not self.link.wait_alive(self.others, timeout):
            missing = sorted(set(self.others) - self.link.alive)
            raise RuntimeError(f"robots {missing} did not appear on zenoh within {timeout} s")
        self._open_writer()
        # Drives last: once enabled they expect cyclic RPDOs, so nothing may stand between
        # enabling them and the first tick.
        d = self.cfg.drives
        for name, drive in (("left", self.left), ("right", self.right)):
            drive.bring_up(name, d.accel_counts_s2, d.accel_counts_s2, d.heartbeat_ms)
        # From here on only PDOs, SYNC, heartbeats and EMCYs travel: the loop reads them itself.
        self.pump = BusPump.take_over(self.network)
        for drive in (self.left, self.right):
            drive.pump = self.pump

    # -- one tick: inputs from the links, the pure tick, outputs to the links ----------------------
    def run_tick(self, k: int, t: float, dt: float) -> None:
        try:
            self._tick(k, t, dt)
        except BusDown as e:
            # No frame reaches the drives, and none comes back: nothing this loop does moves the
            # wheels (the drives stop by their own watchdog). The fault is the bus's, latched and
            # named; the loop ends, and the process exits in fault for its supervisor to see.
            self._latch(f"{e.why}: the drives are out of reach", t, k)
            self.stop()

    def _tick(self, k: int, t: float, dt: float) -> None:
        if k == self.cfg.kill_at_tick:
            # Failure injection, as PX4's `failure` command: the bench's planned kill, at an exact
            # tick so that a lockstep run with it reproduces; the process dies as under kill -9.
            # First a moment for zenoh to put last tick's state on the wire (puts are sent from
            # its own threads): the fleet must have what the robot published before it died.
            time.sleep(KILL_FLUSH_S)
            print(json.dumps({"robot": self.cfg.robot.id, "kill": k, "wall_s": time.time()}), flush=True)
            os.kill(os.getpid(), signal.SIGKILL)
        ph = self.phases
        ph.start(time.perf_counter())
        wheels: tuple[int, int] | None = None
        if self.lockstep:
            # This tick's SYNC went out at the end of the last one, right after its RPDOs
            # (_actuate): robot_sim answers the k-th SYNC once the world is at tick k, and this
            # tick waits for that answer below.
            if not self._synced:
                self._sync()
            self._synced = False
        else:
            # Realtime: the answer to the SYNC sent at the last tick's start, as it stands, then
            # the next SYNC at once. robot_sim answers SYNCs at its own world tick, between two of
            # ours (hil.scenario.build.phase_of). Sent at the end of the tick after a wait for its
            # answer, a SYNC that once missed the world's tick (the first tick's, a stall's) made the
            # next tick wait for the world's next one, which put that tick's SYNC after it too:
            # robots stayed locked 2-5 ms a tick in that wait for the rest of a run (three runs in
            # four of 40-60 s, 24 December). From the tick's start, no wait can move the SYNC.
            wheels = self._feedback()  # it hands canopen what is queued: the SYNC needs no drain of its own
            ph.mark("can_feedback", time.perf_counter())
            if k + 1 < self.cfg.loop.ticks:
                self._send_sync()
                self._synced = True
        ph.mark("sync", time.perf_counter())
        if self.lockstep:
            self.link.now_s = t  # the plausibility check's clock: the fleet's control time
            self._await_lockstep_inputs(k, t)
        else:
            self.sensors.drain()
        ph.mark("sensors", time.perf_counter())
        fix, scan = self.sensors.pose, self.sensors.scan
        new_scan = scan is not None and scan.stamp_s > self._scan_used
        if new_scan:
            self._scan_used = scan.stamp_s  # type: ignore[union-attr]
        new_fix = fix is not None and fix.stamp_s > self._fix_used
        if new_fix:
            self._fix_used = fix.stamp_s  # type: ignore[union-attr]
        pose_fix = fix.pose if new_fix else None  # type: ignore[union-attr]
        heard = self._heard(k, t, pose_fix)
        ground = self._ground_commands()
        ph.mark("neighbours", time.perf_counter())
        if wheels is None:
            wheels = self._feedback()
            ph.mark("can_feedback", time.perf_counter())
        c0 = time.perf_counter()
        self._check_drives(t, k)
        inputs = TickInputs(
            k=k,
            t=t,
            dt=dt,
            wheel_counts_per_s=wheels,
            pose_fix=pose_fix,
            scan=scan.scan if new_scan else None,  # type: ignore[union-attr]
            heard=heard,
            ground=ground,
            fault=self.stats.fault or self.holds.holding,  # held: wheels at zero, no law (no wind-up)
        )
        ph.mark("inputs", time.perf_counter())
        out = self.tick.step(inputs)
        if out.fault is not None and self.stats.fault is None:
            self._latch(out.fault, t, k)  # ends the run in fault, like a drive's; the wheels are already at zero
        self.link.stats.stale_events += len(out.newly_stale)
        for age in out.neighbour_ages:
            self.stats.neighbour_age.record(age)
        for j in out.newly_stale:
            self.stats.went_missing(t, j)
        self.safety.note(t, dt, out.command is not None and out.command.guarded)
        ph.mark("law", time.perf_counter())
        self._actuate(out)
        if self.lockstep and k + 1 < self.cfg.loop.ticks:
            self._sync()  # the next tick's SYNC (see the top of run_tick)
            self._synced = True
        ph.mark("outputs", time.perf_counter())
        if self.gcs is not None:
            v, w = out.measured
            self.gcs.telemetry(t, out.pose, v, w, self.stats.fault, lambda: self.tick.formation_error(t))
        ph.mark("gcs", time.perf_counter())
        self.stats.tick_done(time.perf_counter() - c0)
        self._status(k)

    def _sync(self) -> None:
        """The frames queued so far (heartbeats, EMCYs, late ones) to canopen, then SYNC."""
        if self.pump is not None:
            self.pump.drain()
        self._send_sync()

    def _send_sync(self) -> None:
        """SYNC: from here both drives' TPDOs are this SYNC's answer."""
        for d in (self.left, self.right):
            d.expect_feedback()
        self.network.sync.transmit()

    def _feedback(self) -> tuple[int, int]:
        """The last SYNC's TPDOs from both drives: (left, right) velocity actual. Lockstep waits
        for them; realtime takes what has arrived (a drive's answer not in yet leaves its last
        values, and the tick is counted in ``tpdo_timeouts``)."""
        if self.lockstep:
            wait = self.cfg.loop.lockstep_timeout_s
        else:
            if self.pump is not None:
                self.pump.drain()  # the frames queued so far (heartbeats, EMCYs, the answers) to canopen
            if not self._synced:
                return self._wheels()  # the first tick: no SYNC was sent yet
            wait = 0.0
        if not (self.left.wait_feedback(wait) and self.right.wait_feedback(wait)):
            self.stats.tpdo_timeouts += 1
        return self._wheels()

    def _wheels(self) -> tuple[int, int]:
        return self.left.feedback.velocity_counts_per_s, self.right.feedback.velocity_counts_per_s

    def fleet_tick(self, k: int) -> bool:
        lp = self.cfg.loop
        return fleet_tick(k, lp.scan_every, lp.ticks)

    def _await_lockstep_inputs(self, k: int, t: float) -> None:
        """Tick k's pose fix (and scan), every live in-neighbour's state of tick k-1, and every
        live fleet member's too where tick k-1 was a fleet tick."""
        timeout = self.cfg.loop.lockstep_timeout_s
        lt = self.stats.lockstep_timeouts
        if not self.sensors.wait_pose(t, timeout):
            lt["pose"] += 1
        if k % self.cfg.loop.scan_every == 0 and not self.sensors.wait_scan(t, timeout):
            lt["scan"] += 1
        if k == 0:
            return
        sources = self.others if self.fleet_tick(k - 1) else self.in_neighbours
        if not self.link.wait_for([j for j in sources if j in self.link.alive], k - 1, timeout):
            lt["neighbours"] += 1

    def _heard(self, k: int, t: float, own: Pose | None) -> dict[int, RobotState]:
        """Lockstep: exactly the states of tick k-1 (deterministic); realtime: the latest. With
        the bench's simulated radio: what it has delivered by t (firmware.io.radio)."""
        if self.link.inbox is not None:
            return self.link.delivered(t, own if own is not None else self.tick.pose)
        return self.link.at_seq(k - 1) if self.lockstep else self.link.latest()

    def _ground_commands(self) -> GroundCommands:
        if self.gcs is None:
            return GroundCommands()
        gains = self.gcs.poll()
        route = self.gcs.take_route()  # a mission, a guided goal, a mode change
        return GroundCommands(gains, None if route is None else [(w.x, w.y) for w in route], self.gcs.held)

    def _actuate(self, out: TickOutputs) -> None:
        # Publish before commanding the wheels: in lockstep the world steps on the last RPDO, and
        # then every neighbour's state for this tick is already on its way.
        self.link.publish(out.state, to_fleet=self.fleet_tick(out.state.seq))
        n_l, n_r = out.wheel_targets
        self.left.command(n_l)
        self.right.command(n_r)

    def _check_drives(self, t: float, k: int) -> None:
        if self.stats.fault is not None:
            return
        # Lockstep: in the simulator's time (its drives beat on it), so a loaded machine stretching
        # the wall clock cannot fault a run; realtime: on the monotonic clock, less the time this
        # loop did not run (DriveMaster.silence_s), this tick's own stall included.
        blind = 0.0 if self.lockstep else self.stats.own_stall_s + self._stalled_in_tick()
        for name, d in (("left", self.left), ("right", self.right)):
            age = d.heartbeat_age_at(t) if self.lockstep else d.silence_s(blind)
            why = None
            if d.emcy_codes:
                why = f"{name} drive EMCY 0x{d.emcy_codes[-1]:04X}"
            elif age > HEARTBEAT_TIMEOUT_S:
                if not self.lockstep and self._can_backlog():
                    # Frames queued: no verdict on the silence until they are read, and no release
                    # either. Released on a TPDO come before the heartbeat (robot_sim back from a
                    # stall answers its SYNCs first), a hold began again a tick later (CI, 24 December).
                    continue
                # Realtime: held first (wheels at zero), a fault only if the drive does not come
                # back having kept control (firmware.runtime.drive_hold); lockstep's time is exact.
                if self.lockstep or not self.holds.silent(name, t, age, d.feedback.tpdo_count):
                    why = f"{name} drive silent: no heartbeat for {age:.2f} s"
            elif d.feedback.tpdo_count and not d.operation_enabled:
                why = f"{name} drive left operation enabled (statusword 0x{d.feedback.statusword:04X})"
            elif not d.nmt_operational:
                why = f"{name} drive not OPERATIONAL (NMT {d.nmt_state}): it restarted"
            else:
                self.holds.heard(name, t, d.feedback.tpdo_count)
            if why is not None:
                self._latch(why, t, k)
                break
        for news in self.holds.take_news():  # rare: a hold begun or ended, for the bench's progress line
            print(json.dumps({"robot": self.cfg.robot.id, "tick": k, "hold": news, "wall_s": time.time()}), flush=True)

    def _latch(self, why: str, t: float, k: int) -> None:
        """The fault latched, stamped when: lockstep, the tick's control time (reproducible);
        realtime, the wall clock now, the tick's start plus what it has run. A tick held inside
        (a 16-robot firmware once for 1.13 s) reads an EMCY that came after the tick started:
        stamped with its start, the fault came before its cause."""
        at = t if self.lockstep else t + self.phases.elapsed(time.perf_counter())
        self.stats.latch_fault(why, at, k)
        self._say_fault(k)

    def _stalled_in_tick(self) -> float:
        """How far this tick has run past one period, if a stall hit it (a frozen machine that
        stopped us mid-tick); the clock counts it into own_stall_s at the next tick's start."""
        over = self.phases.elapsed(time.perf_counter()) - self.cfg.loop.dt_s
        return over if over > clocks.STALL_S else 0.0

    def _can_backlog(self) -> bool:
        """Frames still queued on our side of the bus: after this process was itself stalled
        (a freeze, a starved core) they are heartbeats and EMCYs not yet processed, not
        heartbeats the drive failed to send — no silence verdict until they are read (as
        robot_sim's watchdog does for RPDOs)."""
        bus = getattr(self.network, "bus", None)
        if bus is None:
            return False
        try:
            return bool(select.select([bus], [], [], 0)[0])
        except (OSError, ValueError, TypeError, NotImplementedError):
            return False

    def _say_fault(self, k: int) -> None:
        """The moment a fault latches, a line for the bench (it prints it on the progress line and
        ends the run once every robot has ended); the periodic status repeats it."""
        st = self.stats
        line = {"robot": self.cfg.robot.id, "tick": k, "fault": st.fault, "fault_t_s": st.fault_t_s, "wall_s": time.time()}
        print(json.dumps(line), flush=True)

    def _status(self, k: int) -> None:
        now = time.monotonic()
        if now - self._last_status >= STATUS_PERIOD_S:
            self._last_status = now
            st = self.stats
            line = {"robot": self.cfg.robot.id, "tick": k, "overruns": st.overruns, "fault": st.fault, "fault_t_s": st.fault_t_s}
            print(json.dumps(line), flush=True)
        if self._next_checkpoint is None:
            self._next_checkpoint = now + first_checkpoint_after(self.cfg.robot.id)
        if now >= self._next_checkpoint:
            # on its own grid, so the fleet's stay spread; after a stall, not again at once
            self._next_checkpoint += CHECKPOINT_S
            if self._next_checkpoint <= now:
                self._next_checkpoint = now + CHECKPOINT_S
            self._checkpoint()

    def _open_writer(self) -> None:
        """The statistics writer and its thread, made in start-up, before run_firmware makes every
        thread real-time: so it has the loop's priority (firmware.runtime.stats_file), and the
        first tick does not pay for a thread's start (at 16 robots on two cores, first ticks
        that started it and wrote the first checkpoint ran 0.09-0.27 s, 5-24 ms of it in their
        measured phases)."""
        if self.cfg.stats is None or self._writer is not None:
            return
        self._writer = StatsWriter(Path(self.cfg.stats))
        if self.gcs is not None:
            self.gcs.tlog_to(self._writer.append)

    def _checkpoint(self) -> None:
        """What a SIGKILL must not take: the statistics so far, replaced whole, never half
        written (and the tlog's records of the last second, whole: firmware.gcs.link). Runs after the tick's outputs, in
        the period's slack; what it costs is itself a perf counter, and it is the same after a
        minute and after a day (every figure is of fixed size: firmware.runtime.stats)."""
        if self.cfg.stats is None:
            return
        c0, cpu0 = time.perf_counter(), time.thread_time()
        self.stats.roll_window(time.time())
        self._open_writer()  # a firmware ticked without start() (tests with fake links)
        assert self._writer is not None
        if self.gcs is not None:
            self.gcs.flush_tlog()
        self._writer.submit(self._stats_json())
        self.stats.checkpointed(time.perf_counter() - c0, time.thread_time() - cpu0)

    def _stats_json(self) -> str:
        """The stats file's text. The stall records (most of its bytes) change only when a stall
        happens: their JSON is kept and spliced in, not encoded again every second."""
        doc = self._stats_doc()
        loop = doc["loop"]
        assert isinstance(loop, dict)
        stalls = loop.pop("stalls")
        if self._stalls_json[0] != self.stats.stalls_total:
            self._stalls_json = (self.stats.stalls_total, json.dumps(stalls, separators=(",", ":")))
        text = json.dumps(doc, separators=(",", ":"))
        # "loop" is the first key: its object ends at the first "},\"zenoh\"" (the doc's order)
        head, sep, tail = text.partition('},"zenoh":')
        return f'{head},"stalls":{self._stalls_json[1]}{sep}{tail}' if sep else text

    def _stats_doc(self, final: bool = False) -> dict[str, object]:
        """``final``: after the loop, the drives' last answers given their time (close)."""
        loop = self.stats.summary()
        loop["phases"] = self.phases.summary()
        loop["can_frames_read"] = 0 if self.pump is None else self.pump.frames
        loop["can_tx_dropped"] = getattr(self.network, "tx_dropped", 0)  # a full queue's frames (firmware.io.can_guard)
        loop["can_rx_foreign"] = getattr(self.pump, "foreign", 0)  # COB-IDs no master here listens to
        loop["can_rx_malformed"] = self.left.feedback.malformed + self.right.feedback.malformed  # TPDOs too short for their map
        # of tpdo_timeouts' missing answers, those that never came (the rest came late, to a later tick)
        loop["tpdo_lost"] = {name: d.feedback.answers_lost(final) for name, d in (("left", self.left), ("right", self.right))}
        # tlog bytes the writer thread dropped rather than make the loop wait on the disk
        loop["tlog_dropped_bytes"] = 0 if self._writer is None else self._writer.dropped_bytes
        loop["stats_write_lag_max_ms"] = 0.0 if self._writer is None else round(self._writer.lag_max_s * 1e3, 3)
        loop["drive_holds"] = self.holds.summary()
        st: dict[str, object] = {"loop": loop, "zenoh": asdict(self.link.stats)}
        if self.cfg.robot.safety is not None:
            st["safety"] = self.safety.summary(self.cfg.loop.dt_s)
        if self.link.inbox is not None:
            st["network"] = self.link.inbox.stats.summary()
        if self.gcs is not None:
            st["gcs"] = asdict(self.gcs.stats)
        return st

    # -- loop ------------------------------------------------------------------------------------
    def run(self) -> None:
        lp = self.cfg.loop
        if self.lockstep:
            clocks.run_lockstep(self.run_tick, lp.ticks, lp.dt_s, self._stop.is_set)
            # Stay on the fleet until every live neighbour has finished its last tick too: a
            # neighbour still computing it needs our state of the tick before, and seeing our
            # liveliness go first (a router in between can order them so) would change its result.
            if not self._stop.is_set():
                self.link.wait_for([j for j in self.others if j in self.link.alive], lp.ticks - 1, lp.lockstep_timeout_s)
        else:
            clocks.run_realtime(self.run_tick, lp.ticks, lp.dt_s, self._stop.is_set, self.stats, self.phases.ms, lp.phase_s)

    def stop(self) -> None:
        self._stop.set()

    def close(self) -> None:
        for d in (self.left, self.right):
            d.stop()  # wheels to zero first: statistics can wait
        if self.cfg.stats is not None:
            final = json.dumps(self._stats_doc(final=self._settle_answers()), indent=1)
            if self._writer is not None:
                self._writer.close(final)
            else:
                write_atomic(Path(self.cfg.stats), final)
        self.links.close()

    def _settle_answers(self) -> bool:
        """After the loop: the last SYNC's answers given their time to come, so that the final
        ``tpdo_lost`` is exact. False where the loop never read its bus or the bus is gone (the
        count then leaves the last SYNC out): the final statistics are written either way."""
        if self.pump is None:
            return False
        try:
            for d in (self.left, self.right):
                d.wait_feedback(2 * self.cfg.loop.dt_s)
        except (OSError, can.CanError):
            return False
        return True


def run_firmware(cfg: FirmwareConfig) -> int:
    fw = Firmware(cfg)
    signal.signal(signal.SIGTERM, lambda *_: fw.stop())
    signal.signal(signal.SIGINT, lambda *_: fw.stop())
    try:
        fw.start()
        # Everything allocated so far (modules, numpy, zenoh, canopen) lives for the whole run:
        # freeze it out of the collector, so a full collection in the loop has little to scan
        # and cannot stall a tick for milliseconds. Before the priority below: this collection
        # takes about 30 ms, and at FIFO priority it held the CPU from the firmwares already
        # ticking at the same priority (their first ticks started 8-35 ms late).
        gc.collect()
        gc.freeze()
        # Real-time from the first tick, not before (lockstep too: there wake-up latency sets the
        # speed). Start-up (imports, TLS handshakes, SDO configuration) is no deadline's work: at
        # FIFO priority, 16 firmwares starting at once on two cores starved robot_sim (then below
        # them) until the drives' SDO answers timed out.
        if set_all_threads_realtime(cfg.loop.rt_priority):
            lock_memory()  # a real-time loop must not wait on the disk for a reclaimed code page
        print(json.dumps({"robot": cfg.robot.id, "ready": True}), flush=True)
        fw.run()
    except BaseException:
        # What ended the run is the error to report. Closing after it may fail too (a zenoh
        # session whose peers never came times out closing), and must not take its place.
        try:
            fw.close()
        except Exception as e:  # noqa: BLE001 - any failure to close is secondary here
            print(f"firmware: closing after the error below failed too: {type(e).__name__}: {e}", file=sys.stderr)
        raise
    fw.close()
    return 0 if fw.stats.fault is None else EXIT_FAULT
