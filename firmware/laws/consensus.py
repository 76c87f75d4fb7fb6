"""Second-order consensus formation control on a communication digraph (paper Section 4).

Graph convention (paper 4.1.1): a_ij > 0 when robot i *receives* from robot j. Row i of the
Laplacian L = D - A therefore describes what robot i listens to; a leader that listens to nobody
has a zero row and follows its own planner.

Point model per robot (ENU plane): x_i' = v_i, v_i' = u_i with the protocol

    u_i = -alpha * sum_j a_ij [ (x_i - h_i) - (x_j - h_j) + gamma (v_i - v_j) ]

where h_i is robot i's formation offset. Arrays carry one robot per row.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from firmware.laws.frozen import quick_init

FloatArray = NDArray[np.float64]


def adjacency(n: int, edges: Iterable[tuple[int, int, float]]) -> FloatArray:
    """A with A[i, j] = w for each edge (receiver i, sender j, weight w > 0); indices 0..n-1."""
    a = np.zeros((n, n))
    for i, j, w in edges:
        if i == j:
            raise ValueError(f"self-loop on node {i}")
        if w <= 0:
            raise ValueError(f"edge ({i}, {j}) needs a positive weight, got {w}")
        a[i, j] = w
    return a


def degree(a: FloatArray) -> FloatArray:
    """In-degree matrix D = diag(sum_j a_ij) (weighted)."""
    return np.diag(a.sum(axis=1))


def laplacian(a: FloatArray) -> FloatArray:
    """L = D - A. Every row sums to zero, so a common translation of all robots is invisible."""
    return degree(a) - a


def has_spanning_tree(a: FloatArray) -> bool:
    """True when some node reaches every other along sender -> receiver edges.

    Consensus (second order included) needs a directed spanning tree; without one some robot can
    never learn where the formation is.
    """
    n = a.shape[0]
    for root in range(n):
        seen = {root}
        frontier = [root]
        while frontier:
            j = frontier.pop()
            for i in range(n):  # information flows from sender j to receiver i when a[i, j] > 0
                if a[i, j] > 0 and i not in seen:
                    seen.add(i)
                    frontier.append(i)
        if len(seen) == n:
            return True
    return False


@quick_init
@dataclass(frozen=True)
class PointState:
    """A robot's consensus state as shared with its neighbours (world frame)."""

    position: tuple[float, float]  # [m]
    velocity: tuple[float, float]  # [m/s]


def consensus_input(
    own: PointState,
    own_offset: tuple[float, float],
    neighbours: Mapping[int, tuple[float, PointState, tuple[float, float]]],
    alpha: float,
    gamma: float,
) -> FloatArray:
    """u_i [m/s^2] from the neighbours heard this tick: {id: (a_ij, state_j, h_j)}.

    A neighbour that is missing (stale, lost) simply drops out of the sum: the robot keeps
    consensus with whoever it still hears, rather than steering by old data.
    """
    # Per axis in plain floats: the same IEEE operations in the same order as on 2-vectors (so
    # the same bits), without numpy's per-call overhead on arrays of two, every tick.
    xi0, xi1 = own.position[0] - own_offset[0], own.position[1] - own_offset[1]
    vi0, vi1 = own.velocity
    u0 = u1 = 0.0
    for a_ij, state, h_j in neighbours.values():
        xj0, xj1 = state.position[0] - h_j[0], state.position[1] - h_j[1]
        u0 -= a_ij * ((xi0 - xj0) + gamma * (vi0 - state.velocity[0]))
        u1 -= a_ij * ((xi1 - xj1) + gamma * (vi1 - state.velocity[1]))
    return np.array((alpha * u0, alpha * u1))


def double_integrator(dims: int = 1) -> tuple[FloatArray, FloatArray]:
    """Continuous (A, B) of x' = v, v' = u per axis, state ordered [x, v]."""
    a = np.kron(np.eye(dims), np.array([[0.0, 1.0], [0.0, 0.0]]))
    b = np.kron(np.eye(dims), np.array([[0.0], [1.0]]))
    return a, b


def discretize_zoh(a: FloatArray, b: FloatArray, dt: float) -> tuple[FloatArray, FloatArray]:
    """Exact zero-order hold: A_d = e^{A dt}, B_d = int_0^dt e^{A tau} d tau B.

    Uses the block-matrix identity expm([[A, B], [0, 0]] dt) = [[A_d, B_d], [0, I]].
    """
    from scipy.linalg import expm  # here, not at the top: the firmware's loop never calls this

    n, m = b.shape
    block = np.zeros((n + m, n + m))
    block[:n, :n] = a
    block[:n, n:] = b
    e = expm(block * dt)
    return e[:n, :n], e[:n, n:]


def discretize_euler(a: FloatArray, b: FloatArray, dt: float) -> tuple[FloatArray, FloatArray]:
    """The paper's first-order version (4.2.2): A_d = I + dt A, B_d = dt B."""
    return np.eye(a.shape[0]) + dt * a, dt * b


def step_point(state: PointState, u: FloatArray, dt: float, max_speed: float | None) -> PointState:
    """Advance a double integrator by dt under held u (exact ZOH: B_d = [dt^2/2, dt]).

    The speed cap keeps the reference within what the wheels can follow; without it a large
    initial formation error asks for speeds no robot has.
    """
    (p0, p1), (v0, v1) = state.position, state.velocity
    u0, u1 = float(u[0]), float(u[1])
    c = 0.5 * dt * dt
    p_next = (p0 + dt * v0 + c * u0, p1 + dt * v1 + c * u1)  # per axis, as consensus_input (same bits)
    v_next = (v0 + dt * u0, v1 + dt * u1)
    if max_speed is not None:
        s = float(np.hypot(*v_next))
        if s > max_speed:
            k = max_speed / s
            v_next = (v_next[0] * k, v_next[1] * k)
    return PointState(p_next, v_next)
