"""Supervision of a HIL run and the robots' fates, the part of ``fleet_run.Bench`` that runs once
everything is up: a child that exits early or with an error ends the run (a firmware, with
``on_robot_failure="continue"``, leaves the fleet instead); faults as the firmwares report them,
mapped to sim time; a planned freeze; the end of the world, with the firmwares stopped before
robot_sim powers its drives off; and each robot's fate with whose fault it looks like
(hil.run.attribution)."""

from __future__ import annotations

import signal
import subprocess
import time
from collections import deque
from pathlib import Path
from typing import Any

from firmware.runtime.drive_hold import HOLD_S
from firmware.runtime.exits import EXIT_FAULT
from firmware.runtime.realtime import set_realtime_priority
from hil.run import attribution, host_load, resources
from hil.run.collect import sim_stats
from hil.run.processes import PLAN_RT_PRIORITY, Child, say
from hil.run.recorder_child import RecorderChild
from hil.scenario.schema import Scenario

UNLATCHED_S = 1.0  # a ticking firmware latches its drive's EMCY within a tick
# planned faults that fault the robot's drives (or keep its firmware from seeing that they did)
DRIVE_FAULT_PLANS = ("drive_fault", "freeze", "can_loss")


def _watchdog_of(sim: dict[str, Any], rid: int) -> list[dict[str, Any]]:
    """robot_sim's RPDO-watchdog records for one robot (robot_sim.json)."""
    return [w for w in sim.get("watchdog", []) if w["robot"] == rid]


class Supervisor:
    """Bench's base: what it supervises, set by Bench.__init__ and Bench.start."""

    sc: Scenario
    out: Path
    clock: str
    on_robot_failure: str
    children: list[Child]
    sim: Child | None
    firmwares: list[Child]
    infra: list[Child]
    rec: RecorderChild
    listener: Child | None
    fates: dict[int, dict[str, Any]]
    planned_kills: dict[int, float]
    faults_seen: dict[int, dict[str, Any]]
    events: deque[str]
    ended_early: dict[str, Any] | None
    host: host_load.HostMonitor
    firmware_stalls: dict[int, list[dict[str, Any]]]
    failure: str | None
    go_wall_s: float | None
    cpu: resources.CpuMeter
    rss_peak_mib: dict[str, float]
    memory_locked: dict[str, bool]
    _told_finished: set[int]
    _sim_faulted_at: dict[int, float]  # sim time of robot_sim's first progress line with the robot's drives faulted
    _unlatched_said: set[int]
    _stopping: bool
    _cpu_done: bool

    def sim_progress(self) -> dict[str, Any] | None:
        return None if self.sim is None else self.sim.marks.get("tick")

    def measured(self) -> list[Child]:
        """Every process whose cost the run reports: the fleet's, the CAN listener, the recorder."""
        return [*self.children, *self.infra, *(c for c in (self.listener, self.rec.child) if c is not None)]

    def _sample_resources(self) -> None:
        if self._cpu_done:
            return
        self.cpu.sample()
        for c in self.measured():
            mem = resources.statuses_mib(c.proc.pid, ("VmHWM", "VmLck"))
            if "VmHWM" in mem:
                self.rss_peak_mib[c.name] = max(mem["VmHWM"], self.rss_peak_mib.get(c.name, 0.0))
            if "VmLck" in mem:  # mlockall's reach, not what is resident (MCL_ONFAULT: as touched)
                self.memory_locked[c.name] = self.memory_locked.get(c.name, False) or mem["VmLck"] > 0

    def supervise(self, on_progress: Any = None) -> None:
        """Until robot_sim finishes: a child that exits early, or with an error, ends the run; so
        does every robot having ended (faulted or gone) before the world did."""
        sim = self.sim
        assert sim is not None
        while True:
            self._sample_resources()
            # The robots first: a firmware that died before robot_sim did has its fate recorded
            # even when robot_sim's death then ends the run.
            for c in [*self.firmwares, sim]:
                rc = c.proc.poll()
                if rc is not None and c.robot is not None and c.robot not in self._told_finished:
                    self._told_finished.add(c.robot)
                    self.rec.tell(f"finished {c.robot}")  # its bus's SYNCs have ended: it holds no batch up
                if rc is None or rc == 0:  # 0: finished its ticks (or stopped cleanly by us)
                    continue
                if self.failure is None and not self._stopping:
                    why = " | ".join(c.stderr_tail[-3:]) or "no message"
                    if c.robot is None or self.on_robot_failure == "stop":
                        self.failure = f"{c.name} exited with code {rc}: {why}"
                    elif c.robot not in self.fates:
                        self._robot_left(c, rc, why)
            for c in self.infra:
                if c.proc.poll() is not None and self.failure is None and not self._stopping:
                    self.failure = (
                        f"{c.name} exited with code {c.proc.returncode}: {' | '.join(c.stderr_tail[-3:]) or 'no message'}"
                    )
            if self.failure is not None or (
                sim.proc.poll() is not None and all(c.proc.poll() is not None for c in self.children)
            ):
                return
            world_done = sim.proc.poll() is not None or "done" in sim.marks
            if not world_done and self._every_robot_ended():
                self._end_early()
                if on_progress is not None:
                    on_progress(self)  # the faults and the early end, said before the report
                return
            if world_done:
                self._sample_resources()
                self._cpu_done = True  # the loop's CPU ends with the world: not the teardown
                self.host.stop()
                # The world ended. Lockstep firmwares finish their last tick and exit on their
                # own; realtime ones run on until told, so tell them, and only then let robot_sim
                # power its drives off (it holds them up until "end").
                deadline = self._stop_firmwares(signal_them=self.clock == "realtime")
                self._release_sim()
                while time.monotonic() < deadline + 15.0 and sim.proc.poll() is None:
                    time.sleep(0.05)
                return
            self._watch_unlatched()
            if on_progress is not None:
                on_progress(self)
            time.sleep(0.2)

    def _stop_firmwares(self, signal_them: bool, grace_s: float = 15.0) -> float:
        """SIGTERM the firmwares still running (if asked), and wait up to grace_s for every one
        to be gone; returns that deadline."""
        if signal_them:
            for c in self.firmwares:
                if c.proc.poll() is None:
                    c.proc.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + grace_s
        while time.monotonic() < deadline and any(c.proc.poll() is None for c in self.firmwares):
            time.sleep(0.05)
        return deadline

    # -- faults, as they happen ----------------------------------------------------------------
    def _watch_unlatched(self) -> None:
        """robot_sim's drive faults (its progress lines) that the robot's firmware has not latched
        UNLATCHED_S later: said on the progress line then, since a firmware that is not ticking
        sends no fault line (Supervisor.unlatched gives its fate at the end)."""
        prog = self.sim_progress()
        if not prog or "t" not in prog:
            return
        t = float(prog["t"])
        for key, why in (prog.get("faults") or {}).items():
            rid = int(key)
            if rid in self.faults_seen or rid in self.fates or rid in self._unlatched_said:
                continue
            if self._planned_drive_fault(rid) is not None:
                continue  # planned: a frozen firmware is meant not to latch it yet
            first = self._sim_faulted_at.setdefault(rid, t)
            if t - first >= UNLATCHED_S:
                self._unlatched_said.add(rid)
                self.events.append(f"robot {rid}: robot_sim faulted its drives ({why}); its firmware has not latched it")

    def _planned_drive_fault(self, rid: int) -> Any:
        """The scenario's planned fault of this robot's drives (DRIVE_FAULT_PLANS), or None."""
        return next((f for f in self.sc.faults if f.robot == rid and f.kind in DRIVE_FAULT_PLANS), None)

    def sim_time(self, wall_s: float) -> float | None:
        t = None if self.sim is None or self.sim.clock is None else self.sim.clock.sim_time_at(wall_s)
        if t is None and self.clock == "realtime":
            # No line from the world yet: its clock starts at "go"; before that it is start-up, t = 0.
            t = 0.0 if self.go_wall_s is None else max(0.0, wall_s - self.go_wall_s)
        return t

    def _on_fault(self, child: Child, line: dict[str, Any]) -> None:
        """A firmware's first fault line (its reader thread): when, in sim time, and why."""
        rid = child.robot
        assert rid is not None
        if self.clock == "lockstep":
            t_s = line.get("fault_t_s")
        else:  # the firmware's control time is the wall clock: robot_sim's clock maps it
            t_s = self.sim_time(float(line.get("fault_t_s") or line.get("wall_s") or line["_rx_wall_s"]))
        planned = self._planned_drive_fault(rid) is not None
        self.faults_seen[rid] = {"t_s": t_s, "why": line["fault"], "planned": planned, "wall_s": line.get("wall_s")}
        when = "?" if t_s is None else f"{t_s:.2f}"
        self.events.append(f"robot {rid} {'fault (planned)' if planned else 'FAULT'} at t = {when} s: {line['fault']}")

    def _on_hold(self, child: Child, line: dict[str, Any]) -> None:
        """A firmware's drive hold began or ended (firmware.runtime.drive_hold), said when it comes;
        a hold that ends in a fault is said by the fault's own line."""
        h = line["hold"]
        t = self.sim_time(float(line.get("wall_s") or line["_rx_wall_s"]))
        when = "?" if t is None else f"{t:.2f}"
        if h.get("outcome") == "held":
            self.events.append(f"robot {child.robot} at t = {when} s: {h['drive']} drive silent {h['silent_s']:.2f} s, held "
                               f"(wheels at zero) until it is back, for {HOLD_S:g} s at most")  # fmt: skip
        elif h.get("outcome") == "released":
            held = f"{h['held_s']:.2f}"
            self.events.append(f"robot {child.robot} at t = {when} s: {h['drive']} drive back, released after {held} s")

    def _ended(self, c: Child) -> bool:
        """Faulted or gone before its end: a firmware that exited 0 ran its ticks to the end, which
        in lockstep is a moment before the world's last line, and is not a robot that ended early."""
        rc = c.proc.poll()
        return (rc is not None and rc != 0) or c.robot in self.faults_seen

    def _every_robot_ended(self) -> bool:
        return bool(self.firmwares) and all(self._ended(c) for c in self.firmwares)

    def _end_early(self) -> None:
        """Every robot has faulted or gone before the world's end: nothing is left to run, so the
        run ends now rather than playing stopped robots to the end (the report says so)."""
        prog = self.sim_progress()
        t = None if prog is None else prog["t"]
        self.ended_early = {"t_s": t, "why": "every robot ended (faulted or gone) before the world did"}
        self.events.append(f"every robot has ended at t = {'?' if t is None else f'{t:.2f}'} s: the run ends now")
        self._sample_resources()
        self._cpu_done = True
        self.host.stop()
        self._stop_firmwares(signal_them=True)
        if self.sim is not None and self.sim.proc.poll() is None:
            self.sim.proc.send_signal(signal.SIGTERM)  # robot_sim stops its world and writes its truth
            try:
                self.sim.proc.wait(timeout=15.0)
            except subprocess.TimeoutExpired:
                pass

    def _release_sim(self) -> None:
        say(self.sim, "end")

    def _freeze(self, f: Any) -> None:
        """A planned freeze (realtime): SIGSTOP the robot's firmware at at_s for duration_s, then
        SIGCONT, by pid, as a scheduler stall or a debugger break would."""
        child = next(c for c in self.children if c.robot == f.robot)
        set_realtime_priority(PLAN_RT_PRIORITY)  # this thread only
        time.sleep(max(0.0, self.go_wall_s + f.at_s - time.time()))
        if child.proc.poll() is not None or self._stopping:
            return
        child.proc.send_signal(signal.SIGSTOP)
        try:
            time.sleep(f.duration_s)
        finally:
            if child.proc.poll() is None:
                child.proc.send_signal(signal.SIGCONT)

    def _robot_left(self, c: Child, rc: int, why: str) -> None:
        """A firmware died and the run goes on: its fate is recorded; in lockstep robot_sim is
        told, so the world does not wait for a robot that is gone (in realtime the drives' RPDO
        watchdog finds out by itself, as on a real robot)."""
        rid = c.robot
        assert rid is not None
        if rc == EXIT_FAULT:  # it ended in fault (a drive faulted or fell silent, its bus went away)
            c.drain()  # its fault line comes before its exit, and may not have been read yet
            self.fates[rid] = self.in_fault(rid, self.faults_seen.get(rid, {}).get("why") or why)
        else:
            prog = self.sim_progress()
            planned = rid in self.planned_kills and rc == -signal.SIGKILL
            self.fates[rid] = {
                "fate": "killed (planned)" if planned else "died (unplanned)",
                "exit_code": rc,
                "t_s": self.planned_kills[rid] if planned else (prog["t"] if prog else None),
                "why": None if planned else why,
            }
        if self.clock == "lockstep":
            say(self.sim, f"dead {rid}")  # if robot_sim is gone too, supervision sees to that

    def in_fault(self, rid: int, why: str) -> dict[str, Any]:
        """The fate of a firmware that ran to the end in fault: planned if the scenario faulted
        that robot's drives, froze it or made its bus lossy; t_s is then when that began, else
        when the firmware latched the fault (in sim time), with whose fault it looks like."""
        plan = self._planned_drive_fault(rid)
        seen = self.faults_seen.get(rid, {})
        fate: dict[str, Any] = {
            "fate": "ended in fault (planned)" if plan else "ended in fault (unplanned)",
            "exit_code": EXIT_FAULT,
            "t_s": plan.at_s if plan else seen.get("t_s"),
            "why": None if plan else why,
        }
        if plan is None:
            sim = sim_stats(self.out)  # robot_sim.json, read once
            watchdog = _watchdog_of(sim, rid)
            if watchdog:  # when the drives faulted: a firmware held (or frozen) latches it later
                fate["drive_fault_t_s"] = min(float(w["t_s"]) for w in watchdog)
            fate["attribution"] = attribution.fault_cause(
                why, seen.get("wall_s"), watchdog, self.firmware_stalls.get(rid, []), self.host, sim.get("stalls", []),
            )  # fmt: skip
        return fate

    def unlatched(self, rid: int, sim_why: str, ticks_run: int, ticks: int) -> dict[str, Any]:
        """The fate of a robot whose drives robot_sim faulted while its firmware reported no
        fault: a firmware that ticks latches its drives' EMCY within a tick, so this one was held,
        alive and not ticking, from before the fault to the run's end (16 robots once left three
        so, held by a priority inversion, firmware.runtime.realtime). t_s: when the drives faulted."""
        sim = sim_stats(self.out)
        watchdog = _watchdog_of(sim, rid)
        first = min(watchdog, key=lambda w: float(w["wall_s"]), default=None)
        child = next((c for c in self.firmwares if c.robot == rid), None)
        fate: dict[str, Any] = {
            "fate": "ended in fault (unplanned)",
            "exit_code": None if child is None else child.proc.returncode,
            "t_s": None if first is None else first["t_s"],
            "why": f"its drives faulted ({sim_why}) and the firmware never latched it: its loop ran {ticks_run} of {ticks} ticks",
        }
        # judged as the drive's RPDO-watchdog EMCY it never read, at the watchdog's own time
        emcy = f"drive EMCY {attribution.EMCY_RPDO_TIMEOUT}" if first is not None else sim_why
        fate["attribution"] = attribution.fault_cause(
            emcy, None if first is None else float(first["wall_s"]), watchdog,
            self.firmware_stalls.get(rid, []), self.host, sim.get("stalls", []),
        )  # fmt: skip
        return fate

    def deaths(self) -> dict[int, dict[str, Any]]:
        """The fates, a realtime kill's time taken from the firmware's last words (its wall clock
        mapped to sim time through robot_sim's progress)."""
        out = {}
        for rid, f in self.fates.items():
            f = dict(f)
            child = next(c for c in self.children if c.robot == rid)
            last = child.marks.get("kill")
            if last is not None and self.clock == "realtime":
                f["t_s"] = self.sim_time(last["wall_s"])
            out[rid] = f
        return out

    @property
    def unplanned_deaths(self) -> list[str]:
        return [
            f"robot {rid} {f['fate']} (exit {f['exit_code']}): {f['why']}"
            for rid, f in self.fates.items()
            if not f["fate"].endswith("(planned)")
        ]
