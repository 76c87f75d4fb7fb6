"""The bench's reaper: a small process `fleet run` starts first, that outlives it only if it is
killed (SIGKILL gives the bench no chance to clean up after itself).

The bench tells it each child it starts (``pid PID START`` on stdin, START being the process's
start time in /proc, so a pid reused later is never mistaken for ours) and ``done`` once it has
stopped and removed everything itself. If its stdin reaches EOF without ``done``, the bench is
gone, and the reaper:

1. ends every child still running (SIGCONT + SIGTERM, SIGKILL after GRACE_S), by pid;
2. removes the bench's network namespaces and bridges (its tag, hil.net.hosts.leftovers);
3. writes report.json from what the run left on disk (hil.record.run_files): ground truth or robot_sim's
   journal, the firmwares' last statistics checkpoints, marked ``partial``.

    python -m hil.run.reaper --out DIR --tag cf1234 --scenario square
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import time
from pathlib import Path
from typing import Any

GRACE_S = 3.0


def start_time(pid: int) -> str | None:
    """The process's start time in clock ticks since boot (/proc/PID/stat field 22)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    return stat.rsplit(")", 1)[1].split()[19]  # after "pid (comm)", fields from 3 on


def _ours(pid: int, start: str) -> bool:
    return start_time(pid) == start


def end_children(children: list[tuple[int, str]]) -> list[int]:
    """SIGTERM (after SIGCONT: a frozen one must run to hear it), then SIGKILL; the pids ended."""
    live = [(p, s) for p, s in children if _ours(p, s)]
    for pid, _ in live:
        for sig in (signal.SIGCONT, signal.SIGTERM):
            try:
                os.kill(pid, sig)
            except ProcessLookupError:
                pass
    deadline = time.monotonic() + GRACE_S
    while time.monotonic() < deadline and any(_ours(p, s) for p, s in live):
        time.sleep(0.05)
    for pid, s in live:
        if _ours(pid, s):
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
    return [p for p, _ in live]


def partial_report(out: Path, scenario_arg: str, why: str, duration_s: float | None = None) -> dict[str, Any]:
    from hil import scenario
    from hil.engine import report
    from hil.record import run_files

    sc = scenario.with_duration(scenario.load(scenario_arg), duration_s)
    ids = [r.id for r in sc.robots]
    try:
        rec, faults, _, partial = run_files.truth(out, ids, sc.dt_s, why)
    except run_files.NoTruth as e:
        rep: dict[str, Any] = {"scenario": sc.name, "engine": "hil", "failure": why, "partial": {"until_s": None, "why": str(e)}}
    else:
        loop, zen, gcs, net = run_files.firmware_stats(out, ids, rec)
        rep = report.write(sc, rec, "hil", out)
        rep |= {"loop": loop, "zenoh": zen, "sim_faults": faults, "failure": why}
        rep |= {"gcs": gcs} if gcs else {}
        rep |= {"network": net} if net else {}
        rep["partial"] = partial or {"until_s": rec.t[-1] if rec.t else None, "why": why}
        rep["can_listener"] = "ended with the bench: the CAN logs end at its last flush"
        rep["recording"] = _finish_recording(out, sc, scenario_arg, why)
    # Replaced whole: whoever watches for the report (a user, a test) never reads half of it.
    tmp = out / "report.json.tmp"
    tmp.write_text(json.dumps(rep, indent=2) + "\n")
    os.replace(tmp, out / "report.json")
    return rep


def _finish_recording(out: Path, sc: Any, scenario_arg: str, why: str) -> dict[str, Any] | None:
    """The bench's recording stopped at its last flush, without an index. Write it again, whole
    and indexed, from the run's files (hil.record.follower), to where they end; replaced at once,
    so the cut file stays readable until then."""
    from hil.record import mcap_read, run_mcap
    from hil.record.follower import HilRecorder
    from hil.record.parts import replace_parts

    path = out / "run.mcap"
    if not path.exists():
        return None
    lockstep = json.loads((out / "sim-spec.json").read_text()).get("clock") == "lockstep"
    _, first_ns, _ = mcap_read.salvage_span(path)
    if not lockstep and first_ns is None:
        return None  # a realtime run killed before its first flush: no epoch to stamp with
    tmp = out / "recording.tmp"  # its parts too (hil.record.parts), then each moved over the cut one's
    tmp.mkdir(exist_ok=True)
    mc = run_mcap.open_run(sc, scenario_arg, tmp, engine="hil", clock="lockstep" if lockstep else "realtime")
    follower = HilRecorder(mc, out, [r.id for r in sc.robots], lockstep, sc.dt_s)
    follower.open_sources(None if lockstep or first_ns is None else first_ns / 1e9)
    summary = follower.stop({}, ended=why)
    summary["parts"] = [p.name for p in replace_parts(tmp / "run.mcap", path)]
    tmp.rmdir()
    summary["path"] = path.name
    summary["rewritten_by_reaper"] = True
    return summary


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m hil.run.reaper", description=__doc__.split("\n\n")[0])
    p.add_argument("--out", required=True)
    p.add_argument("--tag", required=True, help="the bench's tag, cf<pid>: what its namespaces and links are named by")
    p.add_argument("--scenario", required=True)
    p.add_argument("--duration", type=float, help="the run's duration_s, where the command line changed it")
    p.add_argument("--bench-pid", type=int, required=True, help="for the report: who was killed")
    a = p.parse_args(argv)
    # Only the end of its stdin (the bench gone: no other process holds the pipe) sets it off;
    # a signal meant for the bench or its process group must not make it end a running fleet.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    children: list[tuple[int, str]] = []
    for line in sys.stdin:
        word, *rest = line.split()
        if word == "done":
            return 0
        if word == "pid":
            children.append((int(rest[0]), rest[1]))
    ended = end_children(children)
    from hil.net.hosts import delete, leftovers

    left = leftovers(a.tag)
    delete([(kind, name) for kind in ("netns", "link") for name in left[kind]])
    why = f"fleet run (pid {a.bench_pid}) was killed; its reaper ended {len(ended)} processes and wrote this partial report"
    print(json.dumps({"reaped": ended, "removed": left}), file=sys.stderr, flush=True)
    partial_report(Path(a.out), a.scenario, why, a.duration)  # last: a report marked partial says the reaper is done
    return 0


if __name__ == "__main__":
    sys.exit(main())
