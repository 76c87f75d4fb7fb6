"""`fleet run`: the whole bench as real processes on real buses.

Starts, in order: a listener per CAN bus (candump log, traffic), the robot_sim process, and one
firmware process per robot; shows live progress; supervises (a process that dies early ends the
run, and the report says which and why); stops everything it started on Ctrl-C; and writes the
same report.json as `fleet sim` with engine "hil" plus "loop", "can", "zenoh" sections.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from collections import deque
from pathlib import Path
from typing import Any

from firmware.io.zenoh_security import router_name
from firmware.runtime.exits import EXIT_FAULT
from firmware.runtime.realtime import set_realtime_priority
from hil.canbus.buses import BusError, resolve
from hil.engine import acceptance, fates, metrics
from hil.engine.recording import Recording
from hil.net.hosts import Host
from hil.net.ports import free_ports
from hil.net.wiring import client_plan, peer_plan, robot_wiring
from hil.record import run_mcap
from hil.run import host_load, reaper, resources
from hil.run.collect import collect as collect_report
from hil.run.credentials import RunCredentials
from hil.run.fault_plan import sim_faults
from hil.run.host_rig import HostRig
from hil.run.options import GcsOptions, RunResult
from hil.run.processes import (
    FIRMWARE_RT_PRIORITY,
    MONITOR_RT_PRIORITY,
    SIM_RT_PRIORITY,
    Child,
    await_ready,
    ready_timeout_s,
    say,
    terminate,
)
from hil.run.reaper_link import ReaperLink
from hil.run.recorder_child import RecorderChild
from hil.run.supervisor import Supervisor
from hil.scenario.build import LEFT_NODE, RIGHT_NODE, Wiring, firmware_config, phase_of
from hil.scenario.build import sim_spec as build_sim_spec
from hil.scenario.schema import REALTIME_ONLY_FAULTS, Scenario, portable
from robot_sim.server import RobotWiring
from robot_sim.spec import dump as dump_sim_spec

INTERRUPTED = "interrupted (Ctrl-C)"  # a run's failure when Ctrl-C stopped it
# Set where this machine's cores are shared with other work (the first part of `make test`): a
# realtime fleet needs them to itself, so it refuses to start rather than run late; a lockstep
# fleet, exact at any speed, runs at normal priority, so that its SCHED_FIFO processes do not
# starve the other work (docs/testing.md).
SHARED_CPUS_ENV = "CF_SHARED_CPUS"


def _refuse_what_cannot_run(sc: Scenario, clock: str, shared_cpus: bool) -> None:
    """BusError, before any process starts, for a run this machine or its settings cannot give."""
    if clock == "realtime" and shared_cpus:
        raise BusError(f"a realtime fleet needs this machine's cores to itself, and {SHARED_CPUS_ENV} is set (they are "
                       "shared with other work): unset it, or run with --clock lockstep")  # fmt: skip
    try:
        ready_timeout_s()  # a bad limit is refused now, not at the first wait
    except ValueError as e:
        raise BusError(str(e)) from None
    if clock == "lockstep" and (rt := [f.kind for f in sc.faults if f.kind in REALTIME_ONLY_FAULTS]):
        raise BusError(f"faults {', '.join(sorted(set(rt)))} need --clock realtime (lockstep stops time for every robot)")


class Bench(Supervisor):
    """One HIL run's processes, started in order and stopped by pid (supervision and the robots'
    fates: hil.run.supervisor)."""

    def __init__(
        self,
        sc: Scenario,
        scenario_arg: str,
        out: Path,
        clock: str,
        transport: str,
        fleet: str | None = None,
        gcs: GcsOptions = GcsOptions(),
        on_robot_failure: str = "continue",
        hosts: int = 0,
        insecure: bool = False,
        live_port: int | None = None,
        compare: bool = False,
        record: bool = True,
        live_host: str = run_mcap.LIVE_HOST,
    ) -> None:
        self.shared_cpus = bool(os.environ.get(SHARED_CPUS_ENV))  # lockstep then: no real-time priorities
        _refuse_what_cannot_run(sc, clock, self.shared_cpus)
        self.sc, self.scenario_arg, self.out, self.clock = sc, scenario_arg, out, clock
        self.gcs = gcs
        self.record = record  # run.mcap (off: to measure what recording costs, or for long soaks)
        self.compare = compare  # also run the reference engine and report the fidelity (hil.engine.fidelity)
        self.rec = RecorderChild(live_port, live_host)
        self._told_finished: set[int] = set()
        self._sim_faulted_at: dict[int, float] = {}
        self._unlatched_said: set[int] = set()
        self.on_robot_failure = on_robot_failure  # continue: a robot that dies leaves the fleet; stop: ends the run
        self.fates: dict[int, dict[str, Any]] = {}  # robots whose firmware exited before the end
        self.planned_kills = {f.robot: f.at_s for f in sc.faults if f.kind == "kill"}
        self.go_wall_s: float | None = None
        self.tag = f"cf{os.getpid()}"
        self.fleet = fleet or self.tag
        self.ids = [r.id for r in sc.robots]
        self.creds = RunCredentials(out, self.fleet, self.ids, insecure)
        self.rig = HostRig(sc, clock, hosts, transport, self.tag)  # several hosts (or none)
        self.transport, self.buses = resolve(self.rig.transport, self.ids, self.tag)
        self.children: list[Child] = []  # robot_sim and the firmwares (found by role: self.sim, self.firmwares)
        self.sim: Child | None = None
        self.firmwares: list[Child] = []
        # Faults as the firmwares report them, the moment they latch: robot -> {t_s (sim time), why, ...}.
        self.faults_seen: dict[int, dict[str, Any]] = {}
        self.events: deque[str] = deque(maxlen=100)  # for the progress display, newest last (hil.cli takes them)
        self.ended_early: dict[str, Any] | None = None  # every robot ended before the world did
        self.host = host_load.HostMonitor()
        self.firmware_stalls: dict[int, list[dict[str, Any]]] = {}
        self.listener: Child | None = None  # the CAN listener process (hil.canbus.listener): its death ends no run
        self.reaper = ReaperLink()  # cleans up after a SIGKILLed bench (hil.run.reaper)
        self.failure: str | None = None
        self._stopping = False
        self.started_s = time.monotonic()
        self.startup_s: float | None = None  # bench start to the world's clock starting
        self.cpu = resources.CpuMeter()  # every process of the run, the world's loop only
        self._cpu_done = False
        self.rss_peak_mib: dict[str, float] = {}  # per process, sampled while it runs
        self.memory_locked: dict[str, bool] = {}  # per process, whether it was seen with its memory locked (mlock)

    # What the report, the live view and the soak read of the parts.
    insecure = property(lambda self: self.creds.insecure)
    keys = property(lambda self: self.creds.keys)
    passphrases = property(lambda self: self.creds.passphrases)
    net = property(lambda self: self.rig.net)
    infra = property(lambda self: self.rig.infra)
    link_events = property(lambda self: self.rig.link_events)
    recorder = property(lambda self: self.rec.child)
    recording = property(lambda self: self.rec.summary)
    live_url = property(lambda self: self.rec.live_url)

    # -- start -----------------------------------------------------------------------------
    def _spawn(
        self, name: str, argv: list[str], rt_priority: int = 0, robot: int | None = None, host: Host | None = None,
        infra: bool = False, listed: bool = True, clock: fates.SimClock | None = None,
    ) -> Child:  # fmt: skip
        # On a host: `ip netns exec` enters its namespace and execs python, so the pid stays ours.
        proc = subprocess.Popen(
            [*(host.exec_prefix() if host else []), sys.executable, *argv],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            start_new_session=True,  # Ctrl-C reaches the bench, which stops the children itself
        )
        # Set from outside, as chrt does, before the child's interpreter has started a thread:
        # every thread it starts inherits the policy.
        set_realtime_priority(self._priority(rt_priority), proc.pid)
        self.reaper.tell(f"pid {proc.pid} {reaper.start_time(proc.pid)}")
        child = Child(
            name,
            proc,
            robot=robot,
            clock=clock,
            on_fault=self._on_fault if robot is not None else None,
            on_hold=self._on_hold if robot is not None else None,
        )
        child.start_readers()
        if listed:
            (self.infra if infra else self.children).append(child)
        return child

    def _start_reaper(self) -> None:
        """First of all: the process that cleans up if this one is killed (hil.run.reaper)."""
        self.reaper.start(self.out, self.tag, portable(self.scenario_arg), self.sc.duration_s)

    def start(self) -> None:
        """Every process of the run, in order (the reaper, the CAN listener, hosts and keys, the
        recorder, robot_sim, the firmwares), each ready before the next; then the world's clock."""
        self.out.mkdir(parents=True, exist_ok=True)
        self._start_reaper()
        (self.out / "mavlink").mkdir(exist_ok=True)
        self._start_listener()
        ports = free_ports(2 * len(self.ids))
        hil_ports = dict(zip(self.ids, ports[: len(self.ids)]))
        zenoh_ports = dict(zip(self.ids, ports[len(self.ids) :]))
        if self.rig.groups:
            self.rig.create()  # first: each router's certificate names its host's addresses
        self.creds.make(self.gcs.signing_secret_file, self.rig.net)
        if self.rig.groups:
            self.rig.start(self.out, self.buses, zenoh_ports, self.creds, self.gcs.endpoint_tuple(), self._spawn)
        if self.record:
            # Before robot_sim starts: in lockstep the world runs as soon as the firmwares do (it
            # waits for no "go"), and a short run can be over before the bench gets that far.
            self.rec.open(self._spawn, self.out, portable(self.scenario_arg), self.sc.duration_s, self.clock,
                          self.transport, self.sc.network.seed)  # fmt: skip
        self._start_sim(hil_ports)
        self._start_firmwares(hil_ports, zenoh_ports)
        self._go()

    def _priority(self, rt_priority: int) -> int:
        """A process's SCHED_FIFO priority in this run: 0 (normal) on shared cores (SHARED_CPUS_ENV)."""
        return 0 if self.shared_cpus else rt_priority

    def _start_listener(self) -> None:
        """The CAN listener (hil.canbus.listener): every bus logged in candump format, counted."""
        (self.out / "can").mkdir(exist_ok=True)
        logs = {rid: str(self.out / "can" / f"robot{rid}.log") for rid in self.ids}
        buses = [{"label": b.label, "interface": b.interface, "channel": b.channel, "log": logs[rid]}
                 for rid, b in zip(self.ids, self.buses)]  # fmt: skip
        (self.out / "can" / "listener.json").write_text(json.dumps(buses, indent=1))
        prio = self._priority(MONITOR_RT_PRIORITY[self.clock])
        spec = str(self.out / "can" / "listener.json")
        self.listener = self._spawn("CAN listener", ["-m", "hil.canbus.listener", "--spec", spec, f"--rt-priority={prio}"], prio,
                                    listed=False)  # fmt: skip
        await_ready([self.listener])

    def _start_sim(self, hil_ports: dict[int, int]) -> None:
        """robot_sim, on its spec (robot_sim.spec): the world and every robot's wiring."""
        wiring = [RobotWiring(rid, b.interface, b.channel, self.rig.rig_addr(rid), hil_ports[rid], LEFT_NODE, RIGHT_NODE)
                  for rid, b in zip(self.ids, self.buses)]  # fmt: skip
        spec = self.out / "sim-spec.json"
        dump_sim_spec(build_sim_spec(self.sc, self.clock, wiring, self.out / "truth.npz", sim_faults(self.sc)), spec)
        self.sim = self._spawn("robot_sim", ["-m", "robot_sim", "--spec", str(spec)], SIM_RT_PRIORITY[self.clock],
                               clock=fates.SimClock())  # fmt: skip
        await_ready([self.sim])

    def _start_firmwares(self, hil_ports: dict[int, int], zenoh_ports: dict[int, int]) -> None:
        """One firmware per robot, each from the config file written for it (RUN/config/robot<id>.json)."""
        (self.out / "config").mkdir(exist_ok=True)
        for rid, b in zip(self.ids, self.buses):
            host = self.rig.host_of(rid)
            wiring = self._firmware_wiring(rid, b, host, hil_ports[rid], zenoh_ports)
            cfg = firmware_config(
                self.rig.fw_sc,
                rid,
                wiring,
                self.clock,
                rt_priority=self._priority(FIRMWARE_RT_PRIORITY),
                phase_s=phase_of(self.sc, rid),
            )
            path = self.out / "config" / f"robot{rid}.json"
            path.write_text(cfg.to_json())
            self.firmwares.append(self._spawn(f"firmware {rid}", ["-m", "firmware", "--config", str(path)], robot=rid, host=host))
        await_ready(self.firmwares)

    def _firmware_wiring(self, rid: int, bus: Any, host: Host | None, sensor_port: int, zenoh_ports: dict[int, int]) -> Wiring:
        """Where robot rid's links go in this run: its bus, its sensor link, its zenoh peers (one
        host) or its host's router (several), the ground station, its files."""
        insecure = self.creds.insecure
        if host is None:  # one host: peers, each listening on loopback and connecting to all
            plan = peer_plan(insecure, zenoh_ports[rid], [zenoh_ports[j] for j in self.ids if j != rid])
        else:  # a client of its host's router only
            plan = client_plan(insecure, self.rig.router_port, (router_name(host.index),))
        keys_dir = None if self.creds.keys is None else self.creds.keys.dir
        passphrase = self.creds.passphrases.get(rid)
        return robot_wiring(
            rid, (bus.interface, bus.channel), plan, fleet=self.fleet, insecure=insecure, keys_dir=keys_dir,
            sensor=(self.rig.rig_addr(rid), sensor_port),
            gcs=self.rig.relay_addr or self.gcs.endpoint_tuple(),  # on other hosts: through the relay
            datum=self.gcs.datum_tuple(),
            signing_key_file=None if passphrase is None else str(passphrase),
            tlog=str(self.out / "mavlink" / f"robot{rid}.tlog") if self.gcs.endpoint != "none" else None,
            tlog_epoch_s=run_mcap.RUN_EPOCH_NS / 1e9 if self.clock == "lockstep" else None,
            stats=str(self.out / f"firmware{rid}.json"),
        )  # fmt: skip

    def _go(self) -> None:
        """Realtime: the world's clock starts now (if robot_sim is gone — a lockstep world already
        over, or a death — supervision says which); the meters and the planned acts start with it."""
        say(self.sim, "go")
        self.go_wall_s = time.time()
        self.rec.tell(f"go {'-' if self.clock == 'lockstep' else repr(self.go_wall_s)}")
        self.startup_s = time.monotonic() - self.started_s
        measured = self.measured()
        self.cpu.start((c.proc.pid for c in measured), {c.proc.pid: c.name for c in measured})
        for pid in (self.sim.marks.get("ready", {}) if self.sim is not None else {}).get("cpu_probes", []):
            self.cpu.add(pid, "cpu probes")  # robot_sim's own children (robot_sim.cpu_probe)
        self.host.start()
        for f in self.sc.faults:
            if f.kind == "freeze":
                threading.Thread(target=self._freeze, args=(f,), daemon=True).start()
        self.rig.play_partitions(self.go_wall_s, lambda: self._stopping)

    def stop(self) -> None:
        """End every process this bench started, by pid: SIGTERM, then SIGKILL after 5 s."""
        self._stopping = True
        self.host.stop()
        terminate(self.children)
        self._stop_listener()
        self.rig.stop()
        self.rec.finish(self.deaths())  # every log is complete now
        self.reaper.release()

    def _stop_listener(self) -> None:
        """Let the listener read what is still queued (a fast lockstep run outpaces it) and close
        its logs; SIGTERM only if it does not within its drain limit."""
        lst = self.listener
        if lst is None:
            return
        if lst.proc.poll() is None:
            try:
                assert lst.proc.stdin is not None
                lst.proc.stdin.write("stop\n")
                lst.proc.stdin.flush()
                lst.proc.wait(timeout=130.0)
            except (OSError, subprocess.TimeoutExpired):
                terminate([lst])
        lst.drain()  # its "final" counts are its last line, exited early or not: read before the report is

    # -- report ------------------------------------------------------------------------------
    def collect(self) -> dict[str, Any]:
        """report.json, once every process has ended (hil.run.collect)."""
        return collect_report(self)


def formation_error_now(sc: Scenario, progress: dict[str, Any]) -> float | None:
    """Largest follower deviation at the sim's last progress line (for the live view)."""
    poses = {int(k): v for k, v in progress.get("poses", {}).items()}
    rec = Recording(list(poses), sc.dt_s)
    rec.t = [progress["t"]]
    for rid, p in poses.items():
        rec.pose[rid] = [tuple(p)]
    devs = metrics.deviations(sc, rec)
    return max((float(d[-1]) for d in devs.values()), default=None)


def run(
    sc: Scenario, scenario_arg: str, out: Path, clock: str, transport: str, on_progress: Any = None, **options: Any
) -> RunResult:
    """A whole HIL run: started, supervised (``on_progress(bench)`` as it goes), stopped, reported.
    ``options`` are the Bench's own keyword arguments (gcs, hosts, insecure, live_port, ...)."""
    bench = Bench(sc, scenario_arg, out, clock, transport, **options)

    def on_sigint(*_: object) -> None:
        bench.failure = bench.failure or INTERRUPTED  # supervise() returns on a failure

    old = signal.signal(signal.SIGINT, on_sigint)
    try:
        bench.start()
        bench.supervise(on_progress)
    except RuntimeError as e:
        bench.failure = str(e)
    finally:
        signal.signal(signal.SIGINT, old)
        bench.stop()
    try:
        rep = bench.collect()
    except RuntimeError as e:
        rep = {"scenario": sc.name, "engine": "hil", "failure": bench.failure or str(e)}
        (out / "report.json").write_text(json.dumps(rep, indent=2) + "\n")
    # A robot that died unplanned fails the run, but only now: the run went on and wrote everything.
    failure = bench.failure or ("; ".join(bench.unplanned_deaths) or None)
    if bench.ended_early is not None and failure is None and any(not f["planned"] for f in bench.faults_seen.values()):
        failure = bench.ended_early["why"]
    if failure != rep.get("failure"):
        rep["failure"] = failure
        (out / "report.json").write_text(json.dumps(rep, indent=2) + "\n")
    code = 0 if failure is None else 1
    if bench.ended_early is not None and failure is not None and bench.failure is None:
        # every robot ended before the world did, and not all as planned: the firmware's own code
        unplanned_faults = [f for f in bench.faults_seen.values() if not f["planned"]]
        code = EXIT_FAULT if unplanned_faults else 1
    if code == 0 and acceptance.failed(rep.get("checks")):
        code = acceptance.EXIT_CHECKS_FAILED  # the processes ran as they should; the scenario's bounds did not hold
    return RunResult(rep, out, failure, code)
