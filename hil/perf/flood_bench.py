"""`fleet flood`: a realtime fleet run with floods (hil.perf.flood) at its inputs, against the same
run without them: what each firmware's loop keeps of its deadlines, and how much memory grows.

Robot ``target`` (default the first follower) takes the UDP floods (its sensor link and its
ground-station link) and the CAN flood (its bus); the zenoh flood goes to every robot's listen
endpoint. Everything starts at ``start_s`` of sim time, all at once.
"""

from __future__ import annotations

import json
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hil.net.ports import free_ports
from hil.run import fleet_run
from hil.run.options import GcsOptions
from hil.scenario.build import LEFT_NODE, RIGHT_NODE
from hil.scenario.schema import Scenario

KINDS = ("zenoh", "gcs", "sensor", "can")


def robot_cob_ids() -> list[int]:
    """The COB-IDs a robot's own bus carries (NMT, SYNC, and each drive's EMCY, PDOs, SDO,
    heartbeat): a flood that left them out measures load, not forged frames."""
    ids = [0x000, 0x080]
    for node in (LEFT_NODE, RIGHT_NODE):
        ids += [base + node for base in (0x080, 0x180, 0x200, 0x280, 0x300, 0x380, 0x400, 0x580, 0x600, 0x700)]
    return ids


def rss_kib(pid: int) -> int | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    except OSError:
        pass
    return None


@dataclass
class Flooding:
    bench: fleet_run.Bench
    kinds: tuple[str, ...]
    count: int
    start_s: float
    target: int
    gcs_port: int
    procs: list[tuple[str, subprocess.Popen[str]]] = field(default_factory=list)
    rss_at_start: dict[int, int] = field(default_factory=dict)
    rss_max: dict[int, int] = field(default_factory=dict)
    started: bool = False

    def on_progress(self, bench: fleet_run.Bench) -> None:
        prog = bench.sim_progress()
        for c in bench.firmwares:
            if c.robot is not None and (kib := rss_kib(c.proc.pid)) is not None:
                self.rss_max[c.robot] = max(self.rss_max.get(c.robot, 0), kib)
                if not self.started:
                    self.rss_at_start[c.robot] = kib
        if not self.started and prog is not None and prog["t"] >= self.start_s:
            self.started = True
            self._start()

    def _argv(self, kind: str) -> list[str]:
        out = self.bench.out / "config"
        docs = {rid: json.loads((out / f"robot{rid}.json").read_text()) for rid in self.bench.ids}
        me = docs[self.target]
        base = [sys.executable, "-m", "hil.perf.flood", f"--count={self.count}"]
        if kind == "zenoh":
            leader = self.bench.sc.leader.id if self.bench.sc.leader is not None else self.bench.ids[0]
            eps = [ep for d in docs.values() for ep in d["zenoh"]["listen"]]
            return [*base, "zenoh", f"--fleet={me['zenoh']['fleet']}", f"--leader={leader}", *(f"--target={e}" for e in eps)]
        if kind == "sensor":
            return [*base, "udp", f"--target={me['sensors']['host']}:{me['sensors']['port']}"]
        if kind == "gcs":
            return [*base, "gcs", f"--listen=127.0.0.1:{self.gcs_port}"]
        d = me["drives"]
        return [*base, "can", f"--interface={d['can_interface']}", f"--channel={d['can_channel']}",
                *(f"--skip={c}" for c in robot_cob_ids())]  # fmt: skip

    def _start(self) -> None:
        for kind in self.kinds:
            p = subprocess.Popen(self._argv(kind), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
            self.procs.append((kind, p))

    def finish(self) -> list[dict[str, Any]]:
        """Each flooder's own line (kind, sent, seconds); ended by pid if still going."""
        out = []
        for kind, p in self.procs:
            try:
                stdout, stderr = p.communicate(timeout=60)
            except subprocess.TimeoutExpired:
                p.kill()
                stdout, stderr = p.communicate()
            line = stdout.strip().splitlines()[-1:] or [json.dumps({"kind": kind, "error": stderr.strip()[-300:]})]
            out.append(json.loads(line[0]) | {"kind": kind})  # the input flooded ("sensor" is a udp flood)
        return out


def run(sc: Scenario, name: str, out: Path, kinds: tuple[str, ...], count: int, start_s: float, insecure: bool,
        target: int | None = None) -> dict[str, Any]:  # fmt: skip
    """One flooded realtime run; its figures (and report.json in ``out``)."""
    (port,) = free_ports(1)
    follower = next((r.id for r in sc.robots if r.role == "follower"), sc.robots[0].id)
    bench = fleet_run.Bench(sc, name, out, "realtime", "auto", gcs=GcsOptions(f"127.0.0.1:{port}"), insecure=insecure)
    flood = Flooding(bench, kinds, count, start_s, follower if target is None else target, port)
    try:
        bench.start()
        bench.supervise(flood.on_progress)
    finally:
        bench.stop()
        floods = flood.finish()
    rep = bench.collect()
    rep["failure"] = bench.failure or "; ".join(bench.unplanned_deaths) or None  # a robot that died is a failure here
    return figures(rep, floods, flood)


def figures(rep: dict[str, Any], floods: list[dict[str, Any]], flood: Flooding | None) -> dict[str, Any]:
    robots = {}
    for rid, lp in rep.get("loop", {}).items():
        z = rep["zenoh"].get(rid, {})
        g = rep.get("gcs", {}).get(rid, {})
        r = int(rid)
        robots[rid] = {
            "ticks": lp["ticks"],
            "overruns": lp["overruns"],
            "period_error_p99_ms": None if lp["period_error_p99_s"] is None else 1e3 * lp["period_error_p99_s"],
            "compute_p99_ms": None if lp["compute_p99_s"] is None else 1e3 * lp["compute_p99_s"],
            "fault": lp["fault"],
            "zenoh_received": z.get("received"),
            "zenoh_refused": sum(z.get("refused", {}).values()),
            "zenoh_rejected": z.get("rejected"),
            "gcs_commands": g.get("commands"),
            "rss_growth_kib": None if flood is None or r not in flood.rss_at_start else flood.rss_max[r] - flood.rss_at_start[r],
        }
    return {
        "floods": floods,
        "robots": robots,
        "failure": rep.get("failure"),
        "collisions": rep.get("metrics", {}).get("collisions"),
        "formation_error_rms_m": rep.get("metrics", {}).get("formation_error_rms_m"),
        "security": rep.get("security"),
    }
