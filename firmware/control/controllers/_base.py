"""What every law shares: its input for one tick, its output, and DWA on top of its command."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Any

from firmware.laws.consensus import PointState
from firmware.laws.dwa import dwa_command
from firmware.laws.enhanced import follow_point
from firmware.laws.frozen import quick_init
from firmware.laws.geometry import Pose
from firmware.laws.obstacles import Circle
from firmware.wire.neighbour_state import RobotState

if TYPE_CHECKING:
    from firmware.control.robot import RobotConfig

SLOW_MPS = 0.05  # below this a point's direction of motion is noise, not a heading


@dataclass
class Command:
    v: float  # [m/s]
    omega: float  # [rad/s]
    avoiding: bool = False  # DWA replaced the law's command this tick
    degraded: bool = False  # a neighbour this law needs is missing
    guarded: bool = False  # the safety layer changed the command this tick


@quick_init
@dataclass(frozen=True)
class LawInput:
    t: float  # [s] control time of the tick
    dt: float  # [s] time since the previous tick
    pose: Pose  # own pose (the fix, or the last one)
    measured: tuple[float, float]  # (v [m/s], omega [rad/s]) from the wheel encoders
    neighbours: Mapping[int, RobotState]  # fresh in-neighbours, dead-reckoned to t
    obstacles: list[Circle] = field(default_factory=list)  # the range sensor's belief


class Law:
    """A law's state between ticks. Subclasses implement ``step``; the base keeps the config, the
    consensus point a follower publishes (its own start for laws without one) and DWA."""

    drives_route = False  # a planning leader: it can be given waypoints to drive

    def __init__(self, cfg: RobotConfig, initial_pose: Pose) -> None:
        self.cfg = cfg
        self.point = PointState((initial_pose.x, initial_pose.y), (0.0, 0.0))

    def set_gains(self, gains: Any) -> None:
        """New gains of the same law, live (the ground station's PARAM_SET); state is kept."""
        self.cfg = replace(self.cfg, gains=gains)

    def step(self, x: LawInput) -> Command:
        raise NotImplementedError

    # A planning leader overrides this (drives_route = True).
    def set_route(self, waypoints: Sequence[tuple[float, float]]) -> None:
        raise ValueError(f"{type(self).__name__} drives no route")

    def leader_target(self, x: LawInput) -> tuple[RobotState, tuple[float, float]] | None:
        """Leader-follower laws: the leader's fresh state and the follow point (its pose +
        follow_offset in its frame), or None when the leader is not heard: then the law stops."""
        leader = x.neighbours.get(self.cfg.leader)  # type: ignore[arg-type]
        if leader is None:
            return None
        return leader, follow_point(leader.pose, self.cfg.follow_offset)

    def avoid(self, x: LawInput, desired: tuple[float, float], target: tuple[float, float]) -> Command:
        """The law's (v, omega), or DWA's replacement when its arc would hit an obstacle."""
        if self.cfg.dwa is None:
            return Command(*desired)
        v, w, engaged = dwa_command(x.pose, x.measured, desired, target, x.obstacles, self.cfg.dwa)
        return Command(v, w, avoiding=engaged)
