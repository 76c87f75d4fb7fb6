"""A mission as the leader drives it: waypoints in the local frame, and which of them the robot
has reached. Pure: the pose comes in each tick, the newly reached sequence numbers go out."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from firmware.laws.geometry import Pose

DEFAULT_ACCEPTANCE_M = 0.5  # a MISSION_ITEM's acceptance radius when it gives 0


@dataclass(frozen=True)
class Waypoint:
    x: float  # east [m]
    y: float  # north [m]
    acceptance_m: float = DEFAULT_ACCEPTANCE_M


def reached(pose: Pose, leg_start: tuple[float, float], wp: Waypoint) -> bool:
    """Within the acceptance radius, or past the line through the waypoint perpendicular to the
    leg (as ArduPilot's rover judges it): a robot that cuts a corner by more than the radius
    still counts the waypoint and goes on, instead of circling back to it."""
    dx, dy = wp.x - pose.x, wp.y - pose.y
    if math.hypot(dx, dy) <= wp.acceptance_m:
        return True
    lx, ly = wp.x - leg_start[0], wp.y - leg_start[1]
    leg = math.hypot(lx, ly)
    if leg < 1e-9:
        return False
    along = ((pose.x - leg_start[0]) * lx + (pose.y - leg_start[1]) * ly) / leg
    return along >= leg


@dataclass
class MissionProgress:
    """The current item (MISSION_CURRENT) and the reached ones (MISSION_ITEM_REACHED)."""

    items: Sequence[Waypoint]
    current: int = 0
    leg_start: tuple[float, float] = (0.0, 0.0)
    started: bool = False

    @property
    def complete(self) -> bool:
        return self.current >= len(self.items)

    def restart(self, pose: Pose, seq: int = 0) -> None:
        """Drive from item seq on, starting the leg where the robot is now."""
        if not 0 <= seq <= len(self.items):
            raise ValueError(f"mission item {seq} does not exist (0..{len(self.items) - 1})")
        self.current = seq
        self.leg_start = (pose.x, pose.y)
        self.started = True

    def update(self, pose: Pose) -> list[int]:
        """Items reached since the last call, in order."""
        out: list[int] = []
        if not self.started:
            return out
        while not self.complete and reached(pose, self.leg_start, self.items[self.current]):
            wp = self.items[self.current]
            out.append(self.current)
            self.leg_start = (wp.x, wp.y)
            self.current += 1
        return out
