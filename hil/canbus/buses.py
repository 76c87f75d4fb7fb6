"""CAN buses for the bench: SocketCAN vcan where the kernel has it, else the loopback-only
``cfloop`` bus; ``fleet vcan up N`` / ``fleet vcan down`` manage vcan links with ip(8)."""

from __future__ import annotations

import shutil
import socket
import subprocess
from dataclasses import dataclass

TRANSPORTS = ("auto", "socketcan", "loopback")  # python-can "virtual" is in-process only: unit tests
VCAN_PREFIX = "vcan"


class BusError(RuntimeError):
    pass


@dataclass(frozen=True)
class BusSpec:
    interface: str  # python-can interface name
    channel: str

    @property
    def label(self) -> str:
        return f"{self.interface}:{self.channel}"


def kernel_has_socketcan() -> bool:
    try:
        s = socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW)
    except (OSError, AttributeError):
        return False
    s.close()
    return True


def link_exists(name: str) -> bool:
    return subprocess.run(["ip", "link", "show", name], capture_output=True).returncode == 0


def vcan_up(n: int) -> list[str]:
    """Create and bring up vcan0..vcan{n-1} (existing ones are left as they are)."""
    if shutil.which("ip") is None:
        raise BusError("ip(8) not found: install iproute2")
    made = []
    for i in range(n):
        name = f"{VCAN_PREFIX}{i}"
        if not link_exists(name):
            r = subprocess.run(["ip", "link", "add", "dev", name, "type", "vcan"], capture_output=True, text=True)
            if r.returncode != 0:
                raise BusError(f"ip link add {name} type vcan: {r.stderr.strip()} (is the vcan module loaded? `modprobe vcan`)")
            made.append(name)
        r = subprocess.run(["ip", "link", "set", "up", name], capture_output=True, text=True)
        if r.returncode != 0:
            raise BusError(f"ip link set up {name}: {r.stderr.strip()}")
    return made


def vcan_down(names: list[str] | None = None) -> list[str]:
    """Delete the given vcan links, or every vcan<N> link if None."""
    if names is None:
        out = subprocess.run(["ip", "-o", "link", "show", "type", "vcan"], capture_output=True, text=True).stdout
        names = [line.split(":")[1].strip().split("@")[0] for line in out.splitlines() if line.strip()]
    for name in names:
        subprocess.run(["ip", "link", "delete", name], capture_output=True)
    return names


def auto_picks_socketcan(n_buses: int) -> bool:
    """What --transport auto takes: vcan where the kernel has SocketCAN and vcan0.. are there."""
    return kernel_has_socketcan() and all(link_exists(f"{VCAN_PREFIX}{i}") for i in range(n_buses))


def resolve(transport: str, robot_ids: list[int], run_tag: str) -> tuple[str, list[BusSpec]]:
    """(transport actually used, one bus per robot in order)."""
    if transport not in TRANSPORTS:
        raise BusError(f"unknown transport {transport!r} (choose from {', '.join(TRANSPORTS)})")
    if transport == "auto":
        transport = "socketcan" if auto_picks_socketcan(len(robot_ids)) else "loopback"
    if transport == "socketcan":
        if not kernel_has_socketcan():
            raise BusError("this kernel has no SocketCAN (CONFIG_CAN unset): use --transport loopback")
        missing = [f"{VCAN_PREFIX}{i}" for i in range(len(robot_ids)) if not link_exists(f"{VCAN_PREFIX}{i}")]
        if missing:
            raise BusError(f"no such CAN links: {', '.join(missing)} (run `fleet vcan up {len(robot_ids)}`)")
        return transport, [BusSpec("socketcan", f"{VCAN_PREFIX}{i}") for i in range(len(robot_ids))]
    # A run tag in the channel name keeps two benches on one machine off each other's buses.
    return "loopback", [BusSpec("cfloop", f"{run_tag}-robot{rid}") for rid in robot_ids]
