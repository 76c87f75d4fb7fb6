"""The statistics file, replaced whole every checkpoint (a reader, or a kill, sees the old file or
the new one, never half of one), written by a thread of its own at normal priority.

The loop only hands over the text it made (a few kB, firmware.runtime.stats): the file system's
part (open, write, rename) cost 0.4-0.6 ms of the loop's time on this project's machines, most of
it in rename(2), and it releases the interpreter lock throughout, so on another thread it costs
the loop nothing. The writer holds one pending text at most: if it falls behind (a saturated
machine starves a normal-priority thread), the newest text replaces the unwritten one.
"""

from __future__ import annotations

import os
import threading
from pathlib import Path


def write_atomic(path: Path, text: str) -> None:
    tmp = f"{path}.tmp"
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
    try:
        data = text.encode()
        while data:
            data = data[os.write(fd, data) :]
    finally:
        os.close(fd)
    os.replace(tmp, path)


class StatsWriter:
    def __init__(self, path: Path) -> None:
        self.path = path
        self._pending: str | None = None
        self._cv = threading.Condition()
        self._closed = False
        self.written = 0
        self.replaced = 0  # texts that a newer one replaced before they were written
        self._thread = threading.Thread(target=self._run, name="stats writer", daemon=True)
        self._thread.start()

    def submit(self, text: str) -> None:
        with self._cv:
            self.replaced += self._pending is not None
            self._pending = text
            self._cv.notify()

    def _run(self) -> None:
        # Normal scheduling, whatever the loop's: a thread inherits its creator's policy, and the
        # file system must never take a real-time core (firmware.runtime.realtime sets the rest).
        try:
            os.sched_setscheduler(threading.get_native_id(), os.SCHED_OTHER, os.sched_param(0))
        except (OSError, AttributeError):
            pass
        while True:
            with self._cv:
                while self._pending is None and not self._closed:
                    self._cv.wait()
                text, self._pending = self._pending, None
                if text is None:
                    return
            write_atomic(self.path, text)
            self.written += 1

    def close(self, final: str | None = None) -> None:
        """Stop the thread; the final text (or the one pending) written here, before returning."""
        with self._cv:
            pending, self._pending = self._pending, None
            self._closed = True
            self._cv.notify()
        self._thread.join(timeout=5.0)
        text = final if final is not None else pending
        if text is not None:
            write_atomic(self.path, text)
