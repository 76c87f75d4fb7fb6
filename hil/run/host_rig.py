"""Several hosts for one run (hil/net/hosts.py): the robots' placement, network namespaces and both
bridges, a CAN-over-UDP gateway at each end of every robot's bus, a zenoh router per host (the
routers joined over the radio), the ground station's relay, and the link-mode partitions played
by taking the cut-off hosts' radio down. The firmwares' simulated radio then leaves those
partitions out (``fw_sc``)."""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import Any

from firmware.runtime.realtime import set_realtime_priority
from hil.canbus.buses import BusError, BusSpec
from hil.net.hosts import Host, HostNetwork, check_can_make_hosts, placement
from hil.net.ports import free_ports
from hil.net.udp_relay import UdpRelay
from hil.run.credentials import RunCredentials
from hil.run.fault_plan import link_partitions, plan_links
from hil.run.processes import MONITOR_RT_PRIORITY, PLAN_RT_PRIORITY, Child, await_ready, terminate
from hil.scenario.schema import Scenario

Spawn = Callable[..., Child]  # Bench._spawn


class HostRig:
    """``hosts`` 0: everything on this machine's loopback (no namespaces; the methods say so)."""

    def __init__(self, sc: Scenario, clock: str, hosts: int, transport: str, tag: str) -> None:
        self.tag, self.clock = tag, clock
        self.ids = [r.id for r in sc.robots]
        self.net: HostNetwork | None = None
        self.infra: list[Child] = []  # gateways and routers: not robots, but the run needs them
        self.link_events: list[dict[str, Any]] = []
        self.relay: UdpRelay | None = None
        self.relay_addr: tuple[str, int] | None = None
        self.router_port = 0
        self.fw_sc = sc  # the scenario the firmwares get
        self.groups: list[tuple[int, ...]] = []
        self.link_plan: list[tuple[Any, list[int]]] = []
        self.transport = transport
        plan = link_partitions(sc, clock, hosts)
        if not hosts:
            return
        check_can_make_hosts()
        if transport == "socketcan":
            raise BusError("--hosts puts each robot's bus on its host's loopback (cfloop), joined to robot_sim by a "
                           "CAN-over-UDP gateway: use --transport loopback (or auto)")  # fmt: skip
        self.transport = "loopback"
        self.groups = placement(self.ids, hosts)
        self.link_plan = plan_links(plan, self.groups, self.ids)
        radio_only = tuple(p for p in sc.network.partitions if p.mode != "link")
        self.fw_sc = replace(sc, network=replace(sc.network, partitions=radio_only))

    def host_of(self, rid: int) -> Host | None:
        return None if self.net is None else self.net.host_of(rid)

    def rig_addr(self, rid: int) -> str:
        """Where robot_sim reaches a robot's computer: loopback, or its host's rig address."""
        return "127.0.0.1" if self.net is None else self.net.host_of(rid).rig_addr

    def create(self) -> None:
        """The namespaces and both bridges (their addresses are then known)."""
        self.net = HostNetwork(self.tag, self.groups)
        self.net.create()

    def start(self, out: Path, buses: list[BusSpec], zenoh_ports: dict[int, int], creds: RunCredentials,
              gcs: tuple[str, int] | None, spawn: Spawn) -> None:  # fmt: skip
        """After create() and the credentials: the gateways, a router per host, the GCS relay."""
        net = self.net
        assert net is not None, "create() first"
        gw_ports = dict(zip(self.ids, free_ports(len(self.ids))))
        self.router_port = zenoh_ports[self.ids[0]]  # each host's own namespace: one number serves all
        bus_of = dict(zip(self.ids, buses))
        (out / "hosts").mkdir(exist_ok=True)

        def gateway(name: str, robots: tuple[int, ...] | list[int], host: Host | None) -> Child:
            """One end of each of these robots' CAN-over-UDP links: the rig's (host None) or a host's."""
            spec = []
            for rid in robots:
                rig, robot = [net.rig_gateway, gw_ports[rid]], [net.host_of(rid).rig_addr, gw_ports[rid]]
                local, remote = (rig, robot) if host is None else (robot, rig)
                bus = bus_of[rid]
                spec.append({"interface": bus.interface, "channel": bus.channel, "local": local, "remote": remote})
            path = out / "hosts" / f"gateway-{'rig' if host is None else f'h{host.index}'}.json"
            path.write_text(json.dumps(spec, indent=1))
            return spawn(name, ["-m", "hil.canbus.gateway", "--spec", str(path)], MONITOR_RT_PRIORITY[self.clock],
                         host=host, infra=True)  # fmt: skip

        proto = creds.proto
        waiting = [gateway("CAN gateway (rig)", self.ids, None)]
        for h in net.hosts:
            waiting.append(gateway(f"CAN gateway (host {h.index})", h.robots, h))
            others = [f"--connect={proto}/{o.radio_addr}:{self.router_port}" for o in net.hosts if o.index < h.index]
            waiting.append(spawn(
                f"zenoh router (host {h.index})",
                ["-m", "hil.net.zenoh_router", f"--listen={proto}/127.0.0.1:{self.router_port}",
                 f"--listen={proto}/{h.radio_addr}:{self.router_port}", *others, *creds.router_args(h, net)],
                host=h, infra=True,
            ))  # fmt: skip
        if gcs is not None:
            host_ip = "127.0.0.1" if gcs[0] == "localhost" else gcs[0]
            self.relay_addr = (net.rig_gateway, free_ports(1)[0])
            self.relay = UdpRelay(self.relay_addr, (host_ip, gcs[1]))
            self.relay.start()
        await_ready(waiting)

    def play_partitions(self, go_wall_s: float, stopping: Callable[[], bool]) -> None:
        for part, cut in self.link_plan:
            threading.Thread(target=self._cut_links, args=(part, cut, go_wall_s, stopping), daemon=True).start()

    def _cut_links(self, part: Any, cut: list[int], go_wall_s: float, stopping: Callable[[], bool]) -> None:
        """A link-mode partition: the cut-off hosts' radio veths down from start_s to end_s."""
        assert self.net is not None
        set_realtime_priority(PLAN_RT_PRIORITY)  # this thread, and the `ip` it forks
        hosts = [self.net.hosts[k] for k in cut]
        for t_s, up in ((part.start_s, False), (part.end_s, True)):
            time.sleep(max(0.0, go_wall_s + t_s - time.time()))
            if stopping():
                return
            for h in hosts:
                self.net.set_radio(h, up)
            self.link_events.append({"t_s": t_s, "wall_s": time.time(), "hosts": cut, "link": "up" if up else "down"})

    def stop(self) -> None:
        """Gateways and routers after everything that used them, then the namespaces and
        bridges; each step also when an earlier one failed half-way (Ctrl-C during start-up)."""
        terminate(self.infra)
        if self.relay is not None:
            self.relay.close()
            self.relay = None
        if self.net is not None:
            self.net.remove()
