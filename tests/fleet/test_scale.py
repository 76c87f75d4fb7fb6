"""Scale (docs/architecture.md §6.4, README "Scale"): the generated N-robot scenario on the HIL
fleet in lockstep — exact, equal to the reference engine, each robot hearing its in-neighbours
every tick and the rest of the fleet at the scan rate — and a loaded machine (processes stopped
for longer than any wall-clock supervision allows) that cannot fault a lockstep run, at 32 robots.
Timing figures are `fleet bench --robots`'s to measure, not these tests'."""

from __future__ import annotations

import math
import signal
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from fleet_cli import FleetRun

from firmware.wire.neighbour_state import fleet_tick
from hil import scenario
from hil.engine import reference
from hil.run import fleet_run
from hil.run.options import GcsOptions

pytestmark = pytest.mark.fleet

NONE = GcsOptions("none")


def _scale(n: int, seconds: float) -> scenario.Scenario:
    return scenario.with_duration(scenario.load(f"scale-{n}"), seconds)


def _truth(out: Path) -> dict[str, np.ndarray]:
    return dict(np.load(out / "truth.npz"))


def _fleet_ticks(ticks: int, every: int) -> int:
    """How many of a run's ticks go to the whole fleet."""
    return sum(fleet_tick(k, every, ticks) for k in range(ticks))


def test_scale_8_in_lockstep_is_exact_equals_the_reference_and_hears_only_what_it_needs(tmp_path: Path) -> None:
    sc = _scale(8, 3.0)
    a = fleet_run.run(sc, "scale-8", tmp_path / "a", "lockstep", "auto", gcs=NONE)
    b = fleet_run.run(sc, "scale-8", tmp_path / "b", "lockstep", "auto", gcs=NONE, insecure=True)
    assert a.failure is None and b.failure is None, (a.failure, b.failure)
    ta, tb = _truth(tmp_path / "a"), _truth(tmp_path / "b")
    ref = reference.run(sc)
    for r in sc.robots:
        # Two runs, mutual TLS and plain: identical to the bit. The reference engine: to the
        # float32 of the pose fix (README "Known limits").
        np.testing.assert_array_equal(ta[f"pose_{r.id}"], tb[f"pose_{r.id}"])
        np.testing.assert_allclose(ta[f"pose_{r.id}"][:, :2], np.asarray(ref.pose[r.id])[:, :2], atol=1e-4)
    rep, T = a.report, sc.ticks
    to_fleet = _fleet_ticks(T, 10)  # range_rate_hz 10 at 100 Hz: every 10th tick
    for r in sc.robots:
        z, loop, can_rep = rep["zenoh"][str(r.id)], rep["loop"][str(r.id)], rep["can"][str(r.id)]
        assert loop["ticks"] == T and loop["fault"] is None
        assert loop["lockstep_timeouts"] == {"pose": 0, "scan": 0, "neighbours": 0}
        # Every state of each in-neighbour, the fleet-rate states of everyone else: not N^2 per tick.
        ins = set(sc.in_neighbours(r.id))
        assert z["received"] == len(ins) * T + (len(sc.robots) - 1 - len(ins)) * to_fleet, (r.id, z)
        assert z["published"] == T and sum(z["refused"].values()) == 0
        # The CAN traffic of a tick is unchanged, and the heartbeats are on the simulator's
        # clock: both drives' boot-up, then one each per 100 ms of sim time, no more, no less.
        fb = can_rep["frames_by_service"]
        assert fb["SYNC"] == T and fb["TPDO1"] == 2 * T and fb["RPDO1"] == 2 * T + 2
        assert fb["heartbeat"] == 2 + 2 * math.ceil(T / 10), fb


def test_a_loaded_machine_cannot_fault_a_lockstep_run_of_32_robots(tmp_path: Path) -> None:
    """robot_sim and one firmware stopped (SIGSTOP) for 1.5 s each, mid-run: far past the drives'
    heartbeat supervision (0.35 s) and RPDO watchdog (0.1 s) on any wall clock. Lockstep owns its
    time: nothing faults, every robot runs every tick, and the run equals the reference."""
    sc = _scale(32, 1.0)
    bench = fleet_run.Bench(sc, "scale-32", tmp_path, "lockstep", "auto", gcs=NONE, insecure=True)
    stopped: list[str] = []

    def stall() -> None:
        sim = bench.sim
        assert sim is not None
        deadline = time.monotonic() + 120.0
        while time.monotonic() < deadline and (bench.sim_progress() or {}).get("tick", 0) < 20:
            time.sleep(0.02)
        fw = next(c for c in bench.children if c.robot == 7)
        for c in (sim, fw):
            if c.proc.poll() is None:
                c.proc.send_signal(signal.SIGSTOP)  # by pid: a child of this bench
                stopped.append(c.name)
                time.sleep(1.5)
                c.proc.send_signal(signal.SIGCONT)

    try:
        bench.start()
        t = threading.Thread(target=stall, daemon=True)
        t.start()
        bench.supervise()
        t.join(timeout=10.0)
    finally:
        bench.stop()
    rep = bench.collect()
    assert stopped == ["robot_sim", "firmware 7"]
    assert rep["failure"] is None and not rep["sim_faults"], (rep["failure"], rep["sim_faults"])
    assert all(lp["fault"] is None and lp["ticks"] == sc.ticks for lp in rep["loop"].values())
    assert rep["wall_s"] > 3.0  # the stalls really were inside the world's loop
    truth, ref = _truth(tmp_path), reference.run(sc)
    for r in sc.robots:
        np.testing.assert_allclose(truth[f"pose_{r.id}"][:, :2], np.asarray(ref.pose[r.id])[:, :2], atol=1e-4)


def test_the_command_line_names_the_generated_fleet_and_refuses_what_does_not_fit(fleet: FleetRun, tmp_path: Path) -> None:
    import json

    ok = fleet("sim", "scale", "--robots", "3", "--duration", "0.5", "--out", str(tmp_path / "s3"))
    assert ok.returncode == 0, ok.stderr
    rep = json.loads((tmp_path / "s3" / "report.json").read_text())
    assert rep["scenario"] == "scale-3" and rep["ticks"] == 50 and len(rep["robots"]) == 3
    for args, says in (
        (("run", "scale"), "--robots N"),
        (("sim", "exp2", "--robots", "4"), "is for the generated scenario"),
        (("sim", "square", "--duration", "-1"), "--duration"),
        (("bench", "--robots", "1,4"), "between 2 and 64"),
    ):
        r = fleet(*args)
        assert r.returncode == 2 and says in r.stderr.replace("\n", " "), (args, r.stderr)
