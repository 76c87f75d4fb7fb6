"""zenoh mutual TLS and access control, on loopback without a fleet: the rules
firmware.io.zenoh_security builds, in a peer mesh and through a router (hil.net.zenoh_router)."""

from __future__ import annotations

import time
from pathlib import Path

import pytest
import zenoh

from firmware.io.neighbours import NeighbourLink, loopback_config
from firmware.io.zenoh_security import TlsFiles, apply_tls, router_name
from firmware.laws.geometry import Pose
from firmware.wire.neighbour_state import RobotState, encode
from hil.net import keys
from hil.net.ports import free_ports
from hil.net.zenoh_router import router_config, secure


def _state(rid: int, seq: int) -> bytes:
    return encode(RobotState(rid, seq, time.time(), Pose(0.0, 0.0, 0.0), 0.0, 0.0, "follower", (0, 0), (0, 0)))


def _tls(k: keys.FleetKeys, rid: int) -> TlsFiles:
    return TlsFiles(str(k.ca), str(k.robots[rid].cert), str(k.robots[rid].key))


def _wait(pred, timeout_s: float = 5.0) -> bool:
    end = time.monotonic() + timeout_s
    while not pred():
        if time.monotonic() > end:
            return False
        time.sleep(0.02)
    return True


def test_through_a_router_a_stolen_key_speaks_only_for_its_robot(tmp_path: Path) -> None:
    """Robots 1 and 2 are clients of one router. A third session holding robot 2's key puts on
    robot 4's key and on robot 2's: the router's ingress drops the first, robot 1 gets the
    second. A session with no certificate gets nothing through."""
    k = keys.make(tmp_path / "keys", "sec", [1, 2, 4], router_addresses={1: ["127.0.0.1"]})
    port = free_ports(1)[0]
    c = router_config([f"tls/127.0.0.1:{port}"], [])
    secure(c, "sec", router_name(1), TlsFiles(str(k.ca), str(k.routers[1].cert), str(k.routers[1].key)), [1, 2, 4], [])
    router = zenoh.open(c)
    ep = [f"tls/127.0.0.1:{port}"]
    trust = (router_name(1),)
    links = {rid: NeighbourLink("sec", rid, [], ep, mode="client", tls=_tls(k, rid), fleet_ids=(1, 2, 4), routers=trust)
             for rid in (1, 2)}  # fmt: skip
    thief_cfg = loopback_config([], ep, "client")
    apply_tls(thief_cfg, _tls(k, 2))
    thief = zenoh.open(thief_cfg)
    anon_cfg = loopback_config([], ep, "client")
    anon_cfg.insert_json5("transport/link/tls", f'{{"root_ca_certificate": "{k.ca}"}}')
    try:
        assert links[1].wait_alive([2], 10.0)  # liveliness passes the rules both ways
        for seq in range(1, 40):
            thief.put("fleet/sec/robot/4/state", _state(4, seq))
            thief.put("fleet/sec/alive/4", b"")
        links[2].publish(RobotState(2, 1, time.time(), Pose(1.0, 2.0, 0.0), 0.0, 0.0, "follower", (0, 0), (0, 0)))
        assert _wait(lambda: 2 in links[1].latest())
        time.sleep(0.5)
        assert 4 not in links[1].latest() and 4 not in links[1].alive
        assert links[1].stats.received == 1  # nothing of robot 4's arrived to be refused either
        with pytest.raises(zenoh.ZError):
            zenoh.open(anon_cfg)  # a client with no certificate is turned away at the handshake
    finally:
        thief.close()
        for lk in links.values():
            lk.close()
        router.close()
