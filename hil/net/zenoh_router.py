"""One host's zenoh router: zenoh-python's own session in router mode (no zenohd is packaged for
Debian or PyPI here). The host's firmwares are zenoh clients of it; it listens on the host's
loopback for them and on the host's radio address for the other routers, and keeps connecting to
those (a lost link is retried every RETRY_MS, so a healed partition reconnects by itself).

    python -m hil.net.zenoh_router --listen tls/127.0.0.1:7447 --listen tls/10.0.0.1:7447 \\
        --connect tls/10.0.0.2:7447 --fleet F --name router1 --tls-ca keys/ca.pem \\
        --tls-cert keys/router1.pem --tls-key keys/router1.key --robot 1 --robot 2 --router router2

With TLS (firmware.io.zenoh_security) the router is where "robot i puts only robot i's keys" is
enforced for its clients: its ingress from robot<j> admits robot j's keys only; from the other
routers (--router) everything. Plain tcp endpoints and no --tls-*: unauthenticated (--insecure runs).
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading

import zenoh

from firmware.io.neighbours import base_config
from firmware.io.zenoh_security import TlsFiles, access_control, apply_access_control, apply_tls, robot_name

LEASE_MS = 1000  # as the firmware's sessions: a router cut off is declared gone after this
RETRY_MS = 250  # how often a router retries a lost connection to another


def router_config(listen: list[str], connect: list[str]) -> zenoh.Config:
    c = base_config("router", listen, connect, LEASE_MS)  # never looks beyond the given endpoints
    c.insert_json5("connect/timeout_ms", "-1")  # the other routers may start later: keep trying
    c.insert_json5("connect/exit_on_failure", "false")
    c.insert_json5(
        "connect/retry", json.dumps({"period_init_ms": RETRY_MS, "period_max_ms": RETRY_MS, "period_increase_factor": 1})
    )
    return c


def secure(c: zenoh.Config, fleet: str, name: str, tls: TlsFiles, robots: list[int], routers: list[str]) -> None:
    apply_tls(c, tls)
    who: dict[str, list[int] | None] = {robot_name(r): [r] for r in robots}
    who |= {r: None for r in routers}
    apply_access_control(c, access_control(fleet, name, None, who))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m hil.net.zenoh_router", description=__doc__.split("\n\n")[0])
    p.add_argument("--listen", action="append", default=[], help="endpoint to listen on (repeat)")
    p.add_argument("--connect", action="append", default=[], help="another router's endpoint (repeat)")
    p.add_argument("--fleet", help="with TLS: the fleet whose keys the access rules cover")
    p.add_argument("--name", help="with TLS: this router's certificate name (router<k>)")
    p.add_argument("--tls-ca", help="the fleet CA certificate (PEM)")
    p.add_argument("--tls-cert", help="this router's certificate (PEM)")
    p.add_argument("--tls-key", help="this router's private key (PEM, mode 0600)")
    p.add_argument(
        "--robot", type=int, action="append", default=[], help="a robot id whose own keys its certificate may bring in"
    )
    p.add_argument("--router", action="append", default=[], help="another router's certificate name, trusted for every key")
    a = p.parse_args(argv)
    c = router_config(a.listen, a.connect)
    tls = [a.tls_ca, a.tls_cert, a.tls_key]
    if any(tls):
        if not all(tls) or not a.fleet or not a.name:
            p.error("TLS needs --tls-ca, --tls-cert, --tls-key, --fleet and --name")
        secure(c, a.fleet, a.name, TlsFiles(*tls), a.robot, a.router)
    done = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: done.set())
    session = zenoh.open(c)
    print(json.dumps({"ready": True, "zid": str(session.info.zid())}), flush=True)
    done.wait()
    session.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
