"""Motor, encoder and world physics."""

import math

import pytest

from robot_sim.motor import Motor, MotorParams
from robot_sim.world import BodyParams, Obstacle, SimRobot, World

P = MotorParams(counts_per_rev=1000, wheel_radius_m=1000 / (2 * math.pi) / 1000)  # 1 mm per count


def test_ideal_motor_follows_target_and_encoder_quantises() -> None:
    m = Motor(P)
    m.target_counts_per_s = 1500
    m.step(0.01)
    assert m.speed_mps == pytest.approx(1.5)
    assert m.velocity_counts_per_s == 1500
    assert m.position_counts == 15  # 15 mm rolled
    m.target_counts_per_s = 50
    m.step(0.01)  # 0.5 mm more: the encoder still shows 15 whole counts
    assert m.position_counts == 15


def test_first_order_lag_reaches_63_percent_in_one_time_constant() -> None:
    m = Motor(MotorParams(1000, P.wheel_radius_m, time_constant_s=0.1))
    m.target_counts_per_s = 1000
    for _ in range(10):
        m.step(0.01)
    assert m.speed_mps == pytest.approx(1.0 * (1 - math.exp(-1)), rel=1e-9)


def test_speed_and_accel_limits() -> None:
    m = Motor(MotorParams(1000, P.wheel_radius_m, max_speed_mps=0.5, max_accel_mps2=10.0))
    m.target_counts_per_s = 100_000
    m.step(0.01)
    assert m.speed_mps == pytest.approx(0.1)  # accel limit: 10 m/s^2 * 0.01 s
    for _ in range(100):
        m.step(0.01)
    assert m.speed_mps == pytest.approx(0.5)  # speed limit


def _robot(x: float, y: float) -> SimRobot:
    return SimRobot(0, BodyParams(0.5, 0.3, P), x, y, 0.0)


def test_robot_drives_a_circle() -> None:
    r = _robot(0.0, 0.0)
    # v_r = 1.25, v_l = 0.75 -> v = 1, omega = 1: a circle of radius 1 in 2 pi seconds
    r.right.target_counts_per_s, r.left.target_counts_per_s = 1250, 750
    for _ in range(628):
        r.step(0.01)
    assert math.hypot(r.x, r.y) < 0.01
    assert r.path_length_m == pytest.approx(6.28, abs=1e-6)


def test_collision_counted_once_per_contact() -> None:
    w = World({0: _robot(0.0, 0.0)}, [Obstacle(1.0, 0.0, 0.5)])
    r = w.robots[0]
    r.right.target_counts_per_s = r.left.target_counts_per_s = 1000
    for _ in range(40):  # drives into and through the obstacle
        w.step(0.01)
    assert w.collisions == 1
    assert w.obstacle_clearance(0) < 0


def test_range_scan_sees_obstacle_straight_ahead() -> None:
    w = World({0: _robot(0.0, 0.0)}, [Obstacle(5.0, 0.0, 1.0)])
    ranges = w.range_scan(0, 72, 10.0)
    assert ranges[0] == pytest.approx(4.0)
    assert math.isinf(ranges[36])  # behind: nothing


def test_robot_sims_own_stall_is_the_time_its_loop_did_not_run() -> None:
    """A 0.5 s stall, then the late ticks run back to back to catch up, each recorded late from
    its own deadline: the loop did not run for 0.5 s of the interval, not for the records' sum
    (seconds) nor for the span of late ticks (the catch-up ran)."""
    from robot_sim.loop_health import LoopHealth

    h = LoopHealth(None)
    t0 = 1_000.0  # the wall clock and the monotonic one alike, here
    h.tick(0, 0.0, t0)
    prev_end, now = t0 + 0.001, t0 + 0.51  # tick 1 (deadline t0 + 0.01) starts 0.5 s late
    for k in range(1, 80):
        deadline = t0 + 0.01 * k
        now = max(now, deadline)
        h.tick(k, now - deadline, deadline, [1.0] * 8, now - max(deadline, prev_end))
        prev_end = now = now + 0.002  # each tick takes 2 ms
    # one stall: a record from its first late tick to the last, however many ticks it took to catch up
    (rec,) = h.summary()["stalls"]
    assert h.stalls_total == rec["ticks"] > 50 and rec["tick"] == 1 and rec["late_ms"] == 500.0
    assert rec["span_ms"] > 500.0 and abs(rec["unrun_ms"] - 500.0) < 1e-6
    assert abs(h.stalled_during(t0, t0 + 2.0) - 0.5) < 1e-6
    assert abs(h.stalled_during(t0 + 0.26, t0 + 0.36) - 0.1) < 1e-6  # a window inside it
    assert h.stalled_during(t0 + 0.52, t0 + 2.0) == 0.0  # catching up, it ran


def test_a_freeze_inside_a_tick_is_time_robot_sims_loop_did_not_run() -> None:
    """The machine frozen in the middle of a world tick (its bus phase here, 0.6 s): the next tick
    starts right after that tick's end, so no time before it went unrun, yet the loop did not run
    for the 0.6 s its phase took. A CI run whose freeze fell there faulted two robots for a gap
    robot_sim had not been running to see."""
    from robot_sim.loop_health import PHASES, LoopHealth

    h = LoopHealth(None)
    to_wall = 995.0  # monotonic 5 is wall 1000 here
    h.tick(0, 0.0, to_wall + 5.0)
    start = 5.0  # tick 0's start (on time), then its phases: the first one frozen
    stamps = [start, start + 0.6, *(start + 0.6 + 1e-4 * i for i in range(1, len(PHASES)))]
    now = stamps[-1] + 1e-5  # tick 1, deadline 5.01, starts as soon as tick 0 ended
    args = (1, now - 5.01, to_wall + 5.01, stamps, now - max(5.01, stamps[-1]))
    h.tick(*args, to_wall)
    assert abs(h.stalled_during(1_000.0, 1_001.0) - 0.6) < 1e-9
    assert h.stalled_during(1_000.6001, 1_001.0) == 0.0  # the phases after it ran
    rec = h.summary()["stalls"][-1]
    assert rec["prev_tick_ms"]["serve_buses"] == 600.0 and abs(rec["unrun_ms"] - 600.0) < 0.01, rec
    # without the clock's offset the phases cannot be placed, and nothing is counted twice
    h2 = LoopHealth(None)
    h2.tick(*args)
    assert h2.stalled_during(1_000.0, 1_001.0) == 0.0


def test_a_late_wake_of_the_bus_reader_is_a_stall_the_drives_silence_is_judged_by() -> None:
    """Before the world's clock starts, robot_sim's bus reader thread sends every drive's
    heartbeat. A machine that does not run it (16 firmwares starving robot_sim at start-up) is
    a stall of robot_sim's, in the same records the attribution of a drive's silence reads: not
    the drives' own silence. The reader's clock is scripted here; nothing sleeps."""
    from robot_sim.bus_reader import BusReader
    from robot_sim.loop_health import LoopHealth

    # clock reads: start; then per wake-up, the check and the wait's start after on_idle
    script = iter([100.0, 100.001, 100.001, 100.302, 100.302, 100.303, 100.303])
    late: list[tuple[float, float]] = []
    calls = 0

    def on_idle() -> float:
        nonlocal calls
        calls += 1
        if calls == 3:
            reader._stop.set()
        return 0.0  # a heartbeat due at once: no real wait

    reader = BusReader([], on_idle, lambda due, s: late.append((due, s)), clock=lambda: next(script))
    reader._run()  # in this thread: three wake-ups
    assert len(late) == 1 and late[0][0] == 100.001 and abs(late[0][1] - 0.301) < 1e-9, late
    h = LoopHealth(None)
    h.reader_late(1_000.0, 0.301)
    rec = h.summary()["stalls"][-1]
    assert rec["in"] == "bus reader" and rec["late_ms"] == 301.0 and h.summary()["stalls_total"] == 1
    assert abs(h.stalled_during(999.0, 1_001.0) - 0.301) < 1e-9
