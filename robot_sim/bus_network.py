"""robot_sim's side of each robot's bus: canopen's Network, with what a real bus does to the
hardware's frames. A frame the kernel's queue cannot take (ENOBUFS: a flood, a rate-limited
link) is lost, as on a bus that is full, and counted. A bus that is gone (the link set down,
the device removed) takes every frame after it: noted once in ``gone``, which the server reads to
fault that robot's drives with the bus named, and the world goes on without it."""

from __future__ import annotations

import errno
import os

import can
import canopen

_GONE = frozenset({errno.ENETDOWN, errno.ENODEV, errno.ENXIO})


class BusNetwork(canopen.Network):
    def __init__(self, bus: can.BusABC) -> None:
        super().__init__(bus)
        self.tx_dropped = 0
        self.gone: str | None = None

    def note(self, e: can.CanError | OSError) -> bool:
        """A send's or a read's error: True if it says the bus is gone (then noted in ``gone``)."""
        code = e.error_code if isinstance(e, can.CanError) else e.errno
        if code in _GONE:
            self.gone = self.gone or f"CAN bus {getattr(self.bus, 'channel', '?')} down ({os.strerror(code)})"
            return True
        return False

    def send_message(self, can_id: int, data: bytes, remote: bool = False) -> None:
        if self.gone is not None:
            return
        try:
            super().send_message(can_id, data, remote)
        except can.CanOperationError as e:
            if self.note(e):
                return
            if e.error_code == errno.ENOBUFS or (e.error_code is None and "buffer full" in str(e)):
                self.tx_dropped += 1
            else:
                raise
