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
from dataclasses import replace
from pathlib import Path
from typing import Any

from firmware.io.zenoh_security import router_name
from firmware.runtime.config import ZenohTlsSection
from firmware.runtime.exits import EXIT_FAULT
from firmware.runtime.realtime import set_realtime_priority
from hil.canbus.buses import BusError, resolve
from hil.engine import fates, metrics
from hil.engine.recording import Recording
from hil.net import keys
from hil.net.hosts import Host, HostNetwork, check_can_make_hosts, placement
from hil.net.ports import free_ports
from hil.net.udp_relay import UdpRelay
from hil.record import run_mcap
from hil.run import attribution, host_load, reaper, resources
from hil.run.collect import collect as collect_report
from hil.run.collect import sim_stats
from hil.run.fault_plan import link_partitions, plan_links, sim_faults
from hil.run.options import GcsOptions, RunResult
from hil.run.processes import (
    FIRMWARE_RT_PRIORITY,
    MONITOR_RT_PRIORITY,
    PLAN_RT_PRIORITY,
    RECORDER_RT_PRIORITY,
    SIM_RT_PRIORITY,
    Child,
    await_ready,
    say,
    terminate,
)
from hil.run.reaper_link import ReaperLink
from hil.scenario.build import LEFT_NODE, RIGHT_NODE, Wiring, firmware_config, phase_of
from hil.scenario.build import sim_spec as build_sim_spec
from hil.scenario.schema import REALTIME_ONLY_FAULTS, Scenario
from robot_sim.server import RobotWiring
from robot_sim.spec import dump as dump_sim_spec

RECORDER_FINISH_S = 300.0  # the recorder's last batches after a fast lockstep run (about 2 ms a tick at 32 robots)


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
        link_plan = link_partitions(sc, clock, hosts)
        if hosts:
            check_can_make_hosts()
            if transport == "socketcan":
                raise BusError("--hosts puts each robot's bus on its host's loopback (cfloop), joined to robot_sim by a "
                               "CAN-over-UDP gateway: use --transport loopback (or auto)")  # fmt: skip
            transport = "loopback"
            self.groups = placement(self.ids, hosts)
            self.link_plan = plan_links(link_plan, self.groups, self.ids)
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
        self.reaper.tell(f"pid {proc.pid} {reaper.start_time(proc.pid)}")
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
        self.reaper.start(self.out, self.tag, self._scenario_for_children(), self.sc.duration_s)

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
        if self.groups:
            self._start_hosts(zenoh_ports)
        else:
            self._make_keys()
        if self.record:
            # Before robot_sim starts: in lockstep the world runs as soon as the firmwares do (it
            # waits for no "go"), and a short run can be over before the bench gets that far.
            self._open_recording()
        self._start_sim(hil_ports)
        self._start_firmwares(hil_ports, zenoh_ports)
        self._go()

    def _start_listener(self) -> None:
        """The CAN listener (hil.canbus.listener): every bus logged in candump format, counted."""
        (self.out / "can").mkdir(exist_ok=True)
        logs = {rid: str(self.out / "can" / f"robot{rid}.log") for rid in self.ids}
        buses = [{"label": b.label, "interface": b.interface, "channel": b.channel, "log": logs[rid]}
                 for rid, b in zip(self.ids, self.buses)]  # fmt: skip
        (self.out / "can" / "listener.json").write_text(json.dumps(buses, indent=1))
        prio = MONITOR_RT_PRIORITY[self.clock]
        spec = str(self.out / "can" / "listener.json")
        self.listener = self._spawn("CAN listener", ["-m", "hil.canbus.listener", "--spec", spec, f"--rt-priority={prio}"], prio,
                                    listed=False)  # fmt: skip
        await_ready([self.listener])

    def _start_sim(self, hil_ports: dict[int, int]) -> None:
        """robot_sim, on its spec (robot_sim.spec): the world and every robot's wiring."""
        wiring = [RobotWiring(rid, b.interface, b.channel, self._rig_addr(rid), hil_ports[rid], LEFT_NODE, RIGHT_NODE)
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
            host = None if self.net is None else self.net.host_of(rid)
            wiring = self._firmware_wiring(rid, b, host, hil_ports[rid], zenoh_ports)
            cfg = firmware_config(
                self.fw_sc, rid, wiring, self.clock, rt_priority=FIRMWARE_RT_PRIORITY, phase_s=phase_of(self.sc, rid)
            )
            path = self.out / "config" / f"robot{rid}.json"
            path.write_text(cfg.to_json())
            self.firmwares.append(self._spawn(f"firmware {rid}", ["-m", "firmware", "--config", str(path)], robot=rid, host=host))
        await_ready(self.firmwares)

    def _firmware_wiring(self, rid: int, bus: Any, host: Host | None, sensor_port: int, zenoh_ports: dict[int, int]) -> Wiring:
        """Where robot rid's links go in this run: its bus, its sensor link, its zenoh peers (one
        host) or its host's router (several), the ground station, its files."""
        proto = "tcp" if self.insecure else "tls"
        if host is None:  # one host: peers, each listening on loopback and connecting to all
            listen = (f"{proto}/127.0.0.1:{zenoh_ports[rid]}",)
            connect = tuple(f"{proto}/127.0.0.1:{zenoh_ports[j]}" for j in self.ids if j != rid)
            mode, routers = "peer", ()
        else:  # a client of its host's router only
            listen, connect, mode = (), (f"{proto}/127.0.0.1:{self.router_port}",), "client"
            routers = () if self.insecure else (router_name(host.index),)
        return Wiring(
            can_interface=bus.interface,
            can_channel=bus.channel,
            sensor_port=sensor_port,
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

    def _go(self) -> None:
        """Realtime: the world's clock starts now (if robot_sim is gone — a lockstep world already
        over, or a death — supervision says which); the meters and the planned acts start with it."""
        say(self.sim, "go")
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
        await_ready([self.recorder])
        self._live_port = self.recorder.marks.get("ready", {}).get("live_port")

    def _tell_recorder(self, line: str) -> None:
        say(self.recorder, line)  # if it died, the report says so (finish_recording)

    @property
    def live_url(self) -> str | None:
        return None if self._live_port is None else f"ws://{self.live_host}:{self._live_port}"

    def finish_recording(self) -> None:
        """After every process has ended and the listener has drained: the rest of the recording."""
        rec = self.recorder
        if rec is None:
            return
        self.recorder = None
        deaths = {str(k): v for k, v in self.deaths().items()}
        say(rec, f"stop {json.dumps(deaths)}")
        try:
            rec.proc.wait(timeout=RECORDER_FINISH_S)
        except subprocess.TimeoutExpired:
            terminate([rec])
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
        await_ready(waiting)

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
    def sim_time(self, wall_s: float) -> float | None:
        return None if self.sim is None or self.sim.clock is None else self.sim.clock.sim_time_at(wall_s)

    def _on_fault(self, child: Child, line: dict[str, Any]) -> None:
        """A firmware's first fault line (its reader thread): when, in sim time, and why."""
        rid = child.robot
        assert rid is not None
        if self.clock == "lockstep":
            t_s = line.get("fault_t_s")
        else:  # the firmware's control time is the wall clock: robot_sim's clock maps it
            t_s = self.sim_time(float(line.get("fault_t_s") or line.get("wall_s") or line["_rx_wall_s"]))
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
        if rc == EXIT_FAULT:  # it ran its ticks to the end, in fault (a drive faulted or fell silent)
            self.fates[rid] = self.in_fault(rid, why)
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
                why, seen.get("wall_s"), [w for w in sim_stats(self.out).get("watchdog", []) if w["robot"] == rid],
                self.firmware_stalls.get(rid, []), self.host, sim_stats(self.out).get("stalls", []),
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

    def stop(self) -> None:
        """End every process this bench started, by pid: SIGTERM, then SIGKILL after 5 s."""
        self._stopping = True
        self.host.stop()
        terminate(self.children)
        self._stop_listener()
        self._stop_hosts()
        self.finish_recording()  # every log is complete now
        self.reaper.release()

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
            terminate([lst])

    def _stop_hosts(self) -> None:
        """Gateways and routers after everything that used them, then the namespaces and
        bridges; each step also when an earlier one failed half-way (Ctrl-C during start-up)."""
        terminate(self.infra)
        if self.relay is not None:
            self.relay.close()
            self.relay = None
        if self.net is not None:
            self.net.remove()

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
