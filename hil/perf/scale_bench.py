"""`fleet bench --robots 2,4,8,16,32`: how the HIL fleet scales, measured (issue 11's figures).

For each fleet size N it runs the generated ``scale-N`` scenario (hil/scenario/generated.py) twice on the
HIL fleet, one run at a time:

- realtime, beside the jitter probe (hil/perf/jitter.py): loop health at 100 Hz — overruns beside the
  probe's own, period error p99 of the worst robot, compute p99, the world's speed;
- lockstep: how much faster than real time, and the wall time one robot-tick costs.

and from both: start-up to the first tick, CPU per robot-tick over every process of the run
(hil/run/resources.py), and each firmware's peak RSS. Writes DIR/bench.json, DIR/bench.png (the
scaling curves) and DIR/bench.md (the table of docs/benchmarks.md), and the runs under DIR/N<n>-<clock>/.
"""

from __future__ import annotations

import json
import platform
from collections.abc import Callable
from pathlib import Path
from typing import Any

from hil import scenario
from hil.perf.timing import cpus, loop_figures, platform_figures, start_probe
from hil.run import fleet_run
from hil.run.options import GcsOptions

GOALS = {  # issue 19 (issue 11's, where it kept them)
    "cpu_per_robot_tick_ms_4": 1.1,
    "realtime_robots": 8,  # overruns <= 0.1 %
    "overrun_pct": 0.1,
    "period_error_p99_ms": 1.0,
    "robots_that_start_and_run": 16,  # realtime, to the end, without a fault
    "lockstep_speed_4": 5.0,
    "lockstep_speed_32": 0.4,
    "startup_32_s": 15.0,
}


def _one(n: int, clock: str, duration_s: float, out: Path) -> dict[str, Any]:
    sc = scenario.with_duration(scenario.load(f"scale-{n}"), duration_s)
    probe = start_probe(out / "jitter.json", duration_s + 90.0) if clock == "realtime" else None
    try:
        res = fleet_run.run(sc, f"scale-{n}", out, clock, "auto", gcs=GcsOptions("none"))
    finally:
        if probe is not None:
            probe.terminate()
            probe.wait()
    rep = res.report
    entry: dict[str, Any] = {"failure": res.failure, "transport": rep.get("transport"), "duration_s": duration_s}
    if "loop" not in rep:
        return entry
    ticks = rep["ticks"]
    entry["loop"] = loop_figures(rep)
    entry["speed"] = rep.get("realtime_factor")
    entry["wall_per_robot_tick_ms"] = 1e3 * rep["wall_s"] / (n * ticks) if rep.get("wall_s") else None
    entry["resources"] = rep.get("resources")
    entry["sim_faults"] = rep.get("sim_faults")
    entry["host_steal_pct"] = _get(rep, "host", "steal_pct")
    late = _get(rep, "robot_sim", "late_p99_s")
    entry["robot_sim_late_p99_ms"] = None if late is None else 1e3 * late
    entry["formation_error_rms_m"] = rep["metrics"]["formation_error_rms_m"]
    if probe is not None and (out / "jitter.json").exists():
        entry["platform"] = platform_figures(json.loads((out / "jitter.json").read_text()), rep)
    return entry


def run(
    out: Path,
    robots: list[int],
    realtime_s: float = 20.0,
    lockstep_s: float = 10.0,
    progress: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    result: dict[str, Any] = {
        "scenario": "scale-N",
        "machine": {"cpus": cpus(), "python": platform.python_version(), "platform": platform.platform()},
        "goals": GOALS,
        "runs": {},
    }
    for n in robots:
        for clock, dur in (("realtime", realtime_s), ("lockstep", lockstep_s)):
            if dur <= 0:
                continue
            if progress:
                progress(f"scale-{n}: {n} robots, {clock}, {dur:g} s of sim time")
            result["runs"].setdefault(str(n), {})[clock] = _one(n, clock, dur, out / f"N{n}-{clock}")
            (out / "bench.json").write_text(json.dumps(result, indent=2) + "\n")  # what is done so far survives a Ctrl-C
    result["summary"] = summary(result)
    (out / "bench.json").write_text(json.dumps(result, indent=2) + "\n")
    (out / "bench.md").write_text(markdown(result))
    plot(result, out / "bench.png")
    return result


def _get(d: Any, *keys: str) -> Any:
    for k in keys:
        d = d.get(k) if isinstance(d, dict) else None
    return d


def row(n: int, runs: dict[str, Any]) -> dict[str, Any]:
    """One fleet size's figures, flat."""
    rt, ls = runs.get("realtime", {}), runs.get("lockstep", {})
    return {
        "robots": n,
        "rt_overrun_pct": _get(rt, "loop", "overrun_pct"),
        "probe_overrun_pct": _get(rt, "platform", "probe_overrun_pct"),
        "rt_period_error_p99_ms": _get(rt, "loop", "period_error_p99_ms_worst_robot"),
        "rt_world_speed": rt.get("speed"),
        "rt_compute_p99_ms": _get(rt, "loop", "compute_p99_ms_worst_robot"),
        "rt_cpu_per_robot_tick_ms": _get(rt, "resources", "cpu_per_robot_tick_ms"),
        "rt_failure": rt.get("failure"),
        "ls_speed": ls.get("speed"),
        "ls_wall_per_robot_tick_ms": ls.get("wall_per_robot_tick_ms"),
        "ls_cpu_per_robot_tick_ms": _get(ls, "resources", "cpu_per_robot_tick_ms"),
        "ls_failure": ls.get("failure"),
        "rt_cpu_share_pct": _shares(_get(rt, "resources", "cpu_share_pct")),
        "rt_host_steal_pct": rt.get("host_steal_pct"),
        # the real-time processes' CPU beside what the kernel lets them have (hil.run.resources)
        "rt_rt_cpu_pct": _get(rt, "resources", "rt_cpu_pct"),
        "rt_budget_pct": _get(rt, "resources", "rt_budget", "pct"),
        "startup_s": _get(ls, "resources", "startup_s") or _get(rt, "resources", "startup_s"),
        "firmware_rss_mib": max(
            (v for v in (_get(rt, "resources", "firmware_rss_peak_mib_max"), _get(ls, "resources", "firmware_rss_peak_mib_max"))
             if v is not None), default=None),
    }  # fmt: skip


def _shares(shares: dict[str, float] | None) -> dict[str, float] | None:
    """Per-process CPU shares (% of a core) grouped: the firmwares' mean, and each other process."""
    if not shares:
        return None
    fw = [v for k, v in shares.items() if k.startswith("firmware")]
    out = {k: v for k, v in shares.items() if not k.startswith("firmware")}
    if fw:
        out["firmware (each, mean)"] = round(sum(fw) / len(fw), 2)
        out["firmwares (all)"] = round(sum(fw), 2)
    return dict(sorted(out.items()))


def summary(result: dict[str, Any]) -> list[dict[str, Any]]:
    return [row(int(n), runs) for n, runs in sorted(result["runs"].items(), key=lambda kv: int(kv[0]))]


def figure(v: Any, nd: int = 2, unit: str = "") -> str:
    """A figure for a table: "-" for none, as it is for text, else to nd decimals with its unit."""
    if v is None:
        return "-"
    if isinstance(v, str):
        return v
    return f"{v:.{nd}f}{unit}"


def rt_share(r: dict[str, Any]) -> str:
    """The real-time processes' CPU and the kernel's budget for them, "190 (190)": equal means
    throttled, or, with the budget at every CPU whole, saturated (docs/known-limits.md)."""
    used, budget = r.get("rt_rt_cpu_pct"), r.get("rt_budget_pct")
    if used is None:
        return "-"
    return f"{figure(used, 0)} ({'unlimited' if budget is None else figure(budget, 0)})"


def markdown(result: dict[str, Any]) -> str:
    m = result["machine"]
    lines = [
        f"Measured with `fleet bench --robots {','.join(str(r['robots']) for r in result['summary'])}` on "
        f"{m['cpus']} CPUs, Python {m['python']} ({m['platform']}).",
        "",
        "| robots | realtime: overruns % (probe %) | period error p99 [ms] | world speed | compute p99 [ms] "
        "| CPU / robot-tick [ms] | real-time CPU % (budget %) | host steal % | lockstep speed "
        "| lockstep wall / robot-tick [ms] | start-up [s] | firmware RSS [MiB] |",
        "|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    f = figure
    for r in result["summary"]:
        rt_fail = " (failed)" if r["rt_failure"] else ""
        ls_fail = " (failed)" if r["ls_failure"] else ""
        lines.append(
            f"| {r['robots']} | {f(r['rt_overrun_pct'], 3)} ({f(r['probe_overrun_pct'], 3)}){rt_fail} "
            f"| {f(r['rt_period_error_p99_ms'])} | {f(r['rt_world_speed'], 3)}x | {f(r['rt_compute_p99_ms'])} "
            f"| {f(r['rt_cpu_per_robot_tick_ms'])} | {rt_share(r)} | {f(r['rt_host_steal_pct'], 1)} "
            f"| {f(r['ls_speed'])}x{ls_fail} | {f(r['ls_wall_per_robot_tick_ms'])} | {f(r['startup_s'], 1)} "
            f"| {f(r['firmware_rss_mib'], 0)} |"
        )
    lines += ["", "CPU per process in realtime, % of one core (report.json `resources.cpu_share_pct`):", ""]
    names = sorted({k for r in result["summary"] for k in (r["rt_cpu_share_pct"] or {})})
    if names:
        lines += ["| robots | " + " | ".join(names) + " |", "|---:|" + "---:|" * len(names)]
        for r in result["summary"]:
            sh = r["rt_cpu_share_pct"] or {}
            lines.append(f"| {r['robots']} | " + " | ".join(figure(sh.get(k), 1) for k in names) + " |")
    return "\n".join(lines) + "\n"


def plot(result: dict[str, Any], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = result["summary"]
    n = [r["robots"] for r in rows]

    def ys(key: str) -> list[float]:
        return [float("nan") if r[key] is None else r[key] for r in rows]

    # A realtime run that failed (faults, a start-up that timed out) ran partly or not at all:
    # its figures are drawn hollow, and the size is named in the panel.
    failed = [r["robots"] for r in rows if r["rt_failure"]]

    def hollow(a: Any, key: str, marker: str) -> None:
        pts = [(r["robots"], r[key]) for r in rows if r["rt_failure"] and r[key] is not None]
        if pts:
            a.plot(*zip(*pts), marker, mfc="white", mec="C3", mew=1.5, ls="none", label="realtime run failed")

    fig, ax = plt.subplots(2, 2, figsize=(11, 8))
    _speed_panel(ax[0][0], n, ys("ls_speed"), ys("rt_world_speed"))
    a = ax[0][1]
    a.plot(n, ys("rt_cpu_per_robot_tick_ms"), "s-", label="CPU, realtime")
    hollow(a, "rt_cpu_per_robot_tick_ms", "s")
    a.plot(n, ys("ls_cpu_per_robot_tick_ms"), "o-", label="CPU, lockstep")
    a.plot(n, ys("ls_wall_per_robot_tick_ms"), "^-", label="wall, lockstep")
    a.axhline(GOALS["cpu_per_robot_tick_ms_4"], color="0.5", lw=0.8, ls="--", label="goal (CPU at 4)")
    a.set(xscale="log", xlabel="robots", ylabel="ms per robot-tick", title="cost of one robot-tick, all processes")
    a.legend()
    a = ax[1][0]
    a.plot(n, ys("rt_period_error_p99_ms"), "s-", label="period error p99, worst robot")
    a.plot(n, ys("rt_compute_p99_ms"), "o-", label="compute p99, worst robot")
    hollow(a, "rt_period_error_p99_ms", "s")
    a.axhline(GOALS["period_error_p99_ms"], color="0.5", lw=0.8, ls="--", label="goal (period error)")
    title = "realtime loop at 100 Hz" + (f" (failed at {', '.join(map(str, failed))} robots)" if failed else "")
    a.set(xscale="log", yscale="log", xlabel="robots", ylabel="ms", title=title)
    a.legend()
    a = ax[1][1]
    a.plot(n, ys("startup_s"), "o-", label="start-up to first tick [s]")
    a.plot(n, ys("firmware_rss_mib"), "s-", label="firmware peak RSS [MiB]")
    a.set(xscale="log", xlabel="robots", title="start-up and memory")
    a.legend()
    for a in ax.flat:  # the fleet sizes themselves on the log axis, not 2 x 10^0
        a.set_xticks(n, [str(x) for x in n])
        a.minorticks_off()
    m = result["machine"]
    fig.suptitle(f"HIL fleet scaling, scale-N scenario, {m['cpus']} CPUs, Python {m['python']}")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _speed_panel(a: Any, n: list[int], lockstep: list[float], realtime: list[float]) -> None:
    """Sim seconds per wall second, each lockstep speed labelled, the lockstep goals marked."""
    a.plot(n, lockstep, "o-", label="lockstep")
    a.plot(n, realtime, "s-", label="realtime (world)")
    for x, y in zip(n, lockstep):
        if y == y:  # not NaN
            a.annotate(f"{y:.2f}x", (x, y), textcoords="offset points", xytext=(6, 4), fontsize=8)
    goals = [(4, GOALS["lockstep_speed_4"]), (32, GOALS["lockstep_speed_32"])]
    a.plot(*zip(*goals), "v", color="0.4", ls="none", label="goal (lockstep at 4 and 32)")
    a.axhline(1.0, color="0.5", lw=0.8, ls="--")
    a.set(xscale="log", yscale="log", xlabel="robots", ylabel="sim s per wall s", title="speed")
    a.set_yticks([0.1, 0.2, 0.5, 1, 2, 5, 10], ["0.1", "0.2", "0.5", "1", "2", "5", "10"])
    a.legend()
