"""Whose a fault or a stall was, from what each process measured about itself: the firmware's own
late ticks (firmware.runtime.stats), robot_sim's own late world ticks and RPDO-watchdog records
(robot_sim.loop_health), and the host's stolen time (hil.run.host_load).

An RPDO-watchdog expiry (EMCY 0x8250) is judged by when the RPDOs *arrived* (robot_sim.drive), so
a robot_sim that did not read its bus cannot cause one; the record still says how much of the gap
robot_sim was itself stalled, and the verdict names whichever process (or the host) was not
running when the RPDOs should have come. A drive gone silent (no heartbeat) is the emulator's when
robot_sim's world loop — which sends every drive's heartbeat — was stalled, or behind its clock, for most of the silence.
Either is the host's first when its hypervisor took a quarter or more of the machine's CPU time
around it (HOST_STOLE): then robot_sim and the firmwares stalled because the host did (a VM's
vCPUs stopped for most of a second, which no 100 ms watchdog outlives).
"""

from __future__ import annotations

import re
from typing import Any

from hil.run.host_load import HostMonitor

EMCY_RPDO_TIMEOUT = "0x8250"
NEAR_S = 0.15  # a stall this close to a gap's end is part of it (the watchdog's 100 ms, and slack)
HOST_STOLE = 0.25  # of the machine's CPU time, around the fault: normal steal here is 0.2-7 %
_SILENT = re.compile(r"no heartbeat for ([0-9.]+) s")


def _stalls_in(stalls: list[dict[str, Any]], start: float, end: float) -> list[dict[str, Any]]:
    return [s for s in stalls if start - NEAR_S <= float(s["wall_s"]) <= end + NEAR_S]


def fault_cause(
    why: str,
    wall_s: float | None,
    watchdog: list[dict[str, Any]],
    firmware_stalls: list[dict[str, Any]],
    host: HostMonitor | None,
    sim_stalls: list[dict[str, Any]] | None = None,
) -> dict[str, Any]:
    """``why``: the firmware's fault; ``wall_s``: when it latched; ``watchdog``: robot_sim's
    watchdog records for this robot; ``sim_stalls``: robot_sim's own late world ticks (each with
    ``wall_s`` of its deadline and ``late_ms``). Returns {cause, and the figures it rests on}."""
    if why.startswith("CAN bus "):  # the link itself down or gone (firmware.io.can_guard)
        return {"cause": "bus (the CAN link went down)", "why": why}
    silent = _SILENT.search(why)
    if silent and wall_s is not None:
        span = float(silent.group(1))
        stalled = _overlap(sim_stalls or [], wall_s - span, wall_s)
        stolen = None if host is None else host.stolen_share(host.at(wall_s - 0.5 * span))
        if stolen is not None and stolen >= HOST_STOLE:
            return {"cause": "host (its hypervisor took the vCPUs)", "why": why, "silent_s": span,
                    "robot_sim_stalled_s": round(stalled, 3), "host_stolen_share": round(stolen, 3)}  # fmt: skip
        if stalled >= 0.5 * span:
            return {"cause": "emulator (robot_sim's loop, the drives' heartbeat, stalled or ran behind)", "why": why,
                    "silent_s": span, "robot_sim_stalled_s": round(stalled, 3)}  # fmt: skip
        return {"cause": "drive (silent)", "why": why, "silent_s": span, "robot_sim_stalled_s": round(stalled, 3)}
    if EMCY_RPDO_TIMEOUT not in why or wall_s is None:
        return {"cause": "drive" if "EMCY" in why else "firmware", "why": why}
    rec = min(watchdog, key=lambda r: abs(float(r["wall_s"]) - wall_s), default=None)
    if rec is None:
        return {"cause": "unknown (no watchdog record from robot_sim)", "why": why}
    end = float(rec["wall_s"])
    start = end - float(rec["gap_s"])
    own = _stalls_in(firmware_stalls, start, end)
    late_ms = max((float(s["late_ms"]) for s in own), default=0.0)
    sample = None if host is None else host.at(start + 0.5 * (end - start))
    steal_ms = None if sample is None else round(1e3 * sample.steal_s, 1)
    stolen = None if host is None else host.stolen_share(sample)
    out = {
        "gap_s": rec["gap_s"],
        "robot_sim_stalled_s": rec.get("robot_sim_stalled_s", 0.0),
        "firmware_late_ms": round(late_ms, 2),
        "host_steal_ms": steal_ms,
    }
    if stolen is not None and stolen >= HOST_STOLE:
        cause = "host (its hypervisor took the vCPUs)"
    elif float(rec.get("robot_sim_stalled_s", 0.0)) >= 0.5 * float(rec["gap_s"]):
        cause = "emulator (robot_sim was itself stalled)"
    elif steal_ms is not None and steal_ms >= 50.0:
        cause = "host (its hypervisor took the vCPUs)"
    elif late_ms >= 20.0:
        cause = "firmware (its loop ran late: the machine's load)"
    else:
        cause = "firmware (it sent no RPDO)"
    return {"cause": cause, **out}


def _overlap(stalls: list[dict[str, Any]], start: float, end: float) -> float:
    """How much of [start, end] the given stall records cover: each from its first deadline for
    its span (robot_sim: first late tick to last), or for its lateness (one late tick)."""
    out = 0.0
    for s in stalls:
        a = float(s["wall_s"])
        b = a + float(s.get("span_ms", s["late_ms"])) / 1e3
        out = max(out, min(b, end) - max(a, start))  # the stalls of one wait overlap: the longest counts
    return max(0.0, out)


def stall_causes(loops: dict[str, dict[str, Any]], host: HostMonitor) -> dict[str, dict[str, int]]:
    """Per robot: its kept stalls counted by whose they look like (HostMonitor.attribute); a stall
    that every robot saw within 50 ms is the machine's."""
    walls = {rid: [float(s["wall_s"]) for s in lp.get("stalls", [])] for rid, lp in loops.items()}
    out: dict[str, dict[str, int]] = {}
    for rid, lp in loops.items():
        counts: dict[str, int] = {}
        for s in lp.get("stalls", []):
            w = float(s["wall_s"])
            seen_by = sum(any(abs(x - w) <= 0.05 for x in ws) for ws in walls.values())
            cause = host.attribute(s, seen_by, len(loops))
            counts[cause] = counts.get(cause, 0) + 1
        out[rid] = counts
    return out
