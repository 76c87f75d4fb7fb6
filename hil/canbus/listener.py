"""The bench's CAN listener process: one BusMonitor (candump log, traffic counters) per robot
bus, all read by one thread (hil.canbus.monitor.read_all), in a process of its own, so that its
reading never competes with the bench's supervision for one interpreter, and so that it can die
(or be killed) without taking the run with it.

    python -m hil.canbus.listener --spec FILE   (a JSON list of {label, interface, channel, log})

Prints ``{"ready": true}``, then every FLUSH_S a line ``{"counts": {label: counters}}`` after
flushing every log (a SIGKILL loses at most that much); on ``stop`` on stdin (or SIGTERM) it
drains what is still queued, closes the logs and prints ``{"final": {...}}``.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
from pathlib import Path
from typing import Any

import can

from firmware.runtime.realtime import lock_memory, set_realtime_priority
from hil.canbus.monitor import BusMonitor, read_all

FLUSH_S = 1.0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m hil.canbus.listener", description=__doc__.split("\n\n")[0])
    p.add_argument("--spec", required=True)
    p.add_argument("--rt-priority", type=int, default=0, help="SCHED_FIFO priority (the bench sets it from outside too)")
    a = p.parse_args(argv)
    if set_realtime_priority(a.rt_priority):
        lock_memory()  # as every real-time process of the fleet (firmware/runtime/realtime.py)
    spec = json.loads(Path(a.spec).read_text())
    # The priority the bench gave this process from outside (chrt-like) covers its one thread.
    monitors = [BusMonitor(b["label"], can.Bus(interface=b["interface"], channel=b["channel"]), Path(b["log"])) for b in spec]
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the bench's to handle

    def read_stdin() -> None:
        for line in sys.stdin:
            if line.strip() == "stop":
                break
        stop.set()  # "stop", or the bench is gone (EOF)

    threading.Thread(target=read_stdin, daemon=True).start()
    print(json.dumps({"ready": True}), flush=True)

    def checkpoint() -> None:
        for m in monitors:
            m.flush()
        print(json.dumps({"counts": _counts(monitors)}), flush=True)

    read_all(monitors, stop.is_set, checkpoint, FLUSH_S)
    for m in monitors:
        m.close()
    print(json.dumps({"final": _counts(monitors)}), flush=True)
    return 0


def _counts(monitors: list[BusMonitor]) -> dict[str, Any]:
    return {m.label: m.counters() for m in monitors}


if __name__ == "__main__":
    sys.exit(main())
