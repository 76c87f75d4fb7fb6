"""What a bus can do to the fleet on real SocketCAN:

- a bus taken down mid-run (`ip link set vcan1 down`) faults that robot, the fault attributed to
  the bus, within the drives' watchdog time; robot_sim faults its drives, and the rest of the
  fleet runs to the end;
- a full transmit queue (ENOBUFS, here a token-bucket qdisc on the link) is a counted drop in
  the firmware and in robot_sim, never a crash.
"""

from __future__ import annotations

import errno
from pathlib import Path

import can
import pytest
from vcan_runs import GcsOptions, exp3_file, run_with, sh

from firmware.io.can_guard import GuardedNetwork
from firmware.runtime.process import HEARTBEAT_TIMEOUT_S
from robot_sim.bus_network import BusNetwork

pytestmark = pytest.mark.vcan


def test_a_bus_taken_down_mid_run_faults_its_robot_by_the_bus_and_the_fleet_goes_on(tmp_path: Path) -> None:
    path = exp3_file(tmp_path, 3.0)
    try:
        res, at = run_with(path, tmp_path / "run", 0.5, lambda: sh("ip", "link", "set", "vcan1", "down"), insecure=True,
                           gcs=GcsOptions("none"))  # fmt: skip
    finally:
        sh("ip", "link", "set", "vcan1", "up")
    rep = res.report
    assert at is not None and at.after_s is not None, "the run ended before the bus could be taken down"
    fate = rep["fates"]["robots"]["1"]
    assert fate["fate"] == "ended in fault (unplanned)", fate
    assert fate["why"].startswith("CAN bus vcan1 down (Network is down)"), fate
    assert fate["attribution"]["cause"] == "bus (the CAN link went down)", fate
    # within the watchdog's time of the link going down, sometime between those two progress lines
    assert at.before_s <= fate["t_s"] <= at.after_s + HEARTBEAT_TIMEOUT_S, (fate["t_s"], at)
    assert "CAN bus vcan1 down" in rep["sim_faults"]["1"]  # robot_sim faulted its drives, naming the bus
    # the fleet goes on: the world and the leader ran every tick, the leader without a fault
    assert rep["ticks"] == 300 and rep["loop"]["0"]["ticks"] == 300 and rep["loop"]["0"]["fault"] is None
    assert res.exit_code == 1 and "robot 1 ended in fault (unplanned)" in (res.failure or "")  # not 3: robot 0 ran to its end


@pytest.fixture
def throttled() -> str:
    """vcan2 behind a token bucket of 10 kbit/s holding a few frames: a queue that fills."""
    sh("modprobe", "sch_tbf")
    sh("tc", "qdisc", "replace", "dev", "vcan2", "root", "tbf", "rate", "10kbit", "burst", "256", "limit", "256")
    yield "vcan2"
    sh("tc", "qdisc", "del", "dev", "vcan2", "root")


@pytest.mark.parametrize("side", [GuardedNetwork, BusNetwork])
def test_a_full_transmit_queue_is_a_counted_drop_not_a_crash(throttled: str, side: type) -> None:
    bus = can.Bus(interface="socketcan", channel=throttled)
    net = side(bus)
    try:
        for k in range(2000):  # a tick's frames for 20 s, at once
            net.send_message(0x200 + (k % 2) + 1, bytes(6))
        assert net.tx_dropped > 1000, net.tx_dropped
    finally:
        bus.shutdown()
    # and the errno behind it is the kernel's own, not a guess
    raw = can.Bus(interface="socketcan", channel=throttled)
    try:
        with pytest.raises(can.CanOperationError) as e:
            for _ in range(2000):
                raw.send(can.Message(arbitration_id=0x201, data=bytes(6), is_extended_id=False))
        assert e.value.error_code in (errno.ENOBUFS, None)  # None: python-can's "Transmit buffer full"
    finally:
        raw.shutdown()
