"""The wire pieces: loopback CAN bus, neighbour messages over zenoh, the MAVLink HIL link."""

import math
import socket
import subprocess
import sys
import time

import can
import numpy as np
import pytest

from firmware.io.neighbours import NeighbourLink
from firmware.io.sensors import SensorLink
from firmware.laws.geometry import Pose
from firmware.wire.neighbour_state import MessageError, RobotState, decode, encode
from hil.canbus.loopback import LoopbackMulticastBus, channel_address
from hil.net.ports import free_ports
from robot_sim.hil_link import HilSender


def test_loopback_bus_sockets_cannot_leave_the_machine() -> None:
    bus = LoopbackMulticastBus(channel="wire-opts")
    try:
        tx = bus._tx
        assert tx.getsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL) == 0  # never routed
        iface = tx.getsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, 4)
        assert socket.inet_ntoa(iface) == "127.0.0.1"  # sent on loopback only
        group, _ = channel_address("wire-opts")
        assert group.startswith("239.255.")  # administratively scoped group
    finally:
        bus.shutdown()


def test_loopback_bus_drops_its_own_frames_in_the_kernel() -> None:
    import select

    a, b = LoopbackMulticastBus(channel="wire-own"), LoopbackMulticastBus(channel="wire-own")
    own = LoopbackMulticastBus(channel="wire-own", receive_own_messages=True)
    try:
        a.send(can.Message(arbitration_id=0x201, data=[7], is_extended_id=False))
        got = b.recv(2.0)
        assert got is not None and got.arbitration_id == 0x201 and got.is_rx
        # The sender's own copy never reached its socket (no wake-up for a frame to throw away)...
        assert not select.select([a._rx], [], [], 0.2)[0]
        # ...while a bus that asks for its own frames gets them, marked as sent.
        own.send(can.Message(arbitration_id=0x202, data=[8], is_extended_id=False))
        echo = [m for m in (own.recv(1.0), own.recv(1.0)) if m is not None and m.arbitration_id == 0x202]
        assert echo and not echo[0].is_rx
    finally:
        for bus in (a, b, own):
            bus.shutdown()


def test_loopback_bus_between_processes() -> None:
    code = (
        "import can, sys; b = can.Bus(interface='cfloop', channel='wire-xproc'); "
        "m = b.recv(10); b.send(can.Message(arbitration_id=m.arbitration_id + 1, data=m.data, is_extended_id=False)); "
        "b.shutdown()"
    )
    child = subprocess.Popen([sys.executable, "-c", code])
    bus = can.Bus(interface="cfloop", channel="wire-xproc")
    other = can.Bus(interface="cfloop", channel="wire-other")
    try:
        time.sleep(1.5)  # the child joins the group
        bus.send(can.Message(arbitration_id=0x181, data=[1, 2, 3], is_extended_id=False))
        reply = None
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline:
            reply = bus.recv(1.0)
            if reply is not None:
                break
        assert reply is not None and reply.arbitration_id == 0x182 and bytes(reply.data) == b"\x01\x02\x03"
        assert other.recv(0.2) is None  # another channel hears nothing
        assert child.wait(10) == 0
    finally:
        bus.shutdown()
        other.shutdown()
        if child.poll() is None:
            child.kill()


def _state(rid: int, seq: int) -> RobotState:
    return RobotState(rid, seq, 0.01 * seq, Pose(1.0, 2.0, 0.5), 1.5, -0.2, "follower", (1.0, 2.0), (0.3, 0.4))


def test_message_round_trip_and_version_check() -> None:
    s = _state(7, 42)
    assert decode(encode(s)) == s
    bad = bytearray(encode(s))
    bad[0] = 99
    with pytest.raises(MessageError, match="schema version"):
        decode(bytes(bad))
    with pytest.raises(MessageError):
        decode(encode(s)[:-1])


def test_dead_reckoning_of_neighbour_state() -> None:
    s = RobotState(1, 0, 0.0, Pose(0.0, 0.0, 0.0), 2.0, 0.0, "leader", (0.0, 0.0), (2.0, 0.0))
    p = s.predicted(0.5)
    assert (p.pose.x, p.pose.y, p.ref_position[0]) == pytest.approx((1.0, 0.0, 1.0))


def test_zenoh_exchange_and_liveliness() -> None:
    pa, pb = free_ports(2)
    a = NeighbourLink("wiretest", 1, [f"tcp/127.0.0.1:{pa}"], [f"tcp/127.0.0.1:{pb}"])
    b = NeighbourLink("wiretest", 2, [f"tcp/127.0.0.1:{pb}"], [f"tcp/127.0.0.1:{pa}"])
    try:
        assert a.wait_alive([2], 10) and b.wait_alive([1], 10)
        for seq in range(5):
            a.publish(_state(1, seq))
        assert b.wait_for([1], 4, 10)
        assert b.latest()[1].seq == 4
        assert b.at_seq(2)[1].seq == 2  # lockstep reads an exact tick
        a.close()
        deadline = time.monotonic() + 10
        while 1 in b.alive and time.monotonic() < deadline:
            time.sleep(0.05)
        assert 1 not in b.alive and 1 not in b.latest()  # a lost robot is dropped at once
        assert b.stats.lost_events == 1
    finally:
        b.close()


def test_hil_link_converts_frames() -> None:
    (port,) = free_ports(1)
    rx = SensorLink("127.0.0.1", port)
    tx = HilSender(3, "127.0.0.1", port)
    try:
        tx.send_pose(1.25, 10.0, -4.0, math.radians(30), 1.0, 0.2)  # ENU, heading 30 deg CCW from east
        ranges = np.full(72, np.inf)
        ranges[18] = 2.5  # 90 deg CCW = to the robot's left
        tx.send_scan(1.25, ranges, 8.0)
        assert rx.wait_pose(1.25, 5) and rx.wait_scan(1.25, 5)
        p = rx.pose.pose
        assert (p.x, p.y, p.heading) == pytest.approx((10.0, -4.0, math.radians(30)), abs=1e-5)
        scan = rx.scan.scan
        hit = [k for k, r in enumerate(scan.ranges_m) if math.isfinite(r)]
        assert hit == [18] and scan.ranges_m[18] == pytest.approx(2.5)
        assert scan.angle_min_rad + 18 * scan.increment_rad == pytest.approx(math.pi / 2)
    finally:
        rx.close()
        tx.close()
