"""``fleet test``'s runs: each scenario a ``fleet run`` (or ``fleet sim``) of its own, in a child
process with its output in the run directory, as many at once as the cores allow, each judged by
its own ``[checks]`` (report.json "checks")."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hil.engine.acceptance import EXIT_CHECKS_FAILED
from hil.run.fleet_run import SHARED_CPUS_ENV
from hil.scenario.acceptance import COMPARE, METRICS
from hil.suite.discover import Case

ENGINES = ("hil", "sim")  # the HIL fleet (fleet run), the reference engine (fleet sim)
LOG = "fleet-test.log"  # each run's own output, in its run directory
# checks held; a check failed; the run itself failed; never started (an interrupted suite)
PASSED, FAILED, ERROR, NOT_RUN = "passed", "failed", "error", "not run"
INTERRUPTED_CODES = (130, -signal.SIGINT)  # fleet's own Ctrl-C exit; Python's, killed by SIGINT
RUN_TIMEOUT_S = 3600.0  # a run still going after this long is stopped and is an error


@dataclass
class Outcome:
    case: Case
    run_dir: Path
    exit_code: int | None = None  # None: not finished (interrupted, or never started)
    seconds: float = 0.0
    report: dict[str, Any] | None = None
    started: float | None = field(default=None, repr=False)  # monotonic; None: never started
    timed_out: bool = False

    @property
    def status(self) -> str:
        if self.started is None:
            return NOT_RUN
        if self.exit_code == 0:
            return PASSED
        if self.exit_code == EXIT_CHECKS_FAILED and self.report is not None and "checks" in self.report:
            return FAILED
        return ERROR

    @property
    def advisory(self) -> str | None:
        """Why this run's checks set no verdict (--duration), or None."""
        a: str | None = ((self.report or {}).get("checks") or {}).get("advisory")
        return a

    @property
    def log(self) -> Path:
        return self.run_dir / LOG

    def log_tail(self, lines: int = 40) -> str:
        return tail(self.log, lines)

    def why(self) -> str:
        """One line: what went wrong (the run's failure, or its exit code)."""
        fail = (self.report or {}).get("failure")
        if self.started is None:
            return "not run: the suite was stopped first"
        if self.timed_out:
            return f"stopped after {self.seconds:.0f} s: past the run time-out"
        if self.exit_code is None:
            return "interrupted before it ended"
        return f"exit {self.exit_code}" + (f": {fail}" if fail else "")


def argv(case: Case, engine: str, clock: str, transport: str, run_dir: Path, gcs: str) -> list[str]:
    """The ``fleet`` command line of one case."""
    base = [sys.executable, "-m", "hil.cli"]
    dur = ["--duration", repr(case.sc.duration_s)]
    if engine == "sim":
        return [*base, "sim", case.arg, "--out", str(run_dir), *dur]
    compare = any(METRICS[c.metric].needs == COMPARE for c in case.sc.checks)
    return [*base, "run", case.arg, "--out", str(run_dir), "--clock", clock, "--transport", transport, "--gcs", gcs, *dur,
            *(["--compare"] if compare else [])]  # fmt: skip


def default_jobs(engine: str, clock: str) -> int:
    """A realtime fleet needs the cores to itself: one at a time. Otherwise one a core."""
    return 1 if engine == "hil" and clock == "realtime" else max(1, len(os.sched_getaffinity(0)))


def run_all(
    cases: list[Case], engine: str, clock: str, transport: str, out: Path, jobs: int, gcs: str = "none",
    on_start: Callable[[Outcome], None] = lambda o: None, on_end: Callable[[Outcome], None] = lambda o: None,
    stop: Callable[[], bool] = lambda: False, timeout_s: float = RUN_TIMEOUT_S,
) -> list[Outcome]:  # fmt: skip
    """Every case run, ``jobs`` at once, in the order given; ``stop()`` true ends the running
    ones with SIGINT (each writes what it has, as on Ctrl-C) and starts no more; a run past
    ``timeout_s`` is stopped the same way. Returns every case's outcome, the unstarted ones too."""
    env = {k: v for k, v in os.environ.items() if k != "FORCE_COLOR"}
    env["NO_COLOR"] = "1"  # plain text in the logs and in the JUnit XML that quotes them
    if engine == "hil" and clock == "lockstep" and jobs > 1:
        env[SHARED_CPUS_ENV] = "1"  # fleets beside each other: none takes real-time priority over the rest
    outcomes = [Outcome(c, out / c.label) for c in cases]
    waiting = list(outcomes)
    running: dict[subprocess.Popen[bytes], Outcome] = {}
    interrupted = False
    while waiting or running:
        if stop() and not interrupted:
            interrupted = True
            for p in running:
                p.send_signal(signal.SIGINT)
            waiting = []
        now = time.monotonic()
        for p, o in running.items():
            if not o.timed_out and o.started is not None and now - o.started > timeout_s:
                o.timed_out = True
                p.send_signal(signal.SIGINT)  # the bench stops its processes, as on Ctrl-C
        while waiting and len(running) < jobs and not interrupted:
            o = waiting.pop(0)
            o.run_dir.mkdir(parents=True, exist_ok=True)
            (o.run_dir / "report.json").unlink(missing_ok=True)  # a report there now is an earlier run's
            with o.log.open("wb") as log:
                # Its own session: the terminal's Ctrl-C reaches this process, which passes it on once.
                p = subprocess.Popen(argv(o.case, engine, clock, transport, o.run_dir, gcs), stdin=subprocess.DEVNULL,
                                     stdout=log, stderr=subprocess.STDOUT, env=env, start_new_session=True)  # fmt: skip
            o.started = time.monotonic()
            running[p] = o
            on_start(o)
        for p in [p for p in running if p.poll() is not None]:
            o = running.pop(p)
            o.exit_code = None if interrupted and p.returncode in INTERRUPTED_CODES else p.returncode
            o.seconds = time.monotonic() - (o.started or 0.0)
            o.report = _report(o.run_dir)
            on_end(o)
        time.sleep(0.1)
    return outcomes


def tail(path: Path, lines: int = 40) -> str:
    """The last lines of a run's output file ("" if it has none)."""
    try:
        return "\n".join(path.read_text(errors="replace").splitlines()[-lines:])
    except OSError:
        return ""


def _report(run_dir: Path) -> dict[str, Any] | None:
    try:
        rep: dict[str, Any] = json.loads((run_dir / "report.json").read_text())
        return rep
    except (OSError, ValueError):
        return None
