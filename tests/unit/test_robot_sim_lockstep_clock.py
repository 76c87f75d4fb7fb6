"""robot_sim's lockstep world clock (its ``wall_s``, the run's speed) counts the world's loop, not
the firmwares' start-up: the world waits at tick 0 until every firmware has asked for it. And the
lockstep world tick's phases are timed, as the realtime one's are."""

from __future__ import annotations

import io
import math
import os
import threading
import time

import can
import pytest

from robot_sim.loop_health import CPU_EVERY, LOCKSTEP_PHASES
from robot_sim.motor import MotorParams
from robot_sim.server import RobotWiring, SimOptions, SimServer
from robot_sim.world import BodyParams, SimRobot, World

TICKS = 40
START_UP_S = 0.6  # how long the fake firmware takes to start before its first SYNC
NODES = (1, 2)


def _world() -> World:
    body = BodyParams(wheel_base_m=0.3, radius_m=0.2, motor=MotorParams(counts_per_rev=1000, wheel_radius_m=0.05))
    return World(robots={1: SimRobot(1, body, 0.0, 0.0, 0.0)}, obstacles=[])


def _fake_firmware(channel: str) -> None:
    """What a firmware's master puts on its bus in lockstep, with nothing in between: NMT start,
    then per tick a SYNC and both drives' RPDO1 (zero controlword and velocity)."""
    bus = can.Bus(interface="cfloop", channel=channel)
    try:
        time.sleep(START_UP_S)
        bus.send(can.Message(arbitration_id=0x000, data=[0x01, 0], is_extended_id=False))  # NMT start, all nodes
        time.sleep(0.05)
        for _ in range(TICKS):
            bus.send(can.Message(arbitration_id=0x080, data=[], is_extended_id=False))
            for node in NODES:
                bus.send(can.Message(arbitration_id=0x200 + node, data=bytes(8), is_extended_id=False))
    finally:
        bus.shutdown()


def _run(monkeypatch: pytest.MonkeyPatch) -> tuple[SimServer, float]:
    """robot_sim in lockstep against the fake firmware, to the end: (the server, the run's wall time)."""
    monkeypatch.setattr("sys.stdin", io.StringIO())  # no bench to say "dead <id>"
    channel = f"lockclock{os.getpid()}"
    wiring = [RobotWiring(1, "cfloop", channel, "127.0.0.1", 9, NODES[0], NODES[1])]
    server = SimServer(_world(), wiring, SimOptions(clock="lockstep", dt_s=0.01, ticks=TICKS, lockstep_timeout_s=5.0))
    master = threading.Thread(target=_fake_firmware, args=(channel,), daemon=True)
    try:
        t0 = time.monotonic()
        master.start()
        server.run()
        elapsed = time.monotonic() - t0
    finally:
        server.stop()
        master.join(timeout=5.0)
        server.close(None)
    return server, elapsed


def test_lockstep_wall_time_starts_when_every_firmware_asked_for_tick_0(monkeypatch: pytest.MonkeyPatch) -> None:
    server, elapsed = _run(monkeypatch)
    assert not server.faults
    assert math.isclose(server.world.t, TICKS * 0.01)  # the world did step every tick
    assert elapsed >= START_UP_S  # it waited for the firmware's start-up ...
    assert 0.0 < server.wall_s < elapsed - 0.5 * START_UP_S  # ... and does not count it as its loop


def test_lockstep_world_ticks_are_timed_phase_by_phase(monkeypatch: pytest.MonkeyPatch) -> None:
    """Every world tick's lockstep phases (LOCKSTEP_PHASES) counted once, the CPU clock read on
    every CPU_EVERY-th, but for tick 0: its serve_buses waited out the firmware's start-up, which
    is not the loop (as wall_s leaves it out)."""
    server, _ = _run(monkeypatch)
    ph = server.health.phases
    assert ph.names == LOCKSTEP_PHASES
    assert ph.ticks == TICKS - 1
    assert ph.cpu_ticks == sum(1 for k in range(1, TICKS) if k % CPU_EVERY == 0)
    summary = server.health.summary()["phases"]
    assert list(summary) == list(LOCKSTEP_PHASES)
    assert summary["serve_buses"]["max_ms"] < 1e3 * 0.5 * START_UP_S  # the start-up's wait not among them
    assert all(v["mean_ms"] >= 0.0 and v["cpu_mean_ms"] >= 0.0 for v in summary.values())
