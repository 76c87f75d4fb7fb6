"""The statistics file, replaced whole every checkpoint (a reader, or a kill, sees the old file or
the new one, never half of one), and the ground-station tlog's records of the last second, both
written by a thread of its own at the loop's priority: the loop thread never waits on a file.

The loop only hands over the text it made (a few kB, firmware.runtime.stats): the file system's
part (open, write, rename) cost 0.4-0.6 ms of the loop's time on this project's machines, most of
it in rename(2), and it releases the interpreter lock throughout, so on another thread it costs
the loop nothing. The writer holds one pending text at most: if it falls behind (a saturated
disk is slow), the newest text replaces the unwritten one. Appends
(the tlog) are written in order; beyond APPEND_BACKLOG_MAX bytes unwritten, a batch is dropped
and counted (``dropped_bytes``) rather than the loop made to wait for the disk. A write can wait on
the file system for over a second on this project's machines (robot_sim.disk says when).
"""

from __future__ import annotations

import os
import threading
import time
from collections import deque
from pathlib import Path
from typing import BinaryIO

APPEND_BACKLOG_MAX = 1 << 20


def _write_all(fd: int, data: bytes) -> None:
    view = memoryview(data)
    while view:  # write(2) may take part of it
        view = view[os.write(fd, view) :]


def write_atomic(path: Path, text: str) -> None:
    tmp = f"{path}.tmp"
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
    try:
        _write_all(fd, text.encode())
    finally:
        os.close(fd)
    os.replace(tmp, path)


class StatsWriter:
    def __init__(self, path: Path) -> None:
        self.path = path
        self._pending: str | None = None
        self._pending_since = 0.0
        # the longest a text waited, handed over to on disk: what a kill loses beyond a checkpoint period
        self.lag_max_s = 0.0
        self._cv = threading.Condition()
        self._closed = False
        self._appends: deque[tuple[BinaryIO, bytes]] = deque()
        self._backlog = 0
        self.dropped_bytes = 0
        self.written = 0
        self.replaced = 0  # texts that a newer one replaced before they were written
        self._thread = threading.Thread(target=self._run, name="stats writer", daemon=True)
        self._thread.start()

    def submit(self, text: str) -> None:
        with self._cv:
            self.replaced += self._pending is not None
            if self._pending is None:
                self._pending_since = time.monotonic()
            self._pending = text
            self._cv.notify()

    def append(self, f: BinaryIO, data: bytes) -> None:
        """``data`` at the end of ``f`` (unbuffered), after what was handed over before."""
        if not data:
            return
        with self._cv:
            if self._backlog + len(data) > APPEND_BACKLOG_MAX:
                self.dropped_bytes += len(data)
                return
            self._appends.append((f, data))
            self._backlog += len(data)
            self._cv.notify()

    def _run(self) -> None:
        # This thread keeps the policy it inherits from the loop that made it (SCHED_FIFO at the
        # loop's priority, firmware.runtime.realtime): it takes the interpreter lock, and a
        # holder of that lock below the loop is a priority inversion. At FIFO 1 (as PX4's log
        # writer, which has no such lock) a 16-robot fleet, whose firmwares kept both cores,
        # left it preempted holding the lock at its first checkpoint, and its loop waited for it
        # to the run's end (20 s). It sleeps in the file system, which takes no core; the Python
        # it runs between the system calls is a few tens of microseconds a checkpoint.
        while True:
            with self._cv:
                while self._pending is None and not self._appends and not self._closed:
                    self._cv.wait()
                appends, self._appends = self._appends, deque()
                text, self._pending = self._pending, None
                since = self._pending_since
                if text is None and not appends:
                    return
            for f, data in appends:
                _write_all(f.fileno(), data)
                with self._cv:
                    self._backlog -= len(data)
            if text is not None:
                write_atomic(self.path, text)
                self.written += 1
                self.lag_max_s = max(self.lag_max_s, time.monotonic() - since)

    def close(self, final: str | None = None) -> None:
        """Stop the thread (the appends handed over written first); the final text (or the one
        pending) written here, before returning."""
        with self._cv:
            pending, self._pending = self._pending, None
            self._closed = True
            self._cv.notify()
        self._thread.join(timeout=5.0)
        text = final if final is not None else pending
        if text is not None:
            write_atomic(self.path, text)
