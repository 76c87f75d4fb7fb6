"""robot_sim's verdict on an RPDO-watchdog expiry (robot_sim.watchdog_judge): the host's steal
is booked only once the taken vCPU runs again, so an expiry nothing explains yet stops the wheel
and waits; the drive faults only if the gap stays unexplained. Times are passed in, nothing sleeps."""

from __future__ import annotations

import itertools

from can_networks import virtual_network

from robot_sim import cia402
from robot_sim.drive import EMCY_RPDO_TIMEOUT, EmulatedDrive
from robot_sim.loop_health import LoopHealth, StealClock
from robot_sim.motor import Motor, MotorParams
from robot_sim.watchdog_judge import SETTLE_S, VERDICT_MAX_S, WatchdogJudge

DT = 0.01
WATCHDOG_S = 0.1
_channels = itertools.count()


class _Drive:
    """A drive's watchdog as the judge sees it: armed, 100 ms, RPDOs arriving when told."""

    def __init__(self, node_id: int) -> None:
        self.node_id = node_id
        self.last_rpdo_s = 0.0
        self.hold = False
        self.state = cia402.OPERATION_ENABLED
        self.faulted: list[int] = []

    def watchdog_gap(self, now_s: float | None = None) -> float | None:
        assert now_s is not None
        gap = now_s - self.last_rpdo_s
        return gap if not self.faulted and gap > WATCHDOG_S else None

    @property
    def watchdog_s(self) -> float:
        return WATCHDOG_S

    def fault(self, code: int) -> None:
        self.faulted.append(code)
        self.state = cia402.FAULT


class _Steal:
    """The host's steal counter, booked when the test says (as the kernel books it on resume)."""

    def __init__(self) -> None:
        self.total = 0.0

    def __call__(self) -> float:
        return self.total


def _run(judge: WatchdogJudge, drive: _Drive, t0: float, t1: float, rpdo_from: float | None = None) -> dict[float, dict]:
    """World ticks from t0 to t1 (RPDOs every tick from ``rpdo_from`` on): {t: faults of the tick}."""
    out = {}
    for k in range(round((t1 - t0) / DT)):
        t = round(t0 + k * DT, 6)
        if rpdo_from is not None and t >= rpdo_from:
            drive.last_rpdo_s = t
        out[t] = judge.judge(t, t, 0.0, [(1, drive)])
    return out


def _judge() -> tuple[WatchdogJudge, _Steal, LoopHealth]:
    steal = _Steal()
    health = LoopHealth(None)
    return WatchdogJudge(health, EMCY_RPDO_TIMEOUT, StealClock(steal)), steal, health


def test_a_gap_whose_steal_is_booked_after_it_holds_the_wheel_then_drives_on() -> None:
    judge, steal, health = _judge()
    d = _Drive(1)
    _run(judge, d, 0.0, 1.0, rpdo_from=0.0)  # RPDOs every tick: nothing to judge
    assert not d.hold and health.forgiven_total == 0
    # Silent from t = 1.0 (its vCPU taken for 0.3 s); robot_sim runs on and sees it expire at 1.1.
    faults = _run(judge, d, 1.0, 1.3)
    assert not any(faults.values()) and d.hold and not d.faulted  # held: wheel stopped, no EMCY yet
    steal.total += 0.3  # the vCPU runs again: its steal is booked, and its RPDOs come back
    faults = _run(judge, d, 1.3, 1.3 + SETTLE_S + 0.02, rpdo_from=1.3)
    assert not any(faults.values()) and not d.faulted and not d.hold  # explained: it drives on
    assert health.forgiven_total == 1 and health.watchdog == []
    rec = health.forgiven[-1]
    assert rec["gap_s"] > 0.29 and rec["host_stolen_s"] == 0.3 and 0.2 < rec["held_s"] < 0.2 + SETTLE_S + 0.02


def test_a_gap_nothing_explains_faults_the_drive_once_the_rpdos_are_back() -> None:
    judge, _, health = _judge()
    d = _Drive(2)
    _run(judge, d, 0.0, 1.0, rpdo_from=0.0)
    _run(judge, d, 1.0, 1.5)  # a firmware frozen 0.5 s (last RPDO at 0.99) on a host that took nothing
    assert d.hold and not d.faulted
    faults = _run(judge, d, 1.5, 1.5 + SETTLE_S + 0.02, rpdo_from=1.5)
    assert d.faulted == [EMCY_RPDO_TIMEOUT] and not d.hold
    (why,) = [f[1] for f in faults.values() if f]
    assert "RPDO watchdog on node 2" in why and "no RPDO for 0.5" in why
    (rec,) = health.watchdog
    assert rec["gap_s"] == 0.51 and rec["host_stolen_s"] == 0.0 and health.forgiven_total == 0


def test_a_master_that_never_comes_back_faults_its_drive_after_the_verdicts_limit() -> None:
    judge, _, health = _judge()
    d = _Drive(1)
    _run(judge, d, 0.0, 1.0, rpdo_from=0.0)
    faults = _run(judge, d, 1.0, 1.0 + WATCHDOG_S + VERDICT_MAX_S + 0.05)
    when = [t for t, f in faults.items() if f]
    assert d.faulted == [EMCY_RPDO_TIMEOUT] and len(when) == 1
    assert abs(when[0] - (1.0 + WATCHDOG_S + VERDICT_MAX_S)) <= 2 * DT
    assert health.watchdog[0]["gap_s"] > VERDICT_MAX_S


def test_a_drive_that_faulted_for_another_reason_while_held_gets_no_second_emcy() -> None:
    judge, _, health = _judge()
    d = _Drive(1)
    _run(judge, d, 0.0, 1.0, rpdo_from=0.0)
    _run(judge, d, 1.0, 1.2)
    assert d.hold
    d.fault(0x2310)  # the bench's planned drive fault, or its firmware gone
    _run(judge, d, 1.2, 1.2 + VERDICT_MAX_S)
    assert d.faulted == [0x2310] and not d.hold and health.watchdog == []


def test_steal_already_booked_forgives_at_once_without_holding() -> None:
    judge, steal, health = _judge()
    d = _Drive(1)
    _run(judge, d, 0.0, 1.0, rpdo_from=0.0)
    steal.total += 0.25
    faults = _run(judge, d, 1.0, 1.2)
    assert not any(faults.values()) and not d.hold and not d.faulted
    assert health.forgiven_total == 1 and "held_s" not in health.forgiven[0]


def test_a_held_drive_stops_its_wheel_and_drives_again_when_released() -> None:
    ch = f"judge-{next(_channels)}"
    net = virtual_network(ch)
    motor = Motor(MotorParams(4096, 0.1))
    drive = EmulatedDrive(net, 1, motor)
    try:
        drive.state, drive.mode, drive.target_velocity = cia402.OPERATION_ENABLED, 3, 2048
        drive.apply_to_motor()
        assert motor.target_counts_per_s == 2048
        drive.hold = True
        drive.apply_to_motor()
        assert motor.target_counts_per_s == 0 and drive.state == cia402.OPERATION_ENABLED
        drive.hold = False
        drive.apply_to_motor()
        assert motor.target_counts_per_s == 2048
    finally:
        drive.close()
        net.disconnect()


class _Held:
    """The CPUs' held intervals (robot_sim.cpu_probe.HeldCpus) as the test sets them."""

    def __init__(self) -> None:
        self.intervals: list[tuple[float, float]] = []

    def held(self, start: float, end: float) -> float:
        return sum(max(0.0, min(b, end) - max(a, start)) for a, b in self.intervals)


def test_a_gap_a_held_cpu_explains_is_forgiven_though_no_steal_was_booked() -> None:
    """The host held the firmware's vCPU 0.3 s and booked none of it as steal; the probe pinned
    to that CPU woke 0.3 s late. The gap is the host's, not the firmware's: no fault."""
    judge, _, health = _judge()
    held = _Held()
    judge.held = held  # type: ignore[assignment]
    d = _Drive(1)
    _run(judge, d, 0.0, 1.0, rpdo_from=0.0)
    _run(judge, d, 1.0, 1.3)
    assert d.hold and not d.faulted
    held.intervals.append((1.0, 1.3))  # the probe's late wake-up, written when it ran again
    faults = _run(judge, d, 1.3, 1.3 + SETTLE_S + 0.02, rpdo_from=1.3)
    assert not any(faults.values()) and not d.faulted and not d.hold
    rec = health.forgiven[-1]
    assert rec["host_stolen_s"] == 0.0 and rec["host_held_s"] > 0.29
