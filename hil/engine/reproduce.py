"""`fleet reproduce`: the paper's experiments, paper vs measured."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

from hil import scenario
from hil.engine import metrics, plots, reference

TABLE1 = [  # (scenario, V [m/s], k2, paper settling distance [m], paper settling time [s])
    ("exp1-v30-k0.25", 30.0, 0.25, 119.98, 34.75),
    ("exp1-v30-k0.5", 30.0, 0.5, 59.99, 17.34),
    ("exp1-v30-k1", 30.0, 1.0, 29.995, 8.62),
    ("exp1-v30-k2", 30.0, 2.0, 14.9975, 4.24),
    ("exp1-v15-k0.5", 15.0, 0.5, 29.99, 15.94),
]
PAPER_E_ENHANCED_M = 0.3334
PAPER_E_PID_M = 0.7863


def _run(name: str, out: Path, progress: Callable[[str], None]) -> tuple[scenario.Scenario, Any, dict[str, Any]]:
    progress(name)
    sc = scenario.load(name)
    rec = reference.run(sc)
    m = metrics.compute(sc, rec)
    plots.trajectories(sc, rec, out / f"{name}.png")
    return sc, rec, m


def reproduce(out: Path, progress: Callable[[str], None] = lambda _: None) -> dict[str, Any]:
    out.mkdir(parents=True, exist_ok=True)
    table1 = []
    for name, v, k2, pd, pt in TABLE1:
        _, _, m = _run(name, out, progress)
        table1.append(
            {
                "leader_speed": v,
                "k2": k2,
                "settling_distance_m": m["settling_distance_m"],
                "settling_time_s": m["settling_time_s"],
                "paper_settling_distance_m": pd,
                "paper_settling_time_s": pt,
            }
        )
    _, _, m2 = _run("exp2", out, progress)
    exp2 = {"settling_time_s": m2["settling_time_s"], "steady_state_error_m": m2["final_deviation_m"]["1"]}
    _, _, me = _run("exp3-enhanced", out, progress)
    _, _, mp = _run("exp3-pid", out, progress)
    e_enh, e_pid = me["E_m"], mp["E_m"]
    exp3 = {
        "E_enhanced_m": e_enh,
        "E_pid_m": e_pid,
        "improvement_pct": 100.0 * (e_pid - e_enh) / e_pid,
        "paper_E_enhanced_m": PAPER_E_ENHANCED_M,
        "paper_E_pid_m": PAPER_E_PID_M,
    }
    sc6, rec6, m6 = _run("fig6", out, progress)
    plots.deviation(sc6, rec6, metrics.deviations(sc6, rec6), out / "fig6-deviation.png")
    fig6 = {
        "goal_reached": m6["goal_reached"],
        "min_obstacle_clearance_m": m6["min_obstacle_clearance_m"],
        "final_formation_error_m": max(m6["final_deviation_m"].values()),
        "collisions": m6["collisions"],
    }
    scq, recq, mq = _run("square", out, progress)
    plots.deviation(scq, recq, metrics.deviations(scq, recq), out / "square-deviation.png")
    square = {
        "goal_reached": mq["goal_reached"],
        "final_deviation_m": [mq["final_deviation_m"][k] for k in sorted(mq["final_deviation_m"], key=int)],
        "min_obstacle_clearance_m": mq["min_obstacle_clearance_m"],
        "min_interrobot_distance_m": mq["min_interrobot_distance_m"],
        "formation_settling_time_s": mq["formation_settling_time_s"],
        "collisions": mq["collisions"],
    }
    return {"table1": table1, "exp2": exp2, "exp3": exp3, "fig6": fig6, "square": square}
