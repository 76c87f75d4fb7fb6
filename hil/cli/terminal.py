"""What `fleet sim` and `fleet run` print at the end: the metrics with units and a sensible
precision, one row per value (a follower's deviation is a row, not a JSON string), and the
HIL loop table with headers that fit 80 columns (units on the header's second line)."""

from __future__ import annotations

from typing import Any

from rich.table import Table


def _m(x: float | None) -> str:
    if x is None:
        return "-"
    return f"{1000 * x:.1f} mm" if abs(x) < 0.1 else f"{x:.3f} m"


def _s(x: float | None) -> str:
    return "-" if x is None else f"{x:.2f} s"


def metrics_table(m: dict[str, Any]) -> Table:
    t = Table("metric", "value", title='metrics (report.json "metrics")', title_justify="left")
    goal = m.get("goal_reached")
    t.add_row("leader reached its goal", "-" if goal is None else ("yes" if goal else "no"))
    t.add_row("formation error, RMS", _m(m.get("formation_error_rms_m")))
    t.add_row("formation settled at", _s(m.get("formation_settling_time_s")))
    for rid, d in sorted(m.get("final_deviation_m", {}).items(), key=lambda kv: int(kv[0])):
        t.add_row(f"final deviation, robot {rid}", _m(d))
    if m.get("E_m") is not None:
        t.add_row("E (paper Eq. 16)", _m(m["E_m"]))
    if m.get("settling_time_s") is not None:
        t.add_row("speed settled at", _s(m["settling_time_s"]))
        t.add_row("settling distance", _m(m.get("settling_distance_m")))
    t.add_row("closest to an obstacle", _m(m.get("min_obstacle_clearance_m")))
    t.add_row("closest two robots", _m(m.get("min_interrobot_distance_m")))
    t.add_row("collisions", str(m.get("collisions", "-")))
    for k, p in enumerate(m.get("partitions", [])):
        span = f"{p['start_s']:g}-{p['end_s']:g} s"
        t.add_row(f"partition {k} ({span}): error RMS", _m(p["formation_error_rms_m"]))
        t.add_row(f"partition {k}: re-formed after", "never" if p["reform_time_s"] is None else _s(p["reform_time_s"]))
    return t


def loop_table(rep: dict[str, Any]) -> Table:
    t = Table(title='firmware loops (report.json "loop", "can")', title_justify="left")
    for head in ("robot", "ticks", "over-\nruns", "period err\np99 \\[ms]", "compute\np99 \\[ms]", "CAN load\n\\[%]", "fault"):
        t.add_column(head, justify="left" if head in ("robot", "fault") else "right")
    for rid, lp in rep["loop"].items():
        c = rep["can"].get(rid, {})
        p99 = lp["period_error_p99_s"]
        t.add_row(
            rid,
            str(lp["ticks"]),
            str(lp["overruns"]),
            "-" if p99 is None else f"{1e3 * p99:.3f}",
            "-" if lp["compute_p99_s"] is None else f"{1e3 * lp['compute_p99_s']:.3f}",
            "-" if c.get("bus_load_pct") is None else f"{c['bus_load_pct']:.1f}",
            str(lp["fault"] or "-"),
        )
    sim = rep.get("robot_sim") or {}
    if sim.get("late_p99_s") is not None:  # the emulated hardware's own loop, beside the firmwares'
        t.add_row("robot_sim", str(sim["ticks"]), "-", f"{1e3 * sim['late_p99_s']:.3f}", "-", "-",
                  f"{sim.get('stalls_total', 0)} stalls")  # fmt: skip
    host = rep.get("host") or {}
    res = rep.get("resources") or {}
    if host.get("steal_pct") is not None:
        cpu = res.get("cpu_per_robot_tick_ms")
        t.caption = (f"host: steal {host['steal_pct']:.1f} % of CPU time, CPU pressure {host['cpu_pressure_some_pct']:.0f} %"
                     + ("" if cpu is None else f"; fleet CPU {cpu:.2f} ms per robot-tick") + rt_throttled(res))  # fmt: skip
    return t


THROTTLE_NEAR = 0.95  # of the real-time budget over the whole run: some of its seconds were over it


def rt_throttled(res: dict[str, Any]) -> str:
    """A caption's warning when the real-time processes used (nearly) all the kernel lets them
    have: then the kernel stops every one of them at once, for the rest of each second over it."""
    budget, used = res.get("rt_budget"), res.get("rt_cpu_pct")
    if not budget or used is None or used < THROTTLE_NEAR * budget["pct"]:
        return ""
    stop_ms = (budget["period_us"] - budget["runtime_us"]) / 1e3
    if stop_ms <= 0:
        # A kernel that lets real-time tasks have every CPU whole never throttles them: the fleet
        # simply took the machine, and whatever runs at normal priority got nothing meanwhile.
        return (
            f"; real-time processes used {used:.0f} % of the machine's {budget['pct']:.0f} %: the CPUs are "
            "saturated (the kernel does not throttle them here; docs: known-limits.md)"
        )
    return (
        f"; real-time processes used {used:.0f} % of the {budget['pct']:.0f} % the kernel allows them: "
        f"throttled, every one stopped for up to {stop_ms:.0f} ms a second (docs: known-limits.md)"
    )


def fidelity_table(fid: dict[str, Any]) -> Table:
    t = Table("robot", "difference\nRMS", "difference\nmax", "max at", title="fidelity: HIL against the reference engine",
              title_justify="left")  # fmt: skip
    for rid, r in fid["robots"].items():
        t.add_row(rid, _m(r["difference_rms_m"]), _m(r["difference_max_m"]), _s(r["difference_max_at_s"]))
    ratio = fid["formation_error_ratio"]
    t.caption = f"formation error HIL / reference: {'-' if ratio is None else f'{ratio:.3f}'}"
    return t


def recording_line(rec: dict[str, Any] | None) -> str:
    if not rec:
        return "recording: none"
    if "messages" not in rec:  # the recorder ended without its summary: only the error is known
        return f"recording: {rec['path']}, [bold red]error: {rec.get('error', 'no summary')}[/]"
    n = sum(rec["messages"].values())
    err = f", [bold red]error: {rec['error']}[/]" if rec.get("error") else ""
    more = len(rec.get("parts", ())) - 1
    path = rec["path"] + (f" and {more} part{'s' if more > 1 else ''} after it" if more > 0 else "")
    return (f"recording: {path}, {n} messages, {rec['bytes'] / 1e6:.1f} MB, "
            f"{rec['cpu_per_tick_us']:.0f} us of CPU a tick ({rec['share_of_period_pct']:.2f} % of the period){err}")  # fmt: skip


def checks_table(sec: dict[str, Any]) -> Table:
    """The scenario's acceptance checks: measured against bound, and the verdict."""
    from hil.scenario.acceptance import METRICS

    t = Table("check", "bound", "measured", "verdict", title='checks (report.json "checks")', title_justify="left")
    style = {"pass": "green", "fail": "bold red", "not measured": "yellow"}
    for v in sec["checks"]:
        unit = METRICS[v["metric"]].unit
        measured = "-" if v["value"] is None else f"{v['value']:.4g}" + (f" {unit}" if unit else "")
        verdict = f"[{style[v['status']]}]{v['status']}[/]"
        if v["value"] is None and v["why"]:  # the measured column has nothing to say why
            verdict += f": {v['why']}"
        t.add_row(v["name"], v["bound"] + (f" {unit}" if unit else ""), measured, verdict)
    c = sec["counts"]
    t.caption = f"{c['pass']} passed, {c['fail']} failed, {c['not measured']} not measured"
    if sec.get("advisory"):
        t.caption += f"; {sec['advisory']} (the exit code ignores them)"
    return t
