"""``fleet test PATH...``: scenario files as a test suite, each judged by its own ``[checks]``."""

from __future__ import annotations

import argparse
import signal
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

from rich.markup import escape
from rich.table import Table

from hil.cli.common import EXIT_INTERRUPTED, UsageError, err, out

if TYPE_CHECKING:
    from hil.suite import discover, runner

STATUS_STYLE = {"passed": "green", "failed": "bold red", "error": "bold red", "not run": "yellow"}
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)  # Ctrl-C; a CI job cancelled; the terminal gone


def register(sub: argparse._SubParsersAction) -> None:
    s = sub.add_parser("test", help="run scenario files or folders as tests, each against its own [checks]; JUnit XML")
    s.add_argument("paths", nargs="+", metavar="PATH", help="scenario .toml files, folders of them, or scenario names")
    s.add_argument("--engine", choices=("hil", "sim"), default="hil",
                   help="hil: the HIL fleet, real processes (default); sim: the reference engine, in-process")  # fmt: skip
    s.add_argument("--clock", choices=("lockstep", "realtime"), default="lockstep",
                   help="the HIL fleet's clock (default lockstep: exact at any speed, so runs go side by side)")  # fmt: skip
    s.add_argument("--transport", choices=("auto", "socketcan", "loopback"), default="auto",
                   help="the CAN buses: vcan where the kernel has SocketCAN, else cfloop (auto)")  # fmt: skip
    s.add_argument("--jobs", type=int, metavar="N", help="runs at once (default: one a core; realtime or SocketCAN: 1)")
    s.add_argument("--junit", metavar="FILE", help="write JUnit XML here (Jenkins, GitLab, GitHub test reporters)")
    s.add_argument("--out", default="runs/test", help="a run directory per scenario under this (default runs/test)")
    s.add_argument("--duration", type=float, metavar="S", help="run each scenario for S simulated seconds, not its duration_s")
    s.add_argument("--gcs", default="none", help="every robot's ground station HOST:PORT (default none)")
    s.add_argument("--timeout", type=float, metavar="S", help="stop a run still going after S seconds: an error (default 3600)")
    s.set_defaults(func=cmd_test)


def _check_files(a: argparse.Namespace) -> None:
    """--out a folder (or to be one), --junit a file that can be written: said now, not after the runs."""
    dest = Path(a.out)
    if dest.exists() and not dest.is_dir():
        raise UsageError(f"--out {a.out}: a file, not a folder")
    if a.junit:
        j = Path(a.junit)
        if j.is_dir():
            raise UsageError(f"--junit {a.junit}: a folder; give the XML file's path")
        try:
            j.parent.mkdir(parents=True, exist_ok=True)
            j.touch()
        except OSError as e:
            raise UsageError(f"--junit {a.junit}: cannot write it ({e.strerror})") from None


def _check_options(a: argparse.Namespace) -> None:
    """Options that cannot go together, or this machine cannot give: UsageError, before anything runs."""
    if a.engine == "sim" and a.clock == "realtime":
        raise UsageError("--clock realtime is the HIL fleet's: the reference engine has no wall clock")
    if a.jobs is not None and a.jobs < 1:
        raise UsageError(f"--jobs must be 1 or more, got {a.jobs}")
    if a.jobs is not None and a.jobs > 1 and a.engine == "hil" and a.clock == "realtime":
        raise UsageError("a realtime fleet needs the cores to itself: --jobs 1 with --clock realtime")
    if a.engine == "hil" and a.transport == "socketcan":
        from hil.canbus.buses import kernel_has_socketcan

        if not kernel_has_socketcan():
            raise UsageError(
                "--transport socketcan: this kernel has no SocketCAN (use loopback, or `fleet vm run -- fleet test ...`)"
            )
    if a.timeout is not None and not a.timeout > 0:
        raise UsageError(f"--timeout must be > 0 seconds, got {a.timeout}")


def _on_vcan(a: argparse.Namespace, cases: list[discover.Case]) -> bool:
    """Whether runs go on the machine's vcan links: --transport socketcan, or auto where it picks them."""
    if a.engine != "hil" or a.transport == "loopback":
        return False
    from hil.canbus.buses import auto_picks_socketcan

    return a.transport == "socketcan" or any(auto_picks_socketcan(len(c.sc.robots)) for c in cases)


def _progress(total: int) -> Callable[[runner.Outcome], None]:
    """The line said as each run ends: n/total, its verdict, its checks' counts, how long."""
    from hil.suite import runner

    n_done = [0]

    def on_end(o: runner.Outcome) -> None:
        n_done[0] += 1
        c = (o.report or {}).get("checks", {}).get("counts")
        what = o.why() if o.status == runner.ERROR else (f"{c['pass']} passed, {c['fail']} failed" if c else "no checks")
        if o.advisory and o.status != runner.ERROR:
            what = f"checks advisory: {what}"
        err.print(f"[{n_done[0]}/{total}] {escape(o.case.label)}: [{STATUS_STYLE[o.status]}]{o.status}[/] "
                  f"({escape(what)}) in {o.seconds:.1f} s", highlight=False)  # fmt: skip

    return on_end


def cmd_test(a: argparse.Namespace) -> int:
    from hil.suite import discover, junit, runner

    _check_options(a)
    passed_over: list[Path] = []
    cases = discover.cases(a.paths, a.duration, passed_over)  # every file loaded first: a bad one is exit 2, nothing run
    _check_files(a)
    on_vcan = _on_vcan(a, cases)
    if on_vcan and a.jobs is not None and a.jobs > 1:
        raise UsageError("on SocketCAN every run takes the machine's vcan0..: one at a time (--jobs 1, or --transport loopback)")
    jobs = a.jobs or (1 if on_vcan else runner.default_jobs(a.engine, a.clock))
    suite = f"fleet test ({a.engine}" + (f", {a.clock})" if a.engine == "hil" else ")")
    dest = Path(a.out)
    say = lambda text: err.print(text, highlight=False, markup=False)  # noqa: E731 - names and paths are not markup
    say(f"{len(cases)} scenario{'s' * (len(cases) != 1)} on {suite[12:-1]}, {jobs} at once -> {dest}/")
    for p in passed_over:
        say(f"  passed over {p}: not a scenario (no [[robots]])")
    for c in cases:
        if not c.sc.checks:
            say(f"  {c.label}: no [checks]: it passes if it runs")
    stop = {"asked": False}

    def on_stop(*_: object) -> None:
        stop["asked"] = True

    t0 = time.monotonic()
    old = {s: signal.signal(s, on_stop) for s in STOP_SIGNALS}
    try:
        outcomes = runner.run_all(cases, a.engine, a.clock, a.transport, dest, jobs, gcs=a.gcs,
                                  on_start=lambda o: say(f"  start {o.case.label}"), on_end=_progress(len(cases)),
                                  stop=lambda: stop["asked"], timeout_s=a.timeout or runner.RUN_TIMEOUT_S)  # fmt: skip
    finally:
        for s, h in old.items():
            signal.signal(s, h)
    seconds = time.monotonic() - t0
    out.print(_table(outcomes))
    if a.junit:
        junit.write(outcomes, Path(a.junit), suite, seconds)
        say(f"JUnit XML -> {a.junit}")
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
        counts = "-" if c is None else f"{c['pass']}/{c['pass'] + c['fail']}"
        if c is not None and c["not measured"]:
            counts += f" (+{c['not measured']} n/m)"
        if o.advisory:
            counts += " advisory"
        why = failed or (o.why() if o.status in ("error", "not run") else "")
        t.add_row(escape(o.case.label), f"[{STATUS_STYLE[o.status]}]{o.status}[/]", counts, escape(why), escape(str(o.run_dir)))
    n = len(outcomes)
    t.caption = f"{sum(o.status == 'passed' for o in outcomes)} of {n} passed"
    return t
