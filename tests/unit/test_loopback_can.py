"""The `cfloop` python-can backend checked the way python-can's own back2back suite checks a
backend: two buses on one channel, each direction, every kind of frame (classic, extended,
remote, short, CAN FD with and without bit rate switch), timestamps, fileno, own messages,
periodic sends, thread safety and filters; and frames no bus could carry refused, not cut."""

from __future__ import annotations

import itertools
import os
import time
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor

import can
import pytest

# Channels are machine-wide (multicast groups): named by this process too, since the tests of
# another pytest-xdist worker count from 0 as well.
_channels = (f"{os.getpid()}-{n}" for n in itertools.count())
TIMEOUT = 0.5


@pytest.fixture
def pair() -> Iterator[tuple[can.BusABC, can.BusABC]]:
    ch = f"b2b-{next(_channels)}"
    a, b = can.Bus(interface="cfloop", channel=ch), can.Bus(interface="cfloop", channel=ch)
    yield a, b
    a.shutdown()
    b.shutdown()


def _same(got: can.Message | None, sent: can.Message) -> None:
    assert got is not None, "nothing received"
    for attr in ("arbitration_id", "is_extended_id", "is_remote_frame", "is_error_frame", "is_fd", "bitrate_switch",
                 "error_state_indicator", "dlc"):  # fmt: skip
        assert getattr(got, attr) == getattr(sent, attr), attr
    if not sent.is_remote_frame:
        assert bytes(got.data) == bytes(sent.data)
    assert got.is_rx


FRAMES = {
    "standard": dict(arbitration_id=0x100, is_extended_id=False, data=[1, 2, 3, 4, 5, 6, 7, 8]),
    "extended": dict(arbitration_id=0x123456, is_extended_id=True, data=[10, 11, 12, 13, 14, 15, 16, 17]),
    "remote": dict(arbitration_id=0x200, is_extended_id=False, is_remote_frame=True, dlc=4),
    "short": dict(arbitration_id=0x300, is_extended_id=False, data=[4, 5, 6]),
    "empty": dict(arbitration_id=0x301, is_extended_id=False, data=[]),
    "fd64": dict(arbitration_id=0x56789, is_extended_id=True, is_fd=True, data=[0xFF] * 64),
    "fd48_brs": dict(arbitration_id=0x98765, is_extended_id=True, is_fd=True, bitrate_switch=True, data=[0xA5] * 48),
    "fd12_esi": dict(arbitration_id=0x7FF, is_extended_id=False, is_fd=True, error_state_indicator=True, data=list(range(12))),
}


@pytest.mark.parametrize("kind", FRAMES)
def test_frames_cross_both_ways(pair, kind: str) -> None:  # type: ignore[no-untyped-def]
    a, b = pair
    msg = can.Message(**FRAMES[kind])
    a.send(msg)
    _same(b.recv(TIMEOUT), msg)
    assert a.recv(0) is None  # a bus does not hear itself
    msg.arbitration_id += 1
    b.send(msg)
    _same(a.recv(TIMEOUT), msg)


@pytest.mark.parametrize(
    "bad",
    [
        dict(arbitration_id=0x10, data=list(range(9)), check=False),  # 9 bytes classic
        dict(arbitration_id=0x10, is_fd=True, data=list(range(13)), check=False),  # no such FD length
        dict(arbitration_id=0x10, is_fd=True, data=list(range(65)), check=False),
    ],
)
def test_frames_no_bus_could_carry_are_refused(pair, bad: dict) -> None:  # type: ignore[no-untyped-def]
    a, b = pair
    with pytest.raises(can.CanOperationError, match="cfloop"):
        a.send(can.Message(**bad))
    assert b.recv(0.05) is None


def test_no_message_and_double_shutdown(pair) -> None:  # type: ignore[no-untyped-def]
    a, _ = pair
    assert a.recv(0.05) is None
    a.shutdown()  # and the fixture's shutdown after it: no error


def test_fileno_and_timestamps(pair) -> None:  # type: ignore[no-untyped-def]
    a, b = pair
    assert a.fileno() > 0
    t0 = time.time()
    b.send(can.Message())
    time.sleep(0.01)
    b.send(can.Message())
    m1, m2 = a.recv(TIMEOUT), a.recv(TIMEOUT)
    t1 = time.time()
    assert m1 is not None and m2 is not None
    # The kernel's arrival stamps, on the epoch as python-can wants, each between its send and its
    # receive. Not asserted: that the second is later. On a machine whose cores are busy with
    # real-time work (CI's first part, beside lockstep fleets) two stamps 10 ms apart in sending
    # once came 60 us apart and reversed: the kernel stamps a looped-back datagram when its
    # softirq gets to it, and that can be deferred.
    assert t0 - 0.001 <= m1.timestamp <= t1 + 0.001 and t0 - 0.001 <= m2.timestamp <= t1 + 0.001
    assert (m1.timestamp % 1) + (m2.timestamp % 1) > 0  # sub-second resolution


def test_own_messages_when_asked_and_unique_instances(pair) -> None:  # type: ignore[no-untyped-def]
    a, b = pair
    with can.Bus(interface="cfloop", channel=a.channel_info.split()[1], receive_own_messages=True) as own:
        msg = can.Message(arbitration_id=0x300, is_extended_id=False, data=[2, 1, 3])
        own.send(msg)
        ra, rb, ro = a.recv(TIMEOUT), b.recv(TIMEOUT), own.recv(TIMEOUT)
        assert ra is not None and rb is not None and ro is not None and not ro.is_rx
        ra.data[0] = 4
        assert rb.data[0] == 2 and ro.data[0] == 2  # each bus its own Message


def test_send_periodic_stops_after_its_duration(pair) -> None:  # type: ignore[no-untyped-def]
    a, b = pair
    for duration, period in [(0.01, 0.003), (0.1, 0.011)]:
        got = []
        b.send_periodic(can.Message(), period, duration)
        while (m := a.recv(period + 0.1)) is not None:
            got.append(m)
        assert got and got[-1].timestamp - got[0].timestamp < duration + 0.05


def test_thread_safe_bus_concurrent_writes_and_filters() -> None:
    ch = f"b2b-{next(_channels)}"
    with can.ThreadSafeBus(interface="cfloop", channel=ch) as tx, can.ThreadSafeBus(interface="cfloop", channel=ch) as rx:
        rx.set_filters([{"can_id": 0x123, "can_mask": 0xFF, "extended": True}])
        keep = can.Message(arbitration_id=0x123, is_extended_id=True, data=[254, 255, 1, 2])
        drop = can.Message(arbitration_id=0x02, is_extended_id=True, data=[1, 2, 3])
        with ThreadPoolExecutor(16) as pool:
            list(pool.map(tx.send, [keep, drop] * 200))
        got = []
        while (m := rx.recv(0.2)) is not None:
            got.append(m)
        assert len(got) == 200 and all(m.arbitration_id == 0x123 and bytes(m.data) == bytes(keep.data) for m in got)


def test_filters_act_in_the_kernel_and_frames_keep_their_arrival_time() -> None:
    """can_filters compile to a socket filter: a SYNC-only bus is not even woken by other frames
    (select says so), python-can's filter semantics hold (mask, the extended flag where given),
    and a frame read late still carries the time it reached the socket (SO_TIMESTAMPNS)."""
    ch = f"filt-{next(_channels)}"
    tx = can.Bus(interface="cfloop", channel=ch)
    sync_only = can.Bus(interface="cfloop", channel=ch, can_filters=[{"can_id": 0x080, "can_mask": 0x7FF, "extended": False}])
    tpdos = can.Bus(interface="cfloop", channel=ch, can_filters=[{"can_id": 0x180, "can_mask": 0x780}])
    everything = can.Bus(interface="cfloop", channel=ch)
    try:
        import select

        tx.send(can.Message(arbitration_id=0x201, data=[1], is_extended_id=False))
        time.sleep(0.05)
        assert select.select([sync_only], [], [], 0.1)[0] == []  # nothing for it: not woken
        sent_at = time.time()
        for arb, ext in ((0x080, False), (0x181, False), (0x182, False), (0x080, True), (0x1000180, True), (0x701, False)):
            tx.send(can.Message(arbitration_id=arb, data=[2], is_extended_id=ext))
        time.sleep(0.3)  # read late: the stamps are still the frames' arrival
        got = {name: [] for name in ("sync", "tpdo", "all")}
        for name, bus in (("sync", sync_only), ("tpdo", tpdos), ("all", everything)):
            while (m := bus.recv(0.0)) is not None:
                got[name].append(m)
        assert [(m.arbitration_id, m.is_extended_id) for m in got["sync"]] == [(0x080, False)]
        assert [m.arbitration_id for m in got["tpdo"]] == [0x181, 0x182, 0x1000180]  # no "extended": both kinds
        assert len(got["all"]) == 7
        assert all(sent_at - 0.05 < m.timestamp < sent_at + 0.15 for m in got["all"][1:])
        assert sync_only._kernel_filtered and tpdos._kernel_filtered
        # recv(0) reads what is queued without a select, and says None when nothing is
        assert everything.recv(0.0) is None
    finally:
        for bus in (tx, sync_only, tpdos, everything):
            bus.shutdown()


class _QueuedBus(can.BusABC):
    """A bus whose socket queue holds given frames in a given order (python-can's own base)."""

    def __init__(self, frames: list[can.Message]) -> None:
        self._frames = list(frames)
        super().__init__(channel="queued")

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        return (self._frames.pop(0) if self._frames else None), False

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        raise NotImplementedError


def test_the_listener_logs_a_batch_in_arrival_order_not_queue_order(tmp_path) -> None:  # type: ignore[no-untyped-def]
    """A drive's SDO answer queued before the request it answers (seen on loopback, the answer
    stamped 160 us later): the log has the request first, as the stamps say; equal stamps keep
    the queue's order."""
    from hil.canbus.monitor import BusMonitor

    req = can.Message(arbitration_id=0x602, data=bytes.fromhex("4041600000000000"), timestamp=100.000299, is_extended_id=False)
    ans = can.Message(arbitration_id=0x582, data=bytes.fromhex("4b41600040020000"), timestamp=100.000459, is_extended_id=False)
    nmt = can.Message(arbitration_id=0x000, data=bytes.fromhex("0102"), timestamp=100.000225, is_extended_id=False)
    hb1 = can.Message(arbitration_id=0x701, data=b"\x05", timestamp=100.0005, is_extended_id=False)
    hb2 = can.Message(arbitration_id=0x702, data=b"\x05", timestamp=100.0005, is_extended_id=False)
    mon = BusMonitor("robot0", _QueuedBus([nmt, ans, req, hb2, hb1]), tmp_path / "robot0.log")
    assert mon.read_queued() == 5
    mon.close()
    ids = [line.split()[2].split("#")[0] for line in (tmp_path / "robot0.log").read_text().splitlines()]
    assert ids == ["000", "602", "582", "702", "701"]
