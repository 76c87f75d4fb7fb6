"""Dynamic Window Approach local obstacle avoidance (Fox, Burgard, Thrun 1997), used as the paper
does in Fig. 6: the follower's own command passes through untouched unless its predicted arc
comes too close to an obstacle; then the best admissible arc in the dynamic window replaces it.
"""

from __future__ import annotations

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


def _arcs(pose: Pose, v: np.ndarray, omega: np.ndarray, horizon_s: float, steps: int = 24) -> np.ndarray:
    """Points (samples, steps, 3) of the constant-(v, omega) arcs from pose, v and omega 1-D."""
    t = np.linspace(horizon_s / steps, horizon_s, steps)[None, :]
    v, w = v[:, None], omega[:, None]
    th = pose.heading + w * t
    straight = np.abs(w) < 1e-6
    w_safe = np.where(straight, 1.0, w)
    x = np.where(straight, pose.x + v * t * math.cos(pose.heading), pose.x + v / w_safe * (np.sin(th) - math.sin(pose.heading)))
    y = np.where(straight, pose.y + v * t * math.sin(pose.heading), pose.y - v / w_safe * (np.cos(th) - math.cos(pose.heading)))
    return np.stack([x, y, th], axis=2)


def _clearance(arcs: np.ndarray, obstacles: Sequence[Circle], robot_radius: float) -> np.ndarray:
    """Smallest footprint-to-surface distance along each arc (samples,)."""
    ob = np.array([(o.x, o.y, o.radius) for o in obstacles])
    d = np.hypot(arcs[:, :, None, 0] - ob[None, None, :, 0], arcs[:, :, None, 1] - ob[None, None, :, 1])
    return (d - ob[None, None, :, 2] - robot_radius).min(axis=(1, 2))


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
    v_des = float(np.clip(desired[0], 0.0, prm.max_speed_mps))
    w_des = float(np.clip(desired[1], -prm.max_omega_rps, prm.max_omega_rps))
    # Every point of the arc lies within v * horizon of the pose (a chord is no longer than its
    # arc): when every obstacle is farther than that plus the margin, the arc keeps the margin
    # and the answer is known without sampling it. The slack keeps the bound clear of rounding,
    # so what passes here would have passed the sampled check too.
    reach = v_des * prm.horizon_s + prm.radius_m + prm.safety_margin_m + _BOUND_SLACK_M
    if all(math.hypot(o.x - pose.x, o.y - pose.y) - o.radius >= reach for o in obstacles):
        return desired[0], desired[1], False
    own = _arcs(pose, np.array([v_des]), np.array([w_des]), prm.horizon_s)
    if _clearance(own, obstacles, prm.radius_m)[0] >= prm.safety_margin_m:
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
    vv, ww = (a.ravel() for a in np.meshgrid(vs, ws, indexing="ij"))
    arcs = _arcs(pose, vv, ww, prm.horizon_s)
    clear = _clearance(arcs, obstacles, prm.radius_m)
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
    w_des = float(np.clip(2.0 * err, -prm.max_omega_rps, prm.max_omega_rps))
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
