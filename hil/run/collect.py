"""A HIL run's report, collected once every process has ended: robot_sim's truth and its own
figures, each firmware's statistics, the CAN listener's counters, the host's load, the fates and
whose each fault was, what protected the links, what the run cost, and (``--compare``) the
reference engine beside it. Written to report.json."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import TYPE_CHECKING, Any

from hil.canbus import monitor
from hil.engine import acceptance, fates, fidelity, reference, report
from hil.record import run_files
from hil.run import attribution
from hil.run.resources import rt_budget

if TYPE_CHECKING:
    from hil.run.fleet_run import Bench


def collect(bench: Bench) -> dict[str, Any]:
    """report.json of a run that has ended: the world's truth, every process's figures, the fates."""
    try:
        rec, faults, wall_s, partial = run_files.truth(bench.out, bench.ids, bench.sc.dt_s, bench.failure)
    except run_files.NoTruth as e:
        raise RuntimeError(str(e)) from None
    seconds = rec.t[-1] if rec.t else 0.0
    loop, zen, gcs, net = run_files.firmware_stats(bench.out, bench.ids, rec)
    bench.firmware_stalls = {int(rid): lp.get("stalls", []) for rid, lp in loop.items()}
    rep = report.write(bench.sc, rec, "hil", bench.out, recording=bench.recording)
    rep["loop"] = loop
    rep["robot_sim"] = sim_stats(bench.out)  # its own world loop's lateness, beside the firmwares'
    rep["host"] = bench.host.summary() | {"stall_causes": attribution.stall_causes(loop, bench.host)}
    if bench.ended_early is not None:
        rep["ended_early"] = bench.ended_early
    counts, listener = can_counters(bench)
    rep["can"] = {str(rid): monitor.summary(counts[b.label], seconds) | {"bus": b.label}
                  for rid, b in zip(bench.ids, bench.buses) if b.label in counts}  # fmt: skip
    rep["can_listener"] = listener
    rep["zenoh"] = zen
    if net:
        rep["network"] = net  # the simulated radio, per receiver: dropped, of which partitioned, delayed
    if gcs:
        rep["gcs"] = gcs
    faults_at_exit(bench, loop, faults, len(rec.t) - 1)
    if bench.sc.faults or bench.fates:
        missing = {int(rid): lp.get("missing", []) for rid, lp in loop.items()}
        to_sim = bench.sim_time if bench.clock == "realtime" else (lambda t: t)
        rep["fates"] = fates.fates(bench.sc, rec, bench.deaths(), missing, to_sim)
    if bench.net is not None:
        gw = [c.marks["stats"] for c in bench.infra if c.name.startswith("CAN gateway") and "stats" in c.marks]
        rep["hosts"] = {
            "n": len(bench.net.hosts),
            "placement": {h.netns: list(h.robots) for h in bench.net.hosts},
            "radio": {h.netns: h.radio_addr for h in bench.net.hosts},
            "link_events": [e | {"sim_t_s": bench.sim_time(e["wall_s"])} for e in bench.link_events],
            "gateways": [s for m in gw for s in m["stats"]],
        }
    if partial is not None:
        rep["partial"] = partial
    rep["security"] = security(bench)
    rep["transport"] = bench.transport
    rep["clock"] = bench.clock
    rep["failure"] = bench.failure
    rep["sim_faults"] = faults
    rep["wall_s"] = wall_s  # the world's loop, start-up excluded
    rep["resources"] = resources(bench, len(rec.t) - 1)
    rep["realtime_factor"] = seconds / wall_s if wall_s > 0 else None
    if bench.compare:
        ref = reference.run(bench.sc)
        rep["fidelity"] = fidelity.compare(bench.sc, rec, ref)
        if ref.not_played:
            rep["fidelity"]["faults_not_played_by_reference"] = ref.not_played
        fidelity.plot(bench.sc, rec, ref, rep["fidelity"], bench.out / "fidelity.png")
    if bench.sc.checks:
        rep["checks"] = acceptance.evaluate(bench.sc, rep)
    (bench.out / "report.json").write_text(json.dumps(rep, indent=2) + "\n")
    return rep


def faults_at_exit(bench: Bench, loop: dict[str, Any], sim_faults: dict[str, str], ticks: int) -> None:
    """The fates only the files tell: a realtime firmware told to stop at the end exits in fault
    (its statistics have it); drives robot_sim faulted under a firmware that never latched it."""
    for rid, lp in loop.items():
        if lp["fault"] is not None and int(rid) not in bench.fates:
            bench.fates[int(rid)] = bench.in_fault(int(rid), lp["fault"])
    for rid, why in sim_faults.items():
        lp = loop.get(str(rid))
        if lp is not None and lp["fault"] is None and int(rid) not in bench.fates:
            bench.fates[int(rid)] = bench.unlatched(int(rid), why, int(lp["ticks"]), ticks)


def sim_stats(out: Path) -> dict[str, Any]:
    """robot_sim's own figures (robot_sim.loop_health), as it last wrote them."""
    try:
        return json.loads((out / "robot_sim.json").read_text())
    except (OSError, ValueError):
        return {}


def can_counters(bench: Bench) -> tuple[dict[str, Any], str]:
    """The listener's last counters per bus, and how it ended."""
    lst = bench.listener
    if lst is None:
        return {}, "not started"
    last = lst.marks.get("final") or lst.marks.get("counts") or {}
    counts = last.get("final", last.get("counts", {}))
    rc = lst.proc.poll()
    if "final" in last and rc == 0:
        return counts, "ok"
    return counts, f"died (exit {rc}): logs and counts end at its last flush"


# -- report ------------------------------------------------------------------------------
def security(bench: Bench) -> dict[str, Any]:
    """What protected this run's links (the live view and report.json say it)."""
    return {
        "zenoh": "insecure (plain tcp, no authentication, no access control)" if bench.insecure
        else "mutual TLS (per-run CA, a certificate per robot) + access control",
        "mavlink": "signed (a key per robot, from the fleet secret)" if bench.passphrases else "unsigned",
        "keys": None if bench.keys is None else str(bench.keys.dir),
    }  # fmt: skip


def resources(bench: Bench, ticks: int) -> dict[str, Any]:
    """Start-up, CPU of the world's loop over every process, and peak memory (hil.run.resources).
    ``cpu_per_robot_tick_ms`` is the fleet's (firmwares, robot_sim, the CAN listener, gateways
    and routers, the bench): what the fleet costs whether recorded or not; the recorder's own
    share is in ``cpu_share_pct`` and in ``cpu_per_robot_tick_ms_with_recorder``."""
    robot_ticks = len(bench.ids) * ticks
    fw = [v for k, v in bench.rss_peak_mib.items() if k.startswith("firmware")]
    fleet = bench.cpu.total_without(("recorder",))
    return {
        "startup_s": bench.startup_s,
        "cpu_loop_s": fleet,
        "cpu_per_robot_tick_ms": 1e3 * fleet / robot_ticks if robot_ticks else None,
        "cpu_per_robot_tick_ms_with_recorder": 1e3 * bench.cpu.total_s / robot_ticks if robot_ticks else None,
        "cpu_share_pct": bench.cpu.shares(),  # of one core, per process, over the world's loop
        # the real-time processes' share beside what the kernel lets them have before it throttles
        "rt_cpu_pct": bench.cpu.rt_share_pct(),
        "rt_budget": rt_budget(os.cpu_count() or 1),
        "rss_peak_mib": dict(sorted(bench.rss_peak_mib.items())),
        "firmware_rss_peak_mib_max": max(fw, default=None),
        "memory_locked": dict(sorted(bench.memory_locked.items())),  # mlockall, as a real-time process does
        "major_faults": bench.cpu.major_faults(),  # over the world's loop, per process
    }
