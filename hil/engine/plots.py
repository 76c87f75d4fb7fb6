"""Report figures: trajectories with formation snapshots (paper Fig. 16) and each follower's
deviation from its desired place over time (Fig. 17)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # headless: reports are written on CI and robots without a display
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from hil.engine.recording import Recording  # noqa: E402
from hil.scenario.schema import Scenario  # noqa: E402


def trajectories(sc: Scenario, rec: Recording, path: Path, snapshots: int = 8) -> None:
    fig, ax = plt.subplots(figsize=(7, 7))
    for o in sc.obstacles:
        ax.add_patch(plt.Circle(o.center, o.radius, color="0.6", alpha=0.7))
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for n, rid in enumerate(rec.robot_ids):
        xy = rec.xy(rid)
        spec = sc.robot(rid)
        ax.plot(xy[:, 0], xy[:, 1], color=colors[n % len(colors)], lw=1.4, label=f"robot {rid} ({spec.role}, {spec.controller})")
        ax.plot(*xy[0], "o", color=colors[n % len(colors)], ms=5)
        ax.plot(*xy[-1], "s", color=colors[n % len(colors)], ms=5)
        guarded = _in_spans(np.asarray(rec.t), rec.safety.get(rid, {}).get("spans", []))
        if guarded.any():  # where the safety layer changed the command: thick, drawn over the path
            ax.plot(np.where(guarded, xy[:, 0], np.nan), np.where(guarded, xy[:, 1], np.nan), color="crimson", lw=3.5, alpha=0.6)
    if any(r.get("active_ticks") for r in rec.safety.values()):
        ax.plot([], [], color="crimson", lw=3.5, alpha=0.6, label="safety layer active")
    if len(rec.robot_ids) > 1:
        order = _formation_order(sc)
        for k in np.linspace(0, len(rec.t) - 1, snapshots).astype(int):
            pts = np.array([rec.xy(rid)[k] for rid in order] + [rec.xy(order[0])[k]])
            ax.plot(pts[:, 0], pts[:, 1], color="0.3", lw=0.7, ls="--", alpha=0.8)
            ax.annotate(f"{rec.t[k]:.0f}s", pts[0], fontsize=7, color="0.3")
    for wp in sc.waypoints:
        ax.plot(*wp, "*", color="gold", mec="k", ms=14)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x (east) [m]")
    ax.set_ylabel("y (north) [m]")
    ax.set_title(f"{sc.name}: trajectories, formation every {rec.t[-1] / max(snapshots - 1, 1):.1f} s")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="best")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _formation_order(sc: Scenario) -> list[int]:
    """Robots in angular order around the formation's centre, so snapshots draw a polygon."""
    offs = np.array([r.formation_offset for r in sc.robots])
    if np.allclose(offs, offs[0]):
        return [r.id for r in sc.robots]
    c = offs.mean(axis=0)
    ang = np.arctan2(offs[:, 1] - c[1], offs[:, 0] - c[0])
    return [sc.robots[i].id for i in np.argsort(ang)]


def _in_spans(t: np.ndarray, spans: list[list[float]]) -> np.ndarray:
    """True at the samples inside any [start, end) span."""
    out = np.zeros(len(t), dtype=bool)
    for a, b in spans:
        out |= (t >= a - 1e-9) & (t < b - 1e-9)
    return out


def deviation(sc: Scenario, rec: Recording, devs: dict[int, np.ndarray], path: Path) -> None:
    active = {rid: s["spans"] for rid, s in sorted(rec.safety.items()) if s.get("spans")}
    if active:  # a strip below: when each robot's safety layer changed its command
        fig, (ax, strip) = plt.subplots(2, 1, figsize=(8, 5), sharex=True, gridspec_kw={"height_ratios": [4, 1]})
        for row, spans in enumerate(active.values()):
            strip.broken_barh([(a, b - a) for a, b in spans], (row - 0.4, 0.8), color="crimson", alpha=0.7)
        strip.set_yticks(range(len(active)), [f"robot {rid}" for rid in active], fontsize=7)
        strip.set_ylim(-0.6, len(active) - 0.4)
        strip.set_title("safety layer active", fontsize=8)
        strip.set_xlabel("time [s]")
        strip.grid(alpha=0.3)
    else:
        fig, ax = plt.subplots(figsize=(8, 4))
        ax.set_xlabel("time [s]")
    t = np.asarray(rec.t)
    for rid, d in devs.items():
        ax.plot(t, d, lw=1.2, label=f"robot {rid}")
        av = np.asarray(rec.avoiding[rid])
        if av.any():
            ax.fill_between(t, 0, d.max(), where=av, alpha=0.12, step="post", label=f"robot {rid} avoiding")
    ax.set_ylabel("deviation from desired place [m]")
    ax.set_title(f"{sc.name}: follower deviation")
    ax.grid(alpha=0.3)
    if devs:
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
