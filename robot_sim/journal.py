"""robot_sim's record of the world: the ground truth and the range scans, appended to files as the
run goes (the record is on disk, never in memory: an hour at four robots is 86 MB of truth).

``truth.journal``: float64 rows (little-endian, appended, flushed every JOURNAL_FLUSH_S of wall
time), each ``t, collisions`` then per robot ``x, y, heading, v, omega, clearance, path_length``;
``truth.journal.json`` names the robots in column order. ``scans.journal`` beside it: rows
``t, robot, range_0 .. range_{n-1}`` [m] (inf: nothing in reach; n = ``scan_sectors`` in the same
.json), flushed with the truth. A robot_sim killed with SIGKILL leaves everything up to its last
flush. At the end, ``truth.npz`` (robot_sim's contract with the bench: ``t``, ``pose_<id>`` (n, 3),
``v_<id>``, ``omega_<id>``, ``clearance_<id>``, ``path_<id>``, ``collisions``, ``wall_s``,
``faults`` as JSON) is written from the journal file, a chunk at a time.

The loop only packs rows into memory; every JOURNAL_FLUSH_S they are handed to robot_sim.disk's
thread, which writes them (scans first), so the world loop never waits on the file system.
"""

from __future__ import annotations

import json
import struct
import time
from pathlib import Path
from typing import Any

import numpy as np

from robot_sim.disk import DiskThread
from robot_sim.world import World

JOURNAL_FLUSH_S = 0.25  # a SIGKILL loses at most this much; the bench's recording follows these files
JOURNAL_BUF_MAX = 1 << 16  # bytes packed before a flush at most, however fast the loop runs (lockstep)
JOURNAL_PER_ROBOT = ("x", "y", "heading", "v", "omega", "clearance", "path_length")


class Journal:
    def __init__(self, path: Path, ids: list[int], sectors: int, disk: DiskThread) -> None:
        self.path = path
        self._disk = disk
        self.ids = ids
        head = {"robots": ids, "per_robot": JOURNAL_PER_ROBOT, "scan_sectors": sectors}
        path.with_name(path.name + ".json").write_text(json.dumps(head))
        self._f = path.open("wb", buffering=0)
        self._scans = path.with_name("scans.journal").open("wb", buffering=0)
        self._rows_buf = bytearray()  # packed since the last flush: JOURNAL_FLUSH_S of rows at most
        self._scans_buf = bytearray()
        self._row = struct.Struct(f"<{2 + len(JOURNAL_PER_ROBOT) * len(ids)}d")
        self._last = time.monotonic()
        self.rows = 0

    def scan(self, t: float, rid: int, ranges: np.ndarray) -> None:
        self._scans_buf += struct.pack("<2d", t, rid)
        self._scans_buf += np.asarray(ranges, dtype="<f8").tobytes()

    def append(self, world: World) -> None:
        row = [world.t, float(world.collisions)]
        for rid in self.ids:
            r = world.robots[rid]
            row += [*r.pose_tuple(), r.v, r.omega, world.obstacle_clearance(rid), r.path_length_m]
        self._rows_buf += self._row.pack(*row)
        self.rows += 1
        now = time.monotonic()
        if now - self._last >= JOURNAL_FLUSH_S or len(self._rows_buf) + len(self._scans_buf) > JOURNAL_BUF_MAX:
            self._last = now
            self.flush()

    def flush(self) -> None:
        # scans first: a scan is never in the file before its tick's truth row is
        self._disk.append(self._scans, bytes(self._scans_buf))
        self._disk.append(self._f, bytes(self._rows_buf))
        self._scans_buf.clear()
        self._rows_buf.clear()

    def close(self) -> None:
        """The last rows handed over and everything written (the caller's disk thread drained)."""
        self.flush()
        self._disk.drain()
        self._scans.close()
        self._f.close()

    def write_npz(self, out: Path, faults: dict[int, str], wall_s: float) -> None:
        """truth.npz from the (closed) journal file. The file is mapped, not read: numpy writes
        each column from the mapping in chunks, so this costs no memory of the run's length."""
        width = self._row.size // 8
        n = self.path.stat().st_size // self._row.size
        rows = np.memmap(self.path, dtype="<f8", mode="r", shape=(n, width)) if n else np.zeros((0, width))
        arrays: dict[str, Any] = {  # Any: numpy types savez's keywords by its allow_pickle
            "t": rows[:, 0],
            "collisions": np.asarray(int(rows[-1, 1]) if n else 0),
            "wall_s": np.asarray(wall_s),
            "faults": np.asarray(json.dumps(faults)),
        }
        per = len(JOURNAL_PER_ROBOT)
        for k, rid in enumerate(self.ids):
            c = 2 + per * k
            arrays[f"pose_{rid}"] = rows[:, c : c + 3]
            arrays[f"v_{rid}"] = rows[:, c + 3]
            arrays[f"omega_{rid}"] = rows[:, c + 4]
            arrays[f"clearance_{rid}"] = rows[:, c + 5]
            arrays[f"path_{rid}"] = np.asarray(rows[-1, c + 6] if n else 0.0)
        np.savez(out, **arrays)
