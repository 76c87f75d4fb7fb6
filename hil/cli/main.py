"""The ``fleet`` command: the parser made of each command group's own (``cmd_*`` modules, each
with its parser beside its commands), and the entry point, which turns bad input
(``common.UsageError``, and the scenario loader's ScenarioError) into one line on stderr and exit
code 2."""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from rich.markup import escape

from hil.cli import cmd_bench_ab, cmd_experiment, cmd_measure, cmd_run, cmd_setup, cmd_sim, cmd_test
from hil.cli.common import EXIT_BAD_INPUT, EXIT_INTERRUPTED, UsageError, err
from hil.experiment.errors import ClusterError, SweepError
from hil.scenario import ScenarioError

GROUPS = (cmd_sim, cmd_experiment, cmd_run, cmd_test, cmd_setup, cmd_measure, cmd_bench_ab)


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="fleet", description="consensus-fleet: leader-follower robot fleet bench")
    sub = p.add_subparsers(dest="command", required=True)
    for group in GROUPS:
        group.register(sub)
    return p


def main(argv: list[str] | None = None) -> int:
    a = parser().parse_args(argv)
    try:
        prof = os.environ.get("CF_PROFILE_DIR")  # developer aid: profile every bench process
        if prof:
            import cProfile

            path = Path(prof) / f"{a.command}-{os.getpid()}.prof"
            prof_run = cProfile.Profile()
            try:
                return int(prof_run.runcall(a.func, a))  # runctx would return None: every run exit 0
            finally:
                prof_run.dump_stats(str(path))
        return int(a.func(a))
    except (UsageError, ScenarioError, SweepError, ClusterError) as e:  # bad input: one line, exit 2, before anything runs
        err.print(f"[bold red]error:[/] {escape(str(e))}", soft_wrap=True)  # one line, however wide the terminal
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:  # a command with no Ctrl-C handling of its own: stopped where it was
        err.print("interrupted (Ctrl-C)")
        return EXIT_INTERRUPTED


if __name__ == "__main__":
    sys.exit(main())
