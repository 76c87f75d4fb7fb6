"""Metrics of a run, computed from ground truth, identical for both engines.

Definitions (docs/reproduction.md documents them for users):
- deviation of a follower: distance from its desired place. Leader-follower laws: the follow point
  (leader pose + follow_offset). Consensus: leader position - h_leader + h_i (or, leaderless, the
  mean of x_j - h_j over all robots, + h_i).
- E (paper Eq. 16): mean deviation over the first N = e_window_ticks samples of the one follower.
- settling (Table 1): the first tick from which |v_follower - v_leader| stays below
  settle_speed_tolerance_mps to the end; settling distance = the follower's distance to the
  leader at that tick. Reproduces all five rows of the paper's Table 1 (docs/reproduction.md).
- formation settling: the first time from which every deviation stays below
  formation_tolerance_m for formation_hold_s.
- goal reached: the leader within goal_tolerance_m of its goal at the end; goal_reached_time_s,
  the first sample it was.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from firmware.control.registry import FOLLOW_POINT, law
from hil.engine.recording import Recording
from hil.scenario.schema import RobotSpec, Scenario


def _follows_a_point(controller: str) -> bool:
    """A leader-follower law: its place is a follow point behind its leader (the registry says)."""
    return law(controller).reference == FOLLOW_POINT


def _leader_id(spec: RobotSpec) -> int:
    """The robot a leader-follower law follows (the scenario loader gives every such law one)."""
    if spec.leader is None:
        raise ValueError(f"robot {spec.id}: a leader-follower law without a leader")
    return spec.leader


def desired_positions(sc: Scenario, rec: Recording, rid: int) -> np.ndarray:
    """(samples, 2) desired world position of follower ``rid``."""
    spec = sc.robot(rid)
    if _follows_a_point(spec.controller):
        lp = np.asarray(rec.pose[_leader_id(spec)])
        fwd, left = spec.follow_offset
        c, s = np.cos(lp[:, 2]), np.sin(lp[:, 2])
        return np.stack([lp[:, 0] + c * fwd - s * left, lp[:, 1] + s * fwd + c * left], axis=1)
    leader = sc.leader
    if leader is not None:
        anchor = rec.xy(leader.id) - np.asarray(leader.formation_offset)
    else:
        anchor = np.mean([rec.xy(r.id) - np.asarray(r.formation_offset) for r in sc.robots], axis=0)
    return anchor + np.asarray(spec.formation_offset)


def deviations(sc: Scenario, rec: Recording) -> dict[int, np.ndarray]:
    return {r.id: np.hypot(*(rec.xy(r.id) - desired_positions(sc, rec, r.id)).T) for r in sc.robots if r.role == "follower"}


def _first_stay_below(x: np.ndarray, tol: float, hold: int) -> int | None:
    """First index i with x[i:i+hold] all below tol (hold clipped at the end of the run)."""
    below = x < tol
    i, n = 0, len(below)
    while i < n:
        if below[i]:
            j = i
            while j < n and below[j]:
                j += 1
            if j - i >= hold or j == n:
                return i
            i = j
        else:
            i += 1
    return None


def speed_settling(sc: Scenario, rec: Recording) -> tuple[float | None, float | None]:
    """Table 1 criterion for a one-leader, one-follower scenario: (time [s], distance [m])."""
    followers = [r for r in sc.robots if r.role == "follower"]
    if len(followers) != 1 or not law(followers[0].controller).speed_settling:
        return None, None
    f = followers[0]
    lead = _leader_id(f)
    err = np.abs(np.asarray(rec.v[f.id]) - np.asarray(rec.v[lead]))
    bad = np.nonzero(err >= sc.metrics.settle_speed_tolerance_mps)[0]
    k = 0 if len(bad) == 0 else int(bad[-1]) + 1
    if k >= len(err):
        return None, None
    gap = rec.xy(f.id)[k] - rec.xy(lead)[k]
    return rec.t[k], float(np.hypot(*gap))


def e_metric(sc: Scenario, devs: dict[int, np.ndarray]) -> float | None:
    """Paper Eq. 16 over samples 0..N-1 (the state seen at each of the first N control steps)."""
    lf = [r for r in sc.robots if _follows_a_point(r.controller)]
    if len(lf) != 1:
        return None
    d = devs[lf[0].id]
    n = min(sc.metrics.e_window_ticks, len(d))
    return float(d[:n].mean())


def partition_effects(sc: Scenario, rec: Recording, devs: dict[int, np.ndarray]) -> list[dict[str, Any]]:
    """Per network partition: the formation error RMS inside its window, and the time from its
    end until every follower's deviation is below formation_tolerance_m for formation_hold_s
    (None: it never re-formed in the run)."""
    if not devs:
        return []
    t = np.asarray(rec.t)
    worst = np.stack(list(devs.values())).max(axis=0)
    stacked = np.stack(list(devs.values()))
    hold = max(1, round(sc.metrics.formation_hold_s / sc.dt_s))
    out = []
    for p in sc.network.partitions:
        inside = (t >= p.start_s) & (t < p.end_s)
        rms = float(np.sqrt(np.mean(stacked[:, inside] ** 2))) if inside.any() else None
        after = np.nonzero(t >= p.end_s)[0]
        reform = None
        if len(after):
            i = _first_stay_below(worst[after[0] :], sc.metrics.formation_tolerance_m, hold)
            reform = None if i is None else float(t[after[0] + i] - p.end_s)
        out.append({"start_s": p.start_s, "end_s": p.end_s, "formation_error_rms_m": rms, "reform_time_s": reform})
    return out


def compute(sc: Scenario, rec: Recording) -> dict[str, Any]:
    devs = deviations(sc, rec)
    goal = sc.goal
    leader = sc.leader
    goal_reached = goal_reached_at = None
    if goal is not None and leader is not None:
        lp = np.asarray(rec.pose[leader.id])
        within = np.nonzero(np.hypot(lp[:, 0] - goal[0], lp[:, 1] - goal[1]) <= sc.goal_tolerance_m)[0]
        goal_reached = bool(within.size and within[-1] == len(lp) - 1)
        goal_reached_at = rec.t[int(within[0])] if within.size else None
    form_rms = form_settle = None
    if devs:
        stacked = np.stack(list(devs.values()))
        form_rms = float(np.sqrt(np.mean(stacked**2)))
        hold = max(1, round(sc.metrics.formation_hold_s / sc.dt_s))
        i = _first_stay_below(stacked.max(axis=0), sc.metrics.formation_tolerance_m, hold)
        form_settle = None if i is None else rec.t[i]
    clear = min((min(c) for c in rec.clearance.values()), default=math.inf)
    ids = rec.robot_ids
    inter = math.inf
    for a in range(len(ids)):
        for b in range(a + 1, len(ids)):
            inter = min(inter, float(np.min(np.hypot(*(rec.xy(ids[a]) - rec.xy(ids[b])).T))))
    st, sd = speed_settling(sc, rec)
    return {
        "goal_reached": goal_reached,
        "goal_reached_time_s": goal_reached_at,
        "final_deviation_m": {str(k): float(v[-1]) for k, v in devs.items()},
        "deviation_rms_m": {str(k): float(np.sqrt(np.mean(v**2))) for k, v in devs.items()},
        "formation_error_rms_m": form_rms,
        "formation_settling_time_s": form_settle,
        "min_obstacle_clearance_m": clear if math.isfinite(clear) else None,
        "min_interrobot_distance_m": inter if math.isfinite(inter) else None,
        "collisions": rec.collisions,
        "E_m": e_metric(sc, devs),
        "settling_time_s": st,
        "settling_distance_m": sd,
    } | ({"partitions": partition_effects(sc, rec, devs)} if sc.network.partitions else {})
