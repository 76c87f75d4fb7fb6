"""Ports for the processes of a run on this machine."""

from __future__ import annotations

import random
import socket
from pathlib import Path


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
