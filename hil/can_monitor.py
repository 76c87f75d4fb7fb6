"""A monitor of each robot bus: candump-format log (python-can's writer) and traffic figures, read
by one loop over all the buses (``read_all``)."""

from __future__ import annotations

import os
import select
import socket
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can

BITRATE = 1_000_000  # the bus load is reported against 1 Mbit/s, the usual CANopen drive rate
RCVBUF_BYTES = 16 << 20  # ~20 000 frames of backlog: a listener must never drop one
DRAIN_QUIET_S = 0.3  # at the end: every bus this long without a frame, and the logs are complete
DRAIN_MAX_S = 120.0


def frame_bits(dlc: int) -> int:
    """Bits on the wire of a standard data frame, worst-case bit stuffing, plus intermission."""
    payload = 8 * dlc
    return 47 + payload + (34 + payload - 1) // 4


@dataclass
class BusMonitor:
    """One bus's log and counters. It reads nothing itself: the listener's one reading loop
    (``read_all``) hands it each frame of its bus."""

    label: str
    bus: can.BusABC
    log_path: Path
    frames: int = 0
    errors: int = 0
    bits: int = 0
    by_service: dict[str, int] = field(default_factory=dict)

    def __post_init__(self) -> None:
        _grow_receive_buffer(self.bus)
        # candump format (python-can's writer for .log), on a line-buffered file: every frame
        # reaches the kernel as it is logged, so even a SIGKILL leaves whole lines only.
        self._file = self.log_path.open("w", buffering=1)
        self._logger = can.CanutilsLogWriter(self._file)

    def on_message(self, msg: can.Message) -> None:
        self._logger.on_message_received(msg)
        if msg.is_error_frame:
            self.errors += 1
            return
        self.frames += 1
        self.bits += frame_bits(msg.dlc)
        svc = service(msg.arbitration_id)
        self.by_service[svc] = self.by_service.get(svc, 0) + 1

    def read_queued(self) -> int:
        """Every frame queued on this bus now (the loop found its socket readable)."""
        n = 0
        while (msg := self.bus.recv(0.0)) is not None:
            self.on_message(msg)
            n += 1
        return n

    def flush(self) -> None:
        """The log's lines to the kernel (line-buffered already: a belt to those braces)."""
        self._file.flush()

    def close(self) -> None:
        self._logger.stop()
        self.bus.shutdown()

    def counters(self) -> dict[str, object]:
        return {"frames": self.frames, "errors": self.errors, "bits": self.bits, "by_service": dict(self.by_service)}


def read_all(monitors: list[BusMonitor], until: Callable[[], bool], on_idle: Callable[[], None], idle_s: float = 1.0) -> None:
    """One thread for every bus (a notifier thread per bus cost a wake-up and a GIL hand-over per
    frame, 32 threads at 32 robots): wait on all their sockets at once and log what arrives,
    calling ``on_idle`` every ``idle_s``, until ``until()``. Then drain: go on reading until no
    bus has had anything for DRAIN_QUIET_S (a fast lockstep run can outpace the listener, and
    what is still queued at the end belongs in the log as much as the rest), at most DRAIN_MAX_S."""
    by_fd = {m.bus.fileno(): m for m in monitors}
    fds = list(by_fd)
    next_idle = time.monotonic() + idle_s
    while not until():
        for fd in select.select(fds, [], [], min(idle_s, 0.1))[0]:
            by_fd[fd].read_queued()
        if time.monotonic() >= next_idle:
            next_idle = time.monotonic() + idle_s
            on_idle()
    end = time.monotonic() + DRAIN_MAX_S
    while time.monotonic() < end:
        ready = select.select(fds, [], [], DRAIN_QUIET_S)[0]
        if not ready:
            return
        for fd in ready:
            by_fd[fd].read_queued()


def summary(counters: dict[str, Any], seconds: float) -> dict[str, object]:
    """report.json's per-bus figures from a listener's counters over a run of ``seconds``."""
    return {
        "frames": counters["frames"],
        "errors": counters["errors"],
        "bus_load_pct": 100.0 * counters["bits"] / (BITRATE * seconds) if seconds > 0 else None,
        "frames_by_service": dict(sorted(counters["by_service"].items())),
    }


def _grow_receive_buffer(bus: can.BusABC) -> None:
    """As root, past net.core.rmem_max (SO_RCVBUFFORCE): bursts of a fast lockstep run queue up
    instead of overflowing the default ~200 KiB."""
    try:
        fd = bus.fileno()
    except NotImplementedError:
        return  # python-can's virtual bus: no socket, nothing to lose
    with socket.socket(fileno=os.dup(fd)) as s:
        for opt in (getattr(socket, "SO_RCVBUFFORCE", 33), socket.SO_RCVBUF):
            try:
                s.setsockopt(socket.SOL_SOCKET, opt, RCVBUF_BYTES)
                return
            except OSError:
                continue


def service(cob: int) -> str:
    """The CANopen service of a COB-ID (predefined connection set)."""
    if cob == 0x000:
        return "NMT"
    if cob == 0x080:
        return "SYNC"
    base = cob & 0x780
    return {
        0x080: "EMCY",
        0x180: "TPDO1",
        0x280: "TPDO2",
        0x200: "RPDO1",
        0x580: "SDO tx",
        0x600: "SDO rx",
        0x700: "heartbeat",
    }.get(base, f"0x{cob:03X}")
