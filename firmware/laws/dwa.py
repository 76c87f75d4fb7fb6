"""Dynamic Window Approach local obstacle avoidance (Fox, Burgard, Thrun 1997), used as the paper
does in Fig. 6: the follower's own command passes through untouched unless its predicted arc
comes too close to an obstacle; then the best admissible arc in the dynamic window replaces it.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from firmware.laws.geometry import Pose
from firmware.laws.obstacles import Circle


@dataclass(frozen=True)
class DwaParams:
    max_speed_mps: float = 2.0  # the window's limits: forward speed [m/s] ...
    max_omega_rps: float = 3.0  # ... turn rate [rad/s]
    max_accel_mps2: float = 4.0  # ... acceleration [m/s^2]
    max_alpha_rps2: float = 12.0  # ... angular acceleration [rad/s^2]
    window_s: float = 0.5  # how far ahead the dynamic window reaches [s]
    horizon_s: float = 2.0  # arc prediction length [s]
    radius_m: float = 0.3  # footprint [m]
    safety_margin_m: float = 0.2  # wanted clearance along the predicted arc [m]
    hard_margin_m: float = 0.1  # never plan an arc closer than this [m] (the wheels lag the plan)
    v_samples: int = 9  # speeds sampled across the window
    omega_samples: int = 21  # turn rates sampled across it
    w_clearance: float = 0.6  # an arc's score: weight of its clearance ...
    w_speed: float = 0.3  # ... of its speed ...
    w_command: float = 1.0  # stay close to the pursuit of the detour sub-goal


_ORBIT_BAND_M = 0.5  # within reach + this of an obstacle, go round it on a circle
_ORBIT_LEAN = 0.2  # outward component of the orbit direction (tangent = 1)
_ORBIT_LOOKAHEAD_M = 1.5  # the orbit sub-goal sits this far ahead of the robot
_DETOUR_SPEED_FRACTION = 0.3  # cruise speed while going round an obstacle, of max speed
_BOUND_SLACK_M = 1e-6


_STEPS = 24  # points sampled along each predicted arc


@functools.lru_cache(maxsize=8)
def _times(horizon_s: float, steps: int = _STEPS) -> tuple[float, ...]:
    """The arcs' sample times (0, horizon] — the same floats for the one-arc check and the window."""
    return tuple(np.linspace(horizon_s / steps, horizon_s, steps).tolist())


def arc_keeps(pose: Pose, v: float, w: float, obstacles: Sequence[Circle], prm: DwaParams) -> bool:
    """Whether the one constant-(v, w) arc from pose keeps the safety margin from every obstacle at
    every sample. Every point of the arc lies within |v| * horizon of the pose (a chord is no longer
    than its arc): an obstacle farther than that plus the margin cannot come within it and is not
    sampled (the slack keeps the bound clear of rounding; "not >=" lets a NaN fail, as sampled).
    Plain floats: numpy's per-call cost on one arc of 24 points was most of the check. The same
    operations in the same order as the window's arrays (math.sin and cos give numpy's bits; only
    hypot may differ by an ulp)."""
    reach = abs(v) * prm.horizon_s + prm.radius_m + prm.safety_margin_m + _BOUND_SLACK_M
    near = [o for o in obstacles if not math.hypot(o.x - pose.x, o.y - pose.y) - o.radius >= reach]
    sh, ch = math.sin(pose.heading), math.cos(pose.heading)
    straight = abs(w) < 1e-6
    k = 0.0 if straight else v / w
    for t in _times(prm.horizon_s) if near else ():
        if straight:
            x, y = pose.x + v * t * ch, pose.y + v * t * sh
        else:
            th = pose.heading + w * t
            x, y = pose.x + k * (math.sin(th) - sh), pose.y - k * (math.cos(th) - ch)
        for o in near:
            if not math.hypot(x - o.x, y - o.y) - o.radius - prm.radius_m >= prm.safety_margin_m:
                return False
    return True


def _arc_clearance(
    pose: Pose, vs: np.ndarray, ws: np.ndarray, horizon_s: float, obstacles: Sequence[Circle], radius: float
) -> np.ndarray:
    """Smallest footprint-to-surface distance along each arc of the window, (len(vs) * len(ws),)
    in the order of meshgrid(vs, ws, indexing="ij").ravel(). The heading, sine and cosine depend
    on (w, t) only, so they are computed once per turn rate, not once per arc (a ninth of the
    transcendentals at 9 speeds); every arc's points are the same floats as arc by arc."""
    t = np.asarray(_times(horizon_s))[None, :]
    sh, ch = math.sin(pose.heading), math.cos(pose.heading)
    straight = np.abs(ws) < 1e-6
    th = pose.heading + ws[:, None] * t  # (w, t)
    k = vs[:, None] / np.where(straight, 1.0, ws)[None, :]  # (v, w)
    x = pose.x + k[:, :, None] * (np.sin(th) - sh)[None, :, :]  # (v, w, t)
    y = pose.y - k[:, :, None] * (np.cos(th) - ch)[None, :, :]
    if straight.any():
        vt = vs[:, None] * t  # (v, t)
        x[:, straight, :] = (pose.x + vt * ch)[:, None, :]
        y[:, straight, :] = (pose.y + vt * sh)[:, None, :]
    ob = np.array([(o.x, o.y, o.radius) for o in obstacles])
    d = np.hypot(x[..., None] - ob[:, 0], y[..., None] - ob[:, 1]) - ob[:, 2] - radius  # (v, w, t, obstacle)
    return d.min(axis=(2, 3)).ravel()


def window_clearance(pose: Pose, vs: np.ndarray, ws: np.ndarray, obstacles: Sequence[Circle], prm: DwaParams) -> np.ndarray:
    """Each window arc's clearance, capped at CAP = max(2 m, the margins): the score uses it capped
    at 2 m and the admissibility tests compare it with the margins, so above CAP its value changes
    nothing. An obstacle farther than the window's longest arc plus CAP from the pose therefore
    cannot count and is left out of the (arcs x samples x obstacles) distances."""
    cap = max(2.0, prm.safety_margin_m, prm.hard_margin_m)
    reach = cap + float(vs.max()) * prm.horizon_s + prm.radius_m + _BOUND_SLACK_M
    inside = [o for o in obstacles if not math.hypot(o.x - pose.x, o.y - pose.y) - o.radius >= reach]
    if not inside:
        return np.full(len(vs) * len(ws), cap)
    return np.minimum(_arc_clearance(pose, vs, ws, prm.horizon_s, inside, prm.radius_m), cap)


def _clip(x: float, lo: float, hi: float) -> float:
    """np.clip of one float, NaN passing through as it does there, without its per-call cost."""
    return lo if x < lo else hi if x > hi else x


def detour_goal(pose: Pose, target: tuple[float, float], obstacles: Sequence[Circle], clearance_m: float) -> tuple[float, float]:
    """The target, or, when an obstacle blocks the straight line to it, a sub-goal beside that
    obstacle's near side. Plain DWA scores heading to a target hidden straight behind an obstacle
    best by standing still; a sub-goal on the tangent gives it somewhere to go."""
    tx, ty = target[0] - pose.x, target[1] - pose.y
    dist = math.hypot(tx, ty)
    if dist < 1e-9:
        return target
    ux, uy = tx / dist, ty / dist
    best: tuple[float, Circle] | None = None
    for o in obstacles:
        ox, oy = o.x - pose.x, o.y - pose.y
        along = ox * ux + oy * uy
        across = -ox * uy + oy * ux
        if 0.0 < along < dist + o.radius and abs(across) < o.radius + clearance_m:
            if best is None or along < best[0]:
                best = (along, o)
    if best is None:
        return target
    o = best[1]
    # Go round on the side of the line obstacle -> target that the robot is already on: that
    # side does not change while it goes round, so the choice cannot flip-flop between ticks.
    nx, ny = -(target[1] - o.y), target[0] - o.x
    nn = math.hypot(nx, ny)
    if nn < 1e-9:
        return target
    nx, ny = nx / nn, ny / nn
    if nx * (pose.x - o.x) + ny * (pose.y - o.y) < 0:
        nx, ny = -nx, -ny
    reach = o.radius + clearance_m + 0.3
    rx, ry = pose.x - o.x, pose.y - o.y
    rd = math.hypot(rx, ry)
    if rd < reach + _ORBIT_BAND_M and rd > 1e-9:
        # Close in: a sub-goal abeam the obstacle would lie behind the robot or through the margin.
        # Head along the obstacle's tangent at the robot, towards the target's side, leaning
        # outwards (more so the deeper inside `reach` it is) so every step gains clearance.
        tx, ty = target[0] - o.x, target[1] - o.y
        turn = 1.0 if rx * ty - ry * tx >= 0 else -1.0
        ux, uy = rx / rd, ry / rd  # outward radial
        lean = _ORBIT_LEAN + max(0.0, reach - rd)
        dx, dy = -turn * uy + lean * ux, turn * ux + lean * uy
        dn = math.hypot(dx, dy)
        return pose.x + _ORBIT_LOOKAHEAD_M * dx / dn, pose.y + _ORBIT_LOOKAHEAD_M * dy / dn
    return o.x + nx * reach, o.y + ny * reach


def dwa_command(
    pose: Pose,
    current: tuple[float, float],
    desired: tuple[float, float],
    target: tuple[float, float],
    obstacles: Sequence[Circle],
    prm: DwaParams,
) -> tuple[float, float, bool]:
    """(v, omega, engaged). ``current`` is the measured (v, omega), ``desired`` the follower law's
    command, ``target`` the point the robot is heading for (its follow point or goal)."""
    if not obstacles:
        return desired[0], desired[1], False
    v_des = _clip(desired[0], 0.0, prm.max_speed_mps)
    w_des = _clip(desired[1], -prm.max_omega_rps, prm.max_omega_rps)
    if arc_keeps(pose, v_des, w_des, obstacles, prm):
        return desired[0], desired[1], False
    v0, w0 = current
    vs = np.linspace(
        max(0.0, v0 - prm.max_accel_mps2 * prm.window_s),
        min(prm.max_speed_mps, v0 + prm.max_accel_mps2 * prm.window_s),
        prm.v_samples,
    )
    ws = np.linspace(
        max(-prm.max_omega_rps, w0 - prm.max_alpha_rps2 * prm.window_s),
        min(prm.max_omega_rps, w0 + prm.max_alpha_rps2 * prm.window_s),
        prm.omega_samples,
    )
    vv, ww = np.repeat(vs, len(ws)), np.tile(ws, len(vs))  # meshgrid(vs, ws, indexing="ij"), raveled
    clear = window_clearance(pose, vs, ws, obstacles, prm)
    # Arcs keeping the safety margin; if there are none (the robot is already inside it, e.g.
    # skirting an obstacle), arcs keeping the hard floor, the clearance term then steering it
    # back out. Demanding "no closer than now" instead freezes a robot that must first curve
    # slightly inwards to get round.
    ok = clear >= prm.safety_margin_m
    if not ok.any():
        ok = clear >= prm.hard_margin_m
    if not ok.any():
        return 0.0, 0.0, True  # boxed in: stop rather than pick the least bad collision
    gx, gy = detour_goal(pose, target, obstacles, prm.radius_m + prm.safety_margin_m)
    # The law's own command points into the obstacle; while avoiding, the command to stay close
    # to is pursuit of the sub-goal instead (else the command term pulls back into the block).
    err = math.atan2(gy - pose.y, gx - pose.x) - pose.heading
    err = math.atan2(math.sin(err), math.cos(err))
    # A law whose point is abeam asks for no speed; going round needs some.
    cruise = max(v_des, _DETOUR_SPEED_FRACTION * prm.max_speed_mps)
    v_des = max(0.0, cruise * math.cos(err))
    w_des = _clip(2.0 * err, -prm.max_omega_rps, prm.max_omega_rps)
    # Scored by closeness to that pursuit command, clearance and speed. A heading-at-arc-end term
    # (classic DWA) is left out: over a 2 s horizon it prefers standing still to turning.
    score = (
        prm.w_clearance * np.minimum(clear, 2.0) / 2.0
        + prm.w_speed * vv / prm.max_speed_mps
        - prm.w_command * (np.abs(vv - v_des) / prm.max_speed_mps + np.abs(ww - w_des) / prm.max_omega_rps)
    )
    score[~ok] = -np.inf
    k = int(np.argmax(score))
    return float(vv[k]), float(ww[k]), True
