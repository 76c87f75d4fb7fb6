"""Fake links for a firmware process under test (no CAN, no zenoh, no sockets), as
ros2_controllers tests a controller against fake interfaces: each records what the tick wrote and
answers what a test set."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from types import SimpleNamespace

from firmware.io.drive_master import Feedback
from firmware.io.neighbours import LinkStats
from firmware.io.sensors import PoseFix
from firmware.laws.geometry import Pose
from firmware.runtime.config import parse
from firmware.runtime.process import Firmware, Links
from firmware.wire.neighbour_state import RobotState
from hil import scenario
from hil.scenario.build import Wiring, firmware_config

ENABLED = 0x0237  # statusword: operation enabled, remote


@dataclass
class FakeDrive:
    velocity: int = 0
    feedback: Feedback = field(default_factory=Feedback)
    commands: list[int] = field(default_factory=list)
    emcy_codes: list[int] = field(default_factory=list)
    heartbeat_age_s: float = 0.01  # wall clock (realtime supervision)
    heartbeat_t: float = 0.0  # control time of the last heartbeat (lockstep supervision)
    answers: bool = True
    nmt_state: str = "OPERATIONAL"

    @property
    def nmt_operational(self) -> bool:
        return self.nmt_state == "OPERATIONAL"

    def heartbeat_age_at(self, t: float) -> float:
        return t - self.heartbeat_t

    def silence_s(self, own_stall_s: float) -> float:  # a heartbeat seen before every stall so far
        return self.heartbeat_age_s - own_stall_s

    def __post_init__(self) -> None:
        self.feedback = Feedback(statusword=ENABLED, velocity_counts_per_s=self.velocity, tpdo_count=1)

    @property
    def operation_enabled(self) -> bool:
        return self.feedback.statusword & 0x6F == 0x27

    def expect_feedback(self) -> None: ...

    def wait_feedback(self, timeout_s: float) -> bool:
        return self.answers

    def command(self, n: int) -> None:
        self.commands.append(n)

    def stop(self) -> None: ...


@dataclass
class FakeSensors:
    pose: PoseFix | None = None
    scan: object = None
    waited: list[float] = field(default_factory=list)

    def drain(self) -> None: ...

    def wait_pose(self, t: float, timeout_s: float) -> bool:
        self.waited.append(t)
        return True

    def wait_scan(self, t: float, timeout_s: float) -> bool:
        return True

    def close(self) -> None: ...


@dataclass
class FakeNeighbours:
    states: list[RobotState] = field(default_factory=list)
    published: list[RobotState] = field(default_factory=list)
    alive: set[int] = field(default_factory=set)
    waited_for: list[tuple[list[int], int]] = field(default_factory=list)
    to_fleet: list[bool] = field(default_factory=list)
    stats: LinkStats = field(default_factory=LinkStats)
    inbox: None = None  # no simulated radio

    def latest(self) -> dict[int, RobotState]:
        return {s.robot_id: s for s in sorted(self.states, key=lambda s: s.seq)}

    def at_seq(self, seq: int) -> dict[int, RobotState]:
        return {s.robot_id: s for s in self.states if s.seq == seq}

    def wait_for(self, ids: list[int], seq: int, timeout_s: float) -> bool:
        self.waited_for.append((list(ids), seq))
        return True

    def publish(self, s: RobotState, to_fleet: bool = True) -> None:
        self.published.append(s)
        self.to_fleet.append(to_fleet)

    def close(self) -> None: ...


def follower_firmware(clock: str) -> tuple[Firmware, Links, list[int]]:
    """exp3-enhanced's robot 1 (following robot 0) on fake links; and the SYNCs it sent."""
    sc = scenario.load("exp3-enhanced")  # robot 0 leads at 4 m/s, robot 1 follows 2 m to its right
    cfg = parse(json.loads(firmware_config(sc, 1, Wiring(gcs=None, zenoh_insecure=True), clock).to_json()))
    syncs: list[int] = []
    net = SimpleNamespace(sync=SimpleNamespace(transmit=lambda: syncs.append(1)), disconnect=lambda: None)
    links = Links(net, FakeDrive(), FakeDrive(), FakeSensors(), FakeNeighbours(alive={0}), None)  # type: ignore[arg-type]
    return Firmware(cfg, links), links, syncs


def leader_state(seq: int, t: float) -> RobotState:
    """Robot 0's state at t: leading north at 4 m/s from the origin."""
    return RobotState(0, seq, t, Pose(0.0, 4.0 * t, math.pi / 2), 4.0, 0.0, "leader", (0.0, 4.0 * t), (0.0, 4.0))
