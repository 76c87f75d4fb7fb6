"""What a run's recording carries besides the samples themselves: its provenance (the commit and
version that made it), the events the scenario plans, the digraph's edges that can carry a state
at an instant, a robot's colour, and a MAVLink message as JSON-able fields."""

from __future__ import annotations

import math
import subprocess
from importlib import metadata as pkg_metadata
from pathlib import Path
from typing import Any

from hil.scenario.schema import Scenario


def commit() -> str:
    """The source's git commit, "unknown" outside a checkout."""
    try:
        r = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, timeout=5, cwd=Path(__file__).parent)
        return r.stdout.strip() if r.returncode == 0 else "unknown"
    except (OSError, subprocess.TimeoutExpired):
        return "unknown"


def run_metadata(sc: Scenario, engine: str, **extra: str) -> dict[str, str]:
    try:
        version = pkg_metadata.version("consensus-fleet")
    except pkg_metadata.PackageNotFoundError:
        version = "unknown"
    return {"scenario": sc.name, "seed": str(sc.network.seed), "engine": engine, "version": version, "commit": commit(),
            "dt_s": repr(sc.dt_s), "duration_s": repr(sc.duration_s), "robots": ",".join(str(r.id) for r in sc.robots),
            **extra}  # fmt: skip


def live_edges(
    sc: Scenario, poses: dict[int, tuple[float, float, float]], t: float, gone: dict[int, float]
) -> list[tuple[int, int]]:
    """(receiver, sender) of the digraph's edges that can carry a state at t: both robots there,
    no partition between them, and (with a radio range) within reach."""
    out = []
    radio = sc.network.radio
    for receiver, sender, _w in sc.edges:
        if any(r in gone and t >= gone[r] for r in (receiver, sender)):
            continue
        if sc.network.partitioned(sender, receiver, t):
            continue
        if radio is not None:
            (xs, ys, _), (xr, yr, _) = poses[sender], poses[receiver]
            if math.hypot(xs - xr, ys - yr) >= radio.range_m:
                continue
        out.append((receiver, sender))
    return out


def plan_events(sc: Scenario) -> list[tuple[float, str, str, str]]:
    """(t, text, source, level) of what the scenario plans: faults, partitions (start and end)."""
    out: list[tuple[float, str, str, str]] = []
    for f in sc.faults:
        what = f.kind.replace("_", " ") + (f" ({f.drive} drive)" if f.kind == "drive_fault" else "")
        out.append((f.at_s, f"planned fault: {what} of robot {f.robot}", f"robot{f.robot}", "warning"))
        if f.duration_s > 0:
            out.append((f.at_s + f.duration_s, f"planned fault over: {what} of robot {f.robot}", f"robot{f.robot}", "info"))
    for k, p in enumerate(sc.network.partitions):
        groups = " | ".join(",".join(str(r) for r in sorted(g)) for g in p.groups)
        out.append((p.start_s, f"partition {k} begins ({p.mode}): {groups}", "network", "warning"))
        out.append((p.end_s, f"partition {k} heals", "network", "info"))
    return sorted(out, key=lambda e: e[0])


PALETTE = [(0.12, 0.47, 0.71), (1.0, 0.5, 0.05), (0.17, 0.63, 0.17), (0.84, 0.15, 0.16), (0.58, 0.4, 0.74),
            (0.55, 0.34, 0.29), (0.89, 0.47, 0.76), (0.5, 0.5, 0.5), (0.74, 0.74, 0.13), (0.09, 0.75, 0.81)]  # fmt: skip


def mavlink_fields(msg: Any) -> dict[str, Any]:
    """A pymavlink message as JSON-able fields (bytes as hex, NaN as null), its name as "msg"."""
    d = msg.to_dict()
    out: dict[str, Any] = {"msg": d.pop("mavpackettype", msg.get_type()), "sysid": msg.get_srcSystem()}
    for k, v in d.items():
        if isinstance(v, bytes | bytearray):
            v = v.hex()
        elif isinstance(v, float) and not math.isfinite(v):
            v = None
        elif isinstance(v, list):
            v = [None if isinstance(x, float) and not math.isfinite(x) else x for x in v]
        out[k] = v
    return out
