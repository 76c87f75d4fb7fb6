"""A sweep's plots (``plots/``): each metric against each axis, the mean over the seeds with its
95 % interval as a band (a line per value of the other axis when there are two), and for two
axes or more a heatmap of the mean over the first two."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from hil.experiment.sweep_file import Sweep  # noqa: E402
from hil.experiment.tables import interval_stats  # noqa: E402

MAX_LINES = 8  # more values of the other axis than this: its marginal instead


def _series(sw: Sweep, runs: list[tuple[tuple[str, ...], dict[str, Any]]], metric: str, k: int, by: int | None) -> dict[str, Any]:
    """{line label: (x labels, stats per x)} for the metric against axis k (lines by axis ``by``)."""
    lines: dict[str, dict[str, list[float]]] = {}
    for labels, r in runs:
        if not r["error"]:
            line = "all" if by is None else f"{sw.axes[by].path} = {labels[by]}"
            lines.setdefault(line, {}).setdefault(labels[k], []).append(r[metric])
    order = {lab: i for i, lab in enumerate(sw.axes[k].labels)}
    return {
        ln: sorted(((x, interval_stats(v, metric)) for x, v in pts.items()), key=lambda t: order[t[0]])
        for ln, pts in lines.items()
    }


def _against(ax: Any, sw: Sweep, k: int, series: dict[str, Any], metric: str) -> None:
    a = sw.axes[k]
    pos = {lab: (v if a.numeric else i) for i, (lab, v) in enumerate(zip(a.labels, a.values))}
    for line, pts in series.items():
        x = np.array([pos[lab] for lab, _ in pts], dtype=float)
        m = np.array([s["mean"] for _, s in pts])
        lo, hi = np.array([s["ci95_low"] for _, s in pts]), np.array([s["ci95_high"] for _, s in pts])
        (h,) = ax.plot(x, m, marker="o", ms=3, lw=1.4, label=line if line != "all" else None)
        ax.fill_between(x, lo, hi, color=h.get_color(), alpha=0.2, lw=0)
    if not a.numeric:
        ax.set_xticks(range(len(a.labels)), a.labels, rotation=30, ha="right", fontsize=8)
    ax.set_xlabel(a.path)
    ax.set_ylabel(metric)
    ax.grid(alpha=0.3)
    if len(series) > 1:
        ax.legend(fontsize=7)


def metric_plots(sw: Sweep, runs: list[tuple[tuple[str, ...], dict[str, Any]]], out: Path) -> list[str]:
    if not sw.axes:
        return []  # seeds alone: the summary's one row says it all
    d = out / "plots"
    d.mkdir(exist_ok=True)
    made = []
    for metric in sw.metrics:
        n = len(sw.axes)
        fig, axs = plt.subplots(1, n, figsize=(5.5 * n, 4.2), squeeze=False)
        for k in range(len(sw.axes)):
            other = 1 - k if len(sw.axes) == 2 and len(sw.axes[1 - k].values) <= MAX_LINES else None
            _against(axs[0][k], sw, k, _series(sw, runs, metric, k, other), metric)
        fig.suptitle(f"{metric}: mean over {len(sw.seeds)} seed(s), 95 % interval shaded")
        fig.tight_layout()
        fig.savefig(d / f"{metric}.png", dpi=110)
        plt.close(fig)
        made.append(f"plots/{metric}.png")
        if len(sw.axes) >= 2:
            made.append(_heatmap(sw, runs, metric, d))
    return made


def _heatmap(sw: Sweep, runs: list[tuple[tuple[str, ...], dict[str, Any]]], metric: str, d: Path) -> str:
    a, b = sw.axes[0], sw.axes[1]
    cells: dict[tuple[str, str], list[float]] = {}
    for labels, r in runs:
        if not r["error"]:
            cells.setdefault((labels[0], labels[1]), []).append(r[metric])
    grid = np.full((len(b.labels), len(a.labels)), math.nan)
    for (la, lb), v in cells.items():
        grid[b.labels.index(lb), a.labels.index(la)] = interval_stats(v, metric)["mean"]
    fig, ax = plt.subplots(figsize=(1.0 + 0.9 * len(a.labels), 1.2 + 0.6 * len(b.labels)))
    im = ax.imshow(grid, origin="lower", aspect="auto", cmap="viridis")
    ax.set_xticks(range(len(a.labels)), a.labels, rotation=30, ha="right", fontsize=8)
    ax.set_yticks(range(len(b.labels)), b.labels, fontsize=8)
    for i in range(grid.shape[0]):
        for j in range(grid.shape[1]):
            if not math.isnan(grid[i, j]):
                bright = float(np.asarray(im.norm(grid[i, j]))) > 0.6  # viridis is light at its top: dark text there
                ax.text(j, i, f"{grid[i, j]:.4g}", ha="center", va="center", fontsize=7, color="k" if bright else "w")
    ax.set_xlabel(a.path)
    ax.set_ylabel(b.path)
    fig.colorbar(im, ax=ax, label=f"{metric} (mean)")
    fig.tight_layout()
    fig.savefig(d / f"{metric}-heatmap.png", dpi=110)
    plt.close(fig)
    return f"plots/{metric}-heatmap.png"
