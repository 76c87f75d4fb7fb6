"""Leader-follower laws of paper Section 3: basic following (Eq. 4-5) and the
integral-separation PID (Eq. 7-9)."""

from __future__ import annotations

import math
from dataclasses import dataclass


def basic_follow(fwd: float, left: float, k1: float, k2: float) -> tuple[float, float]:
    """Eq. 4-5: follow point (fwd, left) in the follower's body frame [m] -> (v, omega).

    omega = k1 * atan2(y, x), v = k2 * sqrt(x^2 + y^2). With the leader driving straight at V the
    gap settles at V / k2: a proportional law keeps a speed-dependent steady-state error.
    """
    return k2 * math.hypot(fwd, left), k1 * math.atan2(left, fwd)


@dataclass
class IntegralSeparationPID:
    """Eq. 7-8: u(k) = Kp e(k) + T beta ki sum_j e(j) + kd (e(k) - e(k-1)) / T,
    beta = 1 if |e(k)| <= epsilon else 0.

    The sum only collects errors while |e| <= epsilon (integral separation), so the large error
    at start-up cannot wind the integrator up. The first call has no e(k-1); it uses e(k), i.e.
    no derivative kick at start.
    """

    kp: float
    ki: float
    kd: float
    epsilon: float  # [same unit as e] integral band
    integral: float = 0.0  # sum of e(j) over the ticks where |e(j)| <= epsilon
    previous_error: float | None = None

    def step(self, error: float, dt: float) -> float:
        if dt <= 0:
            raise ValueError("dt must be > 0")
        if abs(error) <= self.epsilon:
            self.integral += error
        prev = error if self.previous_error is None else self.previous_error
        self.previous_error = error
        return self.kp * error + dt * self.ki * self.integral + self.kd * (error - prev) / dt

    def reset(self) -> None:
        self.integral = 0.0
        self.previous_error = None


# A follow point within this angle of the rear axis counts as behind: the follower reverses to it
# instead of turning round. Narrower than 90 deg so that a point abeam (Experiment 3's start) is
# still approached forwards, as in the paper.
_REVERSE_CONE_RAD = math.pi / 4


def signed_follow_error(fwd: float, left: float) -> tuple[float, float]:
    """(e, bearing) for the PID follower: e = +distance to a point ahead or abeam, -distance to a
    point behind; bearing is the angle to steer by (to the point, or to it over the rear axis).

    The paper's e is the unsigned distance, which only ever grows the integral: once the leader
    stops, a follower carrying integral speed overshoots, turns round and circles its point for
    ever. With the sign the integral unwinds on an overshoot and the follower backs onto the point.
    """
    d = math.hypot(fwd, left)
    if fwd < 0 and abs(math.atan2(left, fwd)) > math.pi - _REVERSE_CONE_RAD:
        return -d, math.atan2(-left, -fwd)
    return d, math.atan2(left, fwd)
