"""The floor under the fleet's cost: what one message of each field library costs in CPython on
this machine, measured in isolation (one process, nothing else running), and what one robot's
control tick costs in the reference engine (``python -m hil.perf.message_costs [OUT.json]``;
docs/benchmarks.md puts them beside `fleet bench --robots`), so a reader can add up what a
robot-tick cannot cost less than.

Each figure is CPU time (process_time: every thread, Rust's included) per message, taking the
median of a few repetitions. The paths are the bench's own:

- ``can_frame``: one classic frame sent on a cfloop bus and received on another member
  (python-can's send + recv, the kernel's loopback multicast);
- ``canopen_tpdo``: one received TPDO through canopen's Network.notify into a RemoteNode's PDO
  map, and its callback reading every mapped variable (as firmware.io.drive_master does);
- ``zenoh_state``: one neighbour state encoded, put on one session and taken from another's
  FIFO channel over TCP loopback, decoded;
- ``mavlink_pose``: one ODOMETRY packed by pymavlink and parsed from its datagram;
- ``tick_<n>``: one robot's tick (firmware.control.tick) in the reference engine on scale-<n>,
  the world's physics included.

``after_sleep`` measures what the figures above leave out: the same work done after the thread
has slept, as a 100 Hz loop sleeps between its ticks. A tick's input decoding (one ODOMETRY
through the firmware's sensor link, one TPDO through canopen into a PDO map, one neighbour state
decoded) is timed alone (thread CPU time, median of many), back to back and after sleeping 1 ms
and 10 ms each time. On a virtual machine whose vCPU halts when idle, code that ran hot a moment
ago runs cold again after every sleep (caches, branch predictors and TLB given to other tenants
meanwhile): the ratio is what each tick of each process pays on top of the figures above.
"""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

REPS = 5


def _per_op(setup_run: Callable[[int], None], n: int) -> float:
    """Median CPU seconds per operation over REPS runs of n operations."""
    out = []
    for _ in range(REPS):
        c0 = time.process_time()
        setup_run(n)
        out.append((time.process_time() - c0) / n)
    return statistics.median(out)


def can_frame(n: int = 5000) -> float:
    import can

    ch = f"costs-{time.monotonic_ns()}"
    with can.Bus(interface="cfloop", channel=ch) as tx, can.Bus(interface="cfloop", channel=ch) as rx:
        msg = can.Message(arbitration_id=0x181, data=bytes(8), is_extended_id=False)

        def go(k: int) -> None:
            for _ in range(k):
                tx.send(msg)
                rx.recv(1.0)

        return _per_op(go, n)


def _tpdo_map(on_pdo: Callable[[Any], object]) -> tuple[Any, Any, bytearray]:
    """(a canopen Network, a RemoteNode's first enabled TPDO map from the drive's EDS, a frame of
    its length): a TPDO received through ``Network.notify`` reaches ``on_pdo``."""
    import canopen

    from robot_sim.drive import EDS_PATH

    net = canopen.Network()
    node = canopen.RemoteNode(1, str(EDS_PATH))
    net.add_node(node)
    node.tpdo.read(from_od=True)
    assert node.tpdo.map is not None  # canopen's TPDO always has its maps
    m = next(m for m in node.tpdo.map.values() if m.enabled)
    m.add_callback(on_pdo)
    return net, m, bytearray(m.length // 8)


def _state() -> Any:
    """A follower's neighbour state, as the fleet publishes them."""
    from firmware.laws.geometry import Pose
    from firmware.wire.neighbour_state import RobotState

    return RobotState(1, 0, 0.0, Pose(1.0, 2.0, 0.3), 1.0, 0.1, "follower", (1.0, 2.0), (0.5, 0.1))


def canopen_tpdo(n: int = 20000) -> float:
    net, m, data = _tpdo_map(lambda pdo: [v.raw for v in pdo])  # as the drive master reads its feedback

    def go(k: int) -> None:
        for _ in range(k):
            net.notify(m.cob_id, data, 0.0)

    return _per_op(go, n)


def zenoh_state(n: int = 3000) -> float:
    import zenoh

    from firmware.io.neighbours import loopback_config
    from firmware.wire.neighbour_state import decode, encode
    from hil.net.ports import free_ports

    pa, pb = free_ports(2)
    a = zenoh.open(loopback_config([f"tcp/127.0.0.1:{pa}"], []))
    b = zenoh.open(loopback_config([f"tcp/127.0.0.1:{pb}"], [f"tcp/127.0.0.1:{pa}"]))
    try:
        sub = b.declare_subscriber("costs/state", zenoh.handlers.FifoChannel(1024))
        pub = a.declare_publisher("costs/state", congestion_control=zenoh.CongestionControl.BLOCK)
        time.sleep(1.0)  # the sessions connect and the subscriber's interest reaches the publisher
        s = _state()

        def go(k: int) -> None:
            for _ in range(k):
                pub.put(encode(s))
                decode(bytes(sub.recv().payload.to_bytes()))

        return _per_op(go, n)
    finally:
        a.close()
        b.close()


def mavlink_pose(n: int = 5000) -> float:
    from pymavlink.dialects.v20 import common as mavlink

    from firmware.wire.mavlink_datagram import parse_datagram

    tx = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    rx = mavlink.MAVLink(None)

    def go(k: int) -> None:
        for i in range(k):
            msg = tx.odometry_encode(i, 1, 1, 1.0, 2.0, 0.0, [1.0, 0.0, 0.0, 0.0], 1.0, 0.0, 0.0, 0.0, 0.0, 0.1,
                                     [float("nan")] * 21, [float("nan")] * 21)  # fmt: skip
            parse_datagram(rx, msg.pack(tx), (mavlink.MAVError,))

    return _per_op(go, n)


def tick(n_robots: int, duration_s: float = 3.0) -> float:
    from hil import scenario
    from hil.engine import reference

    sc = scenario.with_duration(scenario.load(f"scale-{n_robots}"), duration_s)
    c0 = time.process_time()
    reference.run(sc)
    return (time.process_time() - c0) / (sc.ticks * n_robots)


@contextmanager
def tick_inputs() -> Iterator[Callable[[], bool]]:
    """One tick's decoding of its inputs, on the firmware's own paths: a call returns True if all
    three decoded."""
    from pymavlink.dialects.v20 import common as mavlink

    from firmware.io.sensors import SensorLink
    from firmware.wire.neighbour_state import decode, encode

    tx = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    nan21 = [float("nan")] * 21
    q = [1.0, 0.0, 0.0, 0.0]
    odometry = tx.odometry_encode(1, 1, 1, 1.0, 2.0, 0.0, q, 1.0, 0.0, 0.0, 0.0, 0.0, 0.1, nan21, nan21).pack(tx)
    link = SensorLink("127.0.0.1", 0)
    seen: list[list[Any]] = []
    net, m, data = _tpdo_map(lambda pdo: seen.append([v.raw for v in pdo]))
    state = encode(_state())

    def work() -> bool:
        link.pose, seen[:] = None, []
        link.feed(odometry)
        net.notify(m.cob_id, data, 0.0)
        return decode(state).robot_id == 1 and link.pose is not None and bool(seen)

    try:
        yield work
    finally:
        link.close()


def after_sleep(gaps_s: tuple[float, ...] = (0.0, 0.001, 0.01), n: int = 400) -> dict[str, float]:
    """Median thread CPU [us] of one tick's input decoding, done after sleeping each gap."""
    out = {}
    with tick_inputs() as work:
        for _ in range(200):
            if not work():  # warm: imports, first-call caches
                raise RuntimeError("the tick's inputs did not decode")
        for gap in gaps_s:
            cpu = []
            for _ in range(n):
                if gap:
                    time.sleep(gap)
                c0 = time.thread_time_ns()
                work()
                cpu.append(time.thread_time_ns() - c0)
            out[f"{gap * 1e3:g}ms"] = round(statistics.median(cpu) / 1e3, 1)
    return out


def measure(tick_sizes: tuple[int, ...] = (4, 32)) -> dict[str, Any]:
    us = {
        "can_frame": can_frame(),
        "canopen_tpdo": canopen_tpdo(),
        "zenoh_state": zenoh_state(),
        "mavlink_pose": mavlink_pose(),
    }
    us |= {f"tick_{n}": tick(n) for n in tick_sizes}
    return {"cpu_us_per_message": {k: round(1e6 * v, 2) for k, v in us.items()}, "tick_inputs_us_after_sleep": after_sleep()}


if __name__ == "__main__":
    import json
    import sys

    res = measure()
    print(json.dumps(res, indent=1))
    if len(sys.argv) > 1:
        Path(sys.argv[1]).write_text(json.dumps(res, indent=1))
