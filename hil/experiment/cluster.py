"""The Dask cluster a sweep or a study runs on: a LocalCluster of worker processes on this
machine (one thread each: the engine is pure Python, the GIL would serialise threads), on
loopback only and without its dashboard; or an existing cluster's scheduler (``--scheduler
tcp://HOST:PORT``, started as Dask's docs say: docs/experiments.md)."""

from __future__ import annotations

import logging
import os
import signal
import threading
from collections.abc import Iterator
from contextlib import contextmanager

from distributed import Client, LocalCluster

from hil.experiment.errors import ClusterError

LOOPBACK = "127.0.0.1"
CONNECT_S = 20.0  # an existing cluster: to reach its scheduler, and for a first worker to join it


def default_workers() -> int:
    return max(1, len(os.sched_getaffinity(0)))


@contextmanager
def client(workers: int, scheduler: str | None) -> Iterator[Client]:
    if scheduler is not None:
        try:
            c = Client(scheduler, timeout=f"{CONNECT_S}s")
        except OSError as e:
            raise ClusterError(f"--scheduler {scheduler}: cannot reach it ({e})") from None
        with c:
            try:
                c.wait_for_workers(1, timeout=CONNECT_S)
            except TimeoutError:
                raise ClusterError(f"--scheduler {scheduler}: no worker joined it in {CONNECT_S:g} s") from None
            yield c
        return
    with (
        LocalCluster(
            n_workers=workers, threads_per_worker=1, processes=True, host=LOOPBACK, scheduler_port=0,
            dashboard_address=None, silence_logs=logging.ERROR, memory_limit=0,
        ) as cl,
        Client(cl) as c,
    ):  # fmt: skip
        yield c


def worker_count(c: Client) -> int:
    return len(c.scheduler_info().get("workers", {}))


@contextmanager
def ctrl_c_flag() -> Iterator[threading.Event]:
    """While the block runs, Ctrl-C sets the flag instead of raising: a sweep or a study polls it
    between two results (a KeyboardInterrupt could land inside the journal's or the study's write)."""
    stop = threading.Event()
    old = signal.signal(signal.SIGINT, lambda *_: stop.set())
    try:
        yield stop
    finally:
        signal.signal(signal.SIGINT, old)
