"""What the bus itself can do to the firmware's sends and reads, and what the firmware does then.

- A full transmit queue: the kernel's queue or the socket's buffer is full (a flood, a bus on
  which nobody acknowledges, a rate-limited link). The kernel answers ENOBUFS; python-can raises.
  A real master drops that frame and sends the next one a tick later: a PDO or a SYNC is sent
  every tick, so a lost one is the next tick's to make good. The frame is counted
  (``tx_dropped``, the loop statistics' ``can_tx_dropped``), never a crash.
- A bus that is gone: the link set down (ENETDOWN), the device removed (ENODEV, ENXIO). No
  frame reaches the drives any more, and none will come back: ``BusDown``, naming the channel,
  which the loop latches as the robot's fault.
"""

from __future__ import annotations

import errno
import os

import can
import canopen

BUS_GONE = frozenset({errno.ENETDOWN, errno.ENODEV, errno.ENXIO})


class BusDown(can.CanOperationError):
    """The CAN link is down or gone: the drives cannot be reached. ``why`` names the bus."""

    def __init__(self, why: str, error_code: int | None = None) -> None:
        super().__init__(why, error_code)
        self.why = why  # without python-can's "[Error Code N]"


def queue_full(e: can.CanOperationError) -> bool:
    """ENOBUFS, or python-can's own 'Transmit buffer full' (the socket not writable in time)."""
    return e.error_code == errno.ENOBUFS or (e.error_code is None and "buffer full" in str(e))


def bus_down(e: can.CanOperationError, channel: object) -> BusDown | None:
    """The BusDown this error means, or None if it is not one."""
    if e.error_code in BUS_GONE:
        return BusDown(f"CAN bus {channel} down ({os.strerror(e.error_code)})", e.error_code)
    return None


class GuardedNetwork(canopen.Network):
    """canopen's Network whose sends survive a full queue (counted) and name a bus that is gone."""

    def __init__(self, bus: can.BusABC | None = None) -> None:
        super().__init__(bus)
        self.tx_dropped = 0

    @property
    def channel(self) -> object:
        return getattr(self.bus, "channel", None) or "?"

    def send_message(self, can_id: int, data: bytes, remote: bool = False) -> None:
        try:
            super().send_message(can_id, data, remote)
        except can.CanOperationError as e:
            if queue_full(e):
                self.tx_dropped += 1
                return
            down = bus_down(e, self.channel)
            if down is not None:
                raise down from e
            raise
