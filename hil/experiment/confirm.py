"""``--confirm-hil K``: points of a sweep or a study run again as HIL lockstep fleets (every robot
its own firmware process, CAN, zenoh, MAVLink: hil.run.fleet_run), each compared with its
reference run by the run's own ``fidelity`` section (hil.engine.fidelity) and on the metric
the experiment was about. Lockstep, because its runs are exact (docs/architecture.md): what
differs is the engines, not the machine's load."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import tomli_w
from rich.table import Table

from hil import scenario
from hil.experiment.metric_names import LOWER, METRICS, from_report
from hil.experiment.points import Point, document, expand
from hil.experiment.sweep_file import Sweep
from hil.experiment.sweep_run import SweepResult


def hil_run(doc: dict[str, Any], name: str, dest: Path) -> dict[str, Any]:
    """One scenario document as a HIL lockstep run with --compare: its report's metrics and fidelity."""
    from hil.run import fleet_run

    dest.mkdir(parents=True, exist_ok=True)
    path = dest / "scenario.toml"
    path.write_text(tomli_w.dumps(doc))
    sc = scenario.parse(doc, name)
    res = fleet_run.run(sc, str(path), dest, "lockstep", "auto", compare=True, record=False)
    rep = res.report
    return {"dir": str(dest), "failure": res.failure, "metrics": from_report(rep["metrics"]) if "metrics" in rep else None,
            "fidelity": rep.get("fidelity")}  # fmt: skip


def compare(metric: str, reference: float, hil: dict[str, Any]) -> dict[str, Any]:
    got = math.nan if hil["metrics"] is None else hil["metrics"][metric]
    rel = abs(got - reference) / abs(reference) if reference and not math.isnan(got) else math.nan
    fid = hil["fidelity"] or {}
    return {"metric": metric, "reference": reference, "hil": got, "relative_difference": rel,
            "formation_error_ratio": fid.get("formation_error_ratio"), "dir": hil["dir"], "failure": hil["failure"]}  # fmt: skip


def sweep_points(sw: Sweep, res: SweepResult, dest: Path, k: int) -> list[dict[str, Any]]:
    """The K best points by the sweep's first metric (its mean over the seeds), each at its first seed."""
    metric = sw.metrics[0]
    sign = 1.0 if METRICS[metric] == LOWER else -1.0
    ranked = sorted(
        (e for e in res.summary if not math.isnan(e["metrics"][metric]["mean"])),
        key=lambda e: sign * e["metrics"][metric]["mean"],
    )
    by_labels: dict[tuple[str, ...], Point] = {}
    for p in expand(sw):
        by_labels.setdefault(p.labels, p)
    out = []
    for n, e in enumerate(ranked[:k]):
        p = by_labels[e["labels"]]
        doc, name = document(sw, p)
        row = compare(metric, res.rows[p.index][metric], hil_run(doc, name, dest / "confirm" / f"point{p.index}"))
        out.append({"point": dict(zip((a.path for a in sw.axes), e["labels"])), "seed": p.seed, "rank": n + 1} | row)
    return out


def table(rows: list[dict[str, Any]]) -> Table:
    metric = rows[0]["metric"] if rows else ""
    t = Table("point", "seed", "reference", "HIL lockstep", "diff", "fidelity", title=f"HIL confirmation: {metric}")
    t.caption = "fidelity: the fleet's formation error / the reference engine's (report.json fidelity)"
    for r in rows:
        ratio = r["formation_error_ratio"]
        point = ", ".join(str(v) if k == "values" else f"{k}={v}" for k, v in r["point"].items()) or "-"
        hil = f"{r['hil']:.5g}" + (f" ({r['failure']})" if r["failure"] else "")
        diff = f"{100 * r['relative_difference']:.2f} %"
        t.add_row(point, str(r["seed"]), f"{r['reference']:.5g}", hil, diff, "-" if ratio is None else f"{ratio:.4f}")
    return t


def save(rep: dict[str, Any], dest: Path) -> None:
    (dest / "report.json").write_text(json.dumps(rep, indent=2) + "\n")
