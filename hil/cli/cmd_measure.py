"""The measurements, each a command: ``fleet bench`` (loop timing; ``--robots``: scaling),
``fleet soak``, ``fleet flood``, ``fleet bench-security`` and ``fleet network-table``, with their
parsers. Each prints a table and writes its figures (JSON, and a plot where one helps)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from rich.table import Table

from firmware.runtime.config import GCS_PORT
from hil import scenario
from hil.cli.common import EXIT_INTERRUPTED, UsageError, endpoint_arg, err, id_list_arg, out, scenario_name
from hil.run.options import GcsOptions


def register(sub: argparse._SubParsersAction) -> None:
    s = sub.add_parser(
        "network-table",
        help="every built-in and scale-16, ideal vs impaired network, both engines: the table of docs/networks.md",
    )
    s.add_argument("--out", default="runs/network-table", help="output directory")
    s.add_argument("--hil", action="store_true", help="also on the HIL fleet in lockstep (long: about 20 min here)")
    s.add_argument("--scenario", action="append", help="only these (repeatable); default every built-in and scale-16")
    s.add_argument("--loss", type=float, default=0.2, help="the impaired network's loss probability")
    s.add_argument("--delay-ms", type=float, default=50.0, help="... its latency [ms]")
    s.add_argument("--jitter-ms", type=float, default=10.0, help="... its jitter [ms]")
    s.add_argument("--seed", type=int, default=1, help="... the seed of its losses")
    s.set_defaults(func=cmd_network_table)
    s = sub.add_parser("bench", help="measure the HIL fleet: realtime loop health, lockstep speed, CAN load; --robots: scaling")
    s.add_argument("--scenario", default="square", help="built-in name or .toml file")
    s.add_argument("--out", default="runs/bench", help="output directory")
    s.add_argument(
        "--robots", help="fleet sizes, e.g. 2,4,8,16,32: the generated scale-N scenario at each (docs: benchmarks.md, Scale)"
    )
    s.add_argument("--realtime-s", type=float, default=20.0, help="with --robots: sim seconds of each realtime run (0: none)")
    s.add_argument("--lockstep-s", type=float, default=10.0, help="with --robots: sim seconds of each lockstep run (0: none)")
    s.set_defaults(func=cmd_bench)
    s = sub.add_parser(
        "soak", help="the HIL fleet for a long time (RSS and loop figures per minute, a plot), or N runs back to back"
    )
    s.add_argument("scenario", nargs="?", default="square", help="built-in name or .toml file (default square)")
    s.add_argument("--robots", type=int, metavar="N", help="with the scenario `scale`: the generated fleet's size")
    s.add_argument("--duration", type=float, metavar="S", help="seconds of each run (default: the scenario's duration_s)")
    s.add_argument("--runs", type=int, metavar="N", help="N runs back to back instead of one long one, each judged")
    s.add_argument("--sample-every", type=float, default=60.0, metavar="S", help="seconds between samples (default 60)")
    s.add_argument("--out", help="output directory (default runs/soak-<name>)")
    s.add_argument("--transport", choices=("auto", "socketcan", "loopback"), default="auto", help="the CAN buses (as fleet run)")
    s.add_argument("--gcs", default=f"127.0.0.1:{GCS_PORT}", help="ground station HOST:PORT, or none")
    s.add_argument("--insecure", action="store_true", help="plain zenoh (no mutual TLS)")
    s.add_argument("--no-record", action="store_true", help="no run.mcap")
    s.set_defaults(func=cmd_soak)
    s = sub.add_parser("flood", help="a realtime run clean and flooded (zenoh, GCS, sensor link, CAN): deadlines, memory")
    s.add_argument("--scenario", default="square", help="built-in name or .toml file")
    s.add_argument("--out", default="runs/flood", help="output directory")
    s.add_argument("--kind", action="append", help="zenoh, gcs, sensor or can (repeatable; default all four at once)")
    s.add_argument("--count", type=int, default=100_000, help="messages per flood (default %(default)s)")
    s.add_argument("--start-s", type=float, default=5.0, help="sim time the floods start at (default %(default)s)")
    s.add_argument("--insecure", action="store_true", help="plain zenoh: the zenoh flood then reaches the robots")
    s.set_defaults(func=cmd_flood)
    s = sub.add_parser("bench-security", help="neighbour latency p50/p99 and CPU: plain zenoh against mutual TLS + ACL")
    s.add_argument("--messages", type=int, default=3000, help="neighbour states sent per configuration")
    s.add_argument("--rate", type=float, default=100.0, help="states per second (default %(default)s, the loop's rate)")
    s.add_argument("--out", default="runs/bench-security.json", help="the result file (JSON)")
    s.set_defaults(func=cmd_bench_security)


def cmd_network_table(a: argparse.Namespace) -> int:
    from hil.perf import network_table

    names = a.scenario or None
    for n in names or []:
        scenario.load(n)  # bad names exit 2 now
    with err.status("running") as status:
        res = network_table.run(Path(a.out), a.loss, a.delay_ms, a.jitter_ms, a.seed, a.hil, names, progress=status.update)
    out.print(network_table.markdown(res), markup=False, highlight=False, soft_wrap=True)
    err.print(f"-> {a.out}/network.json")
    failed = [f"{n} {k}" for n, runs in res["runs"].items() for k, r in runs.items() if r.get("failure")]
    if failed:
        err.print(f"[bold red]failed:[/] {', '.join(failed)}")
    return 1 if failed else 0


def cmd_bench_scale(a: argparse.Namespace) -> int:
    """`fleet bench --robots 2,4,...`: the scaling figures (hil.perf.scale_bench)."""
    from hil.perf import scale_bench

    robots = id_list_arg(a.robots)
    if any(not 2 <= n <= 64 for n in robots):
        raise UsageError("--robots: fleet sizes between 2 and 64, e.g. 2,4,8,16,32")
    if a.realtime_s < 0 or a.lockstep_s < 0 or a.realtime_s + a.lockstep_s == 0:
        raise UsageError("--realtime-s and --lockstep-s: seconds of sim time >= 0, not both 0")
    dest = Path(a.out)
    dest.mkdir(parents=True, exist_ok=True)
    with err.status("benchmarking") as status:
        res = scale_bench.run(dest, robots, a.realtime_s, a.lockstep_s, progress=lambda m: status.update(m))
    # Eight short columns: it reads at 80 columns; bench.md has every figure.
    t = Table(title=f"HIL fleet scaling (scale-N), {res['machine']['cpus']} CPUs")
    for col in ("robots", "RT overruns %", "RT p99 \\[ms]", "CPU/tick \\[ms]", "RT CPU % (budget)", "lockstep", "start \\[s]",
                "RSS \\[MiB]"):  # fmt: skip
        t.add_column(col, justify="right")
    f = scale_bench.figure
    for r in res["summary"]:
        t.add_row(
            str(r["robots"]),
            "failed" if r["rt_failure"] else f(r["rt_overrun_pct"], 3),
            f(r["rt_period_error_p99_ms"]),
            f(r["rt_cpu_per_robot_tick_ms"] or r["ls_cpu_per_robot_tick_ms"]),
            scale_bench.rt_share(r),
            "failed" if r["ls_failure"] else f(r["ls_speed"], 2, "x"),
            f(r["startup_s"], 1),
            f(r["firmware_rss_mib"], 0),
        )
    out.print(t)
    for r in res["summary"]:
        for clock in ("rt", "ls"):
            if r[f"{clock}_failure"]:
                err.print(f"scale-{r['robots']} {'realtime' if clock == 'rt' else 'lockstep'}: {r[f'{clock}_failure']}")
    err.print(f"-> {dest}/bench.json, bench.png, bench.md")
    return 0


def _per_robot(values: dict[str, float] | None) -> str:
    """One line per robot ("robot 1: 5.52"), not a JSON string."""
    return "\n".join(f"robot {k}: {v:.2f}" for k, v in (values or {}).items()) or "-"


def cmd_bench(a: argparse.Namespace) -> int:
    from hil.perf import timing

    if a.robots:
        return cmd_bench_scale(a)
    dest = Path(a.out)
    with err.status("benchmarking") as status:
        res = timing.run(dest, a.scenario, progress=lambda m: status.update(m))
    t = Table("figure", "realtime", "lockstep", title=f"HIL fleet timing: {a.scenario}, {res['machine']['cpus']} CPUs")
    rt, ls = res["realtime"], res["lockstep"]

    def g(e: dict, *keys: str) -> str:
        v: object = e
        for k in keys:
            v = v.get(k) if isinstance(v, dict) else None
        return "-" if v is None else (f"{v:.4g}" if isinstance(v, float) else str(v))

    t.add_row("loop overruns", f"{g(rt, 'loop', 'overruns')} ({g(rt, 'loop', 'overrun_pct')} %)", "n/a (no deadlines)")
    t.add_row("period error p99, worst robot \\[ms]", g(rt, "loop", "period_error_p99_ms_worst_robot"), "n/a")
    t.add_row("period error max \\[ms]", g(rt, "loop", "period_error_max_ms"), "n/a")
    t.add_row(
        "compute p99, worst robot \\[ms]",
        g(rt, "loop", "compute_p99_ms_worst_robot"),
        g(ls, "loop", "compute_p99_ms_worst_robot"),
    )
    t.add_row("speed (sim s per wall s)", g(rt, "realtime_factor"), g(ls, "realtime_factor"))
    t.add_row(
        "CAN bus load per robot bus \\[%]",
        _per_robot(rt.get("can_bus_load_pct")),
        _per_robot(ls.get("can_bus_load_pct")),
    )
    t.add_row("formation error RMS \\[m]", g(rt, "formation_error_rms_m"), g(ls, "formation_error_rms_m"))
    t.add_row("recording, bench CPU per tick \\[us]", g(rt, "recording_cpu_per_tick_us"), g(ls, "recording_cpu_per_tick_us"))
    pf = rt.get("platform") or {}
    t.add_row(
        f"platform probe (FIFO {pf.get('probe_sched_fifo_priority', '-')}, does nothing): overruns",
        f"{g(pf, 'probe_overruns')} ({g(pf, 'probe_overrun_pct')} %), max late {g(pf, 'probe_late_max_ms')} ms, "
        f"steal {g(pf, 'steal_ms')} ms",
        "n/a",
    )
    t.add_row(
        "firmware stalls > 10 ms / seen by the probe too",
        f"{g(pf, 'firmware_stalls_over_10ms')} / {g(pf, 'of_which_probe_stalled_too')}",
        "n/a",
    )
    t.add_row(
        "failure / drive faults",
        f"{rt['failure'] or '-'} / {rt.get('sim_faults') or '-'}",
        f"{ls['failure'] or '-'} / {ls.get('sim_faults') or '-'}",
    )
    out.print(t)
    err.print(f"-> {dest}/bench.json")
    return 0 if not (rt["failure"] or ls["failure"]) else 1


def cmd_soak(a: argparse.Namespace) -> int:
    """`fleet soak`: a long realtime run sampled every minute, or --runs N back to back (hil.perf.soak)."""
    from hil.canbus.buses import BusError

    name = scenario_name(a)
    sc = scenario.load(name)
    if a.runs is not None and a.runs < 1:
        raise UsageError("--runs: at least 1")
    if a.sample_every <= 0:
        raise UsageError("--sample-every: seconds > 0")
    sc = scenario.with_duration(sc, a.duration)
    endpoint_arg(a.gcs)
    dest = Path(a.out or f"runs/soak-{sc.name}")
    opts = {"gcs": GcsOptions(a.gcs), "insecure": a.insecure, "record": not a.no_record, "transport": a.transport}
    try:
        if a.runs is not None:
            return _soak_runs(sc, name, dest, a.runs, opts)
        return _soak_long(sc, name, dest, a.sample_every, opts)
    except BusError as e:
        raise UsageError(str(e)) from None


def _soak_runs(sc: scenario.Scenario, name: str, dest: Path, n: int, opts: dict[str, Any]) -> int:
    from hil.perf import soak

    t = Table(title=f"fleet soak: {sc.name} x {n}, realtime ({sc.duration_s:g} s each)")
    for col in ("run", "exit", "overruns max %", "p99 max \\[ms]", "CPU/robot-tick \\[ms]", "steal %", "within targets"):
        t.add_column(col, justify="right")

    def row(k: int, r: dict[str, Any]) -> None:
        cpu = "-" if r["cpu_per_robot_tick_ms"] is None else f"{r['cpu_per_robot_tick_ms']:.2f}"
        steal = "-" if r["host_steal_pct"] is None else f"{r['host_steal_pct']:.1f}"
        cells = [str(k), str(r["exit_code"]), f"{r['overrun_pct_max']:.3f}", f"{r['period_error_p99_ms_max']:.2f}",
                 cpu, steal, "yes" if r["within_targets"] else "NO"]  # fmt: skip
        t.add_row(*cells)
        err.print(f"run {k}/{n}: exit {r['exit_code']}, overruns max {r['overrun_pct_max']:.3f} %, "
                  f"p99 max {r['period_error_p99_ms_max']:.2f} ms" + (f", {r['failure']}" if r["failure"] else ""),
                  highlight=False)  # fmt: skip

    doc = soak.runs(sc, name, dest, n, progress=row, **opts)
    out.print(t)
    done = len(doc["runs"])
    stopped = f" (interrupted after {done} of {n})" if doc["interrupted"] else ""
    err.print(f"{doc['passed']} of {done} runs passed{stopped}, {doc['within_targets']} within the loop targets "
              f"(overruns <= {soak.OVERRUN_PCT_MAX} %, p99 <= {1e3 * soak.PERIOD_P99_MAX_S:g} ms) -> {dest}/runs.json",
              highlight=False)  # fmt: skip
    if doc["interrupted"]:
        return EXIT_INTERRUPTED
    return 0 if doc["passed"] == doc["of"] else 1


def _soak_long(sc: scenario.Scenario, name: str, dest: Path, every_s: float, opts: dict[str, Any]) -> int:
    from hil.perf import soak

    def sampled(smp: dict[str, Any]) -> None:
        rss = max((p["rss_mib"] or 0.0) for p in smp["processes"].values())
        over = sum((lp.get("overruns") or 0) for lp in smp["loops"].values())
        err.print(f"soak {sc.name}: {smp['uptime_s'] / 60:.1f} / {sc.duration_s / 60:.1f} min, largest RSS {rss:.1f} MiB, "
                  f"overruns so far {over}", highlight=False)  # fmt: skip

    doc = soak.soak(sc, name, dest, every_s, progress=sampled, **opts)
    v = doc["verdicts"]
    t = Table(title=f"fleet soak: {sc.name}, {sc.duration_s / 60:.0f} min realtime, {len(doc['samples'])} samples")
    t.add_column("process")
    t.add_column("RssAnon at reference \\[MiB]", justify="right")
    t.add_column("at end \\[MiB]", justify="right")
    t.add_column("flat", justify="right")
    for proc, r in (v.get("rss") or {}).items():
        t.add_row(proc, f"{r['reference_mib']:.1f}", f"{r['end_mib']:.1f}", "yes" if r["flat"] else "NO")
    out.print(t)
    for rid, c in (v.get("checkpoint") or {}).items():
        out.print(
            f"robot {rid}: checkpoint p99 {c['reference_p99_ms']:.2f} ms at minute {v['reference_uptime_s'] / 60:.0f}, "
            f"{c['last_p99_ms']:.2f} ms in the last window, {c['ratio']:.2f}x"
            + ("" if c.get("host_ratio") is None else f" ({c['ratio_less_host']:.2f}x less the host's {c['host_ratio']:.2f}x)")
            + f" ({'flat' if c['flat'] else 'NOT flat'})"
        )
    if doc["failure"]:
        err.print(f"[bold red]run failed:[/] {doc['failure']}")
    err.print(f"-> {dest}/soak.json, soak.csv, soak.png")
    flat = v.get("rss_flat", False) and v.get("checkpoint_flat", True)
    return doc["exit_code"] or (0 if flat else 1)


def cmd_flood(a: argparse.Namespace) -> int:
    """The same realtime run clean and flooded (hil.perf.flood_bench): the loop's deadlines and memory."""
    from hil.perf import flood_bench

    sc = scenario.load(a.scenario)
    kinds = tuple(a.kind or flood_bench.KINDS)
    if bad := [k for k in kinds if k not in flood_bench.KINDS]:
        raise UsageError(f"--kind {bad[0]!r}: one of {', '.join(flood_bench.KINDS)}")
    if a.count < 1 or not 0 <= a.start_s < sc.duration_s:
        raise UsageError(f"--count >= 1 and --start-s within the scenario's {sc.duration_s:g} s")
    dest = Path(a.out)
    results = {}
    for label, ks in (("clean", ()), ("flooded", kinds)):
        err.print(f"{label}: {sc.name}, realtime{', floods ' + ', '.join(ks) + f' x {a.count}' if ks else ''} ...")
        results[label] = flood_bench.run(sc, a.scenario, dest / label, ks, a.count, a.start_s, a.insecure)
    (dest / "flood.json").write_text(json.dumps(results, indent=1) + "\n")
    for f in results["flooded"]["floods"]:
        out.print(f"flood {f['kind']}: {f.get('sent', 0)} sent in {f.get('seconds', '-')} s {f.get('error', '')}")
    t = Table("robot", "run", "overruns", "period err p99 \\[ms]", "compute p99 \\[ms]", "RSS growth \\[KiB]", "refused", "fault")
    for rid in results["clean"]["robots"]:
        for label in ("clean", "flooded"):
            r = results[label]["robots"].get(rid, {})
            ms = lambda v: "-" if v is None else f"{v:.3f}"  # noqa: E731
            t.add_row(rid, label, str(r.get("overruns")), ms(r.get("period_error_p99_ms")), ms(r.get("compute_p99_ms")),
                      str(r.get("rss_growth_kib", "-")), str(r.get("zenoh_refused")), str(r.get("fault") or "-"))  # fmt: skip
    out.print(t)
    for label in ("clean", "flooded"):
        r = results[label]
        out.print(
            f"{label}: formation error RMS {r['formation_error_rms_m']}, collisions {r['collisions']}, failure {r['failure']}"
        )
    err.print(f"-> {dest}/flood.json")
    return 0


def cmd_bench_security(a: argparse.Namespace) -> int:
    """Neighbour latency and CPU, plain tcp against mutual TLS + ACL (hil.perf.security_bench)."""
    from hil.perf import security_bench

    if a.messages < 10 or not 0 < a.rate <= 1000:
        raise UsageError("--messages >= 10 and --rate in (0, 1000] Hz")
    rows = []
    for secure in (False, True):
        err.print(f"{'mutual TLS + ACL' if secure else 'plain tcp'}: {a.messages} states at {a.rate:g} Hz, echoed ...")
        rows.append(security_bench.measure(secure, a.messages, a.rate))
    t = Table(
        "zenoh", "round trips", "one way p50 \\[us]", "one way p99 \\[us]", "CPU \\[% of a core] (sender, echo), 10 ms polls"
    )
    for r in rows:
        cpu = ", ".join(f"{c:.1f}" for c in r["cpu_pct"] if c is not None)
        p50, p99 = r["one_way_p50_us"], r["one_way_p99_us"]
        t.add_row(r["zenoh"], str(r["messages"]), "-" if p50 is None else f"{p50:.0f}", "-" if p99 is None else f"{p99:.0f}", cpu)
    out.print(t)
    if a.out:
        Path(a.out).parent.mkdir(parents=True, exist_ok=True)
        Path(a.out).write_text(json.dumps(rows, indent=1) + "\n")
    return 0
