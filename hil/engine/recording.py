"""What a run leaves behind, whichever engine ran it: ground-truth samples per tick."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np


@dataclass
class Recording:
    """Samples k = 0..ticks, taken before tick k's control step (k = ticks: after the last)."""

    robot_ids: list[int]
    dt_s: float
    t: list[float] = field(default_factory=list)
    pose: dict[int, list[tuple[float, float, float]]] = field(default_factory=dict)  # truth
    v: dict[int, list[float]] = field(default_factory=dict)  # true speed over the previous tick [m/s]
    omega: dict[int, list[float]] = field(default_factory=dict)
    clearance: dict[int, list[float]] = field(default_factory=dict)  # to nearest obstacle surface [m]
    avoiding: dict[int, list[bool]] = field(default_factory=dict)  # DWA engaged on this tick
    path_length_m: dict[int, float] = field(default_factory=dict)
    collisions: int = 0
    neighbour_age_s: dict[int, list[float]] = field(default_factory=dict)  # reference engine, per robot
    missing: dict[int, list[dict[str, float]]] = field(default_factory=dict)  # {"t_s", "robot"} per robot
    not_played: list[str] = field(default_factory=list)  # reference engine: realtime-only faults it skipped
    deaths: dict[int, dict[str, object]] = field(default_factory=dict)  # reference engine: the planned kills
    safety: dict[int, dict[str, Any]] = field(default_factory=dict)  # per robot: the safety layer's activity
    network: dict[int, dict[str, object]] = field(default_factory=dict)  # per receiver: the radio's drops, delays, edge up-time
    scans: list[tuple[float, int, np.ndarray]] = field(default_factory=list)  # (t, robot, ranges [m]) as sensed, in time order

    def __post_init__(self) -> None:
        for rid in self.robot_ids:
            self.pose.setdefault(rid, [])
            self.v.setdefault(rid, [])
            self.omega.setdefault(rid, [])
            self.clearance.setdefault(rid, [])
            self.avoiding.setdefault(rid, [])

    def window(self, k0: int, k1: int) -> Recording:
        """Samples k0..k1-1 (truth only: times, poses, speeds, clearances, the collision count)."""
        out = Recording(self.robot_ids, self.dt_s)
        out.t = self.t[k0:k1]
        for rid in self.robot_ids:
            out.pose[rid] = self.pose[rid][k0:k1]
            out.v[rid], out.omega[rid], out.clearance[rid] = (
                self.v[rid][k0:k1],
                self.omega[rid][k0:k1],
                self.clearance[rid][k0:k1],
            )
        out.collisions = self.collisions
        return out

    def drop_before(self, k: int, scans: int) -> None:
        """Forget samples 0..k-1 and the first ``scans`` scans (a follower that has written them:
        what it holds stays bounded however long the run)."""
        del self.t[:k]
        for series in (self.pose, self.v, self.omega, self.clearance, self.avoiding):
            for rid in self.robot_ids:
                del series[rid][:k]
        del self.scans[:scans]

    def xy(self, rid: int) -> np.ndarray:
        return np.asarray(self.pose[rid])[:, :2]
