"""The realtime verdict on each drive's RPDO watchdog: an expiry is the master's silence, unless
the machine itself made it.

On a robot the firmware has its own computer; on this bench it shares vCPUs with robot_sim and
with a host that sometimes takes one of them for a few hundred milliseconds. A firmware whose
timer sleeps on the taken vCPU is frozen though it did nothing wrong, while robot_sim, on the
other vCPU, runs on and sees the RPDOs stop. Two things are not the firmware's to fill:

- time the hypervisor took from this machine in the gap (/proc/stat's steal counter), or held one
  of its CPUs for (robot_sim.cpu_probe: the host often books none of that as steal);
- time robot_sim's own loop did not run in it (LoopHealth's stall records): the frames that came
  meanwhile are still counted by their arrival, so a gap left in them then is the machine
  stopping both.

The drive faults when the gap less the larger of those passes its watchdog time (0x2000).

The kernel books a vCPU's stolen time only once that vCPU runs again (at its next tick), so at
the moment the watchdog expires, the steal that explains it is usually not yet on the counter (a
main job that faulted every robot at once read 0 s of steal in robot_sim for a gap the bench's
own monitor saw 1.2 s stolen in). An expiry the counter does not explain yet is therefore held:
the drive stops its wheel at once (as a drive's watchdog would) but stays in operation enabled,
and the verdict waits until the RPDOs have come back for SETTLE_S (the taken vCPU has run, its
steal is booked) or VERDICT_MAX_S has passed with none. Explained then, the drive takes its
commands again and the gap is forgiven; not explained, it faults with EMCY 0x8250 as it would
have, at most VERDICT_MAX_S later. Every forgiven gap is counted and listed in robot_sim.json.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any, Protocol

from robot_sim import cia402
from robot_sim.cpu_probe import HeldCpus
from robot_sim.loop_health import LoopHealth, StealClock

SETTLE_S = 0.1  # RPDOs back this long: the frozen vCPU has run (and booked its steal) for ten ticks
VERDICT_MAX_S = 1.0  # no RPDO for this long past the expiry: judged on what the counters say then
FORGIVEN_KEYS_MAX = 64  # gaps remembered as forgiven (once each), then forgotten


class Watched(Protocol):
    """What the judge needs of a drive (robot_sim.drive.EmulatedDrive)."""

    node_id: int
    last_rpdo_s: float
    hold: bool
    state: str  # a robot_sim.cia402 state

    def watchdog_gap(self, now_s: float | None = None) -> float | None: ...

    @property
    def watchdog_s(self) -> float: ...

    def fault(self, code: int) -> None: ...


@dataclass
class _Held:
    gap_start: float  # the last RPDO before the silence (monotonic)
    expired_at: float  # when the watchdog ran out (monotonic)
    resumed_at: float | None = None  # the first RPDO seen after it


class WatchdogJudge:
    """One per realtime robot_sim; ``judge`` once a world tick, after the buses were read."""

    def __init__(self, health: LoopHealth, emcy_code: int, steal: StealClock | None = None) -> None:
        self.health = health
        self.steal = StealClock() if steal is None else steal
        self.held: HeldCpus | None = None  # realtime at a real-time policy: the CPUs' held intervals
        self.emcy_code = emcy_code
        self._held: dict[tuple[int, int], _Held] = {}
        self._forgiven: set[tuple[int, int, float]] = set()
        self._t_s = self._now = self._to_wall = 0.0  # the tick being judged (judge's arguments)

    def judge(self, t_s: float, now: float, mono_to_wall: float, drives: Iterable[tuple[int, Watched]]) -> dict[int, str]:
        """Each drive's watchdog at monotonic ``now`` (sim time ``t_s``; ``mono_to_wall`` puts
        monotonic times on the stall records' wall clock): {robot: why} for those that faulted now."""
        self._t_s, self._now, self._to_wall = t_s, now, mono_to_wall
        self.steal.sample(now)
        faults: dict[int, str] = {}
        for rid, d in drives:
            why = self._judge_one(rid, d)
            if why is not None:
                faults.setdefault(rid, why)
        return faults

    def _judge_one(self, rid: int, d: Watched) -> str | None:
        now = self._now
        held = self._held.get((rid, d.node_id))
        if held is None:
            gap = d.watchdog_gap(now)
            if gap is not None and not self._explained(rid, d, now - gap, now, None):
                self._held[(rid, d.node_id)] = _Held(now - gap, now)
                d.hold = True
            return None
        if held.resumed_at is None and d.last_rpdo_s > held.gap_start:
            held.resumed_at = d.last_rpdo_s
        waited = now - held.expired_at
        if (now - held.resumed_at < SETTLE_S) if held.resumed_at is not None else (waited < VERDICT_MAX_S):
            return None
        del self._held[(rid, d.node_id)]
        d.hold = False
        if d.state == cia402.FAULT:
            return None  # faulted meanwhile for another reason (a planned fault, its firmware gone)
        end = now if held.resumed_at is None else held.resumed_at
        self.steal.sample(now, force=True)
        if self._explained(rid, d, held.gap_start, end, waited):
            return None
        d.fault(self.emcy_code)
        self.health.watchdog.append(self._record(rid, d, held.gap_start, end, waited))
        return f"RPDO watchdog on node {d.node_id} at t = {self._t_s:.2f} s (no RPDO for {end - held.gap_start:.3f} s)"

    def _explained(self, rid: int, d: Watched, start: float, end: float, held_s: float | None) -> bool:
        """True (and the gap counted as forgiven, once) if the host's steal, a CPU it held, or
        robot_sim's own stall covers all of the gap [start, end] but the watchdog time."""
        rec = self._record(rid, d, start, end, held_s)
        took = max(rec["host_stolen_s"], rec["host_held_s"], rec["robot_sim_stalled_s"])
        if (end - start) - took > d.watchdog_s:
            return False
        key = (rid, d.node_id, start)
        if key not in self._forgiven:
            if len(self._forgiven) >= FORGIVEN_KEYS_MAX:
                self._forgiven.clear()
            self._forgiven.add(key)
            self.health.forgiven_total += 1
            self.health.forgiven.append(rec)
        return True

    def _record(self, rid: int, d: Watched, start: float, end: float, held_s: float | None) -> dict[str, Any]:
        w = self._to_wall
        rec = {
            "robot": rid, "node": d.node_id, "t_s": round(self._t_s, 6), "wall_s": end + w,
            "gap_s": round(end - start, 4),
            "robot_sim_stalled_s": round(self.health.stalled_during(start + w, end + w), 4),
            # up to now, not to the gap's end: the steal of a gap is booked after it (module doc)
            "host_stolen_s": round(self.steal.stolen(start, self._now), 4),
            # the most the host held any one CPU in it (the firmware's, most likely)
            "host_held_s": round(self.held.held(start, self._now), 4) if self.held is not None else 0.0,
        }  # fmt: skip
        if held_s is not None:
            rec["held_s"] = round(held_s, 4)  # how long the wheel stood waiting for the verdict
        return rec
