"""What became of each robot in a run with faults: its fate, when its wheels stopped after it
died (from ground truth), and whether the survivors' digraph still lets consensus converge.
Shared by both engines' reports."""

from __future__ import annotations

from collections import deque
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

from firmware.laws.consensus import adjacency, has_spanning_tree
from hil.engine.recording import Recording
from hil.scenario.schema import Scenario

STILL_MPS = 1e-3  # slower than this (and turning slower than this in rad/s) is stopped


def wheels_stopped_after(rec: Recording, rid: int, t_dead: float) -> float | None:
    """Seconds from t_dead until the robot stopped for good (None: it never did in the run)."""
    t = np.asarray(rec.t)
    moving = (np.abs(np.asarray(rec.v[rid])) >= STILL_MPS) | (np.abs(np.asarray(rec.omega[rid])) >= STILL_MPS)
    after = np.nonzero(t >= t_dead - 1e-9)[0]
    if not len(after):
        return None
    still_from = after[0]
    moving_after = np.nonzero(moving[after])[0]
    if len(moving_after):
        still_from = after[moving_after[-1]] + 1
    if still_from >= len(t):
        return None
    # v is the speed over the previous tick: the sample where it first reads zero ends the motion.
    return max(0.0, float(t[still_from] - t_dead))


def spanning_tree_without(sc: Scenario, lost: set[int]) -> bool:
    """Whether the digraph of the survivors still has a directed spanning tree."""
    alive = [r.id for r in sc.robots if r.id not in lost]
    index = {rid: k for k, rid in enumerate(alive)}
    edges = [(index[i], index[j], w) for i, j, w in sc.edges if i in index and j in index]
    return bool(alive) and has_spanning_tree(adjacency(len(alive), edges))


class SimClock:
    """robot_sim's sim time at a wall-clock instant, from its progress lines: the wall clock it
    stamped them with (realtime), else when the bench read them. Bounded: the first line and the
    latest MAX_POINTS (about 17 minutes of a realtime run); an instant outside them is carried
    from the nearest kept point at real time's rate (a realtime world keeps to the wall clock), and
    an instant before the world's first line is its start, 0 (so a fault seen at tick 0, when the
    world has printed one line, still has its time: at 16 robots a whole fleet's had none)."""

    MAX_POINTS = 2000

    def __init__(self) -> None:
        self._first: tuple[float, float] | None = None
        self._pts: deque[tuple[float, float]] = deque(maxlen=self.MAX_POINTS)

    def note(self, line: dict[str, Any]) -> None:
        wall = line.get("wall_s", line.get("_rx_wall_s"))
        if "t" not in line or wall is None:
            return
        pt = (float(wall), float(line["t"]))
        if self._first is None:
            self._first = pt
        self._pts.append(pt)

    def sim_time_at(self, wall_s: float) -> float | None:
        pts = ([self._first] if self._first is not None and (not self._pts or self._pts[0] != self._first) else []) + list(
            self._pts
        )
        if not pts:
            return None
        walls, ts = zip(*pts)
        if walls[0] <= wall_s <= walls[-1]:
            return float(np.interp(wall_s, walls, ts))
        w, t = pts[0] if wall_s < walls[0] else pts[-1]
        return max(0.0, t + (wall_s - w))


def noticed(
    sc: Scenario,
    deaths: Mapping[int, dict[str, Any]],
    missing: Mapping[int, list[dict[str, float]]],
    to_sim: Callable[[float], float | None] = lambda t: t,
) -> dict[str, float | None]:
    """For each robot that died and each robot receiving from it ("i<-j"): seconds from the death
    until i counted j missing (None: it never did). ``missing`` holds each robot's own events, in
    its own clock (``to_sim`` maps a realtime firmware's wall clock to sim time)."""
    out: dict[str, float | None] = {}
    for j, d in sorted(deaths.items()):
        if d.get("t_s") is None or not str(d.get("fate", "")).startswith(("killed", "died")):
            continue
        for r in sc.robots:
            if r.id == j or j not in sc.in_neighbours(r.id):
                continue
            seen = [to_sim(e["t_s"]) for e in missing.get(r.id, []) if e["robot"] == j]
            late = [t - d["t_s"] for t in seen if t is not None and t >= d["t_s"] - 1e-9]
            out[f"{r.id}<-{j}"] = min(late) if late else None
    return out


def fates(
    sc: Scenario,
    rec: Recording,
    deaths: Mapping[int, dict[str, Any]],
    missing: Mapping[int, list[dict[str, float]]] | None = None,
    to_sim: Callable[[float], float | None] = lambda t: t,
) -> dict[str, Any]:
    """{"robots": {id: fate}, "after_losses": [...], "noticed_after_s": {...}}; deaths: id ->
    {"fate", "t_s", ...}."""
    robots: dict[str, Any] = {}
    for r in sc.robots:
        d = dict(deaths.get(r.id, {"fate": "ran to the end"}))
        if r.id in deaths and d.get("t_s") is not None:
            d["wheels_stopped_after_s"] = wheels_stopped_after(rec, r.id, d["t_s"])
        robots[str(r.id)] = d
    order = sorted((d["t_s"] if d.get("t_s") is not None else float("inf"), rid) for rid, d in deaths.items())
    lost: set[int] = set()
    after = []
    for t_s, rid in order:
        lost.add(rid)
        leader = sc.leader
        after.append(
            {
                "lost": sorted(lost),
                "t_s": None if t_s == float("inf") else t_s,
                "spanning_tree": spanning_tree_without(sc, lost),
                "leader_lost": leader is not None and leader.id in lost,
            }
        )
    return {"robots": robots, "after_losses": after, "noticed_after_s": noticed(sc, deaths, missing or {}, to_sim)}
