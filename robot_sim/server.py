"""The robot_sim process: one world, two emulated CiA 402 wheel drives per robot on that robot's
CAN bus, and a MAVLink HIL link per robot for its range sensor and pose fix.

Clock modes:
- realtime: the world steps on the wall clock at dt, in one thread that also serves the buses:
  at each world tick it reads everything queued on them since the last (each firmware's SYNC,
  sent at the start of its tick, answered with the drives' TPDOs, and the RPDOs after it; NMT,
  SDO), sends the heartbeats that are due
  on the wall clock, and lets each drive judge its RPDO watchdog by the frames' arrival times — a
  gap robot_sim caused by not reading (a stall of its own) faults nothing. Before "go" and after
  the world's end, a reader thread (robot_sim.bus_reader) serves the buses instead.
- lockstep: the simulator owns time. Tick k's sensor data and TPDOs (answers to the k-th SYNC)
  carry the state at k*dt; the world advances to k+1 only once every live drive has received its
  k-th RPDO. A drive whose RPDO does not come within ``lockstep_timeout_s`` of wall time faults
  (EMCY) and its robot is no longer waited for. The drives' heartbeats are produced on the
  simulator's clock too (every heartbeat period of sim time, before that tick's TPDOs), so the
  master's heartbeat supervision counts the time the simulator owns, not the wall's.

Ground truth and the scans go to journals as the run goes and to truth.npz at the end
(robot_sim.journal); nothing of the run's length is held in memory. How late robot_sim's own loop
ran is kept in ``robot_sim.json`` (robot_sim.loop_health).
"""

from __future__ import annotations

import gc
import json
import math
import os
import random
import select
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import can

from robot_sim.bus_network import BusNetwork
from robot_sim.bus_reader import BusReader
from robot_sim.cpu_probe import end_probes, start_probes
from robot_sim.disk import DiskThread
from robot_sim.drive import EMCY_RPDO_TIMEOUT, EmulatedDrive
from robot_sim.hil_link import SECTORS, HilSender
from robot_sim.journal import Journal
from robot_sim.loop_health import LOCKSTEP_PHASES, LoopHealth, PhaseTimes
from robot_sim.memory_lock import leave_real_time, lock_memory_if_realtime
from robot_sim.watchdog_judge import WatchdogJudge
from robot_sim.world import World

END_HOLD_S = 30.0  # realtime: how long the drives stay up after the world's end, waiting for the bench
DRAIN_MAX = 4096  # frames of one bus handed to its drives per world step at most (a flood waits in the socket)
LOCKSTEP_POLL_S = 0.05  # lockstep: the longest wait on the buses before the time-outs and stop are looked at


@dataclass(frozen=True)
class RobotWiring:
    robot_id: int
    can_interface: str
    can_channel: str
    hil_host: str
    hil_port: int
    left_node: int  # the drives' CANopen node ids, as the firmware's config has them
    right_node: int


@dataclass(frozen=True)
class SimOptions:
    clock: str  # "realtime" | "lockstep"
    dt_s: float
    ticks: int
    range_sectors: int = SECTORS
    range_max_m: float = 10.0
    scan_every: int = 10  # ticks between range scans
    pose_noise_m: float = 0.0
    heading_noise_rad: float = 0.0
    seed: int = 0
    lockstep_timeout_s: float = 10.0
    progress_every: int = 50  # ticks between progress lines on stdout
    wait_for_go: bool = False  # realtime: start the clock on a line on stdin
    # Planned faults robot_sim itself plays: (robot, from tick, until tick, kind, node id, value)
    # with kind "drive_fault" (the node faults at the tick; value: the EMCY code), "sensor_dropout"
    # (no fix, no scan) or "can_loss" (value: the fraction of the bus's frames lost, realtime).
    faults: tuple[tuple[int, int, int, str, int, float], ...] = ()


@dataclass
class _Bus:
    network: BusNetwork
    drives: tuple[EmulatedDrive, EmulatedDrive]
    syncs: int = 0
    answered: int = 0
    answered_at: float = 0.0  # monotonic time the last TPDOs went out
    dead: bool = False
    read_mono: float | None = None  # realtime: when the world loop last emptied this bus's socket

    @property
    def can_bus(self) -> can.BusABC:
        """The network's bus: given at construction (canopen types Network.bus as optional)."""
        assert self.network.bus is not None
        return self.network.bus


class SimServer:
    def __init__(self, world: World, wiring: list[RobotWiring], opt: SimOptions, journal: Path | None = None) -> None:
        self.world = world
        self.opt = opt
        self._cv = threading.Condition()
        self.tick = 0
        self.buses: dict[int, _Bus] = {}
        self.hil: dict[int, HilSender] = {}
        self.faults: dict[int, str] = {}
        # Every file write of the run goes through this thread, never the world loop (robot_sim.disk).
        self.disk = DiskThread() if journal is not None else None
        self.journal = None
        if journal is not None and self.disk is not None:
            self.journal = Journal(journal, sorted(world.robots), opt.range_sectors, self.disk)
        self.health = LoopHealth(None if journal is None else journal.with_name("robot_sim.json"), self.disk)
        self.watchdogs = WatchdogJudge(self.health, EMCY_RPDO_TIMEOUT)
        self._mono_to_wall = time.time() - time.monotonic()
        self._stop = threading.Event()
        self._rng = random.Random(opt.seed)  # lossy-bus draws
        self.wall_s = 0.0
        # Lockstep: when every firmware had its first tick answered. The world waits at tick 0
        # for the slowest firmware's start-up (seconds; tens at 32 robots), which is not its loop.
        self._first_tick_at: float | None = None
        for w in wiring:
            # Each network on its bus without canopen's notifier thread: one reader serves them all.
            net = BusNetwork(can.Bus(interface=w.can_interface, channel=w.can_channel))
            r = world.robots[w.robot_id]
            lockstep = opt.clock == "lockstep"
            left = EmulatedDrive(net, w.left_node, r.left, sim_clock=lockstep)
            right = EmulatedDrive(net, w.right_node, r.right, sim_clock=lockstep)
            bus = _Bus(net, (left, right))
            if opt.clock == "lockstep":
                left.on_sync = lambda _d, rid=w.robot_id: self._on_sync(rid)
                right.on_sync = lambda _d: None  # one SYNC per bus: the left drive counts it
            self.buses[w.robot_id] = bus
            if any(f[0] == w.robot_id and f[3] == "can_loss" for f in opt.faults):
                for d in bus.drives:
                    d.lose = lambda rid=w.robot_id: self._can_lost(rid)
            self.hil[w.robot_id] = HilSender(
                w.robot_id, w.hil_host, w.hil_port, opt.pose_noise_m, opt.heading_noise_rad, opt.seed
            )
        beats = self._beat_realtime if opt.clock == "realtime" else None  # lockstep: on the sim clock (_answer)
        self.reader = BusReader([b.network for b in self.buses.values()], beats, self._reader_late if beats else None)
        self.reader.start()

    # -- lockstep hooks (the CAN reader thread, robot_sim.bus_reader) ------------------------
    def _on_sync(self, rid: int) -> None:
        with self._cv:
            bus = self.buses[rid]
            bus.syncs += 1
            self._answer(rid, bus)

    def _can_lost(self, rid: int) -> bool:
        """Whether this frame on robot rid's bus is lost (a planned can_loss window)."""
        for robot, start, end, kind, _, ratio in self.opt.faults:
            if robot == rid and kind == "can_loss" and start <= self.tick < end:
                return self._rng.random() < ratio
        return False

    def _inject(self, rid: int, k: int) -> None:
        """Planned drive faults of tick k, before its TPDOs: the EMCY precedes them on the bus."""
        for robot, start, _, kind, node, code in self.opt.faults:
            if robot == rid and start == k and kind == "drive_fault":
                next(d for d in self.buses[rid].drives if d.node_id == node).fault(int(code))
                self.faults.setdefault(rid, f"planned drive fault on node {node} at t = {k * self.opt.dt_s:.2f} s")

    def _buses_gone(self) -> None:
        """Robots whose bus went away (robot_sim.bus_network): their drives faulted, the bus
        named, and the world waits for them no more (lock held)."""
        for rid, bus in self.buses.items():
            if bus.network.gone is not None and not bus.dead:
                bus.dead = True
                self.faults.setdefault(rid, f"{bus.network.gone} at t = {self.tick * self.opt.dt_s:.2f} s")
                for d in bus.drives:
                    d.fault(EMCY_RPDO_TIMEOUT)  # its EMCY is lost with the bus: the drive stops all the same
                self._cv.notify_all()

    def robot_gone(self, rid: int) -> None:
        """The bench saw this robot's firmware exit: its drives get what a silent master earns
        (RPDO time-out, EMCY) now, and the world no longer waits for it (lockstep)."""
        with self._cv:
            bus = self.buses.get(rid)
            if bus is None or bus.dead:
                return
            bus.dead = True
            self.faults.setdefault(rid, f"firmware gone at t = {self.tick * self.opt.dt_s:.2f} s")
            for d in bus.drives:
                d.fault(EMCY_RPDO_TIMEOUT)
            self._cv.notify_all()

    def _read_commands(self) -> None:
        """Lines from the bench on stdin: 'dead <robot id>'."""
        for line in sys.stdin:
            words = line.split()
            if len(words) == 2 and words[0] == "dead" and words[1].isdigit():
                self.robot_gone(int(words[1]))

    def _answer(self, rid: int, bus: _Bus) -> None:
        """Answer SYNC number `answered` if the world is at that tick (lock held): that robot's
        sensor data for the tick first, then the TPDOs. Sent only once the firmware asked (its
        SYNC), so nothing is lost to a firmware that is still starting."""
        while bus.answered < bus.syncs and bus.answered == self.tick:
            self._inject(rid, self.tick)
            self._send_sensors(rid, self.tick)
            for d in bus.drives:
                d.send_heartbeat_if_due(self.tick, self.opt.dt_s)  # on the simulator's clock (robot_sim.drive)
                d.send_tpdos()
            bus.answered += 1
            bus.answered_at = time.monotonic()
            if self._first_tick_at is None and all(b.answered or b.dead for b in self.buses.values()):
                self._first_tick_at = bus.answered_at

    # -- sensors -----------------------------------------------------------------------------
    def _send_sensors(self, rid: int, k: int) -> None:
        t = k * self.opt.dt_s
        link, r = self.hil[rid], self.world.robots[rid]
        if any(
            robot == rid and start <= k < end and kind == "sensor_dropout" for robot, start, end, kind, _, _ in self.opt.faults
        ):
            if k % self.opt.scan_every == 0:
                link.send_scan_lost(t, self.opt.range_max_m)
            link.send_pose_lost(t)
            return
        if k % self.opt.scan_every == 0:
            ranges = self.world.range_scan(rid, self.opt.range_sectors, self.opt.range_max_m)
            link.send_scan(t, ranges, self.opt.range_max_m)
            if self.journal is not None:
                self.journal.scan(t, rid, ranges)
        link.send_pose(t, r.x, r.y, r.heading, r.v, r.omega)

    def _progress(self, k: int) -> None:
        if k % self.opt.progress_every and k != self.opt.ticks:
            return
        poses = {str(rid): [round(c, 4) for c in r.pose_tuple()] for rid, r in self.world.robots.items()}
        line = {
            "tick": k,
            "t": round(k * self.opt.dt_s, 6),
            "poses": poses,
            "collisions": self.world.collisions,
            "faults": self.faults,
        }
        if self.opt.clock == "realtime":
            # Its own clock at the tick, at SCHED_FIFO: the bench maps its wall-clock acts (a link
            # cut, a kill) to sim time by it, whatever the latency of its own reading of this line.
            line["wall_s"] = time.time()
        print(json.dumps(line), flush=True)

    # -- loops -------------------------------------------------------------------------------
    def run(self) -> None:
        if self.opt.clock == "lockstep":
            started = time.monotonic()
            self._run_lockstep()
            t0 = started if self._first_tick_at is None else self._first_tick_at
        else:
            t0 = self._run_realtime()
        self.wall_s = time.monotonic() - t0  # the world's loop only: start-up (and the wait for "go") not counted

    def _run_lockstep(self) -> None:
        """The world at the firmwares' pace (module doc), this thread serving the buses itself:
        a reader thread handing each frame over cost a wake-up and an interpreter-lock hand-over
        per frame, ten a tick at four robots."""
        threading.Thread(target=self._read_commands, daemon=True).start()
        self.reader.stop()
        by_fd = {b.can_bus.fileno(): b for b in self.buses.values()}
        ph = self.health.phases = PhaseTimes(names=LOCKSTEP_PHASES)
        clock = time.monotonic
        for k in range(self.opt.ticks + 1):
            ph.begin(k, clock())
            self._sample()
            ph.mark(1, clock())
            self._progress(k)
            ph.mark(2, clock())
            if k == self.opt.ticks or self._stop.is_set():
                break
            with self._cv:
                self.tick = k
                for rid, bus in self.buses.items():
                    self._answer(rid, bus)
            ph.mark(3, clock())
            self._serve_until_rpdos(k + 1, by_fd)
            ph.mark(4, clock())
            for bus in self.buses.values():
                for d in bus.drives:
                    d.apply_to_motor(None if bus.dead else k + 1)
            ph.mark(5, clock())
            self.world.step(self.opt.dt_s)
            ph.mark(6, clock())
            if k:  # tick 0's serve_buses waited out the firmwares' start-up: not the loop (nor in wall_s)
                ph.end()

    def _serve_until_rpdos(self, count: int, by_fd: dict[int, _Bus]) -> None:
        """Serve the buses (SYNCs answered as they come, SDO for a firmware still starting) until
        every live drive has had `count` RPDOs; fault the late ones.

        A robot is late when its RPDOs have not come `lockstep_timeout_s` after its TPDOs for the
        tick went out. One that has not sent this tick's SYNC yet is not late: its firmware may
        still be starting (that takes long in a VM), and the bench bounds start-up itself.
        """

        def pending(bus: _Bus) -> bool:
            return not bus.dead and any(d.rpdo_count < count for d in bus.drives)

        fds = list(by_fd)
        while True:
            with self._cv:
                self._buses_gone()
                if not any(pending(b) for b in self.buses.values()) or self._stop.is_set():
                    return
                now = time.monotonic()
                for rid, bus in self.buses.items():
                    if pending(bus) and bus.answered >= count and now - bus.answered_at > self.opt.lockstep_timeout_s:
                        bus.dead = True
                        self.faults[rid] = f"no RPDO for tick {count - 1} within {self.opt.lockstep_timeout_s} s"
                        for d in bus.drives:
                            d.fault(EMCY_RPDO_TIMEOUT)
            # a bounded wait: a "dead" from the bench (another thread) must not wait for a frame
            for fd in select.select(fds, [], [], LOCKSTEP_POLL_S)[0]:
                bus = by_fd[fd]
                BusReader.read_all(bus.can_bus, bus.network)

    def _sample(self) -> None:
        if self.journal is not None:
            self.journal.append(self.world)

    def _run_realtime(self) -> float:
        """The world on the wall clock (module doc); returns when its clock started."""
        dt = self.opt.dt_s
        # The bench says "go" once every firmware is up, so that sim time 0 is everyone's tick 0.
        if self.opt.wait_for_go:
            sys.stdin.readline()
        self.reader.stop()  # from here this thread serves the buses itself
        # The world ticks on the machine's grid of dt (phase 0 of the monotonic clock), the bench
        # gives each firmware its own phase after it (hil.scenario.build.phase_of): no two of them wake at once.
        now = time.monotonic()
        start = (math.floor(now / dt) + 1) * dt
        wall0 = time.time() + (start - now)
        self._mono_to_wall = wall0 - start  # fixed for the run: a step of the wall clock moves no deadline
        # the tick's start and each phase's end (loop_health.PHASES): a stall's record, the phases' times
        ph = self.health.phases
        stamps = ph.stamps
        clock = time.monotonic
        try:
            for k in range(self.opt.ticks + 1):
                deadline = start + k * dt
                if (left := deadline - clock()) > 0:
                    time.sleep(left)
                now = clock()
                # not run since the later of its deadline and the tick before's end (stamps[-1])
                unrun = now - max(deadline, stamps[-1]) if stamps[0] else now - deadline
                self.health.tick(k, now - deadline, wall0 + (deadline - start), stamps, unrun, self._mono_to_wall)
                ph.begin(k, now)
                read_at = self._serve_buses(now)
                ph.mark(1, clock())
                self._sample()
                ph.mark(2, clock())
                self._progress(k)
                ph.mark(3, clock())
                if k == self.opt.ticks or self._stop.is_set():
                    break
                self.tick = k
                for rid in self.hil:
                    self._inject(rid, k)
                    self._send_sensors(rid, k)
                ph.mark(4, clock())
                self._judge_watchdogs(k, read_at)
                if any(b.network.gone is not None and not b.dead for b in self.buses.values()):
                    with self._cv:
                        self._buses_gone()
                ph.mark(5, clock())
                for bus in self.buses.values():
                    for d in bus.drives:
                        d.apply_to_motor()
                ph.mark(6, clock())
                self.world.step(dt)
                ph.mark(7, clock())
                ph.end()
        finally:
            self.reader = BusReader([b.network for b in self.buses.values()], on_idle=self._beat_realtime)
            self.reader.start()  # the hold after the end: the drives stay up (hold_until_released)
        return start

    def _serve_buses(self, now: float) -> float:
        """Everything queued on the robots' buses since the last world tick, in each bus's order:
        SYNCs (a firmware sends its own at the start of its tick), each answered here with both
        drives' TPDOs, and the RPDOs after them (NMT, SDO too); then the heartbeats that are due.
        Returns the wall-clock time by which every frame counted had arrived (what the watchdogs
        are judged at), on the monotonic clock.

        A SYNC is answered at the world's next tick, not the instant it arrives: the TPDOs carry
        the same values either way (motor and encoder change only when the world steps, after
        this), the firmware reads them at its own next tick, which the phases put after this one
        (hil.scenario.build.phase_of), and robot_sim wakes once a tick instead of once per robot more.
        """
        wall = time.time()
        for bus in self.buses.values():
            # a frame read now came after the last read that emptied the socket (drive.py's doc)
            max_age = 1.0 if bus.read_mono is None else now - bus.read_mono + 0.001
            for d in bus.drives:
                d.read_clock = (wall, now, max_age)
            n = BusReader.read_all(bus.can_bus, bus.network, DRAIN_MAX)
            bus.read_mono = now if n < DRAIN_MAX else None
            for d in bus.drives:
                d.read_clock = None
            self.health.frames_read += n
        self._beat_realtime(now)
        return now

    def _reader_late(self, due: float, late_s: float) -> None:
        self.health.reader_late(due + self._mono_to_wall, late_s)

    def _beat_realtime(self, now: float | None = None) -> float:
        """Realtime heartbeats on the wall clock; returns when the next one is due."""
        t = time.monotonic() if now is None else now
        return min((d.send_heartbeat_at(t) for b in self.buses.values() for d in b.drives), default=float("inf"))

    def _judge_watchdogs(self, k: int, now: float) -> None:
        """Each drive's RPDO watchdog at monotonic time ``now``, by the arrival times of what was read
        by then (every RPDO that came is counted, however late robot_sim read it): an expiry the
        machine did not make faults the drive (robot_sim.watchdog_judge)."""
        drives = ((rid, d) for rid, bus in self.buses.items() for d in bus.drives)
        for rid, why in self.watchdogs.judge(k * self.opt.dt_s, now, self._mono_to_wall, drives).items():
            self.faults.setdefault(rid, why)

    def stop(self) -> None:
        self._stop.set()
        with self._cv:
            self._cv.notify_all()

    def hold_until_released(self, limit_s: float = END_HOLD_S) -> None:
        """Realtime, after the world's last tick: the hardware stays powered (heartbeats, SYNC
        answers) until the bench has stopped the firmwares and says "end" on stdin (or stops us,
        or limit_s passes). Powering the drives off first would make every firmware see its drives
        fall silent in the moment before it is told to stop."""
        print(json.dumps({"done": True}), flush=True)
        deadline = time.monotonic() + limit_s
        while not self._stop.is_set() and time.monotonic() < deadline:
            if select.select([sys.stdin], [], [], 0.1)[0]:
                line = sys.stdin.readline()
                if not line or line.strip() == "end":
                    return

    def close(self, truth_path: Path | None) -> None:
        # The world has ended, but realtime firmwares tick on until the bench stops them (after
        # "done", below). What this thread writes now is no deadline's work (truth.npz: 17 ms for
        # a 130 s square, 0.3 s for an hour), and at its FIFO priority, above theirs, it would
        # hold a CPU from them that long. The bus reader thread, which answers their SYNCs and
        # sends the heartbeats until "end", was made at this priority and keeps it.
        leave_real_time()
        if self.journal is not None:
            self.journal.close()
            if truth_path is not None:
                self.journal.write_npz(truth_path, self.faults, self.wall_s)
        self.health.write(now=True)
        if self.disk is not None:
            self.disk.close()
        if self.opt.clock == "realtime" and self.opt.wait_for_go:
            self.hold_until_released()
        for bus in self.buses.values():
            for d in bus.drives:
                d.close()
        self.reader.stop()
        for bus in self.buses.values():
            bus.network.disconnect()
        for link in self.hil.values():
            link.close()


def serve(world: World, wiring: list[RobotWiring], opt: SimOptions, truth_path: Path) -> int:
    import signal

    # Its real-time priority, if any, is set from outside by the bench that starts it (chrt-like).
    server = SimServer(world, wiring, opt, journal=truth_path.with_suffix(".journal"))
    probes: list[subprocess.Popen[str]] = []
    held = None
    if opt.clock == "realtime" and os.sched_getscheduler(0) in (os.SCHED_FIFO, os.SCHED_RR):
        # Which CPU the host held, and when, for the watchdog's verdict (robot_sim.cpu_probe).
        # Only at a real-time policy: a probe's lateness says the CPU was held only above the fleet.
        probes, held = start_probes(truth_path.parent)
        server.watchdogs.held = server.health.cpus_held = held
    gc.collect()
    gc.freeze()  # as in the firmware: keep full collections short during the run
    lock_memory_if_realtime()
    signal.signal(signal.SIGTERM, lambda *_: server.stop())
    signal.signal(signal.SIGINT, lambda *_: server.stop())
    print(json.dumps({"ready": True, "cpu_probes": [p.pid for p in probes]}), flush=True)
    try:
        server.run()
    finally:
        end_probes(probes)
        server.close(truth_path)  # robot_sim.json's last write reads the rings: before they close
        if held is not None:
            held.close()
    return 0
