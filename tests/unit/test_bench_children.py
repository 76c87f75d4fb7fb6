"""What the bench keeps of a child's output once the child has gone (hil.run.processes), and what
the terminal says of a recording that ended without its summary (hil.cli.terminal)."""

import json
import subprocess
import threading
from collections.abc import Iterator
from typing import Any, cast

from hil.cli.terminal import recording_line
from hil.run.processes import Child


class _ExitedProc:
    """A process that has already exited, its last lines still in the pipe: they come only when
    `release` is set, as on a loaded machine where the reader thread runs after the exit."""

    def __init__(self, lines: list[str], release: threading.Event) -> None:
        self.returncode = 0
        self._lines, self._release = lines, release
        self.stdout: Iterator[str] = self._out()
        self.stderr: Iterator[str] = iter(())

    def _out(self) -> Iterator[str]:
        self._release.wait()
        yield from self._lines

    def poll(self) -> int:
        return 0


def test_drain_waits_for_the_last_lines_of_an_exited_child() -> None:
    release = threading.Event()
    summary = {"summary": {"path": "run.mcap", "messages": {"/tf": 3}}}
    proc = _ExitedProc([json.dumps({"tick": 1}) + "\n", json.dumps(summary) + "\n"], release)
    child = Child("recorder", cast(subprocess.Popen[str], proc))
    child.start_readers()
    assert "summary" not in child.marks  # exited, and its reader has not run yet
    release.set()
    child.drain(timeout_s=10.0)
    assert child.marks["summary"]["summary"] == summary["summary"] and child.marks["tick"]["tick"] == 1


def test_a_recording_without_its_summary_is_named_as_an_error_not_a_crash() -> None:
    rec: dict[str, Any] = {"path": "run.mcap", "error": "the recorder ended without finishing the file: exit 0"}
    line = recording_line(rec)
    assert "run.mcap" in line and "exit 0" in line and "error" in line
    whole = {"path": "run.mcap", "messages": {"/tf": 2, "/events": 1}, "bytes": 2e6, "cpu_per_tick_us": 12.0,
             "share_of_period_pct": 0.12}  # fmt: skip
    assert "3 messages, 2.0 MB" in recording_line(whole)
