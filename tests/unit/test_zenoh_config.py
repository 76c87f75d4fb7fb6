"""The zenoh configs the project opens sessions with (firmware.io.neighbours.loopback_config,
hil.net.zenoh_router.router_config): on this machine's loopback only, and leaving nothing behind."""

from __future__ import annotations

import json
import os
from pathlib import Path

import zenoh

from firmware.io.neighbours import loopback_config
from hil.net.zenoh_router import router_config

SHM = Path("/dev/shm")


def _shm() -> set[str]:
    # Not POSIX named semaphores (sem.*): multiprocessing makes those, in the tests running
    # beside this one on another pytest-xdist worker too; zenoh names its segments <id>.zenoh.
    return {n for n in os.listdir(SHM) if not n.startswith("sem.")} if SHM.is_dir() else set()


def test_no_session_leaves_a_shared_memory_segment_behind() -> None:
    """zenoh's default makes a /dev/shm segment per session that outlives the process (seen after
    `make run`); the project's configs turn that transport off."""
    before = _shm()
    for cfg in (loopback_config(["tcp/127.0.0.1:0"], []), router_config(["tcp/127.0.0.1:0"], [])):
        assert json.loads(cfg.get_json("transport/shared_memory/enabled")) is False
        assert json.loads(cfg.get_json("scouting/multicast/enabled")) is False
        session = zenoh.open(cfg)
        try:
            session.put("consensus-fleet/test/shm", b"x" * 88)
            assert _shm() <= before, _shm() - before
        finally:
            session.close()
    assert _shm() <= before
