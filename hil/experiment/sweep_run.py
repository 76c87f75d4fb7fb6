"""``fleet sweep``'s work: every run not yet in the journal submitted to the cluster (Dask retries a
run whose worker died: ``RETRIES``, and the scheduler reschedules what a lost worker held), rows
journalled as they finish, then the tables, plots and report of every row there is — also after
Ctrl-C, which keeps what finished for ``--resume``."""

from __future__ import annotations

import json
import math
import time
import uuid
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from distributed import as_completed

from hil import scenario
from hil.experiment import cluster, plots, tables
from hil.experiment.journal import Journal
from hil.experiment.points import Point, document, expand
from hil.experiment.sweep_file import Sweep
from hil.experiment.task import run_point

POLL_S = 0.05
RETRIES = 3  # a run whose task failed (its worker killed under it, say) is tried again this often
ProgressFn = Callable[[int, int], None]  # (rows done, rows in all)


@dataclass
class SweepResult:
    report: dict[str, Any]
    summary: list[dict[str, Any]]
    interrupted: bool = False
    rows: dict[int, dict[str, Any]] = field(default_factory=dict)


def _task_args(sw: Sweep, p: Point) -> tuple[Any, ...]:
    try:
        doc, name = document(sw, p)
        return (p.index, p.key(), doc, name, "", sw.metrics)
    except scenario.ScenarioError as e:  # a path this point's base cannot take: a row with its error
        return (p.index, p.key(), None, "", str(e), sw.metrics)


def _bench(rows: list[dict[str, Any]], elapsed_s: float, workers: int, start_s: float) -> dict[str, Any]:
    """Runs per minute and what the scheduler costs per run: the cluster's worker-seconds in the
    sweep's time, less what the runs themselves took, per run."""
    n = len(rows)
    busy = sum(r["wall_s"] for r in rows)
    return {
        "workers": workers, "cluster_start_s": round(start_s, 3), "elapsed_s": round(elapsed_s, 3), "runs": n,
        "runs_per_min": round(60.0 * n / elapsed_s, 2) if n and elapsed_s > 0 else None,
        "run_wall_mean_s": round(busy / n, 4) if n else None,
        "run_cpu_mean_s": round(sum(r["cpu_s"] for r in rows) / n, 4) if n else None,
        "overhead_per_run_ms": round(1e3 * max(0.0, elapsed_s * workers - busy) / n, 2) if n else None,
    }  # fmt: skip


def _failed(p: Point, sw: Sweep, why: str) -> dict[str, Any]:
    """The row of a run whose task never came back (its workers died more often than Dask allows)."""
    return {
        "index": p.index,
        "key": p.key(),
        **dict.fromkeys(sw.metrics, math.nan),
        "error": why,
        "wall_s": 0.0,
        "cpu_s": 0.0,
        "worker": "",
    }


def _gather(
    futs: dict[Any, Point], sw: Sweep, journal: Journal, progress: ProgressFn | None, total: int
) -> tuple[list[dict[str, Any]], bool]:
    """Rows as they finish, until all have or Ctrl-C (cluster.ctrl_c_flag: between two rows)."""
    ran: list[dict[str, Any]] = []
    with cluster.ctrl_c_flag() as stop:
        ac = as_completed(list(futs))
        while not ac.is_empty() and not stop.is_set():
            batch = ac.next_batch(block=False)
            for fut in batch:
                p = futs[fut]
                try:
                    row = fut.result()
                except Exception as e:  # noqa: BLE001 - a task Dask gave up on is a row with its error
                    row = _failed(p, sw, f"task failed: {type(e).__name__}: {e}")
                journal.add(row)
                ran.append(row)
                if progress is not None:
                    progress(len(journal.done), total)
            if not batch:
                stop.wait(POLL_S)
    return ran, stop.is_set()


def _compute(sw: Sweep, todo: list[Point], journal: Journal, workers: int, scheduler: str | None, progress: ProgressFn | None,
             total: int) -> tuple[list[dict[str, Any]], dict[str, Any], bool]:  # fmt: skip
    t0 = time.perf_counter()
    with cluster.client(workers, scheduler) as c:
        started = time.perf_counter() - t0
        n_workers = cluster.worker_count(c)
        t1 = time.perf_counter()
        tag = uuid.uuid4().hex[:8]  # a key of this sweep's own on a shared scheduler
        futs = {
            c.submit(run_point, *_task_args(sw, p), key=f"sweep-{tag}-{p.index}", retries=RETRIES, pure=False): p for p in todo
        }
        ran, interrupted = _gather(futs, sw, journal, progress, total)
        elapsed = time.perf_counter() - t1
        if interrupted:
            c.cancel(list(futs))
    return ran, _bench(ran, elapsed, n_workers, started), interrupted


def run(sw: Sweep, sweep_file: str, out: Path, workers: int, scheduler: str | None = None, resume: bool = False,
        progress: ProgressFn | None = None) -> SweepResult:  # fmt: skip
    points = list(expand(sw))
    journal = Journal(out, sw, resume)
    todo = [p for p in points if p.index not in journal.done]
    skipped = len(points) - len(todo)
    if progress is not None:
        progress(skipped, len(points))
    try:
        ran, bench, interrupted = (
            _compute(sw, todo, journal, workers, scheduler, progress, len(points)) if todo else ([], {}, False)
        )
    finally:
        journal.close()
    rows = journal.done
    tables.write_runs(sw, points, rows, out)
    summ = tables.summary(sw, points, rows)
    tables.write_summary(sw, summ, out)
    made = plots.metric_plots(sw, [(p.labels, rows[p.index]) for p in points if p.index in rows], out)
    report = {
        "sweep": sweep_file, "base": sw.base, "runs": len(points), "done": len(rows), "ran_now": len(ran), "resumed": skipped,
        "errors": sum(1 for r in rows.values() if r["error"]), "interrupted": interrupted,
        "scheduler": scheduler or "LocalCluster", "bench": bench,
        "files": ["runs.csv", "sweep.parquet", "summary.csv", "runs.jsonl", *made],
    }  # fmt: skip
    (out / "report.json").write_text(json.dumps(report, indent=2) + "\n")
    return SweepResult(report, summ, interrupted, rows)
