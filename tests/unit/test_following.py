"""Basic following (Eq. 4-5), the integral-separation PID (Eq. 7-9), enhanced following and the
tracking layer (Eq. 10-15)."""

import math

import pytest

from firmware.laws.enhanced import enhanced_follow, follow_point, formation_errors, offset_from_polar
from firmware.laws.following import IntegralSeparationPID, basic_follow, signed_follow_error
from firmware.laws.geometry import Pose, integrate_unicycle, to_body
from firmware.laws.tracking import Reference, TrackingGains, track_reference


def test_basic_follow_by_hand() -> None:
    v, w = basic_follow(3.0, 4.0, k1=4.0, k2=0.5)
    assert v == pytest.approx(2.5)  # k2 * 5
    assert w == pytest.approx(4.0 * math.atan2(4.0, 3.0))


@pytest.mark.parametrize("speed,k2", [(30.0, 0.5), (30.0, 2.0), (15.0, 0.5)])
def test_basic_follow_steady_gap_is_v_over_k2(speed: float, k2: float) -> None:
    """A follower straight behind a leader driving at V settles at gap V/k2 (pure proportional)."""
    dt = 0.01
    leader = Pose(0.0, 0.0, math.pi / 2)
    follower = Pose(0.0, -1.0, math.pi / 2)
    for _ in range(int(20 / k2 / dt)):
        v, w = basic_follow(*to_body(follower, leader.x, leader.y), 4.0, k2)
        follower = integrate_unicycle(follower, v, w, dt)
        leader = integrate_unicycle(leader, speed, 0.0, dt)
    gap = math.hypot(leader.x - follower.x, leader.y - follower.y)
    assert gap == pytest.approx(speed / k2, rel=1e-4)


def test_pid_terms_by_hand() -> None:
    pid = IntegralSeparationPID(kp=2.0, ki=1.0, kd=0.2, epsilon=3.0)
    # First call: no e(k-1), so no derivative kick; |e| = 1 <= 3 so it is summed.
    assert pid.step(1.0, dt=0.01) == pytest.approx(2.0 + 0.01 * 1.0)
    # Second: sum = 1.5, derivative = (0.5 - 1) / 0.01 = -50
    assert pid.step(0.5, dt=0.01) == pytest.approx(1.0 + 0.01 * 1.5 + 0.2 * -50.0)


def test_integral_separation_ignores_large_errors() -> None:
    pid = IntegralSeparationPID(kp=0.0, ki=1.0, kd=0.0, epsilon=3.0)
    for _ in range(100):
        pid.step(10.0, dt=0.01)  # outside the band: never integrated
    assert pid.integral == 0.0
    pid.step(2.0, dt=0.01)
    assert pid.integral == 2.0


def test_pid_rejects_bad_dt() -> None:
    with pytest.raises(ValueError):
        IntegralSeparationPID(1, 1, 1, 1).step(1.0, dt=0.0)


def test_signed_error_reverses_only_inside_rear_cone() -> None:
    assert signed_follow_error(1.0, 0.0) == pytest.approx((1.0, 0.0))
    e, b = signed_follow_error(0.0, 2.0)  # abeam: forwards, turn left 90 deg
    assert (e, b) == pytest.approx((2.0, math.pi / 2))
    e, b = signed_follow_error(-2.0, 0.0)  # dead behind: back up straight
    assert (e, b) == pytest.approx((-2.0, 0.0))


def test_polar_offset_and_errors() -> None:
    assert offset_from_polar(2.0, 0.0) == pytest.approx((0.0, -2.0))  # 2 m to the right
    with pytest.raises(ValueError):
        offset_from_polar(2.0, math.pi / 2)
    leader = Pose(0.0, 0.0, math.pi / 2)
    assert follow_point(leader, (0.0, -2.0)) == pytest.approx((2.0, 0.0))  # right of north = east
    # Follower at (4, 0): 2 m too far right, level with the leader -> E_tau = 2, E_v = 0.
    assert formation_errors(Pose(4.0, 0.0, math.pi / 2), leader, (0.0, -2.0)) == pytest.approx((2.0, 0.0))


def test_tracking_on_reference_is_pure_feedforward() -> None:
    ref = Reference(1.0, 2.0, 0.3, v=1.5, omega=0.2)
    v, w = track_reference(Pose(1.0, 2.0, 0.3), ref, TrackingGains())
    assert (v, w) == pytest.approx((1.5, 0.2))


def test_enhanced_follower_converges_onto_its_place() -> None:
    """Experiment 3's start: the error must decay to (almost) zero within 5 s."""
    dt = 0.01
    leader, follower = Pose(0.0, 0.0, math.pi / 2), Pose(4.0, 0.0, math.pi / 2)
    offset = (0.0, -2.0)
    for _ in range(500):
        v, w = enhanced_follow(follower, leader, 4.0, 0.0, offset, TrackingGains(10.0, 1.117, 1.0))
        follower = integrate_unicycle(follower, v, w, dt)
        leader = integrate_unicycle(leader, 4.0, 0.0, dt)
    assert math.hypot(*formation_errors(follower, leader, offset)) < 1e-3
