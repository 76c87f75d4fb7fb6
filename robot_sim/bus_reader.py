"""One thread that reads every robot's CAN bus for robot_sim.

canopen's ``Network.connect`` starts a python-can ``Notifier`` thread per bus; with one bus per
robot, a 32-robot world had 32 reading threads contending for one interpreter lock, and every
frame cost a thread wake-up and a GIL hand-over (docs/architecture.md §1). Here one
thread waits on all the buses' sockets at once and hands each frame to its bus's canopen
``Network`` through the network's own listeners (canopen's ``MessageListener``), exactly what
the notifier would have done, so the drives see the same calls in the same order per bus.
"""

from __future__ import annotations

import logging
import select
import threading
import time
from collections.abc import Callable

import can
import canopen

log = logging.getLogger(__name__)
POLL_S = 0.1  # how often a stop request is noticed while every bus is quiet


class BusReader:
    """``on_idle()`` (optional) is called after every wake-up and at least every POLL_S; it
    returns the monotonic time it wants to be called again by (robot_sim's realtime heartbeats
    before the world's clock starts and after it ends)."""

    def __init__(self, networks: list[canopen.Network], on_idle: Callable[[], float] | None = None) -> None:
        self._by_fd: dict[int, tuple[can.BusABC, canopen.Network]] = {}
        for net in networks:
            assert net.bus is not None, "each network needs its bus (canopen.Network(bus))"
            self._by_fd[net.bus.fileno()] = (net.bus, net)
        self._on_idle = on_idle
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="CAN reader (all buses)", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def _run(self) -> None:
        fds = list(self._by_fd)
        wait = POLL_S
        while not self._stop.is_set():
            try:
                ready, _, _ = select.select(fds, [], [], wait)
            except (OSError, ValueError):
                return  # a bus was shut down under us: robot_sim is closing
            for fd in ready:
                bus, net = self._by_fd[fd]
                self.read_all(bus, net)
            if self._on_idle is not None:
                wait = min(POLL_S, max(0.0, self._on_idle() - time.monotonic()))

    @staticmethod
    def read_all(bus: can.BusABC, net: canopen.Network, limit: int | None = None) -> int:
        """Every frame queued on this bus now (at most ``limit``); a frame a drive cannot take is
        logged and dropped, as python-can's notifier would have, so one bad frame cannot end the
        world."""
        n = 0
        while limit is None or n < limit:
            try:
                msg = bus.recv(0.0)
            except (can.CanError, OSError):
                return n
            if msg is None:
                return n
            n += 1
            for listener in net.listeners:
                try:
                    listener.on_message_received(msg)
                except Exception:  # the notifier's policy: log it, keep reading
                    log.exception("CAN frame 0x%03X on %s", msg.arbitration_id, bus.channel_info)
        return n

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2 * POLL_S + 1.0)
