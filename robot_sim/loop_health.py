"""How late robot_sim's own world loop ran, in constant memory: the emulator's side of every stall
story. A firmware's RPDO that reaches a drive late is the firmware's fault only if robot_sim was
running; this is what says whether it was. Written beside the truth as ``robot_sim.json``
(rewritten every second and at the end, replaced whole, by robot_sim.disk's thread), for the
bench's report. Each stall keeps the phase times of the world tick before it (PHASES): a stall
after short phases was the loop not being run (the scheduler, the host), a long phase names itself.
"""

from __future__ import annotations

import json
import math
import os
import time
from collections import deque
from collections.abc import Callable
from pathlib import Path
from typing import Any

from hdrh.histogram import HdrHistogram

from robot_sim.cpu_probe import overlap_s
from robot_sim.disk import DiskThread, replace_file

STALL_S = 0.005  # a world tick this late is a stall (the firmware's threshold too)
_TICK_S = 1.0 / os.sysconf("SC_CLK_TCK")
STEAL_KEPT = 100  # samples of the host's steal counter kept (at STEAL_EVERY_S: the last ten seconds)
STEAL_EVERY_S = 0.1


def steal_s() -> float | None:
    """Time the hypervisor ran something else on this machine's vCPUs, all CPUs summed [s]
    (/proc/stat; 0 on bare metal)."""
    try:
        with open("/proc/stat") as f:
            fields = f.readline().split()
        return int(fields[8]) * _TICK_S
    except (OSError, IndexError, ValueError):
        return None


class StealClock:
    """The host's steal counter over the last seconds, to ask how much of an interval the
    hypervisor took (robot_sim.watchdog_judge: an RPDO gap the host explains is not the
    firmware's). Times are the caller's clock (robot_sim: monotonic); ``read`` is the counter."""

    def __init__(self, read: Callable[[], float | None] = steal_s) -> None:
        self._pts: deque[tuple[float, float]] = deque(maxlen=STEAL_KEPT)
        self._next = 0.0
        self._read = read

    def sample(self, t_s: float, force: bool = False) -> None:
        """Read the counter, at most every STEAL_EVERY_S unless ``force`` (a verdict waits on it)."""
        if (t_s < self._next and not force) or (self._pts and self._pts[-1][0] == t_s):
            return
        self._next = t_s + STEAL_EVERY_S
        s = self._read()
        if s is not None:
            self._pts.append((t_s, s))

    def stolen(self, start_s: float, end_s: float) -> float:
        """Steal [s] from the last sample at or before start to the last at or before end (0 if
        the samples do not reach back that far)."""
        before = [v for w, v in self._pts if w <= start_s]
        upto = [v for w, v in self._pts if w <= end_s]
        if not before or not upto:
            return 0.0
        return max(0.0, upto[-1] - before[-1])


FIRST, LAST = 10, 40  # stalls kept (a record each, however many late ticks): the first ones, and a ring of the latest
WRITE_EVERY_S = 1.0
_QUANTILES = [50.0, 99.0, 99.9]
# The realtime world loop's phases in order (robot_sim.server._run_realtime stamps their ends).
PHASES = ("serve_buses", "journal", "progress", "sensors", "watchdogs", "motors", "world_step")
# The lockstep world loop's (_run_lockstep): "answer" the SYNCs already in (sensors, then TPDOs),
# "serve_buses" until every live drive has this tick's RPDOs, the SYNCs that come meanwhile
# answered as they come. Its wall time is the wait for the slowest firmware; its CPU is serving.
LOCKSTEP_PHASES = ("journal", "progress", "answer", "serve_buses", "motors", "world_step")


CPU_EVERY = 7  # phases timed on the thread's CPU clock on every 7th world tick (as the firmware's)


def _finite_or_none(x: object) -> object:
    return None if isinstance(x, float) and not math.isfinite(x) else x


class PhaseTimes:
    """The world loop's marks: ``stamps``, a tick's start and each phase's end (``names``: PHASES,
    or LOCKSTEP_PHASES) on the monotonic clock (what a realtime stall's record keeps of the tick
    before it), and over the run each
    phase's wall time (mean, max) and its CPU on the loop thread's own clock (``thread_time``, a
    system call: read on every CPU_EVERY-th tick only, the mean over those). Wall time counts
    whatever ran in the loop's place; the CPU clock is robot_sim's own cost, the figure beside the
    firmware's ``loop.phases``. Fixed size: a sum and a max a phase."""

    def __init__(self, cpu_clock: Callable[[], float] = time.thread_time, names: tuple[str, ...] = PHASES) -> None:
        self.names = names
        n = len(names)
        self.stamps = [0.0] * (n + 1)
        self._cpu_marks = [0.0] * (n + 1)
        self._cpu_clock = cpu_clock
        self._sampled = False
        self.ticks = 0
        self.cpu_ticks = 0
        self._wall = [0.0] * n
        self._worst = [0.0] * n
        self._cpu = [0.0] * n

    def begin(self, k: int, now: float) -> None:
        self.stamps[0] = now
        self._sampled = k % CPU_EVERY == 0
        if self._sampled:
            self._cpu_marks[0] = self._cpu_clock()

    def mark(self, i: int, now: float) -> None:
        """Phase ``names[i - 1]`` ended at ``now``."""
        self.stamps[i] = now
        if self._sampled:
            self._cpu_marks[i] = self._cpu_clock()

    def end(self) -> None:
        """The tick's last phase is marked: count it."""
        self.ticks += 1
        st, wall, worst = self.stamps, self._wall, self._worst
        for i in range(len(self.names)):
            d = st[i + 1] - st[i]
            wall[i] += d
            if d > worst[i]:
                worst[i] = d
        if self._sampled:
            self.cpu_ticks += 1
            c = self._cpu_marks
            for i in range(len(self.names)):
                self._cpu[i] += c[i + 1] - c[i]

    def summary(self) -> dict[str, dict[str, float]]:
        n, nc = max(1, self.ticks), max(1, self.cpu_ticks)
        return {
            name: {
                "mean_ms": round(1e3 * self._wall[i] / n, 4),
                "max_ms": round(1e3 * self._worst[i], 3),
                "cpu_mean_ms": round(1e3 * self._cpu[i] / nc, 4),
            }
            for i, name in enumerate(self.names)
        }


class LoopHealth:
    def __init__(self, path: Path | None, disk: DiskThread | None = None) -> None:
        self.path = path
        self._disk = disk
        self._late = HdrHistogram(1, 3_600_000_000, 2)  # microseconds, 1 us .. 1 h
        self.ticks = 0
        self.max_late_s = 0.0
        self.first_stalls: list[dict[str, Any]] = []
        self.last_stalls: deque[dict[str, Any]] = deque(maxlen=LAST)
        self.stalls_total = 0  # world ticks that began late (a stall's every tick)
        self._behind: dict[str, Any] | None = None  # the stall going on: the record its late ticks extend
        # The intervals (wall clock) in which the loop did not run at all (a stall's record spans
        # its catch-up too, the late ticks that ran): what the RPDO watchdog's verdict asks about.
        self._unrun: deque[tuple[float, float]] = deque(maxlen=LAST)
        self.watchdog: list[dict[str, Any]] = []  # each RPDO-watchdog expiry, with what robot_sim was doing
        self.forgiven: deque[dict[str, Any]] = deque(maxlen=LAST)  # gaps the host's stolen time explains
        self.forgiven_total = 0
        self.frames_read = 0  # realtime: frames read off the buses by the world loop
        self.cpus_held: Any = None  # robot_sim.cpu_probe.HeldCpus, when its probes run
        self.phases = PhaseTimes()  # fed by the world loop at each tick's end (lockstep: LOCKSTEP_PHASES)
        self._last_write = time.monotonic()

    def tick(
        self, k: int, late_s: float, wall_s: float, stamps: list[float] | None = None,
        unrun_s: float | None = None, to_wall: float | None = None,
    ) -> None:  # fmt: skip
        """World tick k began late_s after its deadline (wall_s: the deadline on the wall clock);
        ``stamps``: the tick before's start and the end of each of its PHASES (monotonic; plus
        ``to_wall`` on the wall clock); ``unrun_s``: how long before this tick's start the loop
        had not run at all (from the later of the deadline and the tick before's end; late_s if
        not given). After a stall the late ticks run back to back: late, but running."""
        self.ticks += 1
        late = max(0.0, late_s)
        self._late.record_value(min(int(late * 1e6), 3_600_000_000))
        self.max_late_s = max(self.max_late_s, late)
        if late <= STALL_S:
            self._behind = None  # caught up: the stall, if there was one, is over
        else:
            self.stalls_total += 1
            unrun = late if unrun_s is None else min(late, max(0.0, unrun_s))
            if unrun > STALL_S:
                began = wall_s + late
                self._unrun.append((began - unrun, began))
            if stamps and stamps[0]:
                unrun += self._long_phases(stamps, to_wall)
            if self._behind is None:
                rec: dict[str, Any] = {"wall_s": wall_s, "tick": k, "late_ms": round(1e3 * late, 3), "ticks": 0}
                if stamps and stamps[0]:
                    rec["prev_tick_ms"] = {n: round(1e3 * (stamps[i + 1] - stamps[i]), 3) for i, n in enumerate(PHASES)}
                rec["unrun_ms"] = 0.0
                self._keep_stall(rec)
                self._behind = rec
            self._extend(self._behind, late, wall_s, unrun)
        self._write_if_due()

    @staticmethod
    def _extend(rec: dict[str, Any], late: float, wall_s: float, unrun: float) -> None:
        """One more late tick of the stall ``rec``: the world is still behind its clock. A stall
        is one record from its first late tick to the first tick on time, whatever its length:
        a loop that runs behind for seconds (16 firmwares above it on two cores) made a record
        a tick, and the rings then kept only its last 0.6 s, not the moment a drive fell silent."""
        rec["ticks"] += 1
        rec["late_ms"] = max(rec["late_ms"], round(1e3 * late, 3))
        rec["span_ms"] = round(1e3 * (wall_s + late - rec["wall_s"]), 3)  # from its first deadline to this tick's start
        rec["unrun_ms"] = round(rec["unrun_ms"] + 1e3 * unrun, 3)

    def _long_phases(self, stamps: list[float], to_wall: float | None) -> float:
        """The tick before's phases longer than a stall, kept as time not run; their sum. A machine
        frozen in the middle of a tick (SIGSTOP, a host that took both vCPUs) leaves no gap
        before the next tick's start, only one phase that took the whole freeze: the phases are
        a few hundred microseconds of work each, so one that took a stall's length is the loop
        stopped inside it, not working."""
        if to_wall is None:
            return 0.0
        total = 0.0
        for a, b in zip(stamps, stamps[1:]):
            if b - a > STALL_S:
                self._unrun.append((a + to_wall, b + to_wall))
                total += b - a
        return total

    def _keep_stall(self, rec: dict[str, Any]) -> None:
        (self.first_stalls.append if len(self.first_stalls) < FIRST else self.last_stalls.append)(rec)

    def _write_if_due(self) -> None:
        now = time.monotonic()
        if self.path is not None and now - self._last_write >= WRITE_EVERY_S:
            self._last_write = now
            self.write()

    def reader_late(self, due_wall_s: float, late_s: float) -> None:
        """The bus reader thread, which sends every drive's heartbeat before the world's clock
        starts, woke ``late_s`` after ``due_wall_s``: a stall like a world tick's, in the same
        records (the attribution of a drive's silence at start-up looks here). Called from that
        thread, which is stopped before the world loop starts."""
        self.stalls_total += 1
        ms = round(1e3 * late_s, 3)
        self._keep_stall({"wall_s": due_wall_s, "tick": None, "late_ms": ms, "unrun_ms": ms, "in": "bus reader"})
        self._unrun.append((due_wall_s, due_wall_s + late_s))
        self._write_if_due()

    def stalled_during(self, start_wall_s: float, end_wall_s: float) -> float:
        """How much of [start, end] robot_sim's loop did not run at all (its latest LAST stalls)."""
        return overlap_s(self._unrun, start_wall_s, end_wall_s)

    def summary(self) -> dict[str, Any]:
        q = self._late.get_percentile_to_value_dict(_QUANTILES) if self.ticks else {}
        return {
            "ticks": self.ticks,
            "late_p50_s": q[50.0] / 1e6 if q else None,
            "late_p99_s": q[99.0] / 1e6 if q else None,
            "late_p999_s": q[99.9] / 1e6 if q else None,
            "late_max_s": self.max_late_s if self.ticks else None,
            "stalls_total": self.stalls_total,
            "stalls": [*self.first_stalls, *self.last_stalls],
            "frames_read": self.frames_read,
            "watchdog": self.watchdog,
            "watchdog_forgiven_total": self.forgiven_total,
            "watchdog_forgiven": list(self.forgiven),
            "cpus_held": None if self.cpus_held is None else self.cpus_held.summary(),
            "phases": self.phases.summary() if self.phases.ticks else None,
        }

    def write(self, now: bool = False) -> None:
        """The file replaced: by the disk thread, or here when ``now`` (the loop is over)."""
        if self.path is None:
            return
        text = json.dumps(self.summary(), indent=1, default=_finite_or_none)
        if self._disk is not None and not now:
            self._disk.replace(self.path, text)
        else:
            replace_file(self.path, text)
