"""``fleet test PATH...``: scenario files as a test suite, each judged by its own ``[checks]``."""

from __future__ import annotations

import argparse
import signal
import time
from pathlib import Path
from typing import TYPE_CHECKING

from rich.table import Table

from hil.cli.common import EXIT_INTERRUPTED, UsageError, err, out

if TYPE_CHECKING:
    from hil.suite import runner

STATUS_STYLE = {"passed": "green", "failed": "bold red", "error": "bold red"}


def register(sub: argparse._SubParsersAction) -> None:
    s = sub.add_parser("test", help="run scenario files or folders as tests, each against its own [checks]; JUnit XML")
    s.add_argument("paths", nargs="+", metavar="PATH", help="scenario .toml files, folders of them, or built-in names")
    s.add_argument("--engine", choices=("hil", "sim"), default="hil",
                   help="hil: the HIL fleet, real processes (default); sim: the reference engine, in-process")  # fmt: skip
    s.add_argument("--clock", choices=("lockstep", "realtime"), default="lockstep",
                   help="the HIL fleet's clock (default lockstep: exact at any speed, so runs go side by side)")  # fmt: skip
    s.add_argument("--transport", choices=("auto", "socketcan", "loopback"), default="auto",
                   help="the CAN buses: vcan where the kernel has SocketCAN, else cfloop (auto)")  # fmt: skip
    s.add_argument("--jobs", type=int, metavar="N", help="runs at once (default: one a core; realtime: 1)")
    s.add_argument("--junit", metavar="FILE", help="write JUnit XML here (Jenkins, GitLab, GitHub test reporters)")
    s.add_argument("--out", default="runs/test", help="a run directory per scenario under this (default runs/test)")
    s.add_argument("--duration", type=float, metavar="S", help="run each scenario for S simulated seconds, not its duration_s")
    s.add_argument("--gcs", default="none", help="every robot's ground station HOST:PORT (default none)")
    s.set_defaults(func=cmd_test)


def cmd_test(a: argparse.Namespace) -> int:
    from hil.suite import discover, junit, runner

    if a.engine == "sim" and a.clock == "realtime":
        raise UsageError("--clock realtime is the HIL fleet's: the reference engine has no wall clock")
    if a.jobs is not None and a.jobs < 1:
        raise UsageError(f"--jobs must be 1 or more, got {a.jobs}")
    if a.jobs is not None and a.jobs > 1 and a.engine == "hil" and a.clock == "realtime":
        raise UsageError("a realtime fleet needs the cores to itself: --jobs 1 with --clock realtime")
    cases = discover.cases(a.paths, a.duration)  # every file loaded first: a bad one is exit 2, nothing run
    jobs = a.jobs or runner.default_jobs(a.engine, a.clock)
    suite = f"fleet test ({a.engine}" + (f", {a.clock})" if a.engine == "hil" else ")")
    dest = Path(a.out)
    err.print(f"{len(cases)} scenario{'s' * (len(cases) != 1)} on {suite[12:-1]}, {jobs} at once -> {dest}/", highlight=False)
    for c in cases:
        if not c.sc.checks:
            err.print(f"  {c.label}: no [checks]: it passes if it runs", highlight=False)
    stop = {"asked": False}

    def on_sigint(*_: object) -> None:
        stop["asked"] = True

    n_done = [0]

    def on_end(o: runner.Outcome) -> None:
        n_done[0] += 1
        c = (o.report or {}).get("checks", {}).get("counts")
        what = o.why() if o.status == runner.ERROR else (f"{c['pass']} passed, {c['fail']} failed" if c else "no checks")
        err.print(f"[{n_done[0]}/{len(cases)}] {o.case.label}: [{STATUS_STYLE[o.status]}]{o.status}[/] ({what}) "
                  f"in {o.seconds:.1f} s", highlight=False)  # fmt: skip

    t0 = time.monotonic()
    old = signal.signal(signal.SIGINT, on_sigint)
    try:
        outcomes = runner.run_all(cases, a.engine, a.clock, a.transport, dest, jobs, gcs=a.gcs,
                                  on_start=lambda o: err.print(f"  start {o.case.label}", highlight=False),
                                  on_end=on_end, stop=lambda: stop["asked"])  # fmt: skip
    finally:
        signal.signal(signal.SIGINT, old)
    seconds = time.monotonic() - t0
    if a.junit:
        junit.write(outcomes, Path(a.junit), suite, seconds)
        err.print(f"JUnit XML -> {a.junit}", highlight=False)
    out.print(_table(outcomes))
    if stop["asked"]:
        return EXIT_INTERRUPTED
    if any(o.status == runner.ERROR for o in outcomes):
        return 1
    return 0 if all(o.status == runner.PASSED for o in outcomes) else runner.EXIT_CHECKS_FAILED


def _table(outcomes: list[runner.Outcome]) -> Table:
    t = Table("scenario", "result", "checks", "failed checks (measured, bound)", "run directory", title="fleet test",
              title_justify="left")  # fmt: skip
    for o in outcomes:
        sec = (o.report or {}).get("checks", {})
        c = sec.get("counts")
        failed = "; ".join(f"{v['name']} {v['value'] if v['value'] is None else format(v['value'], '.4g')}, {v['bound']}"
                           for v in sec.get("checks", []) if v["status"] == "fail")  # fmt: skip
        counts = (
            "-"
            if c is None
            else f"{c['pass']}/{c['pass'] + c['fail']}" + (f" (+{c['not measured']} n/m)" if c["not measured"] else "")
        )
        why = failed or (o.why() if o.status == "error" else "")
        t.add_row(o.case.label, f"[{STATUS_STYLE[o.status]}]{o.status}[/]", counts, why, str(o.run_dir))
    n = len(outcomes)
    t.caption = f"{sum(o.status == 'passed' for o in outcomes)} of {n} passed"
    return t
