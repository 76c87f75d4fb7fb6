"""`fleet run --compare`: how far the HIL fleet's run is from the reference engine's run of the
same scenario (same seed, same impairments, same faults): per robot the trajectory difference
(RMS and max of the distance between the two positions at each sample), the formation error of
each and their ratio, and an overlay plot (fidelity.png)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from hil.engine import metrics  # noqa: E402
from hil.engine.recording import Recording  # noqa: E402
from hil.scenario.schema import Scenario  # noqa: E402


def compare(sc: Scenario, hil: Recording, ref: Recording) -> dict[str, Any]:
    """The report's "fidelity" section. Samples are paired by index (both engines sample at
    k*dt); a HIL run cut short is compared over the samples it has."""
    n = min(len(hil.t), len(ref.t))
    robots = {}
    for rid in (r.id for r in sc.robots):
        d = np.hypot(*(hil.xy(rid)[:n] - ref.xy(rid)[:n]).T)
        robots[str(rid)] = {"difference_rms_m": float(np.sqrt(np.mean(d**2))), "difference_max_m": float(d.max()),
                            "difference_max_at_s": float(hil.t[int(d.argmax())])}  # fmt: skip
    fe_hil = metrics.compute(sc, hil.window(0, n))["formation_error_rms_m"]
    fe_ref = metrics.compute(sc, ref.window(0, n))["formation_error_rms_m"]
    return {
        "reference": "the reference engine (fleet sim), the same scenario, seed and impairments",
        "samples": n,
        "robots": robots,
        "formation_error_rms_m": {"hil": fe_hil, "reference": fe_ref},
        "formation_error_ratio": fe_hil / fe_ref if fe_hil is not None and fe_ref else None,
        "plot": "fidelity.png",
    }


def plot(sc: Scenario, hil: Recording, ref: Recording, fid: dict[str, Any], path: Path) -> None:
    """Left: both runs' paths (HIL solid, reference dashed); right: the distance between them."""
    n = fid["samples"]
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(12, 5.5), gridspec_kw={"width_ratios": [1, 1.2]})
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for o in sc.obstacles:
        ax.add_patch(plt.Circle(o.center, o.radius, color="0.6", alpha=0.7))
    t = np.asarray(hil.t[:n])
    for k, r in enumerate(sc.robots):
        c = colors[k % len(colors)]
        a, b = hil.xy(r.id)[:n], ref.xy(r.id)[:n]
        ax.plot(a[:, 0], a[:, 1], color=c, lw=1.5, label=f"robot {r.id} HIL")
        ax.plot(b[:, 0], b[:, 1], color=c, lw=1.0, ls="--", label=f"robot {r.id} reference")
        rms_cm = 100 * fid["robots"][str(r.id)]["difference_rms_m"]
        bx.plot(t, 100 * np.hypot(*(a - b).T), color=c, lw=1.2, label=f"robot {r.id}: RMS {rms_cm:.2f} cm")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x (east) [m]")
    ax.set_ylabel("y (north) [m]")
    ax.set_title("paths: HIL (solid) and reference engine (dashed)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, ncol=2)
    ratio = fid["formation_error_ratio"]
    bx.set_title(f"HIL - reference position difference; formation error ratio {'-' if ratio is None else f'{ratio:.3f}'}")
    bx.set_xlabel("t [s]")
    bx.set_ylabel("distance [cm]")
    bx.grid(alpha=0.3)
    bx.legend(fontsize=8)
    fig.suptitle(f"{sc.name}: fidelity of the HIL run")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
