"""``fleet`` as a user runs it: its own process (``python -m hil.cli``, the console script's
module), from the repository, output captured. Every test that drives the command goes through
here (the ``fleet`` fixture of tests/conftest.py, or ``fleet_popen`` for a run to watch or kill)."""

from __future__ import annotations

import os
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
FLEET = (sys.executable, "-m", "hil.cli")


def fleet(
    *args: object, timeout: float = 600.0, input: str | None = None, columns: int | None = None
) -> subprocess.CompletedProcess[str]:
    """``fleet ARGS...`` to its end; ``columns``: the terminal width rich lays its tables out for."""
    env = None if columns is None else {**os.environ, "COLUMNS": str(columns)}
    argv = [*FLEET, *map(str, args)]
    return subprocess.run(argv, capture_output=True, text=True, timeout=timeout, input=input, cwd=REPO, env=env)


def fleet_popen(*args: object, stdout: int | None = subprocess.PIPE, stderr: object = subprocess.PIPE) -> subprocess.Popen[str]:
    """``fleet ARGS...`` started, not waited for: the test watches it, stops it or kills it (and waits)."""
    return subprocess.Popen([*FLEET, *map(str, args)], stdout=stdout, stderr=stderr, text=True, cwd=REPO)  # type: ignore[arg-type]


FleetRun = Callable[..., "subprocess.CompletedProcess[str]"]  # the `fleet` fixture's type
