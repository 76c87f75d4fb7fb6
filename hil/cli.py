"""The ``fleet`` command."""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn
from rich.table import Table

from hil import engine_sim, report, scenario
from hil.reproduce import reproduce

EXIT_BAD_INPUT = 2

err = Console(stderr=True)
out = Console()


def _load(name: str) -> scenario.Scenario:
    try:
        return scenario.load(name)
    except scenario.ScenarioError as e:
        err.print(f"[bold red]error:[/] {e}")
        sys.exit(EXIT_BAD_INPUT)


def cmd_scenarios(_: argparse.Namespace) -> int:
    t = Table("name", "robots", "duration [s]", "description")
    for name in scenario.builtin_names():
        sc = scenario.load(name)
        t.add_row(name, str(len(sc.robots)), f"{sc.duration_s:g}", sc.description)
    out.print(t)
    return 0


def cmd_sim(a: argparse.Namespace) -> int:
    sc = _load(a.scenario)
    dest = Path(a.out or f"runs/{sc.name}-sim")
    t0 = time.perf_counter()
    with Progress(
        TextColumn(f"[bold]{sc.name}[/] sim"),
        BarColumn(),
        TextColumn("{task.completed}/{task.total} ticks"),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
        console=err,
        transient=True,
    ) as bar:
        task = bar.add_task("run", total=sc.ticks)
        rec = engine_sim.run(sc, progress=lambda k, n: bar.update(task, completed=k))
    rep = report.write(sc, rec, "sim", dest)
    m = rep["metrics"]
    err.print(f"{sc.ticks} ticks in {time.perf_counter() - t0:.1f} s -> {dest}/report.json")
    t = Table("metric", "value")
    for k, v in m.items():
        t.add_row(k, json.dumps(v) if not isinstance(v, float) else f"{v:.4g}")
    out.print(t)
    return 0


def _fmt(x: float | None, nd: int = 4) -> str:
    return "-" if x is None else f"{x:.{nd}f}"


def cmd_reproduce(a: argparse.Namespace) -> int:
    dest = Path(a.out)
    t0 = time.perf_counter()
    with err.status("running the paper's experiments") as status:
        res = reproduce(dest, progress=lambda name: status.update(f"running {name}"))
    (dest / "reproduction.json").write_text(json.dumps(res, indent=2) + "\n")
    t = Table("Table 1: V, k2", "settling distance [m] paper / here", "settling time [s] paper / here", title="Experiment 1")
    for row in res["table1"]:
        t.add_row(
            f"{row['leader_speed']:g} m/s, {row['k2']:g}",
            f"{row['paper_settling_distance_m']:.4f} / {_fmt(row['settling_distance_m'])}",
            f"{row['paper_settling_time_s']:.2f} / {_fmt(row['settling_time_s'], 2)}",
        )
    out.print(t)
    e2, e3, f6, sq = res["exp2"], res["exp3"], res["fig6"], res["square"]
    out.print(
        f"Experiment 2 (PID, eps = 3 m): settling {_fmt(e2['settling_time_s'], 2)} s, "
        f"steady-state error {_fmt(e2['steady_state_error_m'], 3)} m (paper: settled at 2.5-3 s, no error)"
    )
    out.print(
        f"Experiment 3: E enhanced {_fmt(e3['E_enhanced_m'])} m (paper {e3['paper_E_enhanced_m']}), "
        f"E PID {_fmt(e3['E_pid_m'])} m (paper {e3['paper_E_pid_m']}), "
        f"{e3['improvement_pct']:.1f} % lower (paper 57.6 %)"
    )
    out.print(
        f"Fig. 6: goal reached {f6['goal_reached']}, min clearance {_fmt(f6['min_obstacle_clearance_m'], 3)} m, "
        f"final formation error {_fmt(f6['final_formation_error_m'], 3)} m, collisions {f6['collisions']}"
    )
    out.print(
        f"Square: goal reached {sq['goal_reached']}, final deviations "
        f"{', '.join(_fmt(d, 3) for d in sq['final_deviation_m'])} m, min clearance "
        f"{_fmt(sq['min_obstacle_clearance_m'], 3)} m, min inter-robot {_fmt(sq['min_interrobot_distance_m'], 2)} m, "
        f"formation settled at {_fmt(sq['formation_settling_time_s'], 2)} s, collisions {sq['collisions']}"
    )
    err.print(f"done in {time.perf_counter() - t0:.1f} s -> {dest}/reproduction.json and one PNG per experiment")
    return 0


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="fleet", description="consensus-fleet: leader-follower robot fleet bench")
    sub = p.add_subparsers(dest="command", required=True)
    s = sub.add_parser("scenarios", help="list the built-in scenarios")
    s.set_defaults(func=cmd_scenarios)
    s = sub.add_parser("sim", help="run a scenario in the in-process reference engine")
    s.add_argument("scenario", help="built-in name (see `fleet scenarios`) or path to a .toml file")
    s.add_argument("--out", help="output directory (default runs/<name>-sim)")
    s.set_defaults(func=cmd_sim)
    s = sub.add_parser("reproduce", help="run the paper's experiments and compare with its numbers")
    s.add_argument("--out", default="runs/reproduce", help="output directory (default runs/reproduce)")
    s.set_defaults(func=cmd_reproduce)
    return p


def main(argv: list[str] | None = None) -> int:
    a = parser().parse_args(argv)
    return int(a.func(a))


if __name__ == "__main__":
    sys.exit(main())
