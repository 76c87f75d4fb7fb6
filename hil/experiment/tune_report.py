"""What ``fleet tune`` leaves: ``best.toml`` (the scenario with the best values set, ready for
``fleet sim`` or ``fleet run``), ``trials.csv`` (every trial: its values, parameters, state),
Optuna's own history and parameter-importance plots, and with two objectives the Pareto front."""

from __future__ import annotations

import csv
import warnings
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import optuna  # noqa: E402
import tomli_w  # noqa: E402
from optuna.visualization import matplotlib as ovm  # noqa: E402

from hil.experiment.points import edited  # noqa: E402


def write_best(base: str, settings: dict[str, Any], path: Path) -> None:
    doc, _ = edited(base, settings.items())
    head = "".join(f"# {k} = {v!r}\n" for k, v in settings.items())
    path.write_text(f"# fleet tune's best values over {base} (and the --under settings):\n{head}" + tomli_w.dumps(doc))


def write_trials(study: optuna.Study, objectives: tuple[str, ...], path: Path) -> None:
    names = sorted({k for t in study.trials for k in t.params})
    with path.open("w", newline="") as f:
        w = csv.writer(f, lineterminator="\n")
        w.writerow(["trial", "state", *objectives, *names])
        for t in study.trials:
            vals = t.values if t.values is not None else [None] * len(objectives)
            params = (format(t.params[n], ".12g") if isinstance(t.params.get(n), float) else t.params.get(n, "") for n in names)
            w.writerow([t.number, t.state.name, *("" if v is None else format(v, ".12g") for v in vals), *params])


def _save(ax: Any, path: Path) -> str:
    fig = ax.figure if hasattr(ax, "figure") else ax.flat[0].figure
    fig.set_size_inches(8, 5)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path.name


def plots(study: optuna.Study, objectives: tuple[str, ...], out: Path) -> list[str]:
    warnings.filterwarnings("ignore", category=optuna.exceptions.ExperimentalWarning)
    made: list[str] = []
    done = [t for t in study.trials if t.state == optuna.trial.TrialState.COMPLETE]
    if not done:
        return made
    for k, m in enumerate(objectives):
        target = (lambda t, k=k: t.values[k]) if len(objectives) > 1 else None
        made.append(_save(ovm.plot_optimization_history(study, target=target, target_name=m), out / f"history-{m}.png"))
        if len({p for t in done for p in t.params}) >= 2 and len(done) >= 4:
            made.append(_save(ovm.plot_param_importances(study, target=target, target_name=m), out / f"importance-{m}.png"))
    if len(objectives) == 2:
        made.append(_save(ovm.plot_pareto_front(study, target_names=list(objectives)), out / "pareto.png"))
    return made
