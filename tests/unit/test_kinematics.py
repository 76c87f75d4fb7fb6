"""Paper Eq. 1-3 and the beta*N encoder conversion."""

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from firmware.laws.geometry import Pose, from_body, integrate_unicycle, to_body, wrap_angle
from firmware.laws.kinematics import (
    WheelGeometry,
    encoder_rates_from_twist,
    turning_radius,
    twist_from_encoder_rates,
    twist_from_wheels,
    wheels_from_twist,
)

GEOM = WheelGeometry(wheel_base_m=0.5, wheel_radius_m=0.1, counts_per_rev=4096)


def test_beta_is_circumference_per_count() -> None:
    assert GEOM.beta == pytest.approx(2 * math.pi * 0.1 / 4096)


def test_eq2_by_hand() -> None:
    # v_r = 1.2, v_l = 0.8, b = 0.5: v = 1.0, omega = 0.4 / 0.5 = 0.8
    assert twist_from_wheels(1.2, 0.8, 0.5) == pytest.approx((1.0, 0.8))
    assert wheels_from_twist(1.0, 0.8, 0.5) == pytest.approx((1.2, 0.8))


def test_eq3_turning_radius() -> None:
    assert turning_radius(1.2, 0.8, 0.5) == pytest.approx(0.25 * 2.0 / 0.4)  # = v / omega = 1.25
    assert turning_radius(1.0, 1.0, 0.5) == math.inf  # straight line
    assert turning_radius(1.0, -1.0, 0.5) == 0.0  # turning on the spot


@given(st.floats(-3, 3), st.floats(-6, 6))
def test_wheel_round_trip_within_one_count(v: float, omega: float) -> None:
    n_r, n_l = encoder_rates_from_twist(v, omega, GEOM)
    v2, w2 = twist_from_encoder_rates(n_r, n_l, GEOM)
    # Rounding to whole counts/s costs at most half a count per wheel.
    assert abs(v2 - v) <= GEOM.beta * 0.5 + 1e-12
    assert abs(w2 - omega) <= GEOM.beta / GEOM.wheel_base_m + 1e-12


def test_drive_limit_keeps_curvature() -> None:
    g = WheelGeometry(0.5, 0.1, 4096, max_wheel_counts_per_s=10_000)
    n_r, n_l = encoder_rates_from_twist(5.0, 4.0, g)  # far beyond the limit
    assert max(abs(n_r), abs(n_l)) == 10_000
    unlimited = encoder_rates_from_twist(5.0, 4.0, GEOM)
    assert n_l / n_r == pytest.approx(unlimited[1] / unlimited[0], rel=1e-3)


def test_invalid_geometry_rejected() -> None:
    with pytest.raises(ValueError):
        WheelGeometry(0.0, 0.1, 4096)


def test_frames_round_trip_and_wrap() -> None:
    p = Pose(1.0, 2.0, math.pi / 2)
    assert to_body(p, 1.0, 3.0) == pytest.approx((1.0, 0.0))  # 1 m north = 1 m ahead
    assert to_body(p, 0.0, 2.0) == pytest.approx((0.0, 1.0))  # 1 m west = 1 m to the left
    assert from_body(p, *to_body(p, 5.0, -7.0)) == pytest.approx((5.0, -7.0))
    assert wrap_angle(3 * math.pi) == pytest.approx(math.pi)
    assert wrap_angle(-3 * math.pi / 2) == pytest.approx(math.pi / 2)


def test_unicycle_arc_is_exact() -> None:
    # A quarter circle of radius 2: v = 2, omega = 1, t = pi/2 from the origin facing +x.
    p = integrate_unicycle(Pose(0.0, 0.0, 0.0), 2.0, 1.0, math.pi / 2)
    assert (p.x, p.y, p.heading) == pytest.approx((2.0, 2.0, math.pi / 2))
    s = integrate_unicycle(Pose(0.0, 0.0, 0.0), 2.0, 0.0, 1.5)
    assert (s.x, s.y) == pytest.approx((3.0, 0.0))
