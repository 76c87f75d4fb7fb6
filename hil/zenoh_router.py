"""One host's zenoh router: zenoh-python's own session in router mode (no zenohd is packaged for
Debian or PyPI here). The host's firmwares are zenoh clients of it; it listens on the host's
loopback for them and on the host's radio address for the other routers, and keeps connecting to
those (a lost link is retried every RETRY_MS, so a healed partition reconnects by itself).

    python -m hil.zenoh_router --listen tcp/127.0.0.1:7447 --listen tcp/10.0.0.1:7447 \\
        --connect tcp/10.0.0.2:7447
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading

import zenoh

LEASE_MS = 1000  # as the firmware's sessions: a router cut off is declared gone after this
RETRY_MS = 250  # how often a router retries a lost connection to another


def router_config(listen: list[str], connect: list[str]) -> zenoh.Config:
    c = zenoh.Config()
    c.insert_json5("mode", '"router"')
    c.insert_json5("scouting/multicast/enabled", "false")  # never look beyond the given endpoints
    c.insert_json5("listen/endpoints", json.dumps(listen))
    c.insert_json5("connect/endpoints", json.dumps(connect))
    c.insert_json5("connect/timeout_ms", "-1")  # the other routers may start later: keep trying
    c.insert_json5("connect/exit_on_failure", "false")
    c.insert_json5(
        "connect/retry", json.dumps({"period_init_ms": RETRY_MS, "period_max_ms": RETRY_MS, "period_increase_factor": 1})
    )
    c.insert_json5("transport/link/tx/lease", str(LEASE_MS))
    c.insert_json5("transport/link/tx/keep_alive", "4")
    c.insert_json5("adminspace/enabled", "false")
    return c


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m hil.zenoh_router", description=__doc__.split("\n\n")[0])
    p.add_argument("--listen", action="append", default=[], help="endpoint to listen on (repeat)")
    p.add_argument("--connect", action="append", default=[], help="another router's endpoint (repeat)")
    a = p.parse_args(argv)
    done = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: done.set())
    session = zenoh.open(router_config(a.listen, a.connect))
    print(json.dumps({"ready": True, "zid": str(session.info.zid())}), flush=True)
    done.wait()
    session.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
