"""robot_sim locks its memory when it runs at a real-time policy (the bench sets it from outside),
as the firmware does (firmware/runtime/realtime.py; the two meet only on the wire, so each has its
own few lines): the emulated drives' loop must not wait on the disk for a code page the kernel
reclaimed (docs/architecture.md §10.3). Its wrap-up after the world's end leaves that policy
(leave_real_time, docs/architecture.md §10.6)."""

from __future__ import annotations

import ctypes
import os
import resource

MCL_CURRENT, MCL_FUTURE, MCL_ONFAULT = 1, 2, 4  # mlockall(2); ONFAULT: lock pages as they are touched
CAP_IPC_LOCK = 14


def _may_lock() -> bool:
    if resource.getrlimit(resource.RLIMIT_MEMLOCK)[0] == resource.RLIM_INFINITY:
        return True
    try:
        with open("/proc/self/status") as f:
            caps = next((int(line.split()[1], 16) for line in f if line.startswith("CapEff:")), 0)
    except OSError:
        return False
    return bool(caps >> CAP_IPC_LOCK & 1)


def lock_memory_if_realtime() -> bool:
    """mlockall(MCL_CURRENT | MCL_FUTURE | MCL_ONFAULT) if this process is at SCHED_FIFO or
    SCHED_RR and may lock without limit; False otherwise (it then runs unlocked)."""
    if os.sched_getscheduler(0) not in (os.SCHED_FIFO, os.SCHED_RR) or not _may_lock():
        return False
    return ctypes.CDLL(None, use_errno=True).mlockall(MCL_CURRENT | MCL_FUTURE | MCL_ONFAULT) == 0


def leave_real_time() -> None:
    """The calling thread to the normal policy, for work that is no deadline's once the world's
    loop is over (Linux: pid 0 is the calling thread, not the process; lowering one's own
    priority needs no privilege)."""
    if os.sched_getscheduler(0) in (os.SCHED_FIFO, os.SCHED_RR):
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
