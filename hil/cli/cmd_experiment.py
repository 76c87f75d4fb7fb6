"""``fleet sweep`` and ``fleet tune``: experiments over many reference-engine runs on a Dask
cluster (hil.experiment; docs/experiments.md)."""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path
from typing import Any

from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn
from rich.table import Table

from hil.cli.common import EXIT_INTERRUPTED, UsageError, err, out

TABLE_ROWS = 40


def register(sub: argparse._SubParsersAction) -> None:
    s = sub.add_parser("sweep", help="run a scenario over axes of values and seeds on a Dask cluster (reference engine)")
    s.add_argument("sweep", help="the sweep file (.toml; docs/experiments.md)")
    s.add_argument("--out", help="output directory (default runs/<sweep file's name>-sweep)")
    _cluster_options(s)
    s.add_argument("--resume", action="store_true", help="keep the runs already in OUT/runs.jsonl and run only the rest")
    s.add_argument("--confirm-hil", type=int, default=0, metavar="K", help="run the K best points again as HIL lockstep fleets")
    s.set_defaults(func=cmd_sweep)
    register_tune(sub)


def _cluster_options(s: argparse.ArgumentParser) -> None:
    s.add_argument("--workers", type=int, help="LocalCluster worker processes (default: one per core)")
    s.add_argument("--scheduler", metavar="tcp://HOST:PORT", help="use this existing Dask cluster instead of a LocalCluster")


def workers_arg(a: argparse.Namespace) -> int:
    if a.workers is not None and a.scheduler is not None:
        raise UsageError("--workers is for the LocalCluster: an existing cluster (--scheduler) has its own")
    if a.workers is not None and not 1 <= a.workers <= 256:
        raise UsageError(f"--workers must be 1..256, got {a.workers}")
    if a.scheduler is not None and not a.scheduler.startswith(("tcp://", "tls://", "inproc://")):
        raise UsageError(f"--scheduler must be a Dask address (tcp://HOST:PORT), got {a.scheduler!r}")
    from hil.experiment import cluster  # Dask: imported by the commands that use it, not by every `fleet`

    return a.workers or cluster.default_workers()


def progress_bar(what: str) -> Progress:
    return Progress(TextColumn(f"[bold]{what}[/]"), BarColumn(), MofNCompleteColumn(), TextColumn("runs"),
                    TimeElapsedColumn(), TextColumn("ETA"), TimeRemainingColumn(), console=err, transient=True)  # fmt: skip


def _cell(st: dict[str, Any]) -> str:
    m, lo = st["mean"], st["ci95_low"]
    if math.isnan(m):
        return "-"
    half = m - lo
    if math.isnan(half):
        return f"{m:.4g}"
    return f"{m:.4g} ± {0.0 if half <= 1e-9 * max(1.0, abs(m)) else half:.2g}"  # no float noise as a width


def summary_table(sw: Any, summ: list[dict[str, Any]]) -> Table:
    t = Table(*(a.path for a in sw.axes), "runs", *sw.metrics[:4],
              title=f"{len(summ)} points x {len(sw.seeds)} seed(s): mean ± half its 95 % interval")  # fmt: skip
    for e in summ[:TABLE_ROWS]:
        errs = f" ({e['errors']} failed)" if e["errors"] else ""
        t.add_row(*e["labels"], f"{e['runs']}{errs}", *(_cell(e["metrics"][m]) for m in sw.metrics[:4]))
    if len(summ) > TABLE_ROWS:
        t.caption = f"first {TABLE_ROWS} of {len(summ)} rows: summary.csv has them all"
    return t


def cmd_sweep(a: argparse.Namespace) -> int:
    from hil.experiment import points, sweep_file, sweep_run

    sw = sweep_file.load(a.sweep)
    points.check_paths(sw)
    workers = workers_arg(a)
    if a.confirm_hil < 0:
        raise UsageError("--confirm-hil K needs K >= 0")
    dest = Path(a.out or f"runs/{Path(a.sweep).stem}-sweep")
    where = a.scheduler or f"a LocalCluster of {workers} worker(s)"
    err.print(f"{sw.runs} runs ({len(sw.axes)} axes, {len(sw.seeds)} seeds) on {where} -> {dest}")
    t0 = time.perf_counter()
    with progress_bar(Path(a.sweep).stem) as bar:
        task = bar.add_task("sweep", total=sw.runs)
        res = sweep_run.run(
            sw, a.sweep, dest, workers, a.scheduler, a.resume, progress=lambda k, n: bar.update(task, completed=k)
        )
    rep = res.report
    out.print(summary_table(sw, res.summary))
    b = rep["bench"]
    if b.get("runs"):
        err.print(f"{b['runs']} runs in {b['elapsed_s']:.1f} s on {b['workers']} worker(s): {b['runs_per_min']} runs/min, "
                  f"{b['overhead_per_run_ms']} ms of scheduling per run")  # fmt: skip
    if rep["errors"]:
        err.print(f"[yellow]{rep['errors']} run(s) failed:[/] their error is in runs.csv")
    if res.interrupted:
        again = f"fleet sweep {a.sweep} --out {dest} --resume"
        err.print(f"[bold]interrupted:[/] {rep['done']} of {rep['runs']} runs kept; `{again}` runs the rest")
        return EXIT_INTERRUPTED
    if a.confirm_hil:
        from hil.experiment import confirm

        rep["confirm_hil"] = confirm.sweep_points(sw, res, dest, a.confirm_hil)
        out.print(confirm.table(rep["confirm_hil"]))
        confirm.save(rep, dest)
    err.print(f"done in {time.perf_counter() - t0:.1f} s -> {dest}/report.json")
    return 0


def register_tune(sub: argparse._SubParsersAction) -> None:
    s = sub.add_parser("tune", help="tune a scenario's parameters with Optuna on a Dask cluster (reference engine)")
    s.add_argument("scenario", help="built-in name, scale-N, or path to a .toml file")
    s.add_argument("--space", required=True, help="the search space (.toml; docs/experiments.md)")
    s.add_argument(
        "--objective", action="append", required=True, metavar="METRIC", help="a metric to optimise (twice: a Pareto front)"
    )
    s.add_argument(
        "--under", action="append", default=[], metavar="PATH=VALUE", help="a setting for every run (network.loss=0.2)"
    )
    s.add_argument("--trials", type=int, default=40, help="trials in the study, in all (default %(default)s)")
    s.add_argument(
        "--seeds", type=int, default=4, help="runs per trial, seeds 0..N-1; the objective is their mean (default %(default)s)"
    )
    s.add_argument(
        "--check-seeds", type=int, default=10, help="fresh seeds for the tuned-against-own check (default %(default)s)"
    )
    s.add_argument("--out", help="output directory (default runs/<scenario>-tune); holds study.db: a second call goes on")
    _cluster_options(s)
    s.add_argument(
        "--confirm-hil",
        type=int,
        default=0,
        metavar="K",
        help="run the tuned and the scenario's own values (K fresh seeds) as HIL lockstep fleets",
    )
    s.set_defaults(func=cmd_tune)


def _under(items: list[str]) -> dict[str, Any]:
    import tomllib

    got: dict[str, Any] = {}
    for item in items:
        path, sep, text = item.partition("=")
        if not sep or not path:
            raise UsageError(f"--under {item!r}: give PATH=VALUE (network.loss=0.2)")
        try:
            got[path.strip()] = tomllib.loads(f"v = {text.strip()}")["v"]
        except tomllib.TOMLDecodeError:
            got[path.strip()] = text.strip()  # a bare word: a string
    return got


def _tune_spec(a: argparse.Namespace) -> Any:
    from hil.experiment import space_file, tune
    from hil.experiment.metric_names import METRICS

    for m in a.objective:
        if m not in METRICS:
            raise UsageError(f"--objective {m!r}: one of {', '.join(METRICS)}")
    if len(a.objective) > 2 or len(set(a.objective)) != len(a.objective):
        raise UsageError("--objective: one metric, or two different ones (a Pareto front)")
    for name, v, low in (
        ("--trials", a.trials, 1),
        ("--seeds", a.seeds, 1),
        ("--check-seeds", a.check_seeds, 2),
        ("--confirm-hil", a.confirm_hil, 0),
    ):
        if v < low:
            raise UsageError(f"{name} must be >= {low}, got {v}")
    return tune.TuneSpec(
        a.scenario, _under(a.under), space_file.load(a.space), tuple(a.objective), a.trials, a.seeds, a.check_seeds
    )


def cmd_tune(a: argparse.Namespace) -> int:
    from hil import scenario
    from hil.experiment import cluster, confirm, tune
    from hil.experiment.points import check_paths, edited
    from hil.experiment.sweep_file import Sweep

    spec = _tune_spec(a)
    check_paths(Sweep(spec.base, spec.under | {p: _probe(d) for p, d in spec.space.items()}, (), (0,), spec.objectives, 0))
    scenario.parse(*edited(spec.base, spec.under.items()))  # the --under settings must make a valid scenario
    workers = workers_arg(a)
    dest = Path(a.out or f"runs/{Path(a.scenario).stem}-tune")
    dest.mkdir(parents=True, exist_ok=True)
    study = tune.study_for(spec, dest)
    t0 = time.perf_counter()
    with cluster.client(workers, a.scheduler) as c:
        with progress_bar(f"tune {Path(a.scenario).stem}") as bar:
            task = bar.add_task("tune", total=spec.trials)
            finished = tune.optimise(spec, study, c, progress=lambda k, n: bar.update(task, completed=k, total=n))
        if not finished:
            err.print(f"[bold]interrupted:[/] the study ({dest}/study.db) keeps its finished trials; the same command goes on")
            return EXIT_INTERRUPTED
        best, front = tune.best_settings(study, spec.objectives)
        with err.status(f"checking the tuned values against the scenario's own on {spec.check_seeds} fresh seeds"):
            checked = tune.check(spec, c, best)
    rep = _tune_outputs(spec, study, best, front, checked, dest, a)
    if a.confirm_hil:
        rep["confirm_hil"] = _confirm_tuned(spec, best, dest, a.confirm_hil)
        out.print(confirm.table(rep["confirm_hil"]))
        confirm.save(rep, dest)
    err.print(f"done in {time.perf_counter() - t0:.1f} s -> {dest}/best.toml, {dest}/report.json")
    return 0


def _probe(d: Any) -> Any:
    """A value of a parameter's range, to find a path that names nothing before anything runs."""
    return d.choices[0] if hasattr(d, "choices") else d.low


def _tune_outputs(
    spec: Any, study: Any, best: dict[str, Any], front: list[Any], checked: dict[str, Any], dest: Path, a: argparse.Namespace
) -> dict[str, Any]:
    import json

    from hil.experiment import tune_report

    tune_report.write_best(spec.base, spec.under | best, dest / "best.toml")
    tune_report.write_trials(study, spec.objectives, dest / "trials.csv")
    made = tune_report.plots(study, spec.objectives, dest)
    t = Table(
        "trial", *spec.objectives, *best, title="best trials" if len(front) == 1 else f"the Pareto front ({len(front)} trials)"
    )
    for tr in front[:TABLE_ROWS]:
        t.add_row(
            str(tr.number),
            *(f"{v:.5g}" for v in tr.values),
            *(f"{tr.params[k]:.5g}" if isinstance(tr.params[k], float) else str(tr.params[k]) for k in best),
        )
    out.print(t)
    c = Table(
        "objective",
        "scenario's own",
        "tuned",
        "improvement",
        title=f"fresh seeds {checked['seeds'][0]}-{checked['seeds'][1]}: mean ± half its 95 % interval",
    )
    for m, r in checked["objectives"].items():
        imp = r["improvement_pct"]
        c.add_row(m, _cell(r["scenario"]), _cell(r["tuned"]), "-" if imp is None else f"{imp:+.1f} %")
    out.print(c)
    rep = {"scenario": spec.base, "under": spec.under, "objectives": list(spec.objectives), "trials": spec.trials,
           "seeds_per_trial": spec.seeds, "best": best,
           "front": [{"trial": tr.number, "values": tr.values, "params": tr.params} for tr in front],
           "check": checked, "files": ["best.toml", "trials.csv", "study.db", *made]}  # fmt: skip
    (dest / "report.json").write_text(json.dumps(rep, indent=2) + "\n")
    return rep


def _confirm_tuned(spec: Any, best: dict[str, Any], dest: Path, k: int) -> list[dict[str, Any]]:
    """The scenario's own and the tuned values at K fresh seeds, each as a HIL lockstep fleet,
    against its reference run on the first objective."""
    from hil.experiment import confirm, points, tune
    from hil.experiment.task import run_point

    rows: list[dict[str, Any]] = []
    for label, settings in (("scenario", {}), ("tuned", best)):
        for seed in range(tune.CHECK_SEED0, tune.CHECK_SEED0 + k):
            doc, name = points.edited(spec.base, [*spec.under.items(), *settings.items(), ("network.seed", seed)])
            ref = run_point(seed, "", doc, name, "", spec.objectives)
            hil = confirm.hil_run(doc, name, dest / "confirm" / f"{label}-seed{seed}")
            rows.append(
                {"point": {"values": label}, "seed": seed, "rank": len(rows) + 1}
                | confirm.compare(spec.objectives[0], ref[spec.objectives[0]], hil)
            )
    return rows
