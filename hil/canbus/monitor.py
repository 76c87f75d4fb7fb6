"""A monitor of each robot bus: candump-format log (python-can's writer) and traffic figures, read
by one loop over all the buses (``read_all``).

The loop reads in batches, every BATCH_S, not at each frame: a listener needs no latency, and a
wake-up per frame cost it a sixth of a core at four robots (the frames' own arrival times come
with them, from the kernel, whatever the batch). Each batch reaches the log in one write of whole
lines, so a SIGKILL never leaves half a line."""

from __future__ import annotations

import io
import os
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
BATCH_S = 0.05  # the buses are read this often; 16 MiB of receive buffer hold ~20 000 frames meanwhile
BATCH_MAX = 20_000  # frames of one bus taken per batch at most (a flood must not starve the others)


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
        # candump format (python-can's writer for .log) into a batch buffer; each batch goes to
        # the file in one write, whole lines only (see the module doc).
        self._fd = os.open(self.log_path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        self._batch = io.StringIO()
        self._logger = can.CanutilsLogWriter(self._batch)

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
        """Every frame queued on this bus now (at most BATCH_MAX), logged in the order of their
        arrival stamps, then the batch to the log.

        The socket's queue is not always in that order: on loopback a frame is queued on the
        sending CPU, and a drive's answer sent from the other CPU has been seen queued here
        before the request it answers (its stamp 160 us later), which made two lockstep runs'
        recordings differ in the start-up SDO exchange. A stable sort of the batch by stamp puts
        every request before its answer (frames of one batch only: 50 ms apart)."""
        batch: list[can.Message] = []
        while len(batch) < BATCH_MAX and (msg := self.bus.recv(0.0)) is not None:
            batch.append(msg)
        batch.sort(key=lambda m: m.timestamp)
        for msg in batch:
            self.on_message(msg)
        if batch:
            self.flush()
        return len(batch)

    def flush(self) -> None:
        """The batch's lines to the kernel, in one write."""
        text = self._batch.getvalue()
        if not text:
            return
        self._batch.seek(0)
        self._batch.truncate()
        data = text.encode()
        while data:  # a regular file takes it whole; the loop is for the letter of write(2)
            data = data[os.write(self._fd, data) :]

    def close(self) -> None:
        self.flush()
        os.close(self._fd)
        self.bus.shutdown()

    def counters(self) -> dict[str, object]:
        return {"frames": self.frames, "errors": self.errors, "bits": self.bits, "by_service": dict(self.by_service)}


def read_all(monitors: list[BusMonitor], until: Callable[[], bool], on_idle: Callable[[], None], idle_s: float = 1.0) -> None:
    """One thread for every bus: every BATCH_S, take what each bus has queued and log it, calling
    ``on_idle`` every ``idle_s``, until ``until()``. Then drain: go on reading until no bus has
    had anything for DRAIN_QUIET_S (a fast lockstep run can outpace the listener, and what is
    still queued at the end belongs in the log as much as the rest), at most DRAIN_MAX_S."""
    next_idle = time.monotonic() + idle_s
    while not until():
        time.sleep(BATCH_S)
        for m in monitors:
            m.read_queued()
        if time.monotonic() >= next_idle:
            next_idle = time.monotonic() + idle_s
            on_idle()
    end = time.monotonic() + DRAIN_MAX_S
    quiet_since = time.monotonic()
    while time.monotonic() < end:
        if sum(m.read_queued() for m in monitors):
            quiet_since = time.monotonic()
        elif time.monotonic() - quiet_since >= DRAIN_QUIET_S:
            return
        time.sleep(BATCH_S)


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
