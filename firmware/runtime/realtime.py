"""SCHED_FIFO for a process, as robot firmware on a Linux controller runs: the one place the
project sets a real-time priority (the firmware on itself; the bench on robot_sim, its CAN
listeners and the jitter probe).

Every thread of a real-time process that runs Python has the loop's priority, none below it: they
share one interpreter lock, which has no priority inheritance, so a thread below the loop that is
preempted while it holds the lock (the machine's cores busy with real-time work above it) holds
the loop too, for as long as that work lasts (a priority inversion; a 16-robot fleet once held
three firmwares in their first tick for 20 s so). Threads inherit the policy of the thread that
starts them; those started before ``set_all_threads_realtime`` are given it there."""

from __future__ import annotations

import os


def set_all_threads_realtime(priority: int) -> bool:
    """SCHED_FIFO ``priority`` for every thread this process has now (``chrt --all-tasks``):
    the firmware takes it once its start-up is done, so its zenoh threads, started during
    start-up, are real-time like the loop they serve."""
    if priority <= 0:
        return False
    ok = True
    for tid in os.listdir("/proc/self/task"):
        ok = set_realtime_priority(priority, int(tid)) and ok
    return ok


def set_realtime_priority(priority: int, pid: int = 0) -> bool:
    """SCHED_FIFO ``priority`` (1..99) for ``pid`` (0: this process's calling thread, and every
    thread it starts from now on). False if not permitted (not root, or a container without the
    capability) or priority <= 0: things still run, with more jitter, and the reports show it."""
    if priority <= 0:
        return False
    try:
        os.sched_setscheduler(pid, os.SCHED_FIFO, os.sched_param(priority))
    except (PermissionError, OSError):
        return False
    return True
