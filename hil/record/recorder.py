"""The HIL fleet's recorder process: writes run.mcap (and serves the live view) by following the
run's files (hil.record.follower), in a process of its own. In the bench's interpreter its CPU-bound
batches held the GIL against the bench's many I/O threads (a reader per child's output), which
then waited in a convoy: progress lines seconds late at 32 robots, an in-process zenoh session's
callbacks a tick late.

    python -m hil.record.recorder --out DIR --scenario S --duration S --clock C --transport T [--seed N]
        [--live PORT [--live-host A]]

Prints ``{"ready": true, "live_port": P}`` once the file (and the server) are open. Reads from
stdin: ``go WALL_S`` (realtime: the world's start, the recording's epoch) or ``go -`` (lockstep),
``finished ROBOT`` (its firmware is gone: its bus holds nothing up), ``stop DEATHS_JSON``
(everything has ended and the logs are complete: write the rest, close, print
``{"summary": {...}}``, exit). Started at SCHED_FIFO 1: below every real-time process of
the fleet, it can take no CPU from them; above the normal processes, it is not starved by them.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
from pathlib import Path
from typing import Any

from firmware.runtime.config import CLOCKS
from hil import scenario
from hil.record import run_mcap
from hil.record.follower import HilRecorder


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m hil.record.recorder", description=__doc__.split("\n\n")[0])
    p.add_argument("--out", required=True)
    p.add_argument("--scenario", required=True)
    p.add_argument("--duration", type=float, required=True)
    p.add_argument("--clock", choices=CLOCKS, required=True)
    p.add_argument("--transport", default="")
    p.add_argument("--seed", type=int)
    p.add_argument("--live", type=int)
    p.add_argument("--live-host", default=run_mcap.LIVE_HOST)
    a = p.parse_args(argv)
    sc = scenario.with_duration(scenario.load(a.scenario), a.duration)
    if a.seed is not None:
        sc = scenario.with_network(sc, None, None, None, a.seed)
    out = Path(a.out)
    mc = run_mcap.open_run(sc, a.scenario, out, engine="hil", live_port=a.live, live_host=a.live_host, clock=a.clock,
                           transport=a.transport)  # fmt: skip
    rec = HilRecorder(mc, out, [r.id for r in sc.robots], a.clock == "lockstep", sc.dt_s)
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(0))  # the file is flushed twice a sim second: readable to then
    print(json.dumps({"ready": True, "live_port": None if mc.server is None else mc.server.port}), flush=True)
    started = False
    for line in sys.stdin:
        cmd, _, arg = line.strip().partition(" ")
        if cmd == "go" and not started:
            rec.start(None if arg == "-" else float(arg))
            started = True
        elif cmd == "finished":
            rec.finished.add(int(arg))
        elif cmd == "stop":
            if not started:
                rec.open_sources(None)
            deaths: dict[int, dict[str, Any]] = {int(k): v for k, v in json.loads(arg or "{}").items()}
            print(json.dumps({"summary": rec.stop(deaths)}), flush=True)
            return 0
    # The bench went away without a word (killed): its reaper ends this process and writes the
    # recording again from the files.
    return 0


if __name__ == "__main__":
    sys.exit(main())
