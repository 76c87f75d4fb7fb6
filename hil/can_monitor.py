"""A listener on each robot bus: candump-format log (python-can's Logger) and traffic figures."""

from __future__ import annotations

import os
import select
import socket
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can

from firmware.runtime.realtime import set_realtime_priority

BITRATE = 1_000_000  # the bus load is reported against 1 Mbit/s, the usual CANopen drive rate
RCVBUF_BYTES = 16 << 20  # ~20 000 frames of backlog: a listener must never drop one


def frame_bits(dlc: int) -> int:
    """Bits on the wire of a standard data frame, worst-case bit stuffing, plus intermission."""
    payload = 8 * dlc
    return 47 + payload + (34 + payload - 1) // 4


@dataclass
class BusMonitor:
    label: str
    bus: can.BusABC
    log_path: Path
    frames: int = 0
    errors: int = 0
    bits: int = 0
    by_service: dict[str, int] = field(default_factory=dict)
    # SCHED_FIFO priority of the listener's thread (0: normal). The bench sets it by clock: a
    # realtime fleet must not be preempted by its own logger (below it); a lockstep fleet runs
    # as fast as it can and would starve a lower one until its socket buffer overflows (above it).
    rt_priority: int = 0

    def __post_init__(self) -> None:
        _grow_receive_buffer(self.bus)
        self._prioritised = False
        # candump format (python-can's writer for .log), on a line-buffered file: every frame
        # reaches the kernel as it is logged, so even a SIGKILL leaves whole lines only.
        self._file = self.log_path.open("w", buffering=1)
        self._logger = can.CanutilsLogWriter(self._file)
        self._notifier = can.Notifier(self.bus, [self._on_message, self._logger])

    def _on_message(self, msg: can.Message) -> None:
        if not self._prioritised:
            self._prioritised = True  # this runs on the notifier's thread: FIFO for it alone
            set_realtime_priority(self.rt_priority)
        if msg.is_error_frame:
            self.errors += 1
            return
        self.frames += 1
        self.bits += frame_bits(msg.dlc)
        svc = _service(msg.arbitration_id)
        self.by_service[svc] = self.by_service.get(svc, 0) + 1

    def drain(self, quiet_s: float = 0.3, limit_s: float = 120.0) -> None:
        """Until the listener has read everything queued (nothing new for quiet_s): a fast
        lockstep run can outpace it, and what is still in the socket buffer at the end belongs
        in the log as much as the rest."""
        try:
            fd = self.bus.fileno()
        except NotImplementedError:
            return
        end = time.monotonic() + limit_s
        while time.monotonic() < end and select.select([fd], [], [], quiet_s)[0]:
            time.sleep(0.05)  # the notifier's thread is reading

    def flush(self) -> None:
        """The log's lines to the kernel (line-buffered already: a belt to those braces)."""
        self._file.flush()

    def close(self) -> None:
        self._notifier.stop()
        self._logger.stop()
        self.bus.shutdown()

    def counters(self) -> dict[str, object]:
        return {"frames": self.frames, "errors": self.errors, "bits": self.bits, "by_service": dict(self.by_service)}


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


def _service(cob: int) -> str:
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
