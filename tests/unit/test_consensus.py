"""Graph helpers, the second-order protocol and the discretisations (paper Section 4)."""

import numpy as np
import pytest
from scipy.signal import cont2discrete

from firmware.laws.consensus import (
    PointState,
    adjacency,
    consensus_input,
    degree,
    discretize_euler,
    discretize_zoh,
    double_integrator,
    has_spanning_tree,
    laplacian,
    step_point,
)

PAPER_EDGES = [(i, j, 1.0) for i in range(3) for j in range(4) if i != j]  # #4 (index 3) leads


def test_paper_laplacian() -> None:
    lap = laplacian(adjacency(4, PAPER_EDGES))
    expected = np.array([[3, -1, -1, -1], [-1, 3, -1, -1], [-1, -1, 3, -1], [0, 0, 0, 0]])
    np.testing.assert_array_equal(lap, expected)
    np.testing.assert_allclose(lap.sum(axis=1), 0.0)  # rows sum to zero
    np.testing.assert_array_equal(np.diag(degree(adjacency(4, PAPER_EDGES))), [3, 3, 3, 0])


def test_spanning_tree_detection() -> None:
    assert has_spanning_tree(adjacency(4, PAPER_EDGES))
    assert not has_spanning_tree(adjacency(3, [(0, 1, 1.0)]))  # node 2 hears no one, reaches no one
    with pytest.raises(ValueError):
        adjacency(2, [(0, 0, 1.0)])
    with pytest.raises(ValueError):
        adjacency(2, [(0, 1, -1.0)])


def test_consensus_input_by_hand() -> None:
    # x_i - h_i = (1, 0) - (0, 0); x_j - h_j = (5, 5) - (5, 5) = 0; v_i - v_j = (1, 0)
    u = consensus_input(
        PointState((1.0, 0.0), (1.0, 0.0)), (0.0, 0.0), {7: (2.0, PointState((5.0, 5.0), (0.0, 0.0)), (5.0, 5.0))}, 1.0, 0.5
    )
    np.testing.assert_allclose(u, -2.0 * (np.array([1.0, 0.0]) + 0.5 * np.array([1.0, 0.0])))


def test_zoh_matches_scipy_and_differs_from_euler() -> None:
    a, b = double_integrator(2)
    dt = 0.01
    ad, bd = discretize_zoh(a, b, dt)
    ad_s, bd_s, *_ = cont2discrete((a, b, np.eye(4), np.zeros((4, 2))), dt, method="zoh")
    np.testing.assert_allclose(ad, ad_s, atol=1e-12)
    np.testing.assert_allclose(bd, bd_s, atol=1e-12)
    # For the double integrator e^{AT} = I + TA exactly, but B_d = [T^2/2, T], not [0, T].
    ae, be = discretize_euler(a, b, dt)
    np.testing.assert_allclose(ad, ae, atol=1e-15)
    assert bd[0, 0] == pytest.approx(dt * dt / 2) and be[0, 0] == 0.0


def test_step_point_is_the_zoh_step_and_caps_speed() -> None:
    a, b = double_integrator(1)
    ad, bd = discretize_zoh(a, b, 0.1)
    s = step_point(PointState((1.0, 0.0), (2.0, 0.0)), np.array([3.0, 0.0]), 0.1, None)
    expected = ad @ np.array([1.0, 2.0]) + (bd * 3.0).ravel()
    assert s.position[0] == pytest.approx(expected[0]) and s.velocity[0] == pytest.approx(expected[1])
    capped = step_point(PointState((0.0, 0.0), (10.0, 0.0)), np.zeros(2), 0.1, max_speed=2.0)
    assert np.hypot(*capped.velocity) == pytest.approx(2.0)


def test_followers_reach_formation_around_moving_leader() -> None:
    """Paper's digraph and square: followers converge to leader - h4 + h_i while #4 moves."""
    h = [(20.0, 0.0), (0.0, 20.0), (0.0, 0.0), (20.0, 20.0)]
    pts = [PointState((0.0, 0.0), (0.0, 0.0)) for _ in range(3)]
    leader = PointState((20.0, 20.0), (1.0, 0.5))
    dt = 0.01
    for _ in range(3000):
        states = pts + [leader]
        new = []
        for i in range(3):
            nb = {j: (1.0, states[j], h[j]) for j in range(4) if j != i}
            new.append(step_point(pts[i], consensus_input(pts[i], h[i], nb, 1.0, 2.0), dt, None))
        pts = new
        leader = step_point(leader, np.zeros(2), dt, None)
    for i in range(3):
        want = np.array(leader.position) - np.array(h[3]) + np.array(h[i])
        assert np.hypot(*(np.array(pts[i].position) - want)) < 1e-3
