"""The leader's potential-field planner, DWA, and obstacles from the range scan."""

import math

import numpy as np
import pytest

from firmware.laws.apf import ApfParams, ApfPlanner, gradient
from firmware.laws.dwa import DwaParams, detour_goal, dwa_command
from firmware.laws.geometry import Pose, integrate_unicycle
from firmware.laws.obstacles import Circle, RangeScan, circles_from_scan
from robot_sim.motor import MotorParams
from robot_sim.world import BodyParams, Obstacle, SimRobot, World


def test_barrier_gradient_by_hand() -> None:
    prm = ApfParams(step_m=0.1, w_a=1.0, w_2=10.0, sigma_m=1.0, radius_m=0.0)
    # At P = (2, 0) with the goal at the origin: attraction gradient 2 w_a (P - P_g) = (4, 0).
    att, rep = gradient((2.0, 0.0), (0.0, 0.0), [], prm)
    assert att == pytest.approx((4.0, 0.0)) and rep == (0.0, 0.0)
    # One obstacle of radius 1 at (3, 0): d^2 = 1, (R + r)^2 = 1 -> e = w_2; grad = e * (-2 dx / s^2)
    _, rep = gradient((2.0, 0.0), (0.0, 0.0), [Circle(3.0, 0.0, 1.0)], prm)
    assert rep == pytest.approx((10.0 * 2.0, 0.0))


def _plan(planner: ApfPlanner, goal: tuple[float, float], obstacles: list[Circle], steps: int) -> list[tuple[float, float]]:
    path = []
    for _ in range(steps):
        path.append(planner.step(goal, obstacles))
        if path[-1] == goal:
            break
    return path


def test_apf_escapes_the_local_minimum_of_an_obstacle_dead_ahead() -> None:
    """An obstacle exactly on the line to the goal: the gradient has no sideways part, so pure
    steepest descent stalls in front of it. The planner must still arrive, without touching it."""
    obstacle = Circle(10.0, 0.0, 1.5)
    prm = ApfParams(step_m=0.05, radius_m=0.3)
    path = _plan(ApfPlanner(prm, (0.0, 0.0)), (20.0, 0.0), [obstacle], 4000)
    assert path[-1] == (20.0, 0.0)
    assert min(math.hypot(x - 10.0, y) for x, y in path) > obstacle.radius + prm.radius_m


def test_pure_gradient_descent_does_stall_there() -> None:
    """The same field without the escape gets stuck: shows the test above tests the escape."""
    prm = ApfParams(step_m=0.05, radius_m=0.3, stall_steps=10**9)  # never detects a stall
    path = _plan(ApfPlanner(prm, (0.0, 0.0)), (20.0, 0.0), [Circle(10.0, 0.0, 1.5)], 4000)
    assert math.hypot(path[-1][0] - 20.0, path[-1][1]) > 5.0


def test_scan_of_a_circle_recovers_it() -> None:
    w = World({0: SimRobot(0, BodyParams(0.5, 0.3, MotorParams(4096, 0.1)), 0.0, 0.0, 0.0)}, [Obstacle(4.0, 1.0, 1.2)])
    ranges = w.range_scan(0, 72, 10.0)
    assert np.isfinite(ranges).sum() > 3
    circles = circles_from_scan(Pose(0.0, 0.0, 0.0), RangeScan(list(ranges), 0.0, 2 * math.pi / 72, 10.0))
    assert len(circles) == 1
    c = circles[0]
    assert math.hypot(c.x - 4.0, c.y - 1.0) < 0.05 and c.radius == pytest.approx(1.2, abs=0.05)


def test_scan_ignores_fleet_members() -> None:
    scan = RangeScan([2.0] * 3 + [math.inf] * 69, 0.0, 2 * math.pi / 72, 10.0)
    assert circles_from_scan(Pose(0.0, 0.0, 0.0), scan, [(2.2, 0.1, 0.6)]) == []


def test_dwa_passes_a_clear_command_through() -> None:
    v, w, engaged = dwa_command(Pose(0, 0, 0), (1.0, 0.0), (1.0, 0.1), (5.0, 0.0), [Circle(0.0, 5.0, 0.5)], DwaParams())
    assert (v, w, engaged) == (1.0, 0.1, False)


def test_dwa_steers_round_an_obstacle_ahead() -> None:
    prm = DwaParams()
    obstacle = Circle(2.0, 0.0, 0.5)
    v, w, engaged = dwa_command(Pose(0, 0, 0), (1.0, 0.0), (1.0, 0.0), (6.0, 0.0), [obstacle], prm)
    assert engaged and abs(w) > 0.1
    # Driving the chosen commands for a while never touches the obstacle and gets past it.
    pose = Pose(0.0, 0.0, 0.0)
    cur = (1.0, 0.0)
    for _ in range(600):
        v, w, _ = dwa_command(pose, cur, (1.0, -1.0 * pose.y), (6.0, 0.0), [obstacle], prm)
        pose = integrate_unicycle(pose, v, w, 0.01)
        cur = (v, w)
        assert math.hypot(pose.x - 2.0, pose.y) > obstacle.radius + prm.radius_m
    assert pose.x > 3.0


def test_detour_side_is_stable() -> None:
    ob = [Circle(2.0, 0.0, 0.5)]
    g1 = detour_goal(Pose(0.0, 0.1, 0.0), (6.0, 0.0), ob, 0.5)
    g2 = detour_goal(Pose(0.5, 0.3, 0.0), (6.0, 0.0), ob, 0.5)
    assert g1[1] > 0 and g2[1] > 0  # both pass on the left, the side the robot is on
