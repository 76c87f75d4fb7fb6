"""`fleet soak`: the HIL fleet run for a long time, or many times, measured from outside.

- ``fleet soak SCENARIO --duration S``: one realtime run; every ``--sample-every`` seconds (default
  60) each process's resident memory (VmRSS) and CPU, and each firmware's loop figures over the
  last window (firmware.runtime.stats.Window: ticks, overruns, period error and compute quantiles,
  what a statistics checkpoint cost), and robot_sim's (robot_sim.loop_health). Written to
  ``soak.jsonl`` as they are taken (a line each: the record an interrupted soak keeps), then
  ``soak.json`` (the samples and the verdicts) and ``soak.csv``, plotted in ``soak.png``. The lines
  must be flat: the verdicts compare the end with the fifth minute. The bench holds no sample
  while the fleet runs (a sample is ~30 KiB as Python objects: a day's soak would be a leak of the
  measuring instrument's own); they are read back once the run has ended.
- ``fleet soak SCENARIO --runs N``: the run N times back to back, each judged against the loop
  targets (overruns, period-error p99), in ``runs.json`` and a table.
"""

from __future__ import annotations

import csv
import json
import os
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from hil.run import fleet_run, resources
from hil.run.processes import Child
from hil.scenario.schema import Scenario

RSS_FLAT_MIB = 5.0  # the end may differ from the reference sample by at most this
REFERENCE_S = 300.0  # the reference sample: at five minutes (start-up and first allocations over)
CHECKPOINT_FLAT = 2.0  # the last window's checkpoint p99 at most this many times the reference's
# ... or at most that many times it once the host's own drift is taken out: the ratio of the same
# windows' compute p50 (the tick's fixed work; the hour soaks here saw every process, the CAN
# listener's fixed work too, cost a fifth to a half more by the end, every robot's checkpoint
# rising with it).
OVERRUN_PCT_MAX = 0.1
PERIOD_P99_MAX_S = 0.001


def rss_mib(pid: int) -> float | None:
    return resources.status_mib(pid, "VmRSS")


def anon_mib(pid: int) -> float | None:
    """Anonymous resident memory (RssAnon): what a leak grows. VmRSS also counts file pages a
    process maps, such as robot_sim mapping its hour of journal to write truth.npz at the end
    (91 -> 176 MiB in the last sample of a soak, gone with the process)."""
    return resources.status_mib(pid, "RssAnon")


@dataclass
class Sampler:
    """Samples a running Bench from its supervision loop (on_progress, every 0.2 s)."""

    every_s: float
    out: Path
    started: float = 0.0
    next_at: float = 0.0
    on_sample: Callable[[dict[str, Any]], None] | None = None

    def __post_init__(self) -> None:
        self.taken = 0  # samples written to soak.jsonl (none kept here: module doc)
        self._cpu: dict[int, float] = {}
        self._last_t = 0.0

    def __call__(self, bench: fleet_run.Bench) -> None:
        now = time.monotonic()
        if not self.started:
            self.started = self._last_t = now
            self.next_at = now + self.every_s
            self._cpu = {c.proc.pid: resources.cpu_s(c.proc.pid) or 0.0 for c in _processes(bench)}
            self._cpu[os.getpid()] = resources.cpu_s(os.getpid()) or 0.0
            return
        if now < self.next_at:
            return
        self.next_at += self.every_s
        smp = self.sample(bench, now)
        with (self.out / "soak.jsonl").open("a") as f:
            f.write(json.dumps(smp) + "\n")
        self.taken += 1
        if self.on_sample is not None:
            self.on_sample(smp)

    def sample(self, bench: fleet_run.Bench, now: float) -> dict[str, Any]:
        span = max(now - self._last_t, 1e-9)
        self._last_t = now
        prog = bench.sim_progress() or {}
        s: dict[str, Any] = {"uptime_s": round(now - self.started, 1), "sim_t_s": prog.get("t"), "processes": {}}
        for name, pid in [*((c.name, c.proc.pid) for c in _processes(bench)), ("bench", os.getpid())]:
            cpu = resources.cpu_s(pid)
            prev = self._cpu.get(pid)
            s["processes"][name] = {
                "rss_mib": rss_mib(pid),
                "anon_mib": anon_mib(pid),
                "cpu_pct": None if cpu is None or prev is None else round(100.0 * (cpu - prev) / span, 2),
            }
            if cpu is not None:
                self._cpu[pid] = cpu
        s["loops"] = {}
        for rid in bench.ids:
            st = _read_json(self.out / f"firmware{rid}.json")
            loop = st.get("loop", {}) if st else {}
            s["loops"][str(rid)] = {
                "ticks": loop.get("ticks"),
                "overruns": loop.get("overruns"),
                "fault": loop.get("fault"),
                "window": loop.get("window"),  # the last whole window (WINDOW_S) of the loop's figures
                "checkpoint_p99_s": loop.get("checkpoint_p99_s"),
            }
        sim = _read_json(self.out / "robot_sim.json") or {}
        s["robot_sim"] = {k: sim.get(k) for k in ("ticks", "late_p99_s", "late_max_s", "stalls_total")}
        return s


def _processes(bench: fleet_run.Bench) -> list[Child]:
    return [c for c in (*bench.children, bench.listener, bench.recorder, *bench.infra) if c is not None]


def _read_json(path: Path) -> dict[str, Any] | None:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def soak(
    sc: Scenario,
    scenario_arg: str,
    out: Path,
    every_s: float,
    progress: Callable[[dict[str, Any]], None] | None = None,
    **run: Any,
) -> dict[str, Any]:
    """One long realtime run, sampled (module doc). ``run``: fleet_run.run's options."""
    out.mkdir(parents=True, exist_ok=True)
    head = {"scenario": sc.name, "duration_s": sc.duration_s, "sample_every_s": every_s}

    (out / "soak.jsonl").unlink(missing_ok=True)
    sampler = Sampler(every_s, out, on_sample=progress)
    res = fleet_run.run(sc, scenario_arg, out, "realtime", run.pop("transport", "auto"), on_progress=sampler, **run)
    samples = read_samples(out / "soak.jsonl")
    doc = head | {
        "failure": res.failure,
        "exit_code": res.exit_code,
        "samples": samples,
        "verdicts": verdicts(samples, sc.duration_s),
        "report": {k: res.report.get(k) for k in ("resources", "host", "robot_sim") if k in res.report},
    }
    (out / "soak.json").write_text(json.dumps(doc, indent=1))
    write_csv(samples, out / "soak.csv")
    if samples:
        plot(doc, out / "soak.png")
    return doc


def read_samples(path: Path) -> list[dict[str, Any]]:
    """soak.jsonl's samples, but for a last line a kill cut short."""
    try:
        lines = path.read_text().splitlines()
    except OSError:
        return []
    out = []
    for line in lines:
        try:
            out.append(json.loads(line))
        except ValueError:
            pass
    return out


def _host_drift(ratio: float, ref_win: dict[str, Any], last_win: dict[str, Any]) -> dict[str, Any]:
    """The checkpoint's growth judged raw and with the host's drift taken out (CHECKPOINT_FLAT):
    ``host_ratio`` is the last window's compute p50 over the reference window's."""
    a, b = ref_win.get("compute_p50_s"), last_win.get("compute_p50_s")
    if not a or not b:
        return {"ratio": round(ratio, 3), "host_ratio": None, "ratio_less_host": None, "flat": ratio <= CHECKPOINT_FLAT}
    host = b / a
    return {
        "ratio": round(ratio, 3),
        "host_ratio": round(host, 3),
        "ratio_less_host": round(ratio / host, 3),
        "flat": min(ratio, ratio / host) <= CHECKPOINT_FLAT,
    }


def verdicts(samples: list[dict[str, Any]], duration_s: float | None = None) -> dict[str, Any]:
    """Flat lines: each process's RSS at the end against its value at REFERENCE_S (or the first
    sample of a shorter soak); each firmware's checkpoint cost in its last window against its
    window at that same reference.
    The end for memory is the last sample taken while the world ran (sim time short of
    ``duration_s``): a sample at the world's last tick meets robot_sim turning its hour of journal
    into truth.npz (15 MiB of arrays, freed with it), the run's wrap-up, not its uptime."""
    if not samples:
        return {}
    ref = next((s for s in samples if s["uptime_s"] >= REFERENCE_S), samples[0])
    end = samples[-1]
    running = [s for s in samples if duration_s is not None and s.get("sim_t_s") is not None and s["sim_t_s"] < duration_s - 1e-6]
    mem_end = running[-1] if running and running[-1]["uptime_s"] > ref["uptime_s"] else end
    rss: dict[str, Any] = {}
    for name, p in mem_end["processes"].items():
        key = "anon_mib" if p.get("anon_mib") is not None else "rss_mib"  # older soak.json: VmRSS only
        a, b = (ref["processes"].get(name) or {}).get(key), p.get(key)
        if a is not None and b is not None:
            rss[name] = {
                "reference_mib": round(a, 2),
                "end_mib": round(b, 2),
                "growth_mib": round(b - a, 2),
                "flat": abs(b - a) <= RSS_FLAT_MIB,
            }
    ckpt: dict[str, Any] = {}
    for rid in end["loops"]:
        # (uptime, window) of each sample; the reference is the window at the memory's reference
        # sample, past the first minutes' start-up (the first window is listed, not judged by)
        wins = [(s["uptime_s"], s["loops"][rid]["window"]) for s in samples if (s["loops"].get(rid) or {}).get("window")]
        if len(wins) >= 2:
            ref_win = next((w for t, w in wins if t >= ref["uptime_s"]), wins[0][1])
            first, a, b = (w.get("checkpoint_p99_s") for w in (wins[0][1], ref_win, wins[-1][1]))
            if a and b:
                ckpt[rid] = {
                    "first_p99_ms": None if not first else round(1e3 * first, 3),
                    "reference_p99_ms": round(1e3 * a, 3),
                    "last_p99_ms": round(1e3 * b, 3),
                    **_host_drift(b / a, ref_win, wins[-1][1]),
                }
    loops: dict[str, Any] = {}
    for rid, lp in end["loops"].items():
        ticks, over = lp.get("ticks") or 0, lp.get("overruns") or 0
        loops[rid] = {
            "ticks": ticks,
            "overruns": over,
            "overrun_pct": round(100.0 * over / max(1, ticks + over), 4),
            "fault": lp.get("fault"),
        }
    return {
        "reference_uptime_s": ref["uptime_s"],
        "end_uptime_s": mem_end["uptime_s"],
        "rss": rss,
        "checkpoint": ckpt,
        "loops": loops,
        "rss_flat": all(v["flat"] for v in rss.values()),
        "checkpoint_flat": all(v["flat"] for v in ckpt.values()),
    }


def write_csv(samples: list[dict[str, Any]], path: Path) -> None:
    """One row per sample and process (RSS, CPU) and per sample and robot (the loop's window)."""
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(
            [
                "uptime_s",
                "who",
                "rss_mib",
                "anon_mib",
                "cpu_pct",
                "ticks",
                "overruns",
                "period_error_p99_ms",
                "compute_p99_ms",
                "checkpoint_p99_ms",
            ]
        )
        for s in samples:
            for name, p in s["processes"].items():
                w.writerow([s["uptime_s"], name, p["rss_mib"], p.get("anon_mib"), p["cpu_pct"], "", "", "", "", ""])
            for rid, lp in s["loops"].items():
                win = lp.get("window") or {}
                ms = [
                    None if win.get(k) is None else round(1e3 * win[k], 4)
                    for k in ("period_error_p99_s", "compute_p99_s", "checkpoint_p99_s")
                ]
                w.writerow([s["uptime_s"], f"robot {rid}", "", "", "", win.get("ticks"), win.get("overruns"), *ms])


def plot(doc: dict[str, Any], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    samples = doc["samples"]
    t = [s["uptime_s"] / 60.0 for s in samples]
    mem = "anon_mib" if any(p.get("anon_mib") is not None for p in samples[-1]["processes"].values()) else "rss_mib"
    fig, axes = plt.subplots(3, 1, figsize=(9, 9), sharex=True)
    ax = axes[0]
    for name in samples[-1]["processes"]:
        ax.plot(t, [(s["processes"].get(name) or {}).get(mem) for s in samples], marker=".", label=name)
    ax.set_ylabel("anonymous resident\nmemory (RssAnon) [MiB]" if mem == "anon_mib" else "resident memory (VmRSS) [MiB]")
    ax.set_title(f"fleet soak: {doc['scenario']}, {doc['duration_s'] / 60:.0f} min realtime")
    ax.legend(fontsize=7, ncol=3)
    for rid in samples[-1]["loops"]:
        win = [(s["loops"].get(rid) or {}).get("window") or {} for s in samples]
        axes[1].plot(t, [None if w.get("period_error_p99_s") is None else 1e3 * w["period_error_p99_s"] for w in win],
                     marker=".", label=f"robot {rid} period error p99")  # fmt: skip
        axes[2].plot(t, [None if w.get("checkpoint_p99_s") is None else 1e3 * w["checkpoint_p99_s"] for w in win],
                     marker=".", label=f"robot {rid}")  # fmt: skip
        axes[1].plot(t, [w.get("overruns") for w in win], ls=":", label=f"robot {rid} overruns / window")
    axes[1].set_ylabel("per window: p99 [ms], overruns")
    axes[1].legend(fontsize=7, ncol=2)
    axes[2].set_ylabel("statistics checkpoint p99 [ms]")
    axes[2].set_xlabel("uptime [min]")
    axes[2].legend(fontsize=7, ncol=4)
    for ax in axes:
        ax.grid(alpha=0.3)
        ax.set_ylim(bottom=0)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def judge(rep: dict[str, Any]) -> dict[str, Any]:
    """One run's loop figures against the targets (OVERRUN_PCT_MAX, PERIOD_P99_MAX_S)."""
    loop = rep.get("loop", {})
    pct = {rid: 100.0 * lp["overruns"] / max(1, lp["ticks"] + lp["overruns"]) for rid, lp in loop.items()}
    p99 = {rid: lp.get("period_error_p99_s") for rid, lp in loop.items()}
    ok = (
        rep.get("failure") is None
        and bool(loop)
        and all(v <= OVERRUN_PCT_MAX for v in pct.values())
        and all(v is not None and v <= PERIOD_P99_MAX_S for v in p99.values())
    )
    return {
        "failure": rep.get("failure"),
        "overrun_pct_max": round(max(pct.values(), default=0.0), 4),
        "period_error_p99_ms_max": round(1e3 * max((v for v in p99.values() if v is not None), default=0.0), 3),
        "faults": {rid: lp["fault"] for rid, lp in loop.items() if lp.get("fault")},
        "cpu_per_robot_tick_ms": (rep.get("resources") or {}).get("cpu_per_robot_tick_ms"),
        "host_steal_pct": (rep.get("host") or {}).get("steal_pct"),
        "within_targets": ok,
    }


def runs(
    sc: Scenario, scenario_arg: str, out: Path, n: int, progress: Callable[[int, dict[str, Any]], None] | None = None, **run: Any
) -> dict[str, Any]:
    """The run n times back to back (module doc); each in out/run<k>. Ctrl-C ends the run it
    stops and the series with it (``interrupted`` in the result): the runs so far are judged."""
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    interrupted = False
    for k in range(1, n + 1):
        res = fleet_run.run(sc, scenario_arg, out / f"run{k}", "realtime", run.get("transport", "auto"),
                            **{key: v for key, v in run.items() if key != "transport"})  # fmt: skip
        row = {"run": k, "exit_code": res.exit_code, **judge(res.report)}
        rows.append(row)
        if progress is not None:
            progress(k, row)
        (out / "runs.json").write_text(json.dumps({"scenario": sc.name, "runs": rows}, indent=1))
        if res.failure == fleet_run.INTERRUPTED:
            interrupted = True
            break
    passed = sum(r["exit_code"] == 0 for r in rows)
    within = sum(r["within_targets"] for r in rows)
    doc = {"scenario": sc.name, "runs": rows, "passed": passed, "within_targets": within, "of": n,
           "interrupted": interrupted}  # fmt: skip
    (out / "runs.json").write_text(json.dumps(doc, indent=1))
    return doc
