"""Floods, from a process of their own (an attacker's, or a babbling node's): as many messages as
fast as this machine sends them, at one of a running fleet's inputs.

    python -m hil.perf.flood zenoh  --target tcp/127.0.0.1:7447 [--target ...] --fleet F --count 100000
    python -m hil.perf.flood udp    --target 127.0.0.1:14600 --count 100000    (a sensor or GCS port)
    python -m hil.perf.flood gcs    --listen 127.0.0.1:14550 --count 100000    (answers every vehicle heard)
    python -m hil.perf.flood can    --interface cfloop --channel cf1-robot1 --count 100000 [--skip 0x181 ...]

What is sent: zenoh: states on the leader's key that no plausibility check passes, interleaved
with states of robot ids outside the fleet on the fleet-rate key every robot hears; UDP: random
bytes, and MAVLink 2 packets of the messages the firmware handles (COMMAND_LONG, PARAM_SET, ODOMETRY, OBSTACLE_DISTANCE) with
random fields, unsigned; CAN: frames with random identifiers (except --skip: the robot's own
COB-IDs, so that what is measured is load, not forged feedback) and random data.
Prints one JSON line: {"kind", "sent", "seconds"}.
"""

from __future__ import annotations

import argparse
import json
import random
import socket
import sys
import time
from collections.abc import Callable

SEED = 10  # the same flood every time


def mavlink_junk(rng: random.Random) -> Callable[[], bytes]:
    """A maker of well-formed MAVLink 2 frames with random fields, for the ground-station and sensor floods."""
    from pymavlink.dialects.v20 import common as m

    mav = m.MAVLink(None, srcSystem=255, srcComponent=190)

    def one() -> bytes:
        k = rng.randrange(5)
        if k == 0:
            return rng.randbytes(rng.randrange(1, 280))
        f = lambda: rng.uniform(-1e9, 1e9)  # noqa: E731
        if k == 1:
            msg = mav.command_long_encode(rng.randrange(256), 1, rng.randrange(65536), 0, f(), f(), f(), f(), f(), f(), f())
        elif k == 2:
            msg = mav.param_set_encode(rng.randrange(256), 1, b"SPEED_MPS", f(), 9)
        elif k == 3:
            msg = mav.odometry_encode(rng.randrange(2**63), 1, 8, f(), f(), f(), [f()] * 4, 0, 0, 0, 0, 0, 0,
                                      [float("nan")] * 21, [float("nan")] * 21, 0, 0, 100)  # fmt: skip
        else:
            msg = mav.obstacle_distance_encode(rng.randrange(2**63), 0, [rng.randrange(65536) for _ in range(72)], 5, 10, 500)
        return msg.pack(mav)

    return one


def flood_udp(target: tuple[str, int], count: int) -> int:
    rng = random.Random(SEED)
    one = mavlink_junk(rng)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        for _ in range(count):
            try:
                s.sendto(one(), target)
            except OSError:
                pass  # ICMP port unreachable from an earlier datagram: go on
    return count


def flood_gcs(listen: tuple[str, int], count: int, wait_s: float = 5.0) -> int:
    """A ground station's port: wait for the vehicles' heartbeats, then flood each one back."""
    rng = random.Random(SEED)
    one = mavlink_junk(rng)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(listen)
        s.settimeout(0.2)
        vehicles: set[tuple[str, int]] = set()
        end = time.monotonic() + wait_s
        while time.monotonic() < end:
            try:
                vehicles.add(s.recvfrom(4096)[1])
            except TimeoutError:
                continue
        if not vehicles:
            return 0
        targets = sorted(vehicles)
        for k in range(count):
            s.sendto(one(), targets[k % len(targets)])
    return count


def flood_zenoh(targets: list[str], fleet: str, leader: int, count: int) -> int:
    import zenoh

    from firmware.io.neighbours import loopback_config
    from firmware.laws.geometry import Pose
    from firmware.wire.neighbour_state import RobotState, encode

    session = zenoh.open(loopback_config([], targets))
    try:
        pub = session.declare_publisher(f"fleet/{fleet}/robot/{leader}/state")
        # On the fleet-rate key, which every robot subscribes to for every id (firmware.io.neighbours):
        # a stranger's state key would reach nobody at all.
        stranger = session.declare_publisher(f"fleet/{fleet}/robot/999/fleet")
        now = time.time()
        for k in range(count):
            if k % 2:
                pub.put(encode(RobotState(leader, k, now, Pose(1e4 + k, 0.0, 0.0), 0.0, 0.0, "leader", (0.0, 0.0), (0.0, 0.0))))
            else:
                stranger.put(encode(RobotState(999, k, now, Pose(0.0, 0.0, 0.0), 0.0, 0.0, "follower", (0.0, 0.0), (0.0, 0.0))))
    finally:
        session.close()
    return count


def flood_can(interface: str, channel: str, count: int, skip: set[int]) -> int:
    import can

    rng = random.Random(SEED)
    with can.Bus(interface=interface, channel=channel) as bus:
        sent = 0
        while sent < count:
            cob = rng.randrange(0x800)
            if cob in skip:
                continue
            n = rng.randrange(9)
            try:
                bus.send(can.Message(arbitration_id=cob, data=rng.randbytes(n), is_extended_id=False))
            except can.CanError:
                time.sleep(0.0005)  # a full transmit queue: a real bus would be saturated too
                continue
            sent += 1
    return count


def _addr(text: str) -> tuple[str, int]:
    host, _, port = text.rpartition(":")
    return host, int(port)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m hil.perf.flood", description=__doc__.split("\n\n")[0])
    p.add_argument("kind", choices=("zenoh", "udp", "gcs", "can"))
    p.add_argument("--count", type=int, default=100_000)
    p.add_argument("--target", action="append", default=[], help="zenoh endpoint or UDP HOST:PORT (repeatable)")
    p.add_argument("--listen", help="gcs: the ground-station port the vehicles send to")
    p.add_argument("--fleet", default="default")
    p.add_argument("--leader", type=int, default=0)
    p.add_argument("--interface", default="cfloop")
    p.add_argument("--channel")
    p.add_argument("--skip", action="append", default=[], help="can: a COB-ID not to send (repeatable; 0x181 or 385)")
    a = p.parse_args(argv)
    t0 = time.perf_counter()
    if a.kind == "zenoh":
        sent = flood_zenoh(a.target, a.fleet, a.leader, a.count)
    elif a.kind == "udp":
        sent = sum(flood_udp(_addr(t), a.count) for t in a.target)
    elif a.kind == "gcs":
        sent = flood_gcs(_addr(a.listen), a.count)
    else:
        sent = flood_can(a.interface, a.channel, a.count, {int(x, 0) for x in a.skip})
    print(json.dumps({"kind": a.kind, "sent": sent, "seconds": round(time.perf_counter() - t0, 3)}), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
