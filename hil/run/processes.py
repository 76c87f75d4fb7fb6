"""The processes of a HIL run, one by one: the real-time priority each is started at, what one has
said (``Child``: its latest lines, the line of each kind that matters, its first fault), how the
bench talks to one (``say``), waits for them (``await_ready``) and ends them, by pid (``terminate``)."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Any

from hil.engine import fates

# Runs ask for SCHED_FIFO (granted to root), above everything else on the machine; without the
# right they run at normal priority. robot_sim is the hardware, and on a robot the drives are
# hardware of their own that no firmware can starve, so it runs above the firmwares in both clocks.
# Realtime: it once sat below them, when its world tick took a few ms at four robots and landed on
# their deadlines (period error p99 4.3-5.2 ms below, 5.4-10.8 ms above); its tick now takes about
# 1 ms, and above them the square's five runs back to back held p99 0.07-0.08 ms with no overrun.
# Below sixteen firmwares it starved until every drive it plays fell silent within two seconds;
# above, five runs of 16 robots (15-20 s) ended with 0, 0, 1, 2 and 6 robots faulted. Its own lateness is
# measured and reported beside the firmwares' (robot_sim.loop_health), its drives judge the RPDO
# watchdog by arrival stamps, and each robot has its slot in the period after the world's tick
# (hil.scenario.build.phase_of). Lockstep: the processes are stages of one pipeline, one tick after
# another, and robot_sim is the hub every stage waits on: it goes first, and its wake-ups set the
# speed (3.4-3.9x instead of 2.5-2.8x on a 30 s square here).
FIRMWARE_RT_PRIORITY = 20
SIM_RT_PRIORITY = {"realtime": 25, "lockstep": 25}  # above FIRMWARE_RT_PRIORITY in both
MONITOR_RT_PRIORITY = {"realtime": 5, "lockstep": 30}  # the candump listeners (hil/canbus/monitor.py)
# The recorder (hil/record/recorder.py): SCHED_FIFO 1, below every process of the fleet, so it never
# takes a core from one; but above the machine's normal processes, or on two cores saturated by the
# fleet it got only leftovers and a killed run's recording ended seconds before the kill.
RECORDER_RT_PRIORITY = 1
# The bench's planned acts in realtime (a freeze's SIGSTOP, a link partition's `ip link`): a thread
# that sleeps to its instant and acts for a millisecond, above the fleet, because the act is what the
# scenario times. At normal priority on two cores saturated by a --hosts fleet, CI saw a link come
# back 0.25 s late (the thread's wake-up and the forked `ip` both queued behind SCHED_FIFO work).
PLAN_RT_PRIORITY = 40
# A child's start-up (imports, TLS handshakes) must end within this, or the run stops and names it.
# READY_TIMEOUT_ENV overrides it: `fleet run --vm` sets it for its guest, whose CPUs are emulated in
# software (an import there takes 40-80 s; on a loaded CI host the fleet's start-up went past 120 s).
READY_TIMEOUT_S = 120.0
READY_TIMEOUT_ENV = "CF_READY_TIMEOUT_S"


READER_DRAIN_S = 10.0  # an exited child's pipes are at their end: its readers finish as soon as they run
LINES_KEPT = 200  # a child's latest stdout lines; the ones that matter are also kept by key (Child.marks)
MARK_KEYS = ("ready", "tick", "kill", "done", "summary", "final", "counts", "stats")


@dataclass
class Child:
    """A process the bench started, and what it has said. Bounded whatever the run's length:
    the latest LINES_KEPT lines, the last line carrying each of MARK_KEYS, the first fault line
    (a firmware's), and robot_sim's clock (wall time to sim time)."""

    name: str
    proc: subprocess.Popen[str]
    lines: deque[dict[str, Any]] = field(default_factory=lambda: deque(maxlen=LINES_KEPT))
    marks: dict[str, dict[str, Any]] = field(default_factory=dict)
    fault: dict[str, Any] | None = None  # the first line that reported a fault, as received
    stderr_tail: list[str] = field(default_factory=list)
    ready: threading.Event = field(default_factory=threading.Event)
    expected_exit: bool = False
    robot: int | None = None  # a firmware's robot id
    clock: fates.SimClock | None = None  # robot_sim's: its progress lines map wall time to sim time
    on_fault: Any = None  # called with (child, line) on the first fault line, from the reader thread
    on_hold: Any = None  # called with (child, line) on each line saying a drive's hold began or ended
    readers: list[threading.Thread] = field(default_factory=list)

    def start_readers(self) -> None:
        self.readers = [threading.Thread(target=f, daemon=True) for f in (self._read_out, self._read_err)]
        for t in self.readers:
            t.start()

    def drain(self, timeout_s: float = READER_DRAIN_S) -> None:
        """After the process has exited: until its readers have taken the last of its output. Its
        exit comes before they read its final lines (a summary, the last counts), and on a loaded
        machine well before: marks read without this could miss them."""
        deadline = time.monotonic() + timeout_s
        for t in self.readers:
            t.join(max(0.0, deadline - time.monotonic()))

    def _read_out(self) -> None:
        assert self.proc.stdout is not None
        for raw in self.proc.stdout:
            try:
                msg = json.loads(raw)
            except json.JSONDecodeError:
                continue
            if not isinstance(msg, dict):
                continue
            if msg.get("ready"):
                self.ready.set()
            msg["_rx_wall_s"] = time.time()  # when the bench read it (maps robot_sim's sim time to the wall)
            self.lines.append(msg)
            for key in MARK_KEYS:
                if key in msg:
                    self.marks[key] = msg
            if self.clock is not None:
                self.clock.note(msg)
            if "hold" in msg and self.on_hold is not None:
                self.on_hold(self, msg)
            if msg.get("fault") and self.fault is None:
                self.fault = msg
                if self.on_fault is not None:
                    self.on_fault(self, msg)

    def _read_err(self) -> None:
        assert self.proc.stderr is not None
        for raw in self.proc.stderr:
            self.stderr_tail.append(raw.rstrip())
            del self.stderr_tail[:-20]


def ready_timeout_s() -> float:
    """The start-up limit: READY_TIMEOUT_ENV's seconds if set (a positive number), else READY_TIMEOUT_S."""
    raw = os.environ.get(READY_TIMEOUT_ENV)
    if raw is None:
        return READY_TIMEOUT_S
    try:
        value = float(raw)
    except ValueError:
        value = math.nan  # not a number: refused below, with the same words
    if not (math.isfinite(value) and value > 0):
        raise ValueError(f"{READY_TIMEOUT_ENV}={raw!r}: give the start-up limit in seconds, a positive number")
    return value


def await_ready(children: list[Child]) -> None:
    """Until each of these has said it is ready; RuntimeError naming the first that exits or is too slow."""
    limit_s = ready_timeout_s()
    deadline = time.monotonic() + limit_s
    for c in children:
        while not c.ready.wait(0.1):
            if c.proc.poll() is not None:
                raise RuntimeError(f"{c.name} exited during start-up ({c.proc.returncode}): {' | '.join(c.stderr_tail[-3:])}")
            if time.monotonic() > deadline:
                why = " | ".join(c.stderr_tail[-3:]) or "no message"
                raise RuntimeError(f"{c.name} not ready within {limit_s:g} s ({READY_TIMEOUT_ENV} sets the limit): {why}")


def say(c: Child | None, line: str) -> None:
    """A line to a child's stdin, if it is still there to read it."""
    if c is not None and c.proc.poll() is None and c.proc.stdin is not None:
        try:
            c.proc.stdin.write(line + "\n")
            c.proc.stdin.flush()
        except OSError:
            pass  # it has just gone: supervision (or the report) says so


def terminate(children: list[Child], grace_s: float = 5.0) -> None:
    """End these processes by pid: SIGTERM, then SIGKILL for any still there after grace_s."""
    for c in children:
        if c.proc.poll() is None:
            c.proc.send_signal(signal.SIGCONT)  # a frozen one must run to hear SIGTERM
            c.proc.send_signal(signal.SIGTERM)
    deadline = time.monotonic() + grace_s
    for c in children:
        try:
            c.proc.wait(timeout=max(0.0, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            c.proc.kill()
            c.proc.wait()
        c.drain()
