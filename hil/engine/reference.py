"""The reference engine: the firmware's own tick (firmware.control.tick) on robot_sim's physics
in one process, no buses. Semantics match the HIL fleet in lockstep: on tick k each robot reads
its sensors (ground truth here), uses its in-neighbours' states of tick k-1 and every other
robot's newest fleet-rate state (firmware.wire.neighbour_state.fleet_tick),
commands its wheels in counts/s, publishes."""

from __future__ import annotations

import math
from collections.abc import Callable

from firmware.control.safety import SafetyActivity
from firmware.control.tick import RobotTick, TickInputs
from firmware.io.radio import Inbox
from firmware.laws.geometry import Pose
from firmware.laws.obstacles import RangeScan
from firmware.wire.neighbour_state import RobotState, fleet_tick
from hil.engine.recording import Recording
from hil.scenario.build import robot_config, scan_every, world
from hil.scenario.schema import DRIVE_FAULT_EMCY, REALTIME_ONLY_FAULTS, Scenario
from robot_sim.world import World

ProgressFn = Callable[[int, int], None]
BatchFn = Callable[[Recording, int], None]  # (the recording so far, samples in it): a recorder's feed
BATCH_TICKS = 50


def run(sc: Scenario, progress: ProgressFn | None = None, on_batch: BatchFn | None = None) -> Recording:
    e = _Engine(sc)
    for k in range(sc.ticks + 1):
        t = k * sc.dt_s
        _sample(e.rec, e.w, t, e.avoiding)
        if on_batch is not None and (k % BATCH_TICKS == 0 or k == sc.ticks):
            on_batch(e.rec, k + 1)
        if k == sc.ticks:
            break
        outgoing: dict[int, RobotState] = {}
        for rid, tick in e.ticks.items():
            state = e.robot_step(rid, tick, k, t)
            if state is not None:
                outgoing[rid] = state
        e.broadcast(k, outgoing)
        e.w.step(sc.dt_s)
        if progress is not None and (k % 100 == 0 or k == sc.ticks - 1):
            progress(k + 1, sc.ticks)
    return e.finish()


class _Engine:
    """The world, every robot's tick and what they hear, stepped by ``run``."""

    def __init__(self, sc: Scenario) -> None:
        self.sc = sc
        self.w = w = world(sc)
        self.ticks = {r.id: RobotTick(robot_config(sc, r), Pose(*w.robots[r.id].pose_tuple())) for r in sc.robots}
        self.rec = Recording([r.id for r in sc.robots], sc.dt_s)
        self.published: dict[int, RobotState] = {}  # tick k-1's states
        self.fleet_rate: dict[int, RobotState] = {}  # each robot's newest fleet-rate state
        self.every = scan_every(sc)
        self.sources = {r.id: set(sc.in_neighbours(r.id)) for r in sc.robots}
        self.inc = 2.0 * math.pi / sc.sensors.range_sectors
        self.avoiding = {rid: False for rid in self.ticks}
        self.guarded = {rid: SafetyActivity() for rid in self.ticks}
        # The simulated radio (firmware.io.radio), as the HIL firmwares run it: off on an ideal network.
        self.inboxes = None if sc.network.ideal else {rid: Inbox(sc.network, rid) for rid in self.ticks}
        self.faults = _Faults(sc)

    def robot_step(self, rid: int, tick: RobotTick, k: int, t: float) -> RobotState | None:
        """Robot rid's tick k: its sensors, what it heard, its law, its wheels; the state it publishes."""
        sc, rec, faults = self.sc, self.rec, self.faults
        sim = self.w.robots[rid]
        if faults.dead(rid, k):  # killed: publishes nothing, its drives stop (as robot_sim's do)
            sim.left.target_counts_per_s = sim.right.target_counts_per_s = 0
            return None
        dropout = faults.dropout(rid, t)
        scan = None
        if k % self.every == 0 and not dropout:
            ranges = self.w.range_scan(rid, sc.sensors.range_sectors, sc.sensors.range_max_m)
            scan = RangeScan(list(ranges), 0.0, self.inc, sc.sensors.range_max_m)
            rec.scans.append((t, rid, ranges))
        own = None if dropout else Pose(*sim.pose_tuple())  # pose fix: ground truth every tick here
        if self.inboxes is None:
            src = self.sources[rid]
            heard = {j: s for j, s in self.fleet_rate.items() if j not in src and j != rid}
            heard |= {j: s for j, s in self.published.items() if j in src}
        else:
            heard = self.inboxes[rid].deliver(t, own if own is not None else tick.pose)
        wheels = (sim.left.velocity_counts_per_s, sim.right.velocity_counts_per_s)
        out = tick.step(TickInputs(k, t, sc.dt_s, wheels, own, scan, heard, fault=faults.drive_fault(rid, k)))
        self.avoiding[rid] = out.command is not None and out.command.avoiding
        if out.fault is not None and rid not in rec.deaths:
            rec.deaths[rid] = {"fate": "ended in fault (unplanned)", "t_s": t, "why": out.fault}
        self.guarded[rid].note(t, sc.dt_s, out.command is not None and out.command.guarded)
        rec.neighbour_age_s.setdefault(rid, []).extend(out.neighbour_ages)
        rec.missing.setdefault(rid, []).extend({"t_s": t, "robot": j} for j in out.newly_stale)
        sim.left.target_counts_per_s, sim.right.target_counts_per_s = out.wheel_targets
        for side in faults.faulted_drives(rid, k):  # a drive in FAULT holds its wheel at zero
            getattr(sim, side).target_counts_per_s = 0
        return out.state

    def broadcast(self, k: int, outgoing: dict[int, RobotState]) -> None:
        """Tick k's states: to every robot next tick, the fleet-rate ones to all, through the radio."""
        self.published = outgoing
        to_fleet = fleet_tick(k, self.every, self.sc.ticks)
        if to_fleet:
            self.fleet_rate |= outgoing
        if self.inboxes is not None:
            for s in outgoing.values():  # on the air now; usable from the next tick at the earliest
                for rid, box in self.inboxes.items():
                    if rid != s.robot_id and (to_fleet or s.robot_id in self.sources[rid]):
                        box.offer(s, s.stamp_s + self.sc.dt_s)

    def finish(self) -> Recording:
        sc, rec, faults = self.sc, self.rec, self.faults
        rec.collisions = self.w.collisions
        if sc.safety is not None:
            rec.safety = {rid: g.summary(sc.dt_s) for rid, g in self.guarded.items()}
        rec.not_played = [f"{f.kind} of robot {f.robot} at {f.at_s:g} s" for f in sc.faults if f.kind in REALTIME_ONLY_FAULTS]
        unplanned = rec.deaths  # robots whose own tick faulted (a non-finite state)
        rec.deaths = {f.robot: {"fate": "ended in fault (planned)", "t_s": f.at_s} for f in faults.drives}
        rec.deaths |= {rid: {"fate": "killed (planned)", "t_s": k * sc.dt_s} for rid, k in faults.kill.items()}
        rec.deaths |= {rid: d for rid, d in unplanned.items() if rid not in rec.deaths}
        if self.inboxes is not None:
            rec.network = {rid: box.stats.summary() for rid, box in self.inboxes.items()}
        rec.path_length_m = {rid: r.path_length_m for rid, r in self.w.robots.items()}
        return rec


class _Faults:
    """The scenario's planned faults, as the HIL fleet applies them (the same tick, the same
    effect): kill -> the robot is gone from that tick; drive_fault -> EMCY from that drive, the
    robot in fault; sensor_dropout -> no pose fix and no scan in the window."""

    def __init__(self, sc: Scenario) -> None:
        self.dt = sc.dt_s
        self.kill = {f.robot: f.tick(sc.dt_s) for f in sc.faults if f.kind == "kill"}
        self.drives = [f for f in sc.faults if f.kind == "drive_fault"]
        self.dropouts = [f for f in sc.faults if f.kind == "sensor_dropout"]

    def dead(self, rid: int, k: int) -> bool:
        return rid in self.kill and k >= self.kill[rid]

    def dropout(self, rid: int, t: float) -> bool:
        return any(f.robot == rid and f.active(t) for f in self.dropouts)

    def faulted_drives(self, rid: int, k: int) -> list[str]:
        return [f.drive for f in self.drives if f.robot == rid and k >= f.tick(self.dt)]

    def drive_fault(self, rid: int, k: int) -> str | None:
        first = min((f for f in self.drives if f.robot == rid and k >= f.tick(self.dt)), key=lambda f: f.at_s, default=None)
        return None if first is None else f"{first.drive} drive EMCY 0x{DRIVE_FAULT_EMCY:04X}"


def _sample(rec: Recording, w: World, t: float, avoiding: dict[int, bool]) -> None:
    rec.t.append(t)
    for rid, r in w.robots.items():
        rec.pose[rid].append(r.pose_tuple())
        rec.v[rid].append(r.v)
        rec.omega[rid].append(r.omega)
        rec.clearance[rid].append(w.obstacle_clearance(rid))
        rec.avoiding[rid].append(avoiding[rid])
