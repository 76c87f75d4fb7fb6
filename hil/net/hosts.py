"""Several hosts on one machine: network namespaces the bench makes, joined by veth links on
bridges of its own, and removed again (docs/architecture.md §1.1).

Two networks, as on a real HIL rig:
- the *radio* (bridge ``<tag>r``): the robots' own network, which zenoh's routers use between
  hosts. A link-mode partition takes a host's veth on it down.
- the *rig* (bridge ``<tag>h``, address .254 in the root namespace): what joins each robot
  computer to the simulator — its CAN bus through a CAN-over-UDP gateway, the MAVLink sensor link,
  and the ground station. It is never partitioned: a real rig's wiring is not the radio.

Names carry the bench's tag (``cf<pid>``) so two benches never meet; the addresses are two free
/24s of 10.0.0.0/8 that no interface of this machine uses. Everything made is remembered and
removed by ``remove`` (deleting a namespace deletes the veth ends inside it and so their peers).
"""

from __future__ import annotations

import ipaddress
import os
import shutil
import subprocess
from dataclasses import dataclass, field

from hil.canbus.buses import BusError

_SUBNET_BASE = (10, 213)  # the first candidate /24 is 10.213.x.0; later ones step on from there


@dataclass(frozen=True)
class Host:
    index: int
    netns: str
    robots: tuple[int, ...]
    radio_addr: str  # on the radio bridge
    rig_addr: str  # on the rig bridge
    radio_link: str  # the root side of its radio veth: down = the host is off the radio

    def exec_prefix(self) -> list[str]:
        return ["ip", "netns", "exec", self.netns]


def placement(robot_ids: list[int], n: int) -> list[tuple[int, ...]]:
    """Robots in contiguous blocks of the scenario's order, as even as they go."""
    if not 1 <= n <= len(robot_ids):
        raise BusError(f"--hosts {n}: between 1 and the number of robots ({len(robot_ids)})")
    return [tuple(robot_ids[k * len(robot_ids) // n : (k + 1) * len(robot_ids) // n]) for k in range(n)]


def _run(*argv: str) -> None:
    r = subprocess.run(list(argv), capture_output=True, text=True)
    if r.returncode != 0:
        raise BusError(f"{' '.join(argv)}: {r.stderr.strip() or r.returncode}")


def _used_networks() -> list[ipaddress.IPv4Network]:
    out = subprocess.run(["ip", "-o", "-4", "addr", "show"], capture_output=True, text=True).stdout
    nets = []
    for line in out.splitlines():
        parts = line.split()
        if "inet" in parts:  # -4: IPv4 addresses only
            nets.append(ipaddress.IPv4Interface(parts[parts.index("inet") + 1]).network)
    return nets


def free_subnets(n: int, seed: int) -> list[ipaddress.IPv4Network]:
    """n /24s of 10.0.0.0/8 overlapping nothing this machine has an address in."""
    used = _used_networks()
    found: list[ipaddress.IPv4Network] = []
    for k in range(4096):
        b = _SUBNET_BASE[1] + (k // 256)
        c = (seed + k) % 256
        net = ipaddress.IPv4Network(f"{_SUBNET_BASE[0]}.{b}.{c}.0/24")
        if b > 254 or any(net.overlaps(u) for u in used + found):
            continue
        found.append(net)
        if len(found) == n:
            return found
    raise BusError("no free 10.x.y.0/24 for the hosts' networks")


def check_can_make_hosts() -> None:
    if os.geteuid() != 0:
        raise BusError("--hosts needs root: the bench makes network namespaces, veth links and bridges (run as root)")
    if shutil.which("ip") is None:
        raise BusError("--hosts needs ip(8): install iproute2")


@dataclass
class HostNetwork:
    tag: str  # cf<pid>: every name made starts with it
    groups: list[tuple[int, ...]]  # robots per host
    hosts: list[Host] = field(default_factory=list)
    rig_gateway: str = ""  # the root namespace's address on the rig bridge
    _made: list[tuple[str, str]] = field(default_factory=list)  # ("netns" | "link", name), in order

    @property
    def radio_bridge(self) -> str:
        return f"{self.tag}r"

    @property
    def rig_bridge(self) -> str:
        return f"{self.tag}h"

    def host_of(self, robot: int) -> Host:
        return next(h for h in self.hosts if robot in h.robots)

    def create(self) -> None:
        check_can_make_hosts()
        radio, rig = free_subnets(2, os.getpid())
        try:
            for br in (self.radio_bridge, self.rig_bridge):
                _run("ip", "link", "add", br, "type", "bridge")
                self._made.append(("link", br))
                _run("ip", "link", "set", br, "up")
            self.rig_gateway = str(rig[254])
            _run("ip", "addr", "add", f"{self.rig_gateway}/24", "dev", self.rig_bridge)
            for k, robots in enumerate(self.groups):
                ns = f"{self.tag}-h{k}"
                _run("ip", "netns", "add", ns)
                self._made.append(("netns", ns))
                _run("ip", "-n", ns, "link", "set", "lo", "up")
                host = Host(k, ns, robots, str(radio[k + 1]), str(rig[k + 1]), f"{self.tag}r{k}")
                for bridge, root_end, inner, addr in (
                    (self.radio_bridge, host.radio_link, "radio0", host.radio_addr),
                    (self.rig_bridge, f"{self.tag}h{k}", "rig0", host.rig_addr),
                ):
                    _run("ip", "link", "add", root_end, "type", "veth", "peer", "name", inner, "netns", ns)
                    self._made.append(("link", root_end))
                    _run("ip", "link", "set", root_end, "master", bridge, "up")
                    _run("ip", "-n", ns, "addr", "add", f"{addr}/24", "dev", inner)
                    _run("ip", "-n", ns, "link", "set", inner, "up")
                self.hosts.append(host)
        except BusError:
            self.remove()
            raise

    def set_radio(self, host: Host, up: bool) -> None:
        """A host on or off the radio network: its veth's carrier, for real (a cable pulled)."""
        _run("ip", "link", "set", host.radio_link, "up" if up else "down")

    def remove(self) -> None:
        """Everything made, newest first; what is already gone is skipped."""
        delete(list(reversed(self._made)))
        self._made.clear()


def delete(made: list[tuple[str, str]]) -> None:
    """(kind, name) pairs, netns or link, in the order given; what is already gone is skipped."""
    for kind, name in made:
        subprocess.run(["ip", "netns" if kind == "netns" else "link", "delete", name], capture_output=True)


def leftovers(tag: str | None = None) -> dict[str, list[str]]:
    """Namespaces and links named by a bench (cf<pid>...) whose process is gone; given a tag,
    that bench's (its reaper knows it is gone, even while it is still a zombie)."""
    out: dict[str, list[str]] = {"netns": [], "link": []}
    ns = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True).stdout.split("\n")
    links = subprocess.run(["ip", "-o", "link", "show"], capture_output=True, text=True).stdout.splitlines()
    names = [("netns", line.split()[0]) for line in ns if line.strip()]
    names += [("link", line.split(":")[1].strip().split("@")[0]) for line in links]
    for kind, name in names:
        if not name.startswith("cf") or (pid := pid_of(name)) is None:
            continue
        if (f"cf{pid}" == tag) if tag is not None else not os.path.exists(f"/proc/{pid}"):
            out[kind].append(name)
    return out


def pid_of(name: str) -> int | None:
    """The bench's pid in a name it made (cf<pid>...), or None if the name is not one of a bench's."""
    digits = ""
    for ch in name[2:]:
        if not ch.isdigit():
            break
        digits += ch
    return int(digits) if digits and name[2 + len(digits) :][:1] in ("r", "h", "-") else None
