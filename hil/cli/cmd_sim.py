"""``fleet scenarios``, ``fleet sim`` (the reference engine), ``fleet reproduce`` (the paper) and
``fleet replay`` (an animation of a run): the commands that need no fleet of processes."""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from rich.markup import escape
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn
from rich.table import Table

from hil import scenario
from hil.cli import terminal
from hil.cli.common import (
    UsageError,
    check_live_port,
    err,
    fmt,
    impaired,
    live_option,
    network_options,
    out,
    safety_line,
    scenario_name,
)
from hil.record import run_mcap


def register(sub: argparse._SubParsersAction) -> None:
    s = sub.add_parser("scenarios", help="list the built-in scenarios")
    s.set_defaults(func=cmd_scenarios)
    s = sub.add_parser("sim", help="run a scenario in the in-process reference engine")
    s.add_argument("scenario", help="built-in name (see `fleet scenarios`) or path to a .toml file")
    s.add_argument("--out", help="output directory (default runs/<name>-sim)")
    live_option(s)
    network_options(s)
    s.set_defaults(func=cmd_sim)
    s = sub.add_parser("reproduce", help="run the paper's experiments and compare with its numbers")
    s.add_argument("--out", default="runs/reproduce", help="output directory (default runs/reproduce)")
    s.set_defaults(func=cmd_reproduce)
    s = sub.add_parser("replay", help="an animation (GIF, MP4) of a run from its recording or trajectories.csv")
    s.add_argument("dir", help="the run's directory (fleet sim / fleet run --out)")
    s.add_argument("--out", help="the animation: .gif (Pillow) or .mp4 (needs ffmpeg); default DIR/replay.gif")
    s.add_argument("--speed", type=float, default=1.0, help="sim seconds per second of animation (default %(default)s)")
    s.add_argument("--fps", type=int, default=15, help="frames per second (default %(default)s)")
    s.set_defaults(func=cmd_replay)


def cmd_scenarios(_: argparse.Namespace) -> int:
    t = Table("name", "robots", "duration \\[s]", "description")
    for name in scenario.builtin_names():
        sc = scenario.load(name)
        t.add_row(name, str(len(sc.robots)), f"{sc.duration_s:g}", sc.description)
    g = scenario.load("scale-16")
    t.add_row("scale-N", "N (2-64)", f"{g.duration_s:g}", g.description.replace("16 robots", "N robots"))
    out.print(t)
    return 0


def cmd_sim(a: argparse.Namespace) -> int:
    # Here, not at the top: the report's plots import matplotlib, a second of every `fleet`
    # command's start-up (a minute in the VM's software-emulated CPUs), whatever the command.
    from hil.engine import acceptance, reference, report

    sc = impaired(scenario.load(scenario_name(a)), a)
    dest = Path(a.out or f"runs/{sc.name}-sim")
    live_port = check_live_port(a)
    t0 = time.perf_counter()
    with Progress(
        TextColumn(f"[bold]{escape(sc.name)}[/] sim"),
        BarColumn(),
        TextColumn("{task.completed}/{task.total} ticks"),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
        console=err,
        transient=True,
    ) as bar:
        task = bar.add_task("run", total=sc.ticks)
        dest.mkdir(parents=True, exist_ok=True)
        mc = run_mcap.open_run(sc, scenario_name(a), dest, engine="sim", live_port=live_port, live_host=a.live_host)
        if mc.server is not None:
            err.print(f"live view: ws://{a.live_host}:{mc.server.port} (Foxglove / Lichtblick: Open connection)")
        rec = reference.run(sc, progress=lambda k, n: bar.update(task, completed=k), on_batch=mc.feed)
        mc.deaths(rec.deaths)
    rep = report.write(sc, rec, "sim", dest, recording=mc.close())
    err.print(f"{sc.ticks} ticks in {time.perf_counter() - t0:.1f} s -> {dest}/report.json")
    out.print(terminal.metrics_table(rep["metrics"]))
    out.print(safety_line(rep))
    out.print(terminal.recording_line(rep.get("recording")), highlight=False)
    if "checks" in rep:
        out.print(terminal.checks_table(rep["checks"]))
        return acceptance.EXIT_CHECKS_FAILED if acceptance.failed(rep["checks"]) else 0
    return 0


def cmd_reproduce(a: argparse.Namespace) -> int:
    dest = Path(a.out)
    t0 = time.perf_counter()
    from hil.engine.reproduce import reproduce

    with err.status("running the paper's experiments") as status:
        res = reproduce(dest, progress=lambda name: status.update(f"running {name}"))
    (dest / "reproduction.json").write_text(json.dumps(res, indent=2) + "\n")
    t = Table("Table 1: V, k2", "settling distance \\[m] paper / here", "settling time \\[s] paper / here", title="Experiment 1")
    for row in res["table1"]:
        t.add_row(
            f"{row['leader_speed']:g} m/s, {row['k2']:g}",
            f"{row['paper_settling_distance_m']:.4f} / {fmt(row['settling_distance_m'])}",
            f"{row['paper_settling_time_s']:.2f} / {fmt(row['settling_time_s'], 2)}",
        )
    out.print(t)
    e2, e3, f6, sq = res["exp2"], res["exp3"], res["fig6"], res["square"]
    out.print(
        f"Experiment 2 (PID, eps = 3 m): settling {fmt(e2['settling_time_s'], 2)} s, "
        f"steady-state error {fmt(e2['steady_state_error_m'], 3)} m (paper: settled at 2.5-3 s, no error)"
    )
    out.print(
        f"Experiment 3: E enhanced {fmt(e3['E_enhanced_m'])} m (paper {e3['paper_E_enhanced_m']}), "
        f"E PID {fmt(e3['E_pid_m'])} m (paper {e3['paper_E_pid_m']}), "
        f"{e3['improvement_pct']:.1f} % lower (paper 57.6 %)"
    )
    out.print(
        f"Fig. 6: goal reached {f6['goal_reached']}, min clearance {fmt(f6['min_obstacle_clearance_m'], 3)} m, "
        f"final formation error {fmt(f6['final_formation_error_m'], 3)} m, collisions {f6['collisions']}"
    )
    out.print(
        f"Square: goal reached {sq['goal_reached']}, final deviations "
        f"{', '.join(fmt(d, 3) for d in sq['final_deviation_m'])} m, min clearance "
        f"{fmt(sq['min_obstacle_clearance_m'], 3)} m, min inter-robot {fmt(sq['min_interrobot_distance_m'], 2)} m, "
        f"formation settled at {fmt(sq['formation_settling_time_s'], 2)} s, collisions {sq['collisions']}"
    )
    err.print(f"done in {time.perf_counter() - t0:.1f} s -> {dest}/reproduction.json and one PNG per experiment")
    return 0


def cmd_replay(a: argparse.Namespace) -> int:
    from hil.record import replay

    run_dir = Path(a.dir)
    dest = Path(a.out) if a.out else run_dir / "replay.gif"
    try:
        run = replay.load(run_dir)
        with Progress(TextColumn(f"[bold]replay[/] {dest.name}"), BarColumn(), TextColumn("{task.completed}/{task.total} frames"),
                      TimeElapsedColumn(), console=err, transient=True) as bar:  # fmt: skip
            task = bar.add_task("frames", total=None)
            frames = replay.render(run, dest, speed=a.speed, fps=a.fps,
                                   progress=lambda i, n: bar.update(task, completed=i + 1, total=n))  # fmt: skip
    except replay.ReplayError as e:
        raise UsageError(str(e)) from None
    span = run.rec.t[-1]
    err.print(f"{frames} frames ({span:.1f} s of sim time at {a.speed:g}x, {a.fps} fps) from {run.source} -> {dest}",
              highlight=False)  # fmt: skip
    return 0
