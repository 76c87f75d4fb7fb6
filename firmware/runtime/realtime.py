"""SCHED_FIFO for a process, as robot firmware on a Linux controller runs: the one place the
project sets a real-time priority (the firmware on itself; the bench on robot_sim, its CAN
listeners and the jitter probe).

Every thread of a real-time process that runs Python has the loop's priority, none below it: they
share one interpreter lock, which has no priority inheritance, so a thread below the loop that is
preempted while it holds the lock (the machine's cores busy with real-time work above it) holds
the loop too, for as long as that work lasts (a priority inversion; a 16-robot fleet once held
three firmwares in their first tick for 20 s so). Threads inherit the policy of the thread that
starts them; those started before ``set_all_threads_realtime`` are given it there.

A real-time process also locks its memory (``lock_memory``), as PREEMPT_RT's guidance has every
real-time application do: the kernel may otherwise reclaim the file pages it runs from (the
interpreter's and the libraries' code; this machine's DAMON ``pageout`` scheme did, with 23 GB
free), and the tick that next runs that code waits on the disk for each page."""

from __future__ import annotations

import ctypes
import os
import resource

# mlockall(2)'s flags (Linux). MCL_ONFAULT locks each page when it is first touched rather than
# populating every mapping at once: without it MCL_FUTURE would make every thread's 8 MiB stack
# (zenoh starts dozens) resident for good.
MCL_CURRENT, MCL_FUTURE, MCL_ONFAULT = 1, 2, 4
CAP_IPC_LOCK = 14  # capabilities(7): lock memory beyond RLIMIT_MEMLOCK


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


def may_lock_all_memory() -> bool:
    """Whether this process may lock however much memory it comes to use: CAP_IPC_LOCK (root has
    it), or no RLIMIT_MEMLOCK. Without either, locking future mappings would turn the limit into
    failing allocations once the process outgrew it, so it is better not locked at all."""
    soft, _ = resource.getrlimit(resource.RLIMIT_MEMLOCK)
    if soft == resource.RLIM_INFINITY:
        return True
    try:
        with open("/proc/self/status") as f:
            caps = next((int(line.split()[1], 16) for line in f if line.startswith("CapEff:")), 0)
    except OSError:
        return False
    return bool(caps >> CAP_IPC_LOCK & 1)


def lock_memory() -> bool:
    """mlockall: every page this process has, and every page it touches from now on, stays
    resident (report.json ``resources.memory_locked`` shows it per process). False when not
    permitted (``may_lock_all_memory``) or the kernel refuses (before Linux 4.4, no MCL_ONFAULT)."""
    if not may_lock_all_memory():
        return False
    libc = ctypes.CDLL(None, use_errno=True)
    return libc.mlockall(MCL_CURRENT | MCL_FUTURE | MCL_ONFAULT) == 0
