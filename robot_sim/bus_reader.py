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
LATE_S = 0.005  # a wake-up this late is a stall of the reader (robot_sim.loop_health.STALL_S)


class BusReader:
    """``on_idle()`` (optional) is called after every wake-up and at least every POLL_S; it
    returns the monotonic time it wants to be called again by (robot_sim's realtime heartbeats
    before the world's clock starts and after it ends). ``on_late(due, late_s)`` (optional) is
    told each time that call came more than LATE_S after the time it asked for: the thread was
    not run (a starved machine at start-up), and every drive's heartbeat waited with it."""

    def __init__(
        self,
        networks: list[canopen.Network],
        on_idle: Callable[[], float] | None = None,
        on_late: Callable[[float, float], None] | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self._by_fd: dict[int, tuple[can.BusABC, canopen.Network]] = {}
        for net in networks:
            assert net.bus is not None, "each network needs its bus (canopen.Network(bus))"
            self._by_fd[net.bus.fileno()] = (net.bus, net)
        self._on_idle = on_idle
        self._on_late = on_late
        self._clock = clock
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="CAN reader (all buses)", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def _run(self) -> None:
        fds = list(self._by_fd)
        wait = 0.0 if self._on_idle is not None else POLL_S  # on_idle at once: a heartbeat may be due
        due = self._clock() + wait
        while not self._stop.is_set():
            try:
                ready, _, _ = select.select(fds, [], [], wait)
            except (OSError, ValueError):
                return  # a bus was shut down under us: robot_sim is closing
            for fd in ready:
                bus, net = self._by_fd[fd]
                self.read_all(bus, net)
            if self._on_idle is None:
                continue
            now = self._clock()
            if self._on_late is not None and now - due > LATE_S:
                self._on_late(due, now - due)
            want = self._on_idle()
            now = self._clock()  # after the heartbeats it sent: the wait starts here
            wait = min(POLL_S, max(0.0, want - now))
            due = now + wait

    @staticmethod
    def read_all(bus: can.BusABC, net: canopen.Network, limit: int | None = None) -> int:
        """Every frame queued on this bus now (at most ``limit``); a frame a drive cannot take is
        logged and dropped, as python-can's notifier would have, so one bad frame cannot end the
        world."""
        n = 0
        while limit is None or n < limit:
            try:
                msg = bus.recv(0.0)
            except (can.CanError, OSError) as e:
                note = getattr(net, "note", None)  # robot_sim.bus_network: a link gone is that robot's fault
                if note is not None:
                    note(e)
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
