"""The run's recorder process (hil.record.recorder): run.mcap written by a process of its own that
follows the run's files, told "go", each robot's end and "stop" on its stdin. Its death ends no
run; the report says so."""

from __future__ import annotations

import json
import subprocess
from collections.abc import Callable
from pathlib import Path
from typing import Any

from hil.record import run_mcap
from hil.run.processes import RECORDER_RT_PRIORITY, Child, await_ready, say, terminate

RECORDER_FINISH_S = 300.0  # the recorder's last batches after a fast lockstep run (about 2 ms a tick at 32 robots)
Spawn = Callable[..., Child]  # Bench._spawn


class RecorderChild:
    def __init__(self, live_port: int | None, live_host: str = run_mcap.LIVE_HOST) -> None:
        self.live_port = live_port  # serve the recording's channels live (foxglove-sdk) ...
        self.live_host = live_host  # ... on this interface (loopback unless asked)
        self.child: Child | None = None
        self._live_port: int | None = None  # the port it serves on (live_port 0: its choice)
        self.summary: dict[str, Any] | None = None

    def open(self, spawn: Spawn, out: Path, scenario_arg: str, duration_s: float, clock: str, transport: str, seed: int) -> None:
        """Lockstep: the fixed run epoch (the same run, the same file); realtime: the wall at "go"."""
        argv = ["-m", "hil.record.recorder", f"--out={out}", f"--scenario={scenario_arg}", f"--duration={duration_s}",
                f"--clock={clock}", f"--transport={transport}", f"--seed={seed}"]  # fmt: skip
        if self.live_port is not None:
            argv += [f"--live={self.live_port}", f"--live-host={self.live_host}"]
        self.child = spawn("recorder", argv, RECORDER_RT_PRIORITY, listed=False)
        await_ready([self.child])
        self._live_port = self.child.marks.get("ready", {}).get("live_port")

    def tell(self, line: str) -> None:
        say(self.child, line)  # if it died, the report says so (finish)

    @property
    def live_url(self) -> str | None:
        return None if self._live_port is None else f"ws://{self.live_host}:{self._live_port}"

    def finish(self, deaths: dict[int, dict[str, Any]]) -> None:
        """After every process has ended and the listener has drained: the rest of the recording."""
        rec = self.child
        if rec is None:
            return
        self.child = None
        say(rec, f"stop {json.dumps({str(k): v for k, v in deaths.items()})}")
        try:
            rec.proc.wait(timeout=RECORDER_FINISH_S)
        except subprocess.TimeoutExpired:
            terminate([rec])
        rec.drain()
        summary = rec.marks.get("summary", {}).get("summary")
        if summary is None:
            why = " | ".join(rec.stderr_tail[-3:]) or f"exit {rec.proc.returncode}"
            summary = {"path": "run.mcap", "error": f"the recorder ended without finishing the file: {why}"}
        self.summary = summary
