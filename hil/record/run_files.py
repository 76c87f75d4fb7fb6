"""Reading a HIL run's directory back: robot_sim's ground truth (its .npz, or, when robot_sim
died before writing it, its journal) and each firmware's statistics file. Both the bench and
the reaper (a bench killed with SIGKILL) build report.json from these."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from hil.engine.recording import Recording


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
        rec.pose[rid] = [(float(x), float(y), float(th)) for x, y, th in z[f"pose_{rid}"]]
        rec.v[rid] = [float(x) for x in z[f"v_{rid}"]]
        rec.omega[rid] = [float(x) for x in z[f"omega_{rid}"]]
        rec.clearance[rid] = [float(x) for x in z[f"clearance_{rid}"]]
        rec.avoiding[rid] = [False] * len(rec.t)  # only the firmware knows; not on the wire
        rec.path_length_m[rid] = float(z[f"path_{rid}"])
    rec.collisions = int(z["collisions"])
    return rec, json.loads(str(z["faults"])), float(z["wall_s"])


def load_journal(path: Path, dt: float) -> Recording | None:
    """robot_sim's truth journal (robot_sim.server.Journal): every whole row it flushed."""
    f = JournalFollower(path, dt)
    if not f.ready():
        return None
    rec = Recording(f.ids, dt)
    f.read_into(rec)
    return rec if rec.t else None


class JournalFollower:
    """Reads robot_sim's truth and scan journals as they grow (robot_sim.server.Journal): each
    call appends the whole rows flushed since the last one to a Recording."""

    def __init__(self, path: Path, dt: float) -> None:
        self.path, self.dt = path, dt
        self.ids: list[int] = []
        self._per = self._sectors = 0
        self._pos = {"truth": 0, "scans": 0}

    def ready(self) -> bool:
        meta = self.path.with_name(self.path.name + ".json")
        if not self.ids and self.path.exists() and meta.exists():
            head = json.loads(meta.read_text())
            self.ids, self._per, self._sectors = head["robots"], len(head["per_robot"]), head.get("scan_sectors", 0)
        return bool(self.ids)

    def _rows(self, name: str, path: Path, width: int, max_rows: int | None = None) -> np.ndarray:
        with path.open("rb") as f:
            f.seek(self._pos[name])
            data = f.read(-1 if max_rows is None else max_rows * 8 * width)
        whole = len(data) // (8 * width) * 8 * width  # a row cut by a flush or a kill waits (or is dropped)
        self._pos[name] += whole
        return np.frombuffer(data[:whole], dtype="<f8").reshape(-1, width)

    def read_into(self, rec: Recording, max_rows: int | None = None) -> bool:
        """Appends the rows flushed since the last call, at most ``max_rows`` of truth (and of
        scans as many as those ticks can hold); True: the cap was reached, more may wait."""
        if not self.ready():
            return False
        rows = self._rows("truth", self.path, 2 + self._per * len(self.ids), max_rows)
        if len(rows):
            rec.t += rows[:, 0].tolist()
            for k, rid in enumerate(self.ids):
                c = rows[:, 2 + self._per * k : 2 + self._per * (k + 1)]
                rec.pose[rid] += [tuple(p) for p in c[:, 0:3].tolist()]
                rec.v[rid] += c[:, 3].tolist()
                rec.omega[rid] += c[:, 4].tolist()
                rec.clearance[rid] += c[:, 5].tolist()
                rec.avoiding[rid] += [False] * len(rows)
                rec.path_length_m[rid] = float(c[-1, 6])
            rec.collisions = int(rows[-1, 1])
        scans = self.path.with_name("scans.journal")
        if self._sectors and scans.exists():
            width = 2 + self._sectors
            got = self._rows("scans", scans, width, None if max_rows is None else max_rows * len(self.ids))
            if max_rows is not None and len(rows) and len(got):
                # Bounded: no scan later than the truth read (the rest is read again next time).
                keep = int(np.searchsorted(got[:, 0], rows[-1, 0], side="right"))
                self._pos["scans"] -= (len(got) - keep) * 8 * width
                got = got[:keep]
            for r in got:
                rec.scans.append((float(r[0]), int(r[1]), r[2:].copy()))
        return max_rows is not None and len(rows) == max_rows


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
