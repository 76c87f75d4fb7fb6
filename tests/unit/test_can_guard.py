"""What the bus can do to a sender: a full transmit queue (ENOBUFS) is a counted drop, never a
crash; a bus that is gone (ENETDOWN, ENODEV) is the robot's fault with the bus named, the loop
ends, and robot_sim faults that robot's drives and goes on. (On real SocketCAN in the VM:
tests/vcan/test_bus_trouble.py.)"""

from __future__ import annotations

import errno

import can
import pytest
from fake_links import follower_firmware, leader_state

from firmware.io.can_guard import BusDown, GuardedNetwork
from firmware.io.drive_master import BusPump
from robot_sim.bus_network import BusNetwork


class TroubledBus(can.BusABC):
    """A bus whose send or recv fails with the given errno (None: works)."""

    def __init__(self, send_errno: int | None = None, recv_errno: int | None = None, message: str | None = None) -> None:
        self.channel = "vcan7"
        self.send_errno, self.recv_errno, self.message = send_errno, recv_errno, message
        self.sent: list[can.Message] = []
        super().__init__(channel="vcan7")

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if self.message is not None:
            raise can.CanOperationError(self.message)
        if self.send_errno is not None:
            raise can.CanOperationError("Failed to transmit: ...", self.send_errno)
        self.sent.append(msg)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        if self.recv_errno is not None:
            raise can.CanOperationError("Failed to receive: ...", self.recv_errno)
        return None, False


@pytest.mark.parametrize("net_cls", [GuardedNetwork, BusNetwork])
@pytest.mark.parametrize("trouble", [dict(send_errno=errno.ENOBUFS), dict(message="Transmit buffer full")])
def test_a_full_queue_drops_the_frame_and_counts_it(net_cls: type, trouble: dict) -> None:
    net = net_cls(TroubledBus(**trouble))
    for _ in range(3):
        net.send_message(0x80, b"")
    assert net.tx_dropped == 3


def test_a_bus_that_is_gone_is_named_on_the_firmwares_side() -> None:
    net = GuardedNetwork(TroubledBus(send_errno=errno.ENETDOWN))
    with pytest.raises(BusDown, match=r"CAN bus vcan7 down \(Network is down\)"):
        net.send_message(0x201, b"\x0f\x00")
    pump = BusPump(GuardedNetwork(TroubledBus(recv_errno=errno.ENODEV)))
    with pytest.raises(BusDown, match="CAN bus vcan7 down"):
        pump.drain()


def test_any_other_send_error_is_not_swallowed() -> None:
    with pytest.raises(can.CanOperationError):
        GuardedNetwork(TroubledBus(send_errno=errno.EINVAL)).send_message(0x80, b"")


def test_robot_sims_side_notes_a_gone_bus_once_and_sends_nothing_after() -> None:
    bus = TroubledBus(send_errno=errno.ENETDOWN)
    net = BusNetwork(bus)
    net.send_message(0x181, b"\x37\x02")
    assert net.gone == "CAN bus vcan7 down (Network is down)"
    bus.send_errno = None
    net.send_message(0x181, b"\x37\x02")
    assert bus.sent == []  # the bus is gone for the hardware: nothing goes out on it


def test_robot_sims_reader_notes_a_bus_gone_under_it() -> None:
    from robot_sim.bus_reader import BusReader

    net = BusNetwork(TroubledBus(recv_errno=errno.ENETDOWN))
    assert BusReader.read_all(net.bus, net) == 0 and net.gone == "CAN bus vcan7 down (Network is down)"  # type: ignore[arg-type]


@pytest.mark.parametrize("clock", ["realtime", "lockstep"])
def test_the_firmware_latches_a_gone_bus_as_its_fault_and_ends_its_loop(clock: str) -> None:
    fw, links, syncs = follower_firmware(clock)
    links.neighbours.states = [leader_state(0, 0.0), leader_state(1, 0.01)]

    def down() -> None:
        raise BusDown("CAN bus vcan1 down (Network is down)", errno.ENETDOWN)

    links.network.sync.transmit = down  # type: ignore[attr-defined]
    fw.run_tick(2, 0.02, 0.01)
    assert fw.stats.fault == "CAN bus vcan1 down (Network is down): the drives are out of reach"
    at = fw.stats.fault_t_s
    assert (at == 0.02 if clock == "lockstep" else 0.02 <= at < 0.03) and fw._stop.is_set()  # realtime: + the tick's run
