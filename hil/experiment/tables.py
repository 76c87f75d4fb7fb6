"""A sweep's tables, from its rows sorted by run: ``runs.csv`` (axes, seed, metrics, error: the
same bytes whatever ran it), ``sweep.parquet`` (the same and each run's wall and CPU seconds and
worker), ``summary.csv`` (per combination of the axes, over the seeds: mean, std, the 95 %
interval of the mean (Student's t), the worst run). Numbers are written with 12 significant
digits, so a table is a function of the results, not of the order they came in."""

from __future__ import annotations

import csv
import math
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from scipy import stats

from hil.experiment.metric_names import worst
from hil.experiment.points import Point
from hil.experiment.sweep_file import Sweep

STATS = ("mean", "std", "ci95_low", "ci95_high", "worst")


def _num(x: float) -> str:
    return "" if math.isnan(x) else format(x, ".12g")


def _axis_value(sw: Sweep, k: int, p: Point) -> Any:
    return p.values[k] if sw.axes[k].numeric else p.labels[k]


def columns(sw: Sweep) -> list[str]:
    return ["run", *(a.path for a in sw.axes), "seed", *sw.metrics, "error"]


def write_runs(sw: Sweep, points: list[Point], rows: dict[int, dict[str, Any]], out: Path) -> None:
    with (out / "runs.csv").open("w", newline="") as f:
        w = csv.writer(f, lineterminator="\n")
        w.writerow(columns(sw))
        for p in points:
            if (r := rows.get(p.index)) is None:
                continue
            vals = [
                _num(float(v)) if isinstance(v, (int, float)) else v for v in (_axis_value(sw, k, p) for k in range(len(sw.axes)))
            ]
            w.writerow([p.index, *vals, p.seed, *(_num(r[m]) for m in sw.metrics), r["error"]])
    cols: dict[str, list[Any]] = {c: [] for c in [*columns(sw), "wall_s", "cpu_s", "worker"]}
    for p in points:
        if (r := rows.get(p.index)) is None:
            continue
        cols["run"].append(p.index)
        for k, a in enumerate(sw.axes):
            cols[a.path].append(_axis_value(sw, k, p))
        cols["seed"].append(p.seed)
        for m in sw.metrics:
            cols[m].append(None if math.isnan(r[m]) else r[m])  # missing is null, as Arrow means it
        for c in ("error", "wall_s", "cpu_s", "worker"):
            cols[c].append(r[c])
    pq.write_table(pa.table(cols), out / "sweep.parquet")


def interval_stats(values: list[float], name: str) -> dict[str, float]:
    x = np.asarray([v for v in values if not math.isnan(v)], dtype=float)
    n = len(x)
    mean = float(np.mean(x)) if n else math.nan
    std = float(np.std(x, ddof=1)) if n > 1 else math.nan
    half = float(stats.t.ppf(0.975, n - 1) * std / math.sqrt(n)) if n > 1 else math.nan
    return {"mean": mean, "std": std, "ci95_low": mean - half, "ci95_high": mean + half, "worst": worst(name, list(x))}


def summary(sw: Sweep, points: list[Point], rows: dict[int, dict[str, Any]]) -> list[dict[str, Any]]:
    """One entry per combination of the axes' values (in the sweep's order), over its seeds."""
    groups: dict[tuple[str, ...], list[tuple[Point, dict[str, Any]]]] = {}
    for p in points:
        if (r := rows.get(p.index)) is not None:
            groups.setdefault(p.labels, []).append((p, r))
    out = []
    for labels, members in groups.items():
        p0 = members[0][0]
        ok = [r for _, r in members if not r["error"]]
        entry: dict[str, Any] = {"axes": {a.path: _axis_value(sw, k, p0) for k, a in enumerate(sw.axes)}, "labels": labels,
                                 "runs": len(members), "errors": len(members) - len(ok)}  # fmt: skip
        entry["metrics"] = {
            m: interval_stats([r[m] for r in ok], m) | {"missing": sum(math.isnan(r[m]) for r in ok)} for m in sw.metrics
        }
        out.append(entry)
    return out


def write_summary(sw: Sweep, summ: list[dict[str, Any]], out: Path) -> None:
    with (out / "summary.csv").open("w", newline="") as f:
        w = csv.writer(f, lineterminator="\n")
        w.writerow([*(a.path for a in sw.axes), "runs", "errors", *(f"{m}.{s}" for m in sw.metrics for s in (*STATS, "missing"))])
        for e in summ:
            axis_vals = [_num(float(v)) if isinstance(v, (int, float)) else v for v in e["axes"].values()]
            row = [c for m in sw.metrics for c in (*(_num(e["metrics"][m][s]) for s in STATS), e["metrics"][m]["missing"])]
            w.writerow([*axis_vals, e["runs"], e["errors"], *row])
