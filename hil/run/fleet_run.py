"""`fleet run`: the whole bench as real processes on real buses.

Starts, in order: a listener per CAN bus (candump log, traffic), the robot_sim process, and one
firmware process per robot; shows live progress; supervises (a process that dies early ends the
run, and the report says which and why); stops everything it started on Ctrl-C; and writes the
same report.json as `fleet sim` with engine "hil" plus "loop", "can", "zenoh" sections.
"""

from __future__ import annotations

import json
import os
import random
import signal
import socket
import subprocess
import sys
import threading
import time
from collections import deque
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from firmware.gcs.datum import DEFAULT_DATUM, parse_datum
from firmware.io.zenoh_security import router_name
from firmware.runtime.config import ZenohTlsSection
from firmware.runtime.realtime import set_realtime_priority
from hil.canbus import monitor
from hil.canbus.buses import BusError, resolve
from hil.engine import fates, fidelity, metrics, reference, report
from hil.engine.recording import Recording
from hil.net import keys
from hil.net.hosts import Host, HostNetwork, check_can_make_hosts, placement
from hil.net.udp_relay import UdpRelay
from hil.record import run_files, run_mcap
from hil.run import attribution, host_load, reaper, resources
from hil.scenario.build import LEFT_NODE, RIGHT_NODE, Wiring, firmware_config, phase_of
from hil.scenario.build import sim_spec as build_sim_spec
from hil.scenario.schema import DRIVE_FAULT_EMCY, REALTIME_ONLY_FAULTS, Scenario
from robot_sim.server import RobotWiring
from robot_sim.spec import dump as dump_sim_spec

# Runs ask for SCHED_FIFO (granted to root), above everything else on the machine; without the
# right they run at normal priority. Realtime: the firmwares above the simulated hardware. On a
# robot the drives are hardware of their own and take none of the firmware's CPU; on this bench
# they share two cores with it, and above the firmwares robot_sim's world tick (a few ms at four
# robots) lands on their deadlines: period error p99 4.3-5.2 ms with robot_sim below, 5.4-10.8 ms
# with it above, in interleaved runs here. robot_sim's own lateness is measured and reported beside
# the firmwares' (robot_sim.loop_health), its drives judge the RPDO watchdog by arrival stamps (a
# robot_sim running late faults nothing), and each robot has its slot in the period
# (hil.scenario.build.phase_of). Lockstep: the processes are stages of one pipeline, one tick after
# another, and robot_sim is the hub every stage waits on: it goes first, and its wake-ups set the
# speed (3.4-3.9x instead of 2.5-2.8x on a 30 s square here).
FIRMWARE_RT_PRIORITY = 20
SIM_RT_PRIORITY = {"realtime": 10, "lockstep": 25}
MONITOR_RT_PRIORITY = {"realtime": 5, "lockstep": 30}  # the candump listeners (hil/canbus/monitor.py)
# The recorder (hil/record/recorder.py): SCHED_FIFO 1, below every process of the fleet, so it never
# takes a core from one; but above the machine's normal processes, or on two cores saturated by the
# fleet it got only leftovers and a killed run's recording ended seconds before the kill.
RECORDER_RT_PRIORITY = 1
# The bench's planned acts in realtime (a freeze's SIGSTOP, a link partition's `ip link`): a thread
# that sleeps to its instant and acts for a millisecond, above the fleet, because the act is what the
# scenario times. At normal priority on two cores saturated by a --hosts fleet, CI saw a link come
# back 0.25 s late (the thread's wake-up and the forked `ip` both queued behind SCHED_FIFO work).
PLAN_RT_PRIORITY = 40
EXIT_FAULT = 3  # the firmware ran to the end in fault (firmware.runtime.process.EXIT_FAULT)
RECORDER_FINISH_S = 300.0  # the recorder's last batches after a fast lockstep run (about 2 ms a tick at 32 robots)
READY_TIMEOUT_S = 120.0  # start-up of a child (imports, TLS handshakes; in the CI's software-emulated VM it took 60 s once)


def _ephemeral_range() -> tuple[int, int]:
    try:
        lo, hi = Path("/proc/sys/net/ipv4/ip_local_port_range").read_text().split()
        return int(lo), int(hi)
    except (OSError, ValueError):
        return 32768, 60999  # Linux's default


def free_ports(n: int) -> list[int]:
    """n loopback ports free for both TCP and UDP, chosen below the kernel's ephemeral range: the
    children bind them a moment later, and in that moment every other socket the bench's
    processes open (bound to port 0) draws from the ephemeral range, so it cannot take one."""
    lo, _ = _ephemeral_range()
    low = max(1024, lo - 12_000)
    rng = random.Random()  # not seeded: two benches on one machine must not pick alike
    ports: list[int] = []
    while len(ports) < n:
        p = rng.randrange(low, lo)
        if p in ports:
            continue
        try:
            for kind in (socket.SOCK_STREAM, socket.SOCK_DGRAM):
                with socket.socket(socket.AF_INET, kind) as s:
                    s.bind(("127.0.0.1", p))
        except OSError:
            continue  # in use
        ports.append(p)
    return ports


LINES_KEPT = 200  # a child's latest stdout lines; the ones that matter are also kept by key (Child.marks)
MARK_KEYS = ("ready", "tick", "kill", "done", "summary", "final", "counts", "stats")


@dataclass
class Child:
    """A process the bench started, and what it has said. Bounded whatever the run's length:
    the latest LINES_KEPT lines, the last line carrying each of MARK_KEYS, the first fault line
    (a firmware's), and robot_sim's clock (wall time to sim time)."""

    name: str
    proc: subprocess.Popen[str]
    lines: deque[dict[str, Any]] = field(default_factory=lambda: deque(maxlen=LINES_KEPT))
    marks: dict[str, dict[str, Any]] = field(default_factory=dict)
    fault: dict[str, Any] | None = None  # the first line that reported a fault, as received
    stderr_tail: list[str] = field(default_factory=list)
    ready: threading.Event = field(default_factory=threading.Event)
    expected_exit: bool = False
    robot: int | None = None  # a firmware's robot id
    clock: fates.SimClock | None = None  # robot_sim's: its progress lines map wall time to sim time
    on_fault: Any = None  # called with (child, line) on the first fault line, from the reader thread

    def start_readers(self) -> None:
        threading.Thread(target=self._read_out, daemon=True).start()
        threading.Thread(target=self._read_err, daemon=True).start()

    def _read_out(self) -> None:
        assert self.proc.stdout is not None
        for raw in self.proc.stdout:
            try:
                msg = json.loads(raw)
            except json.JSONDecodeError:
                continue
            if not isinstance(msg, dict):
                continue
            if msg.get("ready"):
                self.ready.set()
            msg["_rx_wall_s"] = time.time()  # when the bench read it (maps robot_sim's sim time to the wall)
            self.lines.append(msg)
            for key in MARK_KEYS:
                if key in msg:
                    self.marks[key] = msg
            if self.clock is not None:
                self.clock.note(msg)
            if msg.get("fault") and self.fault is None:
                self.fault = msg
                if self.on_fault is not None:
                    self.on_fault(self, msg)

    def _read_err(self) -> None:
        assert self.proc.stderr is not None
        for raw in self.proc.stderr:
            self.stderr_tail.append(raw.rstrip())
            del self.stderr_tail[:-20]


def parse_endpoint(text: str) -> tuple[str, int] | None:
    """A ground-station endpoint HOST:PORT, or None for "none"; ValueError if it is neither."""
    if text.lower() == "none":
        return None
    host, _, port = text.rpartition(":")
    if not host or not port.isdigit():
        raise ValueError(f"--gcs wants HOST:PORT or none, got {text!r}")
    return host, int(port)


@dataclass(frozen=True)
class GcsOptions:
    """Every robot's ground-station link: endpoint HOST:PORT (or none), datum, signing (a file
    holding the fleet secret: each robot signs with its own key derived from it)."""

    endpoint: str = "127.0.0.1:14550"
    datum: str = ",".join(str(x) for x in DEFAULT_DATUM)
    signing_secret_file: str | None = None

    def endpoint_tuple(self) -> tuple[str, int] | None:
        return parse_endpoint(self.endpoint)

    def datum_tuple(self) -> tuple[float, float, float]:
        d = parse_datum(self.datum)
        return d.lat_deg, d.lon_deg, d.alt_m


@dataclass
class RunResult:
    report: dict[str, Any]
    out: Path
    failure: str | None
    exit_code: int = 0  # fleet run's: 0 clean, 1 failed, EXIT_FAULT (3) every robot ended in fault early


class Bench:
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
        self.gcs = gcs
        self.record = record  # run.mcap (off: to measure what recording costs, or for long soaks)
        self.compare = compare  # also run the reference engine and report the fidelity (hil.engine.fidelity)
        self.live_port = live_port  # serve the recording's channels live (foxglove-sdk) ...
        self.live_host = live_host  # ... on this interface (loopback unless asked)
        self.recorder: Child | None = None  # the recorder process (hil.record.recorder): its death ends no run
        self._live_port: int | None = None
        self._told_finished: set[int] = set()
        self.recording: dict[str, Any] | None = None
        self.insecure = insecure  # plain zenoh: no certificates, no access control (said in the report)
        self.keys: keys.FleetKeys | None = None
        self.passphrases: dict[int, Path] = {}  # each robot's MAVLink signing passphrase file
        self.on_robot_failure = on_robot_failure  # continue: a robot that dies leaves the fleet; stop: ends the run
        self.fates: dict[int, dict[str, Any]] = {}  # robots whose firmware exited before the end
        self.planned_kills = {f.robot: f.at_s for f in sc.faults if f.kind == "kill"}
        self.go_wall_s: float | None = None
        if clock == "lockstep" and (rt := [f.kind for f in sc.faults if f.kind in REALTIME_ONLY_FAULTS]):
            raise BusError(f"faults {', '.join(sorted(set(rt)))} need --clock realtime (lockstep stops time for every robot)")
        self.sc, self.scenario_arg, self.out, self.clock = sc, scenario_arg, out, clock
        self.tag = f"cf{os.getpid()}"
        self.fleet = fleet or self.tag
        self.ids = [r.id for r in sc.robots]
        # Several hosts (hil/net/hosts.py): the robots' placement, and which hosts each link-mode
        # partition cuts off the radio. The firmwares' simulated radio then leaves those out.
        self.net: HostNetwork | None = None
        self.infra: list[Child] = []  # gateways and routers: not robots, but the run needs them
        self.link_events: list[dict[str, Any]] = []
        self.relay: UdpRelay | None = None
        self.fw_sc = sc
        self.groups: list[tuple[int, ...]] = []
        self.link_plan: list[tuple[Any, list[int]]] = []
        self.relay_addr: tuple[str, int] | None = None
        self.router_port = 0
        link_plan = _link_partitions(sc, clock, hosts)
        if hosts:
            check_can_make_hosts()
            if transport == "socketcan":
                raise BusError("--hosts puts each robot's bus on its host's loopback (cfloop), joined to robot_sim by a "
                               "CAN-over-UDP gateway: use --transport loopback (or auto)")  # fmt: skip
            transport = "loopback"
            self.groups = placement(self.ids, hosts)
            self.link_plan = _plan_links(link_plan, self.groups, self.ids)
            radio_only = tuple(p for p in sc.network.partitions if p.mode != "link")
            self.fw_sc = replace(sc, network=replace(sc.network, partitions=radio_only))
        self.transport, self.buses = resolve(transport, self.ids, self.tag)
        self.children: list[Child] = []  # robot_sim and the firmwares (found by role: self.sim, self.firmwares)
        self.sim: Child | None = None
        self.firmwares: list[Child] = []
        # Faults as the firmwares report them, the moment they latch: robot -> {t_s (sim time), why, ...}.
        self.faults_seen: dict[int, dict[str, Any]] = {}
        self.events: deque[str] = deque(maxlen=100)  # for the progress display, newest last (hil.cli takes them)
        self.ended_early: dict[str, Any] | None = None  # every robot ended before the world did
        self.host = host_load.HostMonitor()
        self._firmware_stalls: dict[int, list[dict[str, Any]]] = {}
        self.listener: Child | None = None  # the CAN listener process (hil.canbus.listener): its death ends no run
        self.reaper: subprocess.Popen[str] | None = None  # cleans up after a SIGKILLed bench (hil.run.reaper)
        self.failure: str | None = None
        self._stopping = False
        self.started_s = time.monotonic()
        self.startup_s: float | None = None  # bench start to the world's clock starting
        self.cpu = resources.CpuMeter()  # every process of the run, the world's loop only
        self._cpu_done = False
        self.rss_peak_mib: dict[str, float] = {}  # per process, sampled while it runs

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
        set_realtime_priority(rt_priority, proc.pid)
        self._tell_reaper(f"pid {proc.pid} {reaper.start_time(proc.pid)}")
        child = Child(name, proc, robot=robot, clock=clock, on_fault=self._on_fault if robot is not None else None)
        child.start_readers()
        if listed:
            (self.infra if infra else self.children).append(child)
        return child

    def _scenario_for_children(self) -> str:
        """The scenario argument as another process may read it: a file by its absolute path."""
        return str(Path(self.scenario_arg).resolve()) if Path(self.scenario_arg).is_file() else self.scenario_arg

    def _start_reaper(self) -> None:
        """First of all: the process that cleans up if this one is killed (hil.run.reaper)."""
        arg = self._scenario_for_children()
        log = (self.out / "reaper.log").open("w")
        self.reaper = subprocess.Popen(
            [sys.executable, "-m", "hil.run.reaper", f"--out={self.out}", f"--tag={self.tag}", f"--scenario={arg}",
             f"--duration={self.sc.duration_s}", f"--bench-pid={os.getpid()}"],
            stdin=subprocess.PIPE, stdout=subprocess.DEVNULL, stderr=log, text=True, start_new_session=True,
        )  # fmt: skip
        log.close()

    def _tell_reaper(self, line: str) -> None:
        if self.reaper is not None and self.reaper.stdin is not None:
            try:
                self.reaper.stdin.write(line + "\n")
                self.reaper.stdin.flush()
            except OSError:
                pass  # it died: then nobody cleans up after a kill -9, but this run goes on

    def _release_reaper(self) -> None:
        """Everything is stopped and removed: the reaper has nothing left to do."""
        if self.reaper is None:
            return
        self._tell_reaper("done")
        try:
            self.reaper.wait(timeout=5.0)
        except subprocess.TimeoutExpired:
            self.reaper.kill()
            self.reaper.wait()
        self.reaper = None

    def start(self) -> None:
        self.out.mkdir(parents=True, exist_ok=True)
        self._start_reaper()
        (self.out / "can").mkdir(exist_ok=True)
        (self.out / "mavlink").mkdir(exist_ok=True)
        logs = {rid: str(self.out / "can" / f"robot{rid}.log") for rid in self.ids}
        buses = [{"label": b.label, "interface": b.interface, "channel": b.channel, "log": logs[rid]}
                 for rid, b in zip(self.ids, self.buses)]  # fmt: skip
        (self.out / "can" / "listener.json").write_text(json.dumps(buses, indent=1))
        prio = MONITOR_RT_PRIORITY[self.clock]
        spec = str(self.out / "can" / "listener.json")
        self.listener = self._spawn("CAN listener", ["-m", "hil.canbus.listener", "--spec", spec, f"--rt-priority={prio}"], prio,
                                    listed=False)  # fmt: skip
        self._await_ready([self.listener])
        ports = free_ports(2 * len(self.ids))
        hil_ports = dict(zip(self.ids, ports[: len(self.ids)]))
        zenoh_ports = dict(zip(self.ids, ports[len(self.ids) :]))
        if self.groups:
            self._start_hosts(zenoh_ports)
        else:
            self._make_keys()
        wiring = [RobotWiring(rid, b.interface, b.channel, self._rig_addr(rid), hil_ports[rid], LEFT_NODE, RIGHT_NODE)
                  for rid, b in zip(self.ids, self.buses)]  # fmt: skip
        dump_sim_spec(build_sim_spec(self.sc, self.clock, wiring, self.out / "truth.npz", sim_faults(self.sc)),
                      self.out / "sim-spec.json")  # fmt: skip
        if self.record:
            # Before robot_sim starts: in lockstep the world runs as soon as the firmwares do (it
            # waits for no "go"), and a short run can be over before the bench gets that far.
            self._open_recording()
        sim = self._spawn(
            "robot_sim", ["-m", "robot_sim", "--spec", str(self.out / "sim-spec.json")], SIM_RT_PRIORITY[self.clock],
            clock=fates.SimClock(),
        )  # fmt: skip
        self.sim = sim
        self._await_ready([sim])
        fws = []
        (self.out / "config").mkdir(exist_ok=True)
        for rid, b in zip(self.ids, self.buses):
            host = None if self.net is None else self.net.host_of(rid)
            proto = "tcp" if self.insecure else "tls"
            if host is None:  # one host: peers, each listening on loopback and connecting to all
                listen, connect, mode, routers = (
                    (f"{proto}/127.0.0.1:{zenoh_ports[rid]}",),
                    tuple(f"{proto}/127.0.0.1:{zenoh_ports[j]}" for j in self.ids if j != rid),
                    "peer",
                    (),
                )
            else:  # a client of its host's router only
                listen, connect, mode = (), (f"{proto}/127.0.0.1:{self.router_port}",), "client"
                routers = () if self.insecure else (router_name(host.index),)
            wiring = Wiring(
                can_interface=b.interface,
                can_channel=b.channel,
                sensor_port=hil_ports[rid],
                sensor_host=self._rig_addr(rid),
                fleet=self.fleet,
                zenoh_listen=listen,
                zenoh_connect=connect,
                zenoh_mode=mode,
                zenoh_tls=self._tls(rid),
                zenoh_insecure=self.insecure,
                zenoh_routers=routers,
                gcs=self._gcs_endpoint(),
                datum=self.gcs.datum_tuple(),
                signing_key_file=None if rid not in self.passphrases else str(self.passphrases[rid]),
                tlog=str(self.out / "mavlink" / f"robot{rid}.tlog") if self.gcs.endpoint != "none" else None,
                tlog_epoch_s=run_mcap.RUN_EPOCH_NS / 1e9 if self.clock == "lockstep" else None,
                stats=str(self.out / f"firmware{rid}.json"),
            )
            cfg = firmware_config(
                self.fw_sc, rid, wiring, self.clock, rt_priority=FIRMWARE_RT_PRIORITY, phase_s=phase_of(self.sc, rid)
            )
            path = self.out / "config" / f"robot{rid}.json"
            path.write_text(cfg.to_json())
            fws.append(self._spawn(f"firmware {rid}", ["-m", "firmware", "--config", str(path)], robot=rid, host=host))
        self.firmwares = fws
        self._await_ready(fws)
        # Realtime: the world's clock starts now. If robot_sim is gone (a lockstep world already
        # over, or a death), supervision says which.
        _say(sim, "go")
        self.go_wall_s = time.time()
        self._tell_recorder(f"go {'-' if self.clock == 'lockstep' else repr(self.go_wall_s)}")
        self.startup_s = time.monotonic() - self.started_s
        others = [c for c in (self.listener, self.recorder) if c is not None]
        measured = [*self.children, *self.infra, *others]
        self.cpu.start((c.proc.pid for c in measured), {c.proc.pid: c.name for c in measured})
        self.host.start()
        for f in self.sc.faults:
            if f.kind == "freeze":
                threading.Thread(target=self._freeze, args=(f,), daemon=True).start()
        for part, cut in self.link_plan:
            threading.Thread(target=self._cut_links, args=(part, cut), daemon=True).start()

    def _open_recording(self) -> None:
        """run.mcap, written by a process of its own that follows the run's files (hil.record.recorder).
        Lockstep: the fixed run epoch (the same run, the same file); realtime: the wall at "go"."""
        arg = self._scenario_for_children()
        argv = ["-m", "hil.record.recorder", f"--out={self.out}", f"--scenario={arg}", f"--duration={self.sc.duration_s}",
                f"--clock={self.clock}", f"--transport={self.transport}", f"--seed={self.sc.network.seed}"]  # fmt: skip
        if self.live_port is not None:
            argv += [f"--live={self.live_port}", f"--live-host={self.live_host}"]
        self.recorder = self._spawn("recorder", argv, RECORDER_RT_PRIORITY, listed=False)
        self._await_ready([self.recorder])
        self._live_port = self.recorder.marks.get("ready", {}).get("live_port")

    def _tell_recorder(self, line: str) -> None:
        _say(self.recorder, line)  # if it died, the report says so (finish_recording)

    @property
    def live_url(self) -> str | None:
        return None if self._live_port is None else f"ws://{self.live_host}:{self._live_port}"

    def finish_recording(self) -> None:
        """After every process has ended and the listener has drained: the rest of the recording."""
        rec = self.recorder
        if rec is None:
            return
        self.recorder = None
        deaths = {str(k): v for k, v in self._deaths().items()}
        _say(rec, f"stop {json.dumps(deaths)}")
        try:
            rec.proc.wait(timeout=RECORDER_FINISH_S)
        except subprocess.TimeoutExpired:
            _terminate([rec])
        summary = rec.marks.get("summary", {}).get("summary")
        if summary is None:
            why = " | ".join(rec.stderr_tail[-3:]) or f"exit {rec.proc.returncode}"
            summary = {"path": "run.mcap", "error": f"the recorder ended without finishing the file: {why}"}
        self.recording = summary

    # -- credentials -------------------------------------------------------------------------
    def _make_keys(self) -> None:
        """A fresh CA and every robot's (and router's) certificate for this run, in DIR/keys
        (hil.net.keys; the CA's own key is never written), and each robot's MAVLink passphrase."""
        if self.gcs.signing_secret_file is not None:
            (self.out / "keys").mkdir(mode=0o700, exist_ok=True)
            secret = Path(self.gcs.signing_secret_file).read_text().strip()
            self.passphrases = keys.write_passphrases(self.out / "keys", secret, self.ids)
        if self.insecure:
            return
        routers = {} if self.net is None else {h.index: ["127.0.0.1", h.radio_addr] for h in self.net.hosts}
        self.keys = keys.make(self.out / "keys", self.fleet, self.ids, router_addresses=routers)

    def _tls(self, rid: int) -> ZenohTlsSection | None:
        if self.keys is None:
            return None
        mine = self.keys.robots[rid]
        return ZenohTlsSection(str(self.keys.ca), str(mine.cert), str(mine.key))

    def _router_tls_args(self, h: Host) -> list[str]:
        if self.keys is None or self.net is None:
            return []
        mine = self.keys.routers[h.index]
        return [f"--fleet={self.fleet}", f"--name={router_name(h.index)}", f"--tls-ca={self.keys.ca}",
                f"--tls-cert={mine.cert}", f"--tls-key={mine.key}", *(f"--robot={r}" for r in self.ids),
                *(f"--router={router_name(o.index)}" for o in self.net.hosts if o is not h)]  # fmt: skip

    # -- several hosts -------------------------------------------------------------------------
    def _rig_addr(self, rid: int) -> str:
        """Where robot_sim reaches a robot's computer: loopback, or its host's rig address."""
        return "127.0.0.1" if self.net is None else self.net.host_of(rid).rig_addr

    def _gcs_endpoint(self) -> tuple[str, int] | None:
        """The ground station as the firmwares see it: on other hosts, through the relay."""
        return self.relay_addr if self.relay_addr is not None else self.gcs.endpoint_tuple()

    def _start_hosts(self, zenoh_ports: dict[int, int]) -> None:
        """The namespaces and both bridges, a CAN gateway at each end of every robot's bus, a
        zenoh router per host (routers connected to each other over the radio), the GCS relay."""
        self.net = net = HostNetwork(self.tag, self.groups)
        net.create()
        self._make_keys()
        proto = "tcp" if self.insecure else "tls"
        gw_ports = dict(zip(self.ids, free_ports(len(self.ids))))
        self.router_port = zenoh_ports[self.ids[0]]  # each host's own namespace: one number serves all
        bus_of = dict(zip(self.ids, self.buses))
        (self.out / "hosts").mkdir(exist_ok=True)

        def gateway(name: str, robots: tuple[int, ...] | list[int], host: Host | None) -> Child:
            """One end of each of these robots' CAN-over-UDP links: the rig's (host None) or a host's."""
            spec = []
            for rid in robots:
                rig, robot = [net.rig_gateway, gw_ports[rid]], [net.host_of(rid).rig_addr, gw_ports[rid]]
                local, remote = (rig, robot) if host is None else (robot, rig)
                spec.append(
                    {"interface": bus_of[rid].interface, "channel": bus_of[rid].channel, "local": local, "remote": remote}
                )
            path = self.out / "hosts" / f"gateway-{'rig' if host is None else f'h{host.index}'}.json"
            path.write_text(json.dumps(spec, indent=1))
            return self._spawn(name, ["-m", "hil.canbus.gateway", "--spec", str(path)], MONITOR_RT_PRIORITY[self.clock],
                               host=host, infra=True)  # fmt: skip

        waiting = [gateway("CAN gateway (rig)", self.ids, None)]
        for h in net.hosts:
            waiting.append(gateway(f"CAN gateway (host {h.index})", h.robots, h))
            others = [f"--connect={proto}/{o.radio_addr}:{self.router_port}" for o in net.hosts if o.index < h.index]
            waiting.append(self._spawn(
                f"zenoh router (host {h.index})",
                ["-m", "hil.net.zenoh_router", f"--listen={proto}/127.0.0.1:{self.router_port}",
                 f"--listen={proto}/{h.radio_addr}:{self.router_port}", *others, *self._router_tls_args(h)],
                host=h, infra=True,
            ))  # fmt: skip
        ep = self.gcs.endpoint_tuple()
        if ep is not None:
            host_ip = "127.0.0.1" if ep[0] == "localhost" else ep[0]
            self.relay_addr = (net.rig_gateway, free_ports(1)[0])
            self.relay = UdpRelay(self.relay_addr, (host_ip, ep[1]))
            self.relay.start()
        self._await_ready(waiting)

    def _cut_links(self, part: Any, cut: list[int]) -> None:
        """A link-mode partition: the cut-off hosts' radio veths down from start_s to end_s."""
        assert self.net is not None and self.go_wall_s is not None
        set_realtime_priority(PLAN_RT_PRIORITY)  # this thread, and the `ip` it forks
        hosts = [self.net.hosts[k] for k in cut]
        for t_s, up in ((part.start_s, False), (part.end_s, True)):
            time.sleep(max(0.0, self.go_wall_s + t_s - time.time()))
            if self._stopping:
                return
            for h in hosts:
                self.net.set_radio(h, up)
            self.link_events.append({"t_s": t_s, "wall_s": time.time(), "hosts": cut, "link": "up" if up else "down"})

    def _await_ready(self, children: list[Child]) -> None:
        deadline = time.monotonic() + READY_TIMEOUT_S
        for c in children:
            while not c.ready.wait(0.1):
                if c.proc.poll() is not None:
                    raise RuntimeError(f"{c.name} exited during start-up ({c.proc.returncode}): {' | '.join(c.stderr_tail[-3:])}")
                if time.monotonic() > deadline:
                    why = " | ".join(c.stderr_tail[-3:]) or "no message"
                    raise RuntimeError(f"{c.name} not ready within {READY_TIMEOUT_S} s: {why}")

    # -- supervise ---------------------------------------------------------------------------
    def sim_progress(self) -> dict[str, Any] | None:
        return None if self.sim is None else self.sim.marks.get("tick")

    def _sample_resources(self) -> None:
        if self._cpu_done:
            return
        self.cpu.sample()
        for c in self.children:
            rss = resources.peak_rss_mib(c.proc.pid)
            if rss is not None:
                self.rss_peak_mib[c.name] = max(rss, self.rss_peak_mib.get(c.name, 0.0))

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
                    self._tell_recorder(f"finished {c.robot}")  # its bus's SYNCs have ended: it holds no batch up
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
    def _sim_time(self, wall_s: float) -> float | None:
        return None if self.sim is None or self.sim.clock is None else self.sim.clock.sim_time_at(wall_s)

    def _on_fault(self, child: Child, line: dict[str, Any]) -> None:
        """A firmware's first fault line (its reader thread): when, in sim time, and why."""
        rid = child.robot
        assert rid is not None
        if self.clock == "lockstep":
            t_s = line.get("fault_t_s")
        else:  # the firmware's control time is the wall clock: robot_sim's clock maps it
            t_s = self._sim_time(float(line.get("fault_t_s") or line.get("wall_s") or line["_rx_wall_s"]))
        planned = any(f.robot == rid and f.kind in ("drive_fault", "freeze", "can_loss") for f in self.sc.faults)
        self.faults_seen[rid] = {"t_s": t_s, "why": line["fault"], "planned": planned, "wall_s": line.get("wall_s")}
        when = "?" if t_s is None else f"{t_s:.2f}"
        self.events.append(f"robot {rid} {'fault (planned)' if planned else 'FAULT'} at t = {when} s: {line['fault']}")

    def _ended(self, c: Child) -> bool:
        return c.proc.poll() is not None or c.robot in self.faults_seen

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
        _say(self.sim, "end")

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
        if rc == EXIT_FAULT:  # it ran its ticks to the end, in fault (a drive faulted or fell silent)
            self.fates[rid] = self._in_fault(rid, why)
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
            _say(self.sim, f"dead {rid}")  # if robot_sim is gone too, supervision sees to that

    def _in_fault(self, rid: int, why: str) -> dict[str, Any]:
        """The fate of a firmware that ran to the end in fault: planned if the scenario faulted
        that robot's drives, froze it or made its bus lossy; t_s is then when that began, else
        when the firmware latched the fault (in sim time), with whose fault it looks like."""
        plan = next((f for f in self.sc.faults if f.robot == rid and f.kind in ("drive_fault", "freeze", "can_loss")), None)
        seen = self.faults_seen.get(rid, {})
        fate: dict[str, Any] = {
            "fate": "ended in fault (planned)" if plan else "ended in fault (unplanned)",
            "exit_code": EXIT_FAULT,
            "t_s": plan.at_s if plan else seen.get("t_s"),
            "why": None if plan else why,
        }
        if plan is None:
            fate["attribution"] = attribution.fault_cause(
                why, seen.get("wall_s"), [w for w in self._sim_stats().get("watchdog", []) if w["robot"] == rid],
                self._firmware_stalls.get(rid, []), self.host, self._sim_stats().get("stalls", []),
            )  # fmt: skip
        return fate

    def _sim_stats(self) -> dict[str, Any]:
        """robot_sim's own figures (robot_sim.loop_health), as it last wrote them."""
        try:
            return json.loads((self.out / "robot_sim.json").read_text())
        except (OSError, ValueError):
            return {}

    def _deaths(self) -> dict[int, dict[str, Any]]:
        """The fates, a realtime kill's time taken from the firmware's last words (its wall clock
        mapped to sim time through robot_sim's progress)."""
        out = {}
        for rid, f in self.fates.items():
            f = dict(f)
            child = next(c for c in self.children if c.robot == rid)
            last = child.marks.get("kill")
            if last is not None and self.clock == "realtime":
                f["t_s"] = self._sim_time(last["wall_s"])
            out[rid] = f
        return out

    @property
    def unplanned_deaths(self) -> list[str]:
        return [
            f"robot {rid} {f['fate']} (exit {f['exit_code']}): {f['why']}"
            for rid, f in self.fates.items()
            if not f["fate"].endswith("(planned)")
        ]

    def stop(self) -> None:
        """End every process this bench started, by pid: SIGTERM, then SIGKILL after 5 s."""
        self._stopping = True
        self.host.stop()
        _terminate(self.children)
        self._stop_listener()
        self._stop_hosts()
        self.finish_recording()  # every log is complete now
        self._release_reaper()

    def _stop_listener(self) -> None:
        """Let the listener read what is still queued (a fast lockstep run outpaces it) and close
        its logs; SIGTERM only if it does not within its drain limit."""
        lst = self.listener
        if lst is None or lst.proc.poll() is not None:
            return
        try:
            assert lst.proc.stdin is not None
            lst.proc.stdin.write("stop\n")
            lst.proc.stdin.flush()
            lst.proc.wait(timeout=130.0)
        except (OSError, subprocess.TimeoutExpired):
            _terminate([lst])

    def can_counters(self) -> tuple[dict[str, Any], str]:
        """The listener's last counters per bus, and how it ended."""
        lst = self.listener
        if lst is None:
            return {}, "not started"
        last = lst.marks.get("final") or lst.marks.get("counts") or {}
        counts = last.get("final", last.get("counts", {}))
        rc = lst.proc.poll()
        if "final" in last and rc == 0:
            return counts, "ok"
        return counts, f"died (exit {rc}): logs and counts end at its last flush"

    def _stop_hosts(self) -> None:
        """Gateways and routers after everything that used them, then the namespaces and
        bridges; each step also when an earlier one failed half-way (Ctrl-C during start-up)."""
        _terminate(self.infra)
        if self.relay is not None:
            self.relay.close()
            self.relay = None
        if self.net is not None:
            self.net.remove()

    # -- report ------------------------------------------------------------------------------
    def security(self) -> dict[str, Any]:
        """What protected this run's links (the live view and report.json say it)."""
        return {
            "zenoh": "insecure (plain tcp, no authentication, no access control)" if self.insecure
            else "mutual TLS (per-run CA, a certificate per robot) + access control",
            "mavlink": "signed (a key per robot, from the fleet secret)" if self.passphrases else "unsigned",
            "keys": None if self.keys is None else str(self.keys.dir),
        }  # fmt: skip

    def resources(self, ticks: int) -> dict[str, Any]:
        """Start-up, CPU of the world's loop over every process, and peak memory (hil.run.resources).
        ``cpu_per_robot_tick_ms`` is the fleet's (firmwares, robot_sim, the CAN listener, gateways
        and routers, the bench): what the fleet costs whether recorded or not; the recorder's own
        share is in ``cpu_share_pct`` and in ``cpu_per_robot_tick_ms_with_recorder``."""
        robot_ticks = len(self.ids) * ticks
        fw = [v for k, v in self.rss_peak_mib.items() if k.startswith("firmware")]
        fleet = self.cpu.total_without(("recorder",))
        return {
            "startup_s": self.startup_s,
            "cpu_loop_s": fleet,
            "cpu_per_robot_tick_ms": 1e3 * fleet / robot_ticks if robot_ticks else None,
            "cpu_per_robot_tick_ms_with_recorder": 1e3 * self.cpu.total_s / robot_ticks if robot_ticks else None,
            "cpu_share_pct": self.cpu.shares(),  # of one core, per process, over the world's loop
            "rss_peak_mib": dict(sorted(self.rss_peak_mib.items())),
            "firmware_rss_peak_mib_max": max(fw, default=None),
        }

    def collect(self) -> dict[str, Any]:
        try:
            rec, faults, wall_s, partial = run_files.truth(self.out, self.ids, self.sc.dt_s, self.failure)
        except run_files.NoTruth as e:
            raise RuntimeError(str(e)) from None
        seconds = rec.t[-1] if rec.t else 0.0
        loop, zen, gcs, net = run_files.firmware_stats(self.out, self.ids, rec)
        self._firmware_stalls = {int(rid): lp.get("stalls", []) for rid, lp in loop.items()}
        rep = report.write(self.sc, rec, "hil", self.out, recording=self.recording)
        rep["loop"] = loop
        rep["robot_sim"] = self._sim_stats()  # its own world loop's lateness, beside the firmwares'
        rep["host"] = self.host.summary() | {"stall_causes": attribution.stall_causes(loop, self.host)}
        if self.ended_early is not None:
            rep["ended_early"] = self.ended_early
        counts, listener = self.can_counters()
        rep["can"] = {str(rid): monitor.summary(counts[b.label], seconds) | {"bus": b.label}
                      for rid, b in zip(self.ids, self.buses) if b.label in counts}  # fmt: skip
        rep["can_listener"] = listener
        rep["zenoh"] = zen
        if net:
            rep["network"] = net  # the simulated radio, per receiver: dropped, of which partitioned, delayed
        if gcs:
            rep["gcs"] = gcs
        for rid, lp in loop.items():  # a realtime firmware told to stop at the end exits in fault then
            if lp["fault"] is not None and int(rid) not in self.fates:
                self.fates[int(rid)] = self._in_fault(int(rid), lp["fault"])
        if self.sc.faults or self.fates:
            missing = {int(rid): lp.get("missing", []) for rid, lp in loop.items()}
            to_sim = self._sim_time if self.clock == "realtime" else (lambda t: t)
            rep["fates"] = fates.fates(self.sc, rec, self._deaths(), missing, to_sim)
        if self.net is not None:
            gw = [c.marks["stats"] for c in self.infra if c.name.startswith("CAN gateway") and "stats" in c.marks]
            rep["hosts"] = {
                "n": len(self.net.hosts),
                "placement": {h.netns: list(h.robots) for h in self.net.hosts},
                "radio": {h.netns: h.radio_addr for h in self.net.hosts},
                "link_events": [e | {"sim_t_s": self._sim_time(e["wall_s"])} for e in self.link_events],
                "gateways": [s for m in gw for s in m["stats"]],
            }
        if partial is not None:
            rep["partial"] = partial
        rep["security"] = self.security()
        rep["transport"] = self.transport
        rep["clock"] = self.clock
        rep["failure"] = self.failure
        rep["sim_faults"] = faults
        rep["wall_s"] = wall_s  # the world's loop, start-up excluded
        rep["resources"] = self.resources(len(rec.t) - 1)
        rep["realtime_factor"] = seconds / wall_s if wall_s > 0 else None
        if self.compare:
            ref = reference.run(self.sc)
            rep["fidelity"] = fidelity.compare(self.sc, rec, ref)
            if ref.not_played:
                rep["fidelity"]["faults_not_played_by_reference"] = ref.not_played
            fidelity.plot(self.sc, rec, ref, rep["fidelity"], self.out / "fidelity.png")
        (self.out / "report.json").write_text(json.dumps(rep, indent=2) + "\n")
        return rep


def _say(c: Child | None, line: str) -> None:
    """A line to a child's stdin, if it is still there to read it."""
    if c is not None and c.proc.poll() is None and c.proc.stdin is not None:
        try:
            c.proc.stdin.write(line + "\n")
            c.proc.stdin.flush()
        except OSError:
            pass  # it has just gone: supervision (or the report) says so


def _terminate(children: list[Child], grace_s: float = 5.0) -> None:
    """End these processes by pid: SIGTERM, then SIGKILL for any still there after grace_s."""
    for c in children:
        if c.proc.poll() is None:
            c.proc.send_signal(signal.SIGCONT)  # a frozen one must run to hear SIGTERM
            c.proc.send_signal(signal.SIGTERM)
    deadline = time.monotonic() + grace_s
    for c in children:
        try:
            c.proc.wait(timeout=max(0.0, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            c.proc.kill()
            c.proc.wait()


def _link_partitions(sc: Scenario, clock: str, hosts: int) -> list[tuple[int, Any]]:
    """(index, partition) of the link-mode partitions, or BusError if this run cannot play them."""
    out = [(k, p) for k, p in enumerate(sc.network.partitions) if p.mode == "link"]
    if out and not hosts:
        raise BusError(
            f"network.partitions[{out[0][0]}].mode = 'link' takes a host's radio link down: it needs fleet run --hosts N"
        )
    if out and clock == "lockstep":
        raise BusError(f"network.partitions[{out[0][0]}].mode = 'link' needs --clock realtime: a link really down is "
                       "noticed on the wall clock (zenoh's 1 s lease), which lockstep makes elastic")  # fmt: skip
    return out


def _plan_links(parts: list[tuple[int, Any]], groups: list[tuple[int, ...]], ids: list[int]) -> list[tuple[Any, list[int]]]:
    """Which hosts each link-mode partition takes off the radio. Pulling a host's cable cuts it
    off from all the others, so every group but one must be exactly whole hosts' robots, one host
    each; the one group spanning several hosts (or the robots in no group) keeps its links."""
    plan = []
    for k, p in parts:
        listed = set().union(*p.groups)
        rest = frozenset(set(ids) - listed)
        sides = [g for g in (*p.groups, rest) if g]
        host_sets = []
        for g in sides:
            hs = {h for h, members in enumerate(groups) if set(members) & g}
            split = [h for h in hs if not set(groups[h]) <= g]
            if split:
                raise BusError(
                    f"network.partitions[{k}].groups: host {split[0]} (robots {list(groups[split[0]])}) would be split; "
                    f"a link partition cuts whole hosts off (--hosts places robots as {[list(g) for g in groups]})"
                )
            host_sets.append(sorted(hs))
        multi = [hs for hs in host_sets if len(hs) > 1]
        if len(multi) > 1:
            raise BusError(f"network.partitions[{k}].groups: only one side may span several hosts (one cable per host)")
        keep = multi[0] if multi else host_sets[0]
        plan.append((p, sorted(h for hs in host_sets if hs is not keep for h in hs)))
    return plan


def sim_faults(sc: Scenario) -> list[tuple[int, int, int, str, int, float]]:
    """The planned faults robot_sim plays, in its spec's terms (robot_sim.server.SimOptions.faults)."""
    node = {"left": LEFT_NODE, "right": RIGHT_NODE}
    out = []
    for f in sc.faults:
        if f.kind in ("drive_fault", "sensor_dropout", "can_loss"):
            start = f.tick(sc.dt_s)
            value = f.ratio if f.kind == "can_loss" else DRIVE_FAULT_EMCY
            out.append((f.robot, start, start + round(f.duration_s / sc.dt_s), f.kind, node[f.drive], value))
    return out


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
    sc: Scenario,
    scenario_arg: str,
    out: Path,
    clock: str,
    transport: str,
    on_progress: Any = None,
    gcs: GcsOptions = GcsOptions(),
    on_robot_failure: str = "continue",
    hosts: int = 0,
    insecure: bool = False,
    live_port: int | None = None,
    compare: bool = False,
    record: bool = True,
    live_host: str = run_mcap.LIVE_HOST,
) -> RunResult:
    bench = Bench(
        sc, scenario_arg, out, clock, transport, gcs=gcs, on_robot_failure=on_robot_failure, hosts=hosts, insecure=insecure,
        live_port=live_port, compare=compare, record=record, live_host=live_host,
    )  # fmt: skip

    def on_sigint(*_: object) -> None:
        bench.failure = bench.failure or "interrupted (Ctrl-C)"  # supervise() returns on a failure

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
    return RunResult(rep, out, failure, code)
