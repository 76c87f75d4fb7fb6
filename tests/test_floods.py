"""Floods: 100 000 zenoh messages, 100 000 MAVLink datagrams at the ground-station and sensor
links, and 100 000 CAN frames on a robot's bus, all at once during a realtime run. Every queue
has a limit, so memory stays bounded and the fleet finishes its run; what the floods cost the
loop's deadlines is measured by `fleet flood`, not asserted here."""

from __future__ import annotations

import socket
import time
from importlib import resources
from pathlib import Path

import pytest
import zenoh

from firmware.io.neighbours import HISTORY, PUMP_MAX, QUEUE, NeighbourLink, loopback_config
from firmware.laws.geometry import Pose
from firmware.wire.neighbour_state import RobotState, encode
from hil import flood_bench, scenario

COUNT = 100_000
RSS_BOUND_KIB = 40_000


def _port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_a_zenoh_flood_is_bounded_per_drain_and_in_memory() -> None:
    """A realtime link (ring channel) under 100 000 states on its fleet's keys and on keys of
    robots outside it: no drain takes more than PUMP_MAX, the link holds one entry per fleet
    robot and at most HISTORY states of it, and the honest robot's newest state still wins."""
    port = _port()
    link = NeighbourLink("flood", 1, [f"tcp/127.0.0.1:{port}"], [], fleet_ids=(0,))
    flooder = zenoh.open(loopback_config([], [f"tcp/127.0.0.1:{port}"]))
    try:
        time.sleep(0.5)
        pub0 = flooder.declare_publisher("fleet/flood/robot/0/state")
        pubs = [flooder.declare_publisher(f"fleet/flood/robot/{j}/state") for j in range(100, 110)]
        now = time.time()
        drains = []
        for k in range(COUNT):
            if k % 10 == 0:
                pub0.put(encode(RobotState(0, k, now + 1e-6 * k, Pose(0.0, 0.0, 0.0), 0.0, 0.0, "leader", (0, 0), (0, 0))))
            else:
                j = 100 + k % 10
                pubs[k % 10].put(encode(RobotState(j, k, now, Pose(0.0, 0.0, 0.0), 0.0, 0.0, "follower", (0, 0), (0, 0))))
            if k % 5000 == 0:
                before = link.stats.received + sum(link.stats.refused.values())
                link.latest()
                drains.append(link.stats.received + sum(link.stats.refused.values()) - before)
        time.sleep(0.5)
        for _ in range(4 * QUEUE // PUMP_MAX + 2):
            link.latest()
        assert max(drains) <= PUMP_MAX
        assert set(link.latest()) == {0} and len(link._recent[0]) <= HISTORY
        assert link.stats.refused["unknown_robot"] > 0 and link.guard._last.keys() <= {0}
        # and the honest robot is heard at once after it (a flood leaves nothing queued behind)
        pub0.put(encode(RobotState(0, COUNT, time.time(), Pose(0.0, 0.0, 0.0), 0.0, 0.0, "leader", (0, 0), (0, 0))))
        deadline = time.monotonic() + 2.0
        while link.latest()[0].seq != COUNT and time.monotonic() < deadline:
            time.sleep(0.01)
        assert link.latest()[0].seq == COUNT
    finally:
        flooder.close()
        link.close()


@pytest.mark.fleet
def test_the_fleet_runs_through_every_flood_at_once(tmp_path: Path) -> None:
    text = resources.files("hil.scenarios").joinpath("square.toml").read_text().replace("duration_s = 130.0", "duration_s = 14.0")
    path = tmp_path / "sq.toml"
    path.write_text(text)
    sc = scenario.load(str(path))
    res = flood_bench.run(sc, str(path), tmp_path / "run", flood_bench.KINDS, COUNT, 3.0, insecure=True)
    floods = {f["kind"]: f for f in res["floods"]}
    assert set(floods) == set(flood_bench.KINDS) and all(f.get("sent") == COUNT for f in floods.values()), floods
    # No collision is promised: the sensor flood's random OBSTACLE_DISTANCE scans blind the
    # target robot (the sensor link is the rig's own wire, outside the threat model).
    assert res["failure"] is None
    for rid, r in res["robots"].items():
        assert r["fault"] is None and r["ticks"] >= 1300, (rid, r)
        assert r["rss_growth_kib"] is not None and r["rss_growth_kib"] < RSS_BOUND_KIB, (rid, r)
        assert r["zenoh_refused"] > 0  # the flood did reach every robot (--insecure), and was refused
