"""`fleet bench-security`: what mutual TLS and access control cost the neighbour exchange.

Two processes, each a firmware's own NeighbourLink (robot 1 and robot 2, peers on loopback):
robot 1 publishes a state at ``rate_hz``; robot 2 publishes each one straight back under its own
id, same stamp; robot 1 takes the round trip from the stamp. Each configuration (plain tcp, and
mutual TLS + ACL with a CA and both certificates from hil.net.keys) runs twice:
- for latency, both poll every LATENCY_POLL_S, so the poll adds little to what is measured;
- for CPU, both poll once a control period (10 ms), as the firmware's loop does, and CPU is
  each process's own over the run, in percent of one core.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

LATENCY_POLL_S = 0.0001
LOOP_POLL_S = 0.01


def _state(rid: int, seq: int, stamp: float) -> Any:
    from firmware.laws.geometry import Pose
    from firmware.wire.neighbour_state import RobotState

    return RobotState(rid, seq, stamp, Pose(0.0, 0.0, 0.0), 0.0, 0.0, "follower", (0.0, 0.0), (0.0, 0.0))


def _link(rid: int, ports: dict[int, int], keys: Path | None) -> Any:
    from firmware.io.neighbours import NeighbourLink
    from firmware.io.zenoh_security import TlsFiles

    proto = "tcp" if keys is None else "tls"
    other = 2 if rid == 1 else 1
    tls = None if keys is None else TlsFiles(str(keys / "ca.pem"), str(keys / f"robot{rid}.pem"), str(keys / f"robot{rid}.key"))
    connect = [f"{proto}/127.0.0.1:{ports[other]}"] if rid == 2 else []
    return NeighbourLink("bench", rid, [f"{proto}/127.0.0.1:{ports[rid]}"], connect, tls=tls, fleet_ids=(other,))


def side(rid: int, ports: dict[int, int], keys: Path | None, n: int, rate_hz: float, poll_s: float) -> dict[str, Any]:
    link = _link(rid, ports, keys)
    try:
        if not link.wait_alive([2 if rid == 1 else 1], 20.0):
            return {"error": "the other side did not appear"}
        time.sleep(0.5)
        cpu0, wall0, rtts, seq = time.process_time(), time.monotonic(), [], 0
        if rid == 1:
            period, nxt, done = 1.0 / rate_hz, time.perf_counter(), -1
            end = time.monotonic() + n / rate_hz + 5.0
            while done < n - 1 and time.monotonic() < end:
                now = time.perf_counter()
                if seq < n and now >= nxt:
                    link.publish(_state(1, seq, time.time()))
                    seq, nxt = seq + 1, nxt + period
                back = link.latest().get(2)
                if back is not None and back.seq > done:
                    done = back.seq
                    rtts.append(time.time() - back.stamp_s)
                time.sleep(poll_s)
        else:
            last, end = -1, time.monotonic() + n / rate_hz + 10.0
            while last < n - 1 and time.monotonic() < end:
                got = link.latest().get(1)
                if got is not None and got.seq > last:
                    last = got.seq
                    link.publish(_state(2, got.seq, got.stamp_s))
                time.sleep(poll_s)
            seq = last + 1
        cpu, wall = time.process_time() - cpu0, time.monotonic() - wall0
        return {"messages": seq, "cpu_pct": 100.0 * cpu / wall, "rtt_s": rtts}
    finally:
        link.close()


def measure(secure: bool, n: int, rate_hz: float) -> dict[str, Any]:
    lat = _pair(secure, n, rate_hz, LATENCY_POLL_S)
    cpu = _pair(secure, n, rate_hz, LOOP_POLL_S)
    return lat | {"cpu_pct": cpu["cpu_pct"], "wall_s": lat["wall_s"] + cpu["wall_s"]}


def _pair(secure: bool, n: int, rate_hz: float, poll_s: float) -> dict[str, Any]:
    with tempfile.TemporaryDirectory() as tmp:
        keys = None
        if secure:
            from hil.net import keys as hk

            keys = Path(tmp) / "keys"
            hk.make(keys, "bench", [1, 2])
        from hil.net.ports import free_ports  # here: the two measured processes need none of the bench

        ports = dict(zip((1, 2), free_ports(2)))
        argv = [sys.executable, "-m", "hil.perf.security_bench", "--side", "X", "--ports", json.dumps(ports), "--n", str(n),
                "--rate", str(rate_hz), "--poll", str(poll_s), *(["--keys", str(keys)] if keys else [])]  # fmt: skip
        t0 = time.monotonic()
        procs = [
            subprocess.Popen([a if a != "X" else str(rid) for a in argv], stdout=subprocess.PIPE, text=True) for rid in (1, 2)
        ]
        res = [json.loads(p.communicate(timeout=n / rate_hz + 120)[0].strip().splitlines()[-1]) for p in procs]
        rtt = np.asarray(res[0].get("rtt_s", []))
        one_way = rtt / 2
        return {
            "zenoh": "mutual TLS + ACL" if secure else "plain tcp",
            "messages": len(rtt),
            "one_way_p50_us": float(np.percentile(one_way, 50) * 1e6) if len(rtt) else None,
            "one_way_p99_us": float(np.percentile(one_way, 99) * 1e6) if len(rtt) else None,
            "cpu_pct": [r.get("cpu_pct") for r in res],
            "wall_s": time.monotonic() - t0,
        }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m hil.perf.security_bench")
    p.add_argument("--side", type=int, required=True)
    p.add_argument("--ports", required=True)
    p.add_argument("--n", type=int, required=True)
    p.add_argument("--rate", type=float, required=True)
    p.add_argument("--poll", type=float, required=True)
    p.add_argument("--keys")
    a = p.parse_args(argv)
    ports = {int(k): v for k, v in json.loads(a.ports).items()}
    print(json.dumps(side(a.side, ports, Path(a.keys) if a.keys else None, a.n, a.rate, a.poll)), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
