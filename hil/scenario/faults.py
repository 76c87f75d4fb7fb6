"""A scenario's ``[[faults]]``: the planned faults, each checked against the robots and the run's
length (docs/faults.md)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from hil.scenario.checks import array, fail, integer, num, table

FAULT_KINDS = ("kill", "freeze", "drive_fault", "sensor_dropout", "can_loss")


REALTIME_ONLY_FAULTS = ("freeze", "can_loss")  # the HIL fleet in realtime plays them; docs/faults.md


DRIVE_FAULT_EMCY = 0x2310  # CiA 301/402: continuous over-current, device output side


TIMED_FAULTS = ("freeze", "sensor_dropout", "can_loss")  # these need duration_s


@dataclass(frozen=True)
class FaultSpec:
    """A planned fault: at at_s, robot's firmware is killed (SIGKILL) or frozen (SIGSTOP, for
    duration_s, then SIGCONT), or one of its drives faults (EMCY), or its pose fix and range scan
    stop for duration_s, or its CAN bus loses ``ratio`` of its frames for duration_s."""

    robot: int
    at_s: float
    kind: str
    duration_s: float = 0.0
    drive: str = "left"  # drive_fault: which wheel
    ratio: float = 0.0  # can_loss: fraction of the bus's frames lost

    def tick(self, dt: float) -> int:
        return round(self.at_s / dt)

    def active(self, t: float) -> bool:
        return self.at_s - 1e-9 <= t < self.at_s + self.duration_s - 1e-9


def faults(d: Any, ids: set[int], duration: float) -> tuple[FaultSpec, ...]:
    out = []
    for k, raw in enumerate(array(d, "faults")):
        p = f"faults[{k}]"
        e = table(raw, p, {"robot", "at_s", "kind", "duration_s", "drive", "ratio"}, {"robot", "at_s", "kind"})
        rid = integer(e["robot"], f"{p}.robot")
        if rid not in ids:
            raise fail(f"{p}.robot", f"no robot with id {rid}")
        kind = e["kind"]
        if kind not in FAULT_KINDS:
            raise fail(f"{p}.kind", f"one of {', '.join(FAULT_KINDS)}, got {kind!r}")
        at = num(e["at_s"], f"{p}.at_s", 0.0, duration, strict_low=True)
        dur = num(e["duration_s"], f"{p}.duration_s", 0.0, 1e6, strict_low=True) if "duration_s" in e else 0.0
        if kind in TIMED_FAULTS and dur <= 0:
            raise fail(f"{p}.duration_s", f"a {kind} needs a duration")
        drive = e.get("drive", "left")
        if drive not in ("left", "right"):
            raise fail(f"{p}.drive", f"'left' or 'right', got {drive!r}")
        ratio = num(e["ratio"], f"{p}.ratio", 0.0, 1.0) if "ratio" in e else 0.0
        if kind == "can_loss" and ratio <= 0:
            raise fail(f"{p}.ratio", "a can_loss needs the fraction of frames lost, in (0, 1]")
        out.append(FaultSpec(rid, at, kind, dur, drive, ratio))
    killed = [f.robot for f in out if f.kind == "kill"]
    if len(killed) != len(set(killed)):
        raise fail("faults", "a robot can be killed once")
    return tuple(out)
