"""DWA's cheap paths give the sampled answer: the one-arc check in plain floats, the window's
per-turn-rate trigonometry and the far obstacles left out agree exactly with the straightforward
formulation below (every arc's 24 points against every obstacle, in arrays)."""

import math
import random

import numpy as np
import pytest

from firmware.laws import dwa
from firmware.laws.dwa import DwaParams, arc_keeps, dwa_command, window_clearance
from firmware.laws.geometry import Pose
from firmware.laws.obstacles import Circle


def _arcs(pose: Pose, v: np.ndarray, omega: np.ndarray, horizon_s: float, steps: int = 24) -> np.ndarray:
    t = np.linspace(horizon_s / steps, horizon_s, steps)[None, :]
    v, w = v[:, None], omega[:, None]
    th = pose.heading + w * t
    straight = np.abs(w) < 1e-6
    w_safe = np.where(straight, 1.0, w)
    x = np.where(straight, pose.x + v * t * math.cos(pose.heading), pose.x + v / w_safe * (np.sin(th) - math.sin(pose.heading)))
    y = np.where(straight, pose.y + v * t * math.sin(pose.heading), pose.y - v / w_safe * (np.cos(th) - math.cos(pose.heading)))
    return np.stack([x, y], axis=2)


def _clearance(arcs: np.ndarray, obstacles: list[Circle], radius: float) -> np.ndarray:
    ob = np.array([(o.x, o.y, o.radius) for o in obstacles])
    d = np.hypot(arcs[:, :, None, 0] - ob[None, None, :, 0], arcs[:, :, None, 1] - ob[None, None, :, 1])
    return (d - ob[None, None, :, 2] - radius).min(axis=(1, 2))


def _sampled_keeps(pose: Pose, v: float, w: float, obstacles: list[Circle], prm: DwaParams) -> bool:
    return bool(
        _clearance(_arcs(pose, np.array([v]), np.array([w]), prm.horizon_s), obstacles, prm.radius_m)[0] >= prm.safety_margin_m
    )


def _sampled_window(pose: Pose, vs: np.ndarray, ws: np.ndarray, obstacles: list[Circle], prm: DwaParams) -> np.ndarray:
    vv, ww = (a.ravel() for a in np.meshgrid(vs, ws, indexing="ij"))
    cap = max(2.0, prm.safety_margin_m, prm.hard_margin_m)
    return np.minimum(_clearance(_arcs(pose, vv, ww, prm.horizon_s), obstacles, prm.radius_m), cap)


def _case(r: random.Random) -> tuple[Pose, tuple[float, float], tuple[float, float], tuple[float, float], list[Circle]]:
    pose = Pose(r.uniform(-5, 5), r.uniform(-5, 5), r.uniform(-math.pi, math.pi))
    current = (r.uniform(0.0, 2.0), r.choice([0.0, r.uniform(-3.0, 3.0)]))
    # a straight command (omega 0) and a window centred on 0 give the straight arcs
    desired = (r.uniform(-0.5, 2.5), r.choice([0.0, r.uniform(-4.0, 4.0)]))
    target = (pose.x + r.uniform(-6, 6), pose.y + r.uniform(-6, 6))
    # obstacles from touching to far beyond every arc's reach, so that every path is taken
    spread = r.choice([1.5, 4.0, 12.0])
    obstacles = [
        Circle(pose.x + r.uniform(-spread, spread), pose.y + r.uniform(-spread, spread), r.uniform(0.05, 1.0))
        for _ in range(r.randint(1, 8))
    ]
    return pose, current, desired, target, obstacles


PARAMS = [DwaParams(), DwaParams(horizon_s=1.0, v_samples=5, omega_samples=11, safety_margin_m=2.5)]


@pytest.mark.parametrize("prm", PARAMS)
def test_one_arc_is_judged_as_sampled(prm: DwaParams) -> None:
    r = random.Random(5)
    kept = 0
    for _ in range(3000):
        pose, _, (v, w), _, obstacles = _case(r)
        v = min(max(v, 0.0), prm.max_speed_mps)
        assert arc_keeps(pose, v, w, obstacles, prm) == _sampled_keeps(pose, v, w, obstacles, prm)
        kept += arc_keeps(pose, v, w, obstacles, prm)
    assert 300 < kept < 2700  # both answers were exercised


@pytest.mark.parametrize("prm", PARAMS)
def test_the_window_clearance_is_every_arc_sampled_against_every_obstacle(prm: DwaParams) -> None:
    """Up to its cap: far obstacles left out and the per-turn-rate trigonometry change no value."""
    r = random.Random(11)
    cap = max(2.0, prm.safety_margin_m, prm.hard_margin_m)
    capped = 0
    for _ in range(1000):
        pose, (v0, w0), _, _, obstacles = _case(r)
        vs = np.linspace(max(0.0, v0 - 2.0), min(prm.max_speed_mps, v0 + 2.0), prm.v_samples)
        ws = np.linspace(r.choice([-3.0, w0 - 6.0]), r.choice([3.0, w0 + 6.0]), prm.omega_samples)  # some hold w = 0
        want = _sampled_window(pose, vs, ws, obstacles, prm)
        assert np.array_equal(window_clearance(pose, vs, ws, obstacles, prm), want)
        capped += int((want == cap).sum())
    assert capped > 5_000  # far obstacles were in play, not only near ones


@pytest.mark.parametrize("prm", PARAMS)
def test_the_command_is_the_sampled_one(prm: DwaParams, monkeypatch: pytest.MonkeyPatch) -> None:
    r = random.Random(7)
    cases = [(*_case(r), prm) for _ in range(600)] + [
        (Pose(0.0, 0.0, 0.0), (1.0, 0.0), (math.nan, 0.0), (5.0, 0.0), [Circle(1.5, 0.0, 0.4)], prm)
    ]
    fast = [dwa_command(*c) for c in cases]
    monkeypatch.setattr(dwa, "arc_keeps", _sampled_keeps)
    monkeypatch.setattr(dwa, "window_clearance", _sampled_window)
    assert fast == [dwa_command(*c) for c in cases]
    assert 100 < sum(e for _, _, e in fast) < 500  # engaged and passed through, both
    assert fast[-1][2]  # a NaN command is sampled, fails, and the window answers it, as before
