"""Ports for the processes of a run on this machine."""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import random
import socket
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

# A port chosen here is bound by a child seconds later (a 32-robot fleet's last firmware binds its
# zenoh port some 15 s after the choice). In that window a second bench on the machine (make test's
# first part runs two at once) could choose it too: the bind check alone cannot see a port that
# nobody has bound yet. So every choice is also written down, under a lock, for LEASE_S; another
# choice skips the ports a live process has leased. A bench killed before its children bind leaves
# leases that lapse with its pid.
LEASES = Path(tempfile.gettempdir()) / "consensus-fleet-port-leases.json"
LEASE_S = 600.0  # past every start-up limit but the software-emulated VM's (whose network is its own)


def _ephemeral_range() -> tuple[int, int]:
    try:
        lo, hi = Path("/proc/sys/net/ipv4/ip_local_port_range").read_text().split()
        return int(lo), int(hi)
    except (OSError, ValueError):
        return 32768, 60999  # Linux's default


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True  # another user's process
    return True


@contextlib.contextmanager
def _leases() -> Iterator[dict[int, tuple[int, float]]]:
    """The live leases {port: (pid, when)}, under an exclusive lock; what the caller leaves in the
    dict is written back. Where the file cannot be written (a read-only file system), an empty dict
    and nothing kept: the bind check alone, as before leases."""
    try:
        fd = os.open(LEASES, os.O_RDWR | os.O_CREAT, 0o666)
    except OSError:
        yield {}
        return
    with os.fdopen(fd, "r+") as f:
        fcntl.flock(f, fcntl.LOCK_EX)
        try:
            raw = json.loads(f.read() or "{}")
            held = {int(p): (int(pid), float(t)) for p, (pid, t) in raw.items()}
        except (ValueError, TypeError):
            held = {}  # a torn or foreign file: start afresh
        now = time.time()
        live = {p: (pid, t) for p, (pid, t) in held.items() if now - t < LEASE_S and _alive(pid)}
        yield live
        f.seek(0)
        f.truncate()
        f.write(json.dumps({str(p): list(v) for p, v in live.items()}))


def free_ports(n: int) -> list[int]:
    """n loopback ports free for both TCP and UDP, chosen below the kernel's ephemeral range: the
    children bind them a moment later, and in that moment every other socket the bench's
    processes open (bound to port 0) draws from the ephemeral range, so it cannot take one; nor can
    another bench, which sees this one's leases (LEASES)."""
    lo, _ = _ephemeral_range()
    low = max(1024, lo - 12_000)
    rng = random.Random()  # not seeded: two benches on one machine must not pick alike
    ports: list[int] = []
    with _leases() as leased:
        if n > lo - low - len(leased):
            raise RuntimeError(f"{n} ports asked for, and only {lo - low - len(leased)} of {low}..{lo - 1} are not leased")
        while len(ports) < n:
            p = rng.randrange(low, lo)
            if p in ports or p in leased:
                continue
            try:
                for kind in (socket.SOCK_STREAM, socket.SOCK_DGRAM):
                    with socket.socket(socket.AF_INET, kind) as s:
                        s.bind(("127.0.0.1", p))
            except OSError:
                continue  # in use
            ports.append(p)
        now = time.time()
        leased.update({p: (os.getpid(), now) for p in ports})
    return ports
