"""Defence in depth on the neighbour exchange: implausible states are refused and counted by
reason, honest ones pass, on the guard alone and through a real zenoh link."""

import math
import time

import pytest
import zenoh

from firmware.io.neighbours import NeighbourLink, loopback_config
from firmware.io.plausibility import StateGuard
from firmware.laws.geometry import Pose
from firmware.wire.neighbour_state import RobotState, encode


def _s(rid: int, seq: int, t: float, x: float, y: float = 0.0) -> RobotState:
    return RobotState(rid, seq, t, Pose(x, y, 0.0), 1.0, 0.0, "leader", (x, y), (1.0, 0.0))


def test_an_honest_sequence_passes() -> None:
    g = StateGuard(max_speed_mps=3.0)
    assert all(g.check(_s(0, k, 0.01 * k, 0.02 * k), 0, 0.01 * k) is None for k in range(500))
    assert sum(g.rejected.values()) == 0


@pytest.mark.parametrize(
    "bad, reason",
    [
        (_s(0, 11, 0.11, 42.0), "jump"),  # the forged leader of issue 10: the real state moved 42 m
        (_s(0, 9, 0.09, 0.2), "seq_back"),
        (_s(0, 10, 0.10, 0.2), "duplicate"),
        (_s(0, 11, 5.0, 0.2), "future"),
        (_s(0, 11, 0.11, math.nan), "non_finite"),
        (RobotState(0, 11, 0.11, Pose(0.2, 0.0, math.inf), 1.0, 0.0, "leader", (0.2, 0.0), (1.0, 0.0)), "non_finite"),
    ],
)
def test_implausible_states_are_refused_by_reason(bad: RobotState, reason: str) -> None:
    g = StateGuard(max_speed_mps=3.0)
    assert g.check(_s(0, 10, 0.10, 0.2), 0, 0.1) is None
    assert g.check(bad, 0, 0.11) == reason and g.rejected[reason] == 1
    assert g.check(_s(0, 11, 0.11, 0.23), 0, 0.11) is None  # the reference was not moved by it


def test_a_robot_cannot_speak_for_another_and_a_restart_is_forgiven() -> None:
    g = StateGuard()
    assert g.check(_s(0, 1, 0.0, 0.0), 3, 0.0) == "wrong_key"
    assert g.check(_s(0, 100, 1.0, 0.0), 0, 1.0) is None
    assert g.check(_s(0, 0, 1.1, 0.0), 0, 1.1) == "seq_back"
    g.forget(0)  # its liveliness went: a new process starts from 0
    assert g.check(_s(0, 0, 1.2, 0.0), 0, 1.2) is None


def test_forged_states_on_a_real_zenoh_link_are_refused() -> None:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    link = NeighbourLink("plaus", 1, [f"tcp/127.0.0.1:{port}"], [], max_speed_mps=3.0)
    forger = zenoh.open(loopback_config([], [f"tcp/127.0.0.1:{port}"]))
    try:
        time.sleep(0.5)
        put = forger.declare_publisher("fleet/plaus/robot/0/state")
        now = time.time()
        put.put(encode(_s(0, 1, now, 0.0)))  # a first, honest-looking state
        put.put(encode(_s(0, 2, now + 0.01, 42.0)))  # moved 42 m in 10 ms
        put.put(encode(_s(2, 3, now + 0.01, 0.0)))  # robot 2 on robot 0's key
        put.put(encode(_s(0, 4, now + 60.0, 0.0)))  # from the future
        deadline = time.monotonic() + 3.0
        while sum(link.stats.refused.values()) < 3 and time.monotonic() < deadline:
            link.latest()
            time.sleep(0.02)
        assert link.stats.refused["jump"] == 1 and link.stats.refused["wrong_key"] == 1 and link.stats.refused["future"] == 1
        assert link.latest()[0].pose.x == 0.0 and 2 not in link.latest()
    finally:
        forger.close()
        link.close()
