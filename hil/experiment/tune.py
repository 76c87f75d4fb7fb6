"""``fleet tune``: Optuna (TPE by default) over a search space, each trial the mean of its
objective(s) over ``seeds`` runs of the reference engine on the Dask cluster; the study in
SQLite (``study.db``), so a second call goes on where the first stopped. Then the best values are
checked against the scenario's own on fresh seeds the study never saw (``CHECK_SEED0`` on).

Trials are asked in batches of the cluster's size (TPE with ``constant_liar``: a batch's trials
do not all land on the same guess) and told as their runs come back."""

from __future__ import annotations

import math
import uuid
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import optuna
from distributed import Client

from hil.experiment import cluster
from hil.experiment.metric_names import LOWER, METRICS
from hil.experiment.points import edited
from hil.experiment.tables import interval_stats
from hil.experiment.task import run_point

CHECK_SEED0 = 1000  # the fresh seeds: 1000, 1001, ... (the study's are 0 .. seeds-1)
RETRIES = 3
POLL_S = 0.1  # the batch is polled, so that Ctrl-C's flag stops it between two polls
ProgressFn = Callable[[int, int], None]


@dataclass(frozen=True)
class TuneSpec:
    base: str
    under: dict[str, Any]  # fixed for every run (--under PATH=VALUE)
    space: dict[str, optuna.distributions.BaseDistribution]
    objectives: tuple[str, ...]
    trials: int
    seeds: int
    check_seeds: int
    sampler_seed: int = 0


def _runs(c: Client, spec: TuneSpec, settings: dict[str, Any], seeds: range, tag: str) -> list[Any]:
    futs = []
    for s in seeds:
        key = f"seed={s}"
        try:
            doc, name = edited(spec.base, [*spec.under.items(), *settings.items(), ("network.seed", s)])
            args: tuple[int, str, dict[str, Any] | None, str, str, tuple[str, ...]] = (s, key, doc, name, "", spec.objectives)
        except Exception as e:  # noqa: BLE001 - a value the scenario cannot take: the trial fails, the study goes on
            args = (s, key, None, "", str(e), spec.objectives)
        futs.append(c.submit(run_point, *args, key=f"tune-{tag}-{uuid.uuid4().hex[:8]}", retries=RETRIES, pure=False))
    return futs


def _means(rows: list[dict[str, Any]], objectives: tuple[str, ...]) -> list[float] | None:
    """The trial's values: each objective's mean over its seeds; None if a run failed or has none."""
    if any(r["error"] for r in rows):
        return None
    vals = [float(sum(r[m] for r in rows) / len(rows)) for m in objectives]
    return None if any(math.isnan(v) for v in vals) else vals


def study_for(spec: TuneSpec, out: Path) -> optuna.Study:
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    warnings.filterwarnings("ignore", category=optuna.exceptions.ExperimentalWarning)
    sampler = optuna.samplers.TPESampler(seed=spec.sampler_seed, constant_liar=True, multivariate=True)
    study = optuna.create_study(
        study_name="tune", storage=f"sqlite:///{out / 'study.db'}", load_if_exists=True, sampler=sampler,
        directions=["minimize" if METRICS[m] == LOWER else "maximize" for m in spec.objectives],
    )  # fmt: skip
    for t in study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.RUNNING,)):
        study.tell(t.number, state=optuna.trial.TrialState.FAIL)  # an interrupted call's: asked again
    return study


def _finished(study: optuna.Study) -> int:
    return sum(
        t.state in (optuna.trial.TrialState.COMPLETE, optuna.trial.TrialState.FAIL) for t in study.get_trials(deepcopy=False)
    )


def optimise(spec: TuneSpec, study: optuna.Study, c: Client, progress: ProgressFn | None) -> bool:
    """Trials until the study has ``spec.trials`` finished ones; False if Ctrl-C stopped it."""
    batch_size = max(1, cluster.worker_count(c))
    with cluster.ctrl_c_flag() as stop:
        while (done := _finished(study)) < spec.trials and not stop.is_set():
            if progress is not None:
                progress(done, spec.trials)
            batch = [study.ask(spec.space) for _ in range(min(batch_size, spec.trials - done))]
            futs = {t.number: _runs(c, spec, dict(t.params), range(spec.seeds), f"t{t.number}") for t in batch}
            pending = [f for fs in futs.values() for f in fs]
            while not all(f.done() for f in pending) and not stop.wait(POLL_S):
                pass
            if stop.is_set():
                c.cancel(pending)
                break
            for t in batch:
                vals = _means([_result(f, spec.objectives) for f in futs[t.number]], spec.objectives)
                study.tell(t, vals, state=optuna.trial.TrialState.COMPLETE if vals is not None else optuna.trial.TrialState.FAIL)
        if progress is not None:
            progress(_finished(study), spec.trials)
    return not stop.is_set()


def _result(fut: Any, objectives: tuple[str, ...]) -> dict[str, Any]:
    try:
        return fut.result()
    except Exception as e:  # noqa: BLE001 - a run Dask gave up on fails its trial
        return {"error": f"task failed: {e}", **dict.fromkeys(objectives, math.nan)}


def best_settings(study: optuna.Study, objectives: tuple[str, ...]) -> tuple[dict[str, Any], list[optuna.trial.FrozenTrial]]:
    """The values to write to best.toml (the best trial; with two objectives, the Pareto front's
    best on the first) and the front (one trial with one objective)."""
    front = study.best_trials if len(objectives) > 1 else [study.best_trial]
    sign = 1.0 if METRICS[objectives[0]] == LOWER else -1.0
    best = min(front, key=lambda t: sign * t.values[0])
    return dict(best.params), sorted(front, key=lambda t: sign * t.values[0])


def check(spec: TuneSpec, c: Client, best: dict[str, Any]) -> dict[str, Any]:
    """The scenario's own values and the best ones on the fresh seeds: the margin on each objective."""
    seeds = range(CHECK_SEED0, CHECK_SEED0 + spec.check_seeds)
    runs = {"scenario": _runs(c, spec, {}, seeds, "check-own"), "tuned": _runs(c, spec, best, seeds, "check-best")}
    rows = {k: [_result(f, spec.objectives) for f in fs] for k, fs in runs.items()}
    out: dict[str, Any] = {"seeds": [seeds.start, seeds.stop - 1], "objectives": {}}
    for m in spec.objectives:
        own = interval_stats([r[m] for r in rows["scenario"] if not r["error"]], m)
        tuned = interval_stats([r[m] for r in rows["tuned"] if not r["error"]], m)
        better = (own["mean"] - tuned["mean"]) if METRICS[m] == LOWER else (tuned["mean"] - own["mean"])
        out["objectives"][m] = {
            "scenario": own,
            "tuned": tuned,
            "improvement_pct": 100.0 * better / abs(own["mean"]) if own["mean"] else None,
        }
    out["errors"] = {k: sum(1 for r in v if r["error"]) for k, v in rows.items()}
    return out
