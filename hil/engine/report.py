"""report.json — the contract every engine fills — plus the trajectory CSV and the plots."""

from __future__ import annotations

import csv
import json
from pathlib import Path
from typing import Any

import numpy as np

from hil.engine import acceptance, fates, layout, metrics, plots
from hil.engine.recording import Recording
from hil.scenario.schema import Scenario

REPORT_KEYS = ("scenario", "engine", "dt_s", "duration_s", "ticks", "robots", "metrics")
# Sections present when the run has them: the safety layer on (the default), an impaired network,
# planned faults.
OPTIONAL_KEYS = ("safety", "network", "fates", "faults_not_played", "neighbours", "recording", "checks")


def build(sc: Scenario, rec: Recording, engine: str) -> dict[str, Any]:
    rep: dict[str, Any] = {
        "scenario": sc.name,
        "engine": engine,
        "dt_s": sc.dt_s,
        "duration_s": sc.duration_s,
        "ticks": len(rec.t) - 1,
        "robots": [
            {
                "id": r.id,
                "role": r.role,
                "controller": r.controller,
                "final_pose": list(rec.pose[r.id][-1]),
                "path_length_m": rec.path_length_m.get(r.id, 0.0),
            }
            for r in sc.robots
        ],
        "metrics": metrics.compute(sc, rec),
    }
    if rec.safety:
        rep["safety"] = {str(k): v for k, v in rec.safety.items()}
    if rec.network:
        rep["network"] = {str(k): v for k, v in rec.network.items()}
    if engine == "sim" and (sc.faults or rec.deaths):  # the HIL bench adds its own, from the processes' fates
        rep["fates"] = fates.fates(sc, rec, rec.deaths, rec.missing)
        if rec.not_played:
            rep["faults_not_played"] = rec.not_played  # freeze, can_loss: the HIL fleet's, in realtime
    if rec.neighbour_age_s and (sc.faults or not sc.network.ideal):  # the HIL's are in "loop"
        rep["neighbours"] = _neighbour_ages(rec)
    return rep


def _neighbour_ages(rec: Recording) -> dict[str, dict[str, float | None]]:
    """The reference engine's in-neighbour state ages per robot: t - stamp of each state used."""
    out = {}
    for rid, ages in rec.neighbour_age_s.items():
        a = np.asarray(ages)
        out[str(rid)] = {
            "neighbour_age_p50_s": float(np.percentile(a, 50)) if len(a) else None,
            "neighbour_age_p99_s": float(np.percentile(a, 99)) if len(a) else None,
            "neighbour_age_max_s": float(a.max()) if len(a) else None,
        }
    return out


def write_trajectories(rec: Recording, path: Path) -> None:
    """One row per sample and robot: t_s, robot_id, x_m, y_m, heading_rad, v_mps, omega_rps."""
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["t_s", "robot_id", "x_m", "y_m", "heading_rad", "v_mps", "omega_rps"])
        for k, t in enumerate(rec.t):
            for rid in rec.robot_ids:
                x, y, h = rec.pose[rid][k]
                w.writerow(
                    [f"{t:.4f}", rid, f"{x:.6f}", f"{y:.6f}", f"{h:.6f}", f"{rec.v[rid][k]:.6f}", f"{rec.omega[rid][k]:.6f}"]
                )


def write(sc: Scenario, rec: Recording, engine: str, out: Path, recording: dict[str, Any] | None = None) -> dict[str, Any]:
    """report.json, trajectories.csv and the plots; recording: what run.mcap holds (hil.record.run_mcap)."""
    out.mkdir(parents=True, exist_ok=True)
    report = build(sc, rec, engine)
    if recording is not None:
        report["recording"] = recording
    if engine == "sim" and sc.checks:  # the HIL bench judges its own once its sections are in
        report["checks"] = acceptance.evaluate(sc, report)
    (out / "report.json").write_text(json.dumps(report, indent=2) + "\n")
    write_trajectories(rec, out / "trajectories.csv")
    layout.write(sc, out / "foxglove-layout.json", rec)  # for the recording: the whole run in view
    plots.trajectories(sc, rec, out / "trajectories.png")
    plots.deviation(sc, rec, metrics.deviations(sc, rec), out / "deviation.png")
    return report
