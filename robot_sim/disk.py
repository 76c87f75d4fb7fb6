"""robot_sim's file writes, made by a thread of their own at the loop's priority, never by the world loop.

The world loop is the drives' heartbeat: while it waits, every emulated drive on every bus falls
silent and every firmware faults (0.35 s without a heartbeat). A write(2) or rename(2) can wait
on the file system and the block device for as long as they like (here a VM's virtio disk). A
one-hour soak once lost the whole fleet at t = 117 s to a 1.18 s wait of robot_sim's loop, the
cores idle and no steal, while that loop wrote its journals and statistics file itself: the
cause was not proven (the loop's stall records now carry its phase times, loop_health.PHASES),
but those writes were the only calls in it that can block so long. So the loop only hands bytes
over: the journal's rows and scans in order (appends), the statistics file whole (newest wins).

Bounded: what is handed over and not yet written is at most PENDING_MAX bytes; beyond that the
loop waits for the writer (a disk that cannot take 35 kB/s for minutes), counted in ``waits``.
"""

from __future__ import annotations

import os
import threading
from collections import deque
from pathlib import Path
from typing import BinaryIO

PENDING_MAX = 32 << 20


def _write_all(fd: int, data: bytes | memoryview) -> None:
    view = memoryview(data)
    while view:
        view = view[os.write(fd, view) :]


def replace_file(path: Path, text: str) -> None:
    """The file replaced whole: a reader (or a kill) sees the old text or the new one."""
    tmp = f"{path}.tmp"
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
    try:
        _write_all(fd, text.encode())
    finally:
        os.close(fd)
    os.replace(tmp, path)


class DiskThread:
    def __init__(self) -> None:
        self._jobs: deque[tuple[BinaryIO, bytes] | Path] = deque()
        self._texts: dict[Path, str] = {}  # the newest text of each file to replace
        self._pending = 0  # bytes of appends handed over, not yet written
        self._cv = threading.Condition()
        self._closed = False
        self._busy = False  # a job taken off the queue and being written
        self.waits = 0
        self.written_bytes = 0
        self._thread = threading.Thread(target=self._run, name="robot_sim disk", daemon=True)
        self._thread.start()

    def append(self, f: BinaryIO, data: bytes) -> None:
        """``data`` at the end of ``f`` (opened unbuffered), after everything handed over before."""
        if not data:
            return
        with self._cv:
            while self._pending > PENDING_MAX and not self._closed:
                self.waits += 1
                self._cv.wait(0.1)
            self._jobs.append((f, data))
            self._pending += len(data)
            self._cv.notify_all()

    def replace(self, path: Path, text: str) -> None:
        with self._cv:
            if path not in self._texts:
                self._jobs.append(path)
            self._texts[path] = text
            self._cv.notify_all()

    def drain(self, timeout_s: float = 30.0) -> bool:
        """Wait until everything handed over is written; False if that took longer than timeout_s."""
        with self._cv:
            return self._cv.wait_for(lambda: not self._jobs and not self._busy, timeout_s)

    def _run(self) -> None:
        # This thread keeps the real-time policy it inherits from the world loop: it takes the
        # interpreter lock, and a holder of that lock below the loop is a priority inversion. At
        # normal priority, with sixteen firmwares above it keeping both cores, it could be
        # preempted holding the lock for as long as they kept them, and the world loop (every
        # drive's heartbeat) would wait that long: what held the firmwares' loops so (their
        # writer at FIFO 1, firmware.runtime.stats_file). It sleeps in the file system, which
        # takes no core.
        while True:
            with self._cv:
                while not self._jobs and not self._closed:
                    self._cv.wait()
                if not self._jobs:
                    return
                job = self._jobs.popleft()
                text = self._texts.pop(job, None) if isinstance(job, Path) else None
                self._busy = True
            try:
                if isinstance(job, Path):
                    if text is not None:
                        replace_file(job, text)
                else:
                    f, data = job
                    _write_all(f.fileno(), data)
                    self.written_bytes += len(data)
            finally:
                with self._cv:
                    self._busy = False
                    if not isinstance(job, Path):
                        self._pending -= len(job[1])
                    self._cv.notify_all()

    def close(self) -> None:
        """Everything handed over written, then the thread ended."""
        with self._cv:
            self._closed = True
            self._cv.notify_all()
        self._thread.join(timeout=30.0)
