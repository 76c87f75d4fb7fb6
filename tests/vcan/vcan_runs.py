"""What the vcan suite's tests share: a HIL run on vcan0.. with something done to the buses
while it ticks (at a sim time, from the bench's progress), and a tool of can-utils run beside
it. Imported by the tests as a module of this folder (tests/vcan is on no package path)."""

from __future__ import annotations

import subprocess
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from scenario_files import builtin_file

from hil import scenario
from hil.run import fleet_run
from hil.run.options import GcsOptions, RunResult


def exp3_file(tmp: Path, duration_s: float, checks: str = "") -> Path:
    """Exp. 3's two robots (robot 0 leads on vcan0, robot 1 follows on vcan1), its own checks
    left out and these given instead."""
    return builtin_file(tmp, "exp3-enhanced", duration_s, checks, file="exp3-vcan.toml")


@dataclass
class Acted:
    """When ``act`` was done, in sim time: the world's last progress line before it (``after_s``
    >= the world's time when it was done >= ``before_s``) and the first after it."""

    before_s: float
    after_s: float | None = None


def run_with(path: Path, out: Path, at_s: float, act: Callable[[], None], **options: Any) -> tuple[RunResult, Acted | None]:
    """The scenario on SocketCAN in lockstep, ``act()`` done once the world has passed ``at_s``
    of sim time (robot_sim says its time every 50 ticks); None: the run ended first."""
    sc = scenario.load(str(path))
    acted: list[Acted] = []

    def watch(bench: fleet_run.Bench) -> None:
        prog = bench.sim_progress()
        if prog is None:
            return
        if not acted and prog["t"] >= at_s:
            acted.append(Acted(prog["t"]))
            act()
        elif acted and acted[0].after_s is None and prog["t"] > acted[0].before_s:
            acted[0].after_s = prog["t"]

    res = fleet_run.run(sc, str(path), out, "lockstep", "socketcan", on_progress=watch, **options)
    return res, (acted[0] if acted else None)


def quiet(path: Path, for_s: float = 3.0, limit_s: float = 120.0) -> None:
    """Wait until a file has stopped growing for ``for_s`` (a recorder in the slow VM still
    writing what it has read)."""
    size, since, deadline = -1, time.monotonic(), time.monotonic() + limit_s
    while time.monotonic() < deadline:
        now = path.stat().st_size
        if now != size:
            size, since = now, time.monotonic()
        elif time.monotonic() - since >= for_s:
            return
        time.sleep(0.2)


def sh(*argv: str) -> None:
    subprocess.run(argv, check=True, capture_output=True, text=True, timeout=30)


__all__ = ["Acted", "GcsOptions", "exp3_file", "quiet", "run_with", "sh"]
