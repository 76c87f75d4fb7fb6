"""The pure tick (firmware.control.tick) with fake inputs, no buses: what the firmware process and
the reference engine both call. And the clocks' dt bounds."""

from __future__ import annotations

import math

import pytest

from firmware.control.controllers.enhanced import EnhancedGains
from firmware.control.controllers.pid import PidGains
from firmware.control.registry import law, laws
from firmware.control.robot import RobotConfig
from firmware.control.tick import GroundCommands, RobotTick, TickInputs
from firmware.laws.geometry import Pose
from firmware.laws.kinematics import WheelGeometry, encoder_rates_from_twist
from firmware.runtime.clocks import DT_MAX_FACTOR, DT_MIN_FACTOR, bounded_dt
from firmware.wire.neighbour_state import RobotState

GEOM = WheelGeometry(0.5, 0.1, 4096)
DT = 0.01


def _follower(controller: str = "enhanced", gains: object = EnhancedGains()) -> RobotTick:
    cfg = RobotConfig(
        id=1, role="follower", controller=controller, gains=gains, geometry=GEOM,
        leader=0, follow_offset=(0.0, -2.0), neighbours={0: (1.0, (0.0, 0.0))},
    )  # fmt: skip
    return RobotTick(cfg, Pose(2.0, -2.0, math.pi / 2))


def _leader_state(t: float, seq: int, y: float = 0.0, v: float = 1.0) -> RobotState:
    return RobotState(0, seq, t, Pose(0.0, y, math.pi / 2), v, 0.0, "leader", (0.0, y), (0.0, v))


def _inputs(k: int, heard: dict, **kw: object) -> TickInputs:
    base = dict(k=k, t=k * DT, dt=DT, wheel_counts_per_s=(0, 0), pose_fix=None, scan=None, heard=heard)
    base.update(kw)
    return TickInputs(**base)  # type: ignore[arg-type]


def test_follower_in_place_drives_with_the_leader() -> None:
    tick = _follower()
    tick.step(_inputs(0, {}, pose_fix=Pose(2.0, 0.0, math.pi / 2)))  # 2 m to the leader's right
    out = tick.step(_inputs(1, {0: _leader_state(0.01, 0)}))
    # On its follow point, same heading: the feed-forward alone, the leader's speed, both wheels equal.
    n = encoder_rates_from_twist(1.0, 0.0, GEOM)
    assert out.wheel_targets == (n[1], n[0]) and out.wheel_targets[0] > 0
    assert out.command is not None and not out.command.degraded
    assert out.state.robot_id == 1 and out.state.seq == 1 and out.state.stamp_s == pytest.approx(0.01)
    assert out.newly_stale == ()


def test_encoder_feedback_becomes_the_published_twist() -> None:
    tick = _follower()
    left, right = 1000, 3000
    out = tick.step(_inputs(0, {}, wheel_counts_per_s=(left, right)))
    beta = GEOM.beta
    assert out.measured == pytest.approx((0.5 * beta * (left + right), beta * (right - left) / 0.5))
    assert (out.state.v, out.state.omega) == out.measured


def test_a_lost_leader_is_reported_once_and_the_follower_stops() -> None:
    tick = _follower()
    tick.step(_inputs(1, {0: _leader_state(0.0, 0)}))
    out = tick.step(_inputs(2, {}))
    assert out.newly_stale == (0,) and out.wheel_targets == (0, 0)
    assert out.command is not None and out.command.degraded
    assert tick.step(_inputs(3, {})).newly_stale == ()  # still missing: not a new event


def test_old_state_counts_as_stale() -> None:
    tick = _follower()
    old = _leader_state(0.0, 0)
    out = tick.step(_inputs(100, {0: old}))  # 1 s later, timeout 0.3 s
    assert out.newly_stale == (0,) and out.command is not None and out.command.degraded


def test_hold_and_fault_zero_the_wheels_and_freeze_the_law() -> None:
    tick = _follower("pid", PidGains())
    near = {0: _leader_state(0.0, 0)}  # the follow point 2 m ahead: inside the integral band
    held = tick.step(_inputs(1, near, ground=GroundCommands(held=True)))
    assert held.wheel_targets == (0, 0) and held.command is None
    law_state = tick.ctrl.law.pid  # type: ignore[attr-defined]
    assert law_state.integral == 0.0  # no wind-up while held
    faulted = tick.step(_inputs(2, near, fault="left drive EMCY 0x8250"))
    assert faulted.wheel_targets == (0, 0) and faulted.command is None
    running = tick.step(_inputs(3, {0: _leader_state(0.02, 2)}))
    assert running.wheel_targets != (0, 0) and law_state.integral != 0.0


def test_ground_station_gains_change_the_law_live() -> None:
    tick = _follower()
    heard = {0: _leader_state(0.0, 0, y=1.0)}  # the follow point ahead: the along-track gain matters
    slow = tick.step(_inputs(1, heard, ground=GroundCommands(gains=EnhancedGains(k_v=1.0))))
    assert "gains changed" in slow.events and tick.cfg.gains.k_v == 1.0
    fast = tick.step(_inputs(1, heard, ground=GroundCommands(gains=EnhancedGains(k_v=20.0))))
    assert fast.command is not None and slow.command is not None and fast.command.v > slow.command.v


def test_the_pose_fix_is_kept_until_the_next() -> None:
    tick = _follower()
    tick.step(_inputs(0, {}, pose_fix=Pose(5.0, 6.0, 0.0)))
    out = tick.step(_inputs(1, {}))
    assert out.pose == Pose(5.0, 6.0, 0.0) and out.state.pose == out.pose


def test_registry_knows_every_law_and_its_needs() -> None:
    assert set(laws()) == {"constant", "apf", "basic", "pid", "enhanced", "consensus"}
    assert law("pid").reference == "follow_point" and "leader" in law("pid").needs
    assert law("consensus").reference == "formation" and law("apf").role == "leader"
    with pytest.raises(ValueError, match="unknown controller"):
        law("warp")


def test_measured_dt_is_bounded() -> None:
    assert bounded_dt(0.011, DT) == (0.011, False)
    assert bounded_dt(1.0, DT) == (pytest.approx(DT_MAX_FACTOR * DT), True)  # a stall: bounded
    assert bounded_dt(0.0, DT) == (pytest.approx(DT_MIN_FACTOR * DT), True)


class _FakeTime:
    """The clock firmware.runtime.clocks reads, advanced by its own sleeps and by the ticks."""

    def __init__(self) -> None:
        self.now = 100.0

    def monotonic(self) -> float:
        return self.now

    def time(self) -> float:
        return 1.7e9 + self.now

    def process_time(self) -> float:
        return 0.0

    def sleep(self, s: float) -> None:
        self.now += s


def test_the_realtime_clock_sums_the_loops_own_stalls(monkeypatch: pytest.MonkeyPatch) -> None:
    """LoopStats.own_stall_s, which the heartbeat verdict takes off a drive's silence: each time
    two ticks start more than a period and STALL_S apart, what lies beyond the period."""
    from firmware.runtime import clocks
    from firmware.runtime.stats import LoopStats

    fake = _FakeTime()
    monkeypatch.setattr(clocks, "time", fake)
    work = {3: 0.25, 6: 0.004}  # tick 3 is stalled 0.25 s (a frozen VM); tick 6 runs 4 ms long (no stall)
    starts: list[float] = []

    def tick(k: int, t: float, dt: float) -> None:
        starts.append(fake.now)
        fake.now += work.get(len(starts) - 1, 0.001)

    stats = LoopStats()
    clocks.run_realtime(tick, 60, DT, lambda: False, stats, lambda cpu: {})
    gaps = [b - a - DT for a, b in zip(starts, starts[1:])]
    assert stats.own_stall_s == pytest.approx(sum(g for g in gaps if g > clocks.STALL_S))
    assert stats.own_stall_s == pytest.approx(0.25 - DT) and stats.overruns == 23  # the 4 ms tick is no stall


def test_a_non_finite_state_or_command_is_a_fault_with_wheels_at_zero() -> None:
    """round(nan) in the wheel conversion used to raise and kill the process: now the tick faults,
    says why, commands zero and stays there."""
    from hil import scenario
    from hil.scenario import build

    sc = scenario.load("exp3-enhanced")
    tick = RobotTick(build.robot_config(sc, sc.robot(0)), Pose(0.0, 0.0, 0.0))
    ok = tick.step(TickInputs(0, 0.0, 0.01, (0, 0), Pose(0.0, 0.0, 0.0), None, {}))
    assert ok.fault is None and ok.wheel_targets != (0, 0)
    bad = tick.step(TickInputs(1, 0.01, 0.01, (0, 0), Pose(math.nan, 0.0, 0.0), None, {}))
    assert bad.fault is not None and "non-finite" in bad.fault and bad.wheel_targets == (0, 0) and bad.command is None
    assert any(e.startswith("fault:") for e in bad.events)
    later = tick.step(TickInputs(2, 0.02, 0.01, (0, 0), Pose(0.0, 0.0, 0.0), None, {}))
    assert later.fault == bad.fault and later.wheel_targets == (0, 0) and not later.events  # latched, told once


def test_a_stall_inside_a_tick_is_recorded_whole_with_that_tick_s_phases(monkeypatch: pytest.MonkeyPatch) -> None:
    """A tick held 0.25 s (a starved process, a frozen VM) overruns whole periods, which are
    skipped, so the tick after starts nearly on time: the stall must still be on record, once,
    at the deadline it missed and for all its lateness, with the phases of the tick it hit. A
    late start (here before tick 9) is recorded as before, and only once too."""
    from firmware.runtime import clocks
    from firmware.runtime.stats import LoopStats

    fake = _FakeTime()
    monkeypatch.setattr(clocks, "time", fake)
    ran: list[int] = []
    sleep = fake.sleep

    def oversleep(s: float) -> None:  # the sleep before the ninth tick wakes 31.2 ms late
        sleep(s + (0.0312 if len(ran) == 8 else 0.0))

    monkeypatch.setattr(fake, "sleep", oversleep)

    def tick(k: int, t: float, dt: float) -> None:
        ran.append(k)
        fake.now += 0.2597 if len(ran) == 4 else 0.001  # the fourth tick (k = 3) is held: 9.7 ms left over

    phases = {"law": 259.7}
    stats = LoopStats()
    clocks.run_realtime(tick, 80, DT, lambda: False, stats, lambda cpu: phases)
    stalls = stats.stalls
    inside = [s for s in stalls if s.get("in") == "tick"]
    assert len(inside) == 1, stalls
    s = inside[0]
    assert s["tick"] == 4 and s["prev_tick_ms"] == phases
    assert s["late_ms"] == pytest.approx(1e3 * (0.2597 - DT), abs=0.01)  # past tick 4's deadline
    assert s["wall_s"] == pytest.approx(1.7e9 + 100.0 + DT * (1 + 4), abs=DT)
    late_starts = [s for s in stalls if "in" not in s]
    assert len(late_starts) == 1 and late_starts[0]["late_ms"] > clocks.STALL_S * 1e3, stalls
    assert stats.stalls_total == 2 and stats.overruns >= 25
