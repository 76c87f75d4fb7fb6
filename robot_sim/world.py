"""The world: differential-drive robots, circular obstacles, collisions and ground truth."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from robot_sim.motor import Motor, MotorParams


@dataclass(frozen=True)
class Obstacle:
    x: float  # [m]
    y: float  # [m]
    radius: float  # [m]


@dataclass(frozen=True)
class BodyParams:
    wheel_base_m: float
    radius_m: float  # footprint radius for collisions and ray casts [m]
    motor: MotorParams


@dataclass
class SimRobot:
    robot_id: int
    body: BodyParams
    x: float  # [m] ground truth
    y: float  # [m]
    heading: float  # [rad]
    left: Motor = field(init=False)
    right: Motor = field(init=False)
    v: float = 0.0  # [m/s] true body speed over the last step
    omega: float = 0.0  # [rad/s]
    path_length_m: float = 0.0

    def __post_init__(self) -> None:
        self.left = Motor(self.body.motor)
        self.right = Motor(self.body.motor)

    def pose_tuple(self) -> tuple[float, float, float]:
        return self.x, self.y, self.heading

    def step(self, dt: float) -> None:
        v_l, v_r = self.left.step(dt), self.right.step(dt)
        v, w = 0.5 * (v_r + v_l), (v_r - v_l) / self.body.wheel_base_m
        # The same exact arc as firmware.laws.geometry.integrate_unicycle, written again on purpose:
        # robot_sim is the world's truth and must not borrow the firmware's model of it.
        dth = w * dt
        if abs(dth) < 1e-9:
            mid = self.heading + 0.5 * dth
            dx, dy = v * dt * math.cos(mid), v * dt * math.sin(mid)
        else:
            r = v / w
            dx = r * (math.sin(self.heading + dth) - math.sin(self.heading))
            dy = -r * (math.cos(self.heading + dth) - math.cos(self.heading))
        self.x += dx
        self.y += dy
        self.heading = math.atan2(math.sin(self.heading + dth), math.cos(self.heading + dth))
        self.v, self.omega = v, w
        self.path_length_m += abs(v) * dt


@dataclass
class World:
    robots: dict[int, SimRobot]
    obstacles: list[Obstacle]
    t: float = 0.0
    collisions: int = 0  # contact events (a contact that persists counts once)
    _in_contact: set[tuple[str, int, int]] = field(default_factory=set)

    def step(self, dt: float) -> None:
        for r in self.robots.values():
            r.step(dt)
        self.t += dt
        self._count_contacts()

    def _count_contacts(self) -> None:
        now: set[tuple[str, int, int]] = set()
        robots = list(self.robots.values())
        for r in robots:
            for k, ob in enumerate(self.obstacles):
                if math.hypot(r.x - ob.x, r.y - ob.y) < r.body.radius_m + ob.radius:
                    now.add(("obstacle", r.robot_id, k))
        for a in range(len(robots)):
            for b in range(a + 1, len(robots)):
                ra, rb = robots[a], robots[b]
                if math.hypot(ra.x - rb.x, ra.y - rb.y) < ra.body.radius_m + rb.body.radius_m:
                    now.add(("robot", ra.robot_id, rb.robot_id))
        self.collisions += len(now - self._in_contact)
        self._in_contact = now

    def obstacle_clearance(self, robot_id: int) -> float:
        """Distance from the robot's footprint to the nearest obstacle surface [m]; inf if none."""
        r = self.robots[robot_id]
        return min(
            (math.hypot(r.x - o.x, r.y - o.y) - o.radius - r.body.radius_m for o in self.obstacles),
            default=math.inf,
        )

    def range_scan(self, robot_id: int, sectors: int, max_range_m: float) -> np.ndarray:
        """Ray-cast ranges [m] from the robot's centre, sector k at angle 2*pi*k/sectors CCW from
        its heading; inf where nothing is within max_range_m. Sees obstacles and other robots."""
        me = self.robots[robot_id]
        discs = [(o.x, o.y, o.radius) for o in self.obstacles] + [
            (r.x, r.y, r.body.radius_m) for r in self.robots.values() if r.robot_id != robot_id
        ]
        out = np.full(sectors, np.inf)
        if not discs:
            return out
        c = np.array(discs)
        ang = me.heading + 2.0 * np.pi * np.arange(sectors) / sectors
        d = np.stack([np.cos(ang), np.sin(ang)], axis=1)  # (S, 2) unit rays
        rel = c[:, :2] - np.array([me.x, me.y])  # (D, 2)
        proj = d @ rel.T  # (S, D) distance along ray to closest approach
        perp2 = (rel**2).sum(axis=1)[None, :] - proj**2
        half = np.sqrt(np.maximum(c[None, :, 2] ** 2 - perp2, 0.0))
        hit = (perp2 <= c[None, :, 2] ** 2) & (proj + half > 0)
        dist = np.where(hit, np.maximum(proj - half, 0.0), np.inf)
        r = dist.min(axis=1)
        r[r > max_range_m] = np.inf
        return r
