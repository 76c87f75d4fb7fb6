"""The sweep's summary and tables, from rows made by hand: the statistics are the textbook's, the
worst run is the metric's direction, missing values and failed runs are counted, not averaged."""

from __future__ import annotations

import math
from pathlib import Path

import pyarrow.parquet as pq

from hil.experiment import points, sweep_file, tables

NAN = math.nan


def _setup() -> tuple[sweep_file.Sweep, list[points.Point], dict[int, dict[str, object]]]:
    sw = sweep_file.parse({"base": "square", "seeds": 3, "metrics": ["formation_error_rms_m", "min_interrobot_distance_m"],
                           "axes": [{"path": "network.loss", "values": [0.0, 0.5]}]})  # fmt: skip
    pts = list(points.expand(sw))
    vals = [(1.0, 9.0), (2.0, 8.0), (3.0, 7.0), (4.0, NAN), (NAN, NAN), (6.0, 5.0)]
    rows: dict[int, dict[str, object]] = {}
    for p, (fe, d) in zip(pts, vals):
        err = "network.loss: boom" if p.index == 4 else ""
        rows[p.index] = {"index": p.index, "formation_error_rms_m": fe, "min_interrobot_distance_m": d, "error": err,
                         "wall_s": 0.1, "cpu_s": 0.1, "worker": "0"}  # fmt: skip
    return sw, pts, rows


def test_the_summary_is_mean_std_the_t_interval_and_the_worst_run_by_direction() -> None:
    sw, pts, rows = _setup()
    first, second = tables.summary(sw, pts, rows)
    fe = first["metrics"]["formation_error_rms_m"]
    assert (first["runs"], first["errors"]) == (3, 0)
    assert fe["mean"] == 2.0 and fe["std"] == 1.0
    half = 4.302652729911275 / math.sqrt(3)  # Student's t, 2 degrees of freedom, 97.5 %
    assert math.isclose(fe["ci95_low"], 2.0 - half) and math.isclose(fe["ci95_high"], 2.0 + half)
    assert fe["worst"] == 3.0  # lower is better: the worst is the largest
    assert first["metrics"]["min_interrobot_distance_m"]["worst"] == 7.0  # higher is better: the smallest
    # the second point: one run failed (not averaged), one has no distance (counted as missing)
    assert (second["runs"], second["errors"]) == (3, 1)
    assert second["metrics"]["formation_error_rms_m"]["mean"] == 5.0
    d = second["metrics"]["min_interrobot_distance_m"]
    assert d["mean"] == 5.0 and math.isnan(d["std"]) and d["missing"] == 1


def test_runs_csv_and_parquet_hold_every_row_in_the_sweeps_order(tmp_path: Path) -> None:
    sw, pts, rows = _setup()
    shuffled = {k: rows[k] for k in (5, 2, 0, 4, 1, 3)}  # the order they finished in does not matter
    tables.write_runs(sw, pts, shuffled, tmp_path)
    lines = (tmp_path / "runs.csv").read_text().splitlines()
    assert lines[0] == "run,network.loss,seed,formation_error_rms_m,min_interrobot_distance_m,error"
    assert lines[1] == "0,0,0,1,9," and lines[5] == "4,0.5,1,,,network.loss: boom" and len(lines) == 7
    t = pq.read_table(tmp_path / "sweep.parquet")
    assert t.column("run").to_pylist() == list(range(6))
    assert t.column("min_interrobot_distance_m").to_pylist()[3] is None  # missing is null
