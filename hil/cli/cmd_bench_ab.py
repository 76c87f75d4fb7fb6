"""``fleet bench-ab``: this tree's CPU per robot-tick against a reference tree's, in turns on
this host (hil.perf.ab), with its parser."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from rich.table import Table

from firmware.runtime.config import CLOCKS
from hil import scenario
from hil.cli.common import EXIT_INTERRUPTED, UsageError, err, out


def register(sub: argparse._SubParsersAction) -> None:
    s = sub.add_parser(
        "bench-ab",
        help="CPU per robot-tick of this tree against a reference (git revision or directory), run in turns on this host",
    )
    s.add_argument("ref", nargs="?", help="the reference: a git revision (92c99ee, main~3, a tag)")
    s.add_argument("--ref-tree", metavar="DIR", help="... or a directory holding the reference tree")
    s.add_argument("--repo", metavar="DIR", help="the git repository of REF (default: this tree's, else the working directory's)")
    s.add_argument("--scenario", default="square", help="built-in name or .toml file (default square)")
    s.add_argument("--pairs", type=int, default=3, help="pairs of runs, one of each tree (default %(default)s)")
    s.add_argument("--duration", type=float, metavar="S", help="seconds of each run (default: the scenario's duration_s)")
    s.add_argument("--clock", choices=CLOCKS, default="realtime", help="default realtime")
    s.add_argument("--no-record", action="store_true", help="no run.mcap in either tree's runs")
    s.add_argument("--insecure", action="store_true", help="plain zenoh in both trees' runs")
    s.add_argument("--max-ratio", type=float, metavar="R", help="exit 1 if the median this/ref ratio is above R (a CPU target)")
    s.add_argument("--out", default="runs/bench-ab", help="output directory")
    s.set_defaults(func=cmd_bench_ab)


def _reference(a: argparse.Namespace, dest: Path) -> tuple[Path, str]:
    from hil.perf import ab

    if (a.ref is None) == (a.ref_tree is None):
        raise UsageError("give the reference once: a git revision (REF) or a directory (--ref-tree DIR)")
    if a.ref_tree is not None:
        tree = Path(a.ref_tree).resolve()
        if not ab.is_tree(tree):
            raise UsageError(f"--ref-tree {a.ref_tree}: no {', '.join(ab.TREE_PACKAGES)} packages at its top level")
        return tree, str(tree)
    this = ab.this_tree()
    start = Path(a.repo) if a.repo else (this if (this / ".git").exists() else Path.cwd())
    try:
        return ab.extract_revision(a.ref, dest / "ref-tree", ab.repository(start)), a.ref
    except ab.AbError as e:
        raise UsageError(str(e)) from None


def cmd_bench_ab(a: argparse.Namespace) -> int:
    """The pairs of runs, a line as each ends, then the table and the plot (hil.perf.ab)."""
    from hil.perf import ab

    if a.pairs < 1:
        raise UsageError("--pairs: at least 1")
    if a.duration is not None and a.duration <= 0:
        raise UsageError("--duration: seconds > 0")
    scenario.load(a.scenario)  # a bad scenario is refused here, not in the first child's log
    name = scenario.portable(a.scenario)  # the runs' working directory is a tree
    dest = Path(a.out).resolve()
    dest.mkdir(parents=True, exist_ok=True)
    ref_tree, label = _reference(a, dest)
    plan = ab.AbPlan(name, a.pairs, a.duration, a.clock, not a.no_record, a.insecure)
    err.print(f"fleet bench-ab: {label} against this tree ({ab.this_tree()}), {a.pairs} pairs of {a.scenario}", highlight=False)

    def progress(k: int, side: str, r: dict[str, Any]) -> None:
        cpu = r.get("cpu_per_robot_tick_ms")
        err.print(f"pair {k}/{a.pairs} {side}: exit {r['exit_code']}, "
                  + ("no CPU figure" if cpu is None else f"{cpu:.3f} ms per robot-tick")
                  + f" ({r['wall_s']:.0f} s)" + (f", {r['failure']}" if r.get("failure") else ""), highlight=False)  # fmt: skip

    doc = ab.bench(plan, ref_tree, label, dest, progress)
    if doc["pairs"]:
        ab.plot(doc, dest / "bench-ab.png", a.max_ratio)
        _table(doc)
    if doc["interrupted"]:
        err.print(f"interrupted after {len(doc['pairs'])} whole pairs of {a.pairs} -> {dest}/bench-ab.json", highlight=False)
        return EXIT_INTERRUPTED
    s = doc["summary"]
    ok = s["failed_runs"] == 0 and s["ratio_median"] is not None
    if ok and a.max_ratio is not None and s["ratio_median"] > a.max_ratio:
        err.print(f"[bold red]median ratio {s['ratio_median']:.3f} is above --max-ratio {a.max_ratio:g}[/]")
        ok = False
    err.print(f"-> {dest}/bench-ab.json, bench-ab.png", highlight=False)
    return 0 if ok else 1


def _table(doc: dict[str, Any]) -> None:
    t = Table(title=f"fleet bench-ab: {doc['scenario']} ({doc['clock']}), CPU per robot-tick [ms]")
    for col in ("pair", "order", f"ref {doc['ref']}", "this tree", "this / ref"):
        t.add_column(col, justify="right")
    for row, ratio in zip(doc["pairs"], doc["ratios"]):
        cells = [_ms(row[s]) for s in ("ref", "this")]
        t.add_row(str(row["pair"]), " then ".join(row["order"]), *cells, "-" if ratio is None else f"{ratio:.3f}")
    out.print(t)
    s = doc["summary"]
    med = "-" if s["ratio_median"] is None else f"{s['ratio_median']:.3f}"
    out.print(f"median ratio {med} over {s['pairs_with_figures']} of {s['pairs']} pairs; failed runs {s['failed_runs']}")


def _ms(r: dict[str, Any]) -> str:
    cpu = r.get("cpu_per_robot_tick_ms")
    text = "-" if cpu is None else f"{cpu:.3f}"
    return text if r.get("exit_code") == 0 else f"{text} (exit {r['exit_code']})"
