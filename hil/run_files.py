"""Reading a HIL run's directory back: robot_sim's ground truth (its .npz, or, when robot_sim
died before writing it, its journal) and each firmware's statistics file. Both the bench and
the reaper (a bench killed with SIGKILL) build report.json from these."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from hil.recording import Recording


class NoTruth(RuntimeError):
    """robot_sim left neither ground truth nor a journal with a whole row."""


def truth(
    out: Path, ids: list[int], dt: float, why: str | None
) -> tuple[Recording, dict[str, str], float, dict[str, Any] | None]:
    """(recording, robot_sim's faults, world loop wall time, partial) — partial is None for a
    whole run, else {until_s, why}: the journal's last row and why the run ended there."""
    npz = out / "truth.npz"
    if npz.exists():
        rec, faults, wall_s = load_truth(npz, ids, dt)
        return rec, faults, wall_s, None
    rec_j = load_journal(out / "truth.journal", dt)
    if rec_j is None:
        raise NoTruth(f"robot_sim wrote no ground truth ({why or 'unknown reason'})")
    return rec_j, {}, 0.0, {"until_s": rec_j.t[-1], "why": why or "robot_sim wrote no ground truth"}


def load_truth(path: Path, ids: list[int], dt: float) -> tuple[Recording, dict[str, str], float]:
    z = np.load(path)
    rec = Recording(ids, dt)
    rec.t = [float(x) for x in z["t"]]
    for rid in ids:
        rec.pose[rid] = [tuple(map(float, p)) for p in z[f"pose_{rid}"]]
        rec.v[rid] = [float(x) for x in z[f"v_{rid}"]]
        rec.omega[rid] = [float(x) for x in z[f"omega_{rid}"]]
        rec.clearance[rid] = [float(x) for x in z[f"clearance_{rid}"]]
        rec.avoiding[rid] = [False] * len(rec.t)  # only the firmware knows; not on the wire
        rec.path_length_m[rid] = float(z[f"path_{rid}"])
    rec.collisions = int(z["collisions"])
    return rec, json.loads(str(z["faults"])), float(z["wall_s"])


def load_journal(path: Path, dt: float) -> Recording | None:
    """robot_sim's truth journal (robot_sim.server.Journal): every whole row it flushed."""
    meta = path.with_name(path.name + ".json")
    if not path.exists() or not meta.exists():
        return None
    head = json.loads(meta.read_text())
    ids, per = head["robots"], len(head["per_robot"])
    width = 2 + per * len(ids)
    raw = np.frombuffer(path.read_bytes(), dtype="<f8")
    rows = raw[: len(raw) // width * width].reshape(-1, width)  # a row cut by the kill is dropped
    if not len(rows):
        return None
    rec = Recording(ids, dt)
    rec.t = [float(x) for x in rows[:, 0]]
    for k, rid in enumerate(ids):
        c = rows[:, 2 + per * k : 2 + per * (k + 1)]
        rec.pose[rid] = [tuple(map(float, p)) for p in c[:, 0:3]]
        rec.v[rid], rec.omega[rid], rec.clearance[rid] = (list(map(float, c[:, j])) for j in (3, 4, 5))
        rec.avoiding[rid] = [False] * len(rec.t)
        rec.path_length_m[rid] = float(c[-1, 6])
    rec.collisions = int(rows[-1, 1])
    return rec


def firmware_stats(out: Path, ids: list[int], rec: Recording) -> tuple[dict[str, Any], ...]:
    """Each firmware's last statistics (written at exit, and every second before: a killed one
    leaves its last checkpoint): loop, zenoh, gcs and network sections by robot id; the safety
    layer's activity goes into the recording (only the firmware knows it)."""
    loop: dict[str, Any] = {}
    zen: dict[str, Any] = {}
    gcs: dict[str, Any] = {}
    net: dict[str, Any] = {}
    for rid in ids:
        p = out / f"firmware{rid}.json"
        if not p.exists():
            continue
        st = json.loads(p.read_text())
        loop[str(rid)] = st["loop"]
        zen[str(rid)] = st["zenoh"]
        if "network" in st:
            net[str(rid)] = st["network"]
        if "gcs" in st:
            gcs[str(rid)] = st["gcs"]
        if "safety" in st:
            rec.safety[rid] = st["safety"]
    return loop, zen, gcs, net
