"""The bench's side of its reaper (hil.run.reaper): the process started first of all, told the pid
of every process the bench starts, which ends them (by pid) and writes a partial report if the
bench itself is killed; released once everything is stopped."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path


class ReaperLink:
    def __init__(self) -> None:
        self.proc: subprocess.Popen[str] | None = None

    def start(self, out: Path, tag: str, scenario_arg: str, duration_s: float) -> None:
        log = (out / "reaper.log").open("w")
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "hil.run.reaper", f"--out={out}", f"--tag={tag}", f"--scenario={scenario_arg}",
             f"--duration={duration_s}", f"--bench-pid={os.getpid()}"],
            stdin=subprocess.PIPE, stdout=subprocess.DEVNULL, stderr=log, text=True, start_new_session=True,
        )  # fmt: skip
        log.close()

    def tell(self, line: str) -> None:
        if self.proc is not None and self.proc.stdin is not None:
            try:
                self.proc.stdin.write(line + "\n")
                self.proc.stdin.flush()
            except OSError:
                pass  # it died: then nobody cleans up after a kill -9, but this run goes on

    def release(self) -> None:
        """Everything is stopped and removed: the reaper has nothing left to do."""
        if self.proc is None:
            return
        self.tell("done")
        try:
            self.proc.wait(timeout=5.0)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        self.proc = None
