"""One run of a sweep, as a Dask worker runs it: the point's scenario in the reference engine
(hil.engine.reference), its metrics, what it cost. A pure function of its arguments but for the
cost and the worker's name: the table is the same whoever runs it."""

from __future__ import annotations

import math
import time
from typing import Any

from hil import scenario
from hil.engine import metrics, reference
from hil.experiment.metric_names import from_report


def _worker_name() -> str:
    try:
        from distributed import get_worker

        return str(get_worker().name)
    except (ImportError, ValueError):
        return "local"


def run_point(index: int, key: str, doc: dict[str, Any] | None, name: str, error: str, keep: tuple[str, ...]) -> dict[str, Any]:
    """The row of run ``index``: its metrics, or its error (an invalid scenario is a row, not a
    crash: ``error`` already set when the document could not even be made)."""
    t0, c0 = time.perf_counter(), time.process_time()
    values = {m: math.nan for m in keep}
    if not error and doc is not None:
        try:
            sc = scenario.parse(doc, name)
            m = from_report(metrics.compute(sc, reference.run(sc)))
            values = {k: m[k] for k in keep}
        except scenario.ScenarioError as e:
            error = str(e)
    return {"index": index, "key": key, **values, "error": error,
            "wall_s": time.perf_counter() - t0, "cpu_s": time.process_time() - c0, "worker": _worker_name()}  # fmt: skip
