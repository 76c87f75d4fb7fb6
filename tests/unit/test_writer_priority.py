"""The writer threads of the two real-time processes (the firmware's statistics writer, robot_sim's
disk thread) run at the priority of the loop that starts them, none below it: they take the
interpreter lock, and a lock holder below the loop, preempted, holds the loop too
(firmware.runtime.realtime). Needs SCHED_FIFO (root, as in CI)."""

from __future__ import annotations

import os
import threading
from collections.abc import Callable
from pathlib import Path

import pytest

from firmware.runtime.stats_file import StatsWriter
from robot_sim.disk import DiskThread

LOOP_PRIORITY = 20


def _fifo_permitted() -> bool:
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))
    except PermissionError:
        return False
    os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    return True


pytestmark = pytest.mark.skipif(not _fifo_permitted(), reason="SCHED_FIFO needs root")


def _policy_of_thread_made_by_loop(make: Callable[[], threading.Thread]) -> tuple[int, int]:
    """(policy, priority) of the thread ``make`` starts (and has done one job on), called from a
    thread at SCHED_FIFO LOOP_PRIORITY, as the real loops are."""
    out: dict[str, tuple[int, int]] = {}

    def loop() -> None:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(LOOP_PRIORITY))
        t = make()
        tid = t.native_id
        assert tid is not None
        out["p"] = (os.sched_getscheduler(tid), os.sched_getparam(tid).sched_priority)

    t = threading.Thread(target=loop)
    t.start()
    t.join(10.0)
    return out["p"]


def test_the_firmware_stats_writer_keeps_the_loops_priority(tmp_path: Path) -> None:
    writers: list[StatsWriter] = []

    def make() -> threading.Thread:
        w = StatsWriter(tmp_path / "firmware1.json")
        writers.append(w)
        w.submit("{}")
        while w.written == 0:  # its own start-up (where it once lowered itself) is over
            threading.Event().wait(0.001)
        return w._thread

    assert _policy_of_thread_made_by_loop(make) == (os.SCHED_FIFO, LOOP_PRIORITY)
    writers[0].close()
    assert (tmp_path / "firmware1.json").read_text() == "{}"


def test_robot_sims_disk_thread_keeps_the_loops_priority(tmp_path: Path) -> None:
    disks: list[DiskThread] = []

    def make() -> threading.Thread:
        d = DiskThread()
        disks.append(d)
        d.replace(tmp_path / "robot_sim.json", "{}")
        assert d.drain(10.0)
        return d._thread

    assert _policy_of_thread_made_by_loop(make) == (os.SCHED_FIFO, LOOP_PRIORITY)
    disks[0].close()
    assert (tmp_path / "robot_sim.json").read_text() == "{}"
