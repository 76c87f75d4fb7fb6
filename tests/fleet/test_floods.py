"""Floods: 100 000 zenoh messages, 100 000 MAVLink datagrams at the ground-station and sensor
links, and 100 000 CAN frames on a robot's bus, all at once during a realtime run. Every queue
has a limit, so memory stays bounded and the fleet finishes its run; what the floods cost the
loop's deadlines is measured by `fleet flood`, not asserted here."""

from __future__ import annotations

import time
from pathlib import Path

import pytest
import zenoh
from scenario_files import builtin_file

from firmware.io.neighbours import HISTORY, PUMP_MAX, QUEUE, NeighbourLink, loopback_config
from firmware.laws.geometry import Pose
from firmware.wire.neighbour_state import RobotState, encode
from hil import scenario
from hil.net.ports import free_ports
from hil.perf import flood_bench

COUNT = 100_000
RSS_BOUND_KIB = 40_000


def test_a_zenoh_flood_is_bounded_per_drain_and_in_memory() -> None:
    """A realtime link (ring channel) under 100 000 states on its fleet's keys and on keys of
    robots outside it: no drain takes more than PUMP_MAX, the link holds one entry per fleet
    robot and at most HISTORY states of it, and the honest robot's newest state still wins."""
    port = free_ports(1)[0]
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
@pytest.mark.realtime
def test_the_fleet_runs_through_every_flood_at_once(tmp_path: Path) -> None:
    path = builtin_file(tmp_path, "square", 14.0)
    sc = scenario.load(str(path))
    res = flood_bench.run(sc, str(path), tmp_path / "run", flood_bench.KINDS, COUNT, 3.0, insecure=True)
    floods = {f["kind"]: f for f in res["floods"]}
    assert set(floods) == set(flood_bench.KINDS) and all(f.get("sent") == COUNT for f in floods.values()), floods
    # No collision is promised: the sensor flood's random OBSTACLE_DISTANCE scans blind the
    # target robot (the sensor link is the rig's own wire, outside the threat model). Nor are
    # deadlines (`fleet flood` measures them): on CI's 2 cores, four flooders once starved the
    # RPDO stream of three robots past their drives' 100 ms watchdog. What must hold is that no
    # process crashes, every firmware runs to the end, and memory stays bounded.
    assert res["failure"] is None or all("ended in fault" in part for part in res["failure"].split("; ")), res["failure"]
    for rid, r in res["robots"].items():
        assert r["fault"] is None or "EMCY" in r["fault"], (rid, r)
        assert r["ticks"] >= 1300, (rid, r)
        assert r["rss_growth_kib"] is not None and r["rss_growth_kib"] < RSS_BOUND_KIB, (rid, r)
        assert r["zenoh_refused"] > 0  # the flood did reach every robot (--insecure), and was refused


TRACED = 20_000  # the last of the COUNT inputs are fed under tracemalloc (it is slow)


def _traced_growth_kib(feed, n: int) -> int:
    """Memory kept by the last TRACED of n inputs (an unbounded holder grows with every one)."""
    import gc
    import tracemalloc

    for k in range(n - TRACED):
        feed(k)
    tracemalloc.start()
    try:
        gc.collect()
        before = tracemalloc.get_traced_memory()[0]
        for k in range(n - TRACED, n):
            feed(k)
        gc.collect()
        return (tracemalloc.get_traced_memory()[0] - before) // 1024
    finally:
        tracemalloc.stop()


def test_mavlink_floods_leave_no_memory_behind() -> None:
    """100 000 junk datagrams (random bytes, and packets the firmware handles, with random
    fields) into the ground-station link and the sensor link: pymavlink's stream parser would
    keep every datagram's unparsed tail (26 MiB for 200 000 here before each datagram was parsed
    on its own, firmware/wire/mavlink_datagram.py); now nothing stays."""
    import random

    from firmware.control.controllers.consensus import ConsensusGains
    from firmware.gcs.link import GroundStationLink
    from firmware.io.sensors import SensorLink
    from hil.perf.flood import mavlink_junk

    one = mavlink_junk(random.Random(3))
    junk = [one() for _ in range(2000)]
    gcs = GroundStationLink(1, "127.0.0.1", free_ports(1)[0], ConsensusGains())
    sensors = SensorLink("127.0.0.1", 0)
    try:
        grown = _traced_growth_kib(lambda k: (gcs.feed(junk[k % 2000], 0.0), sensors.feed(junk[(k * 7) % 2000])), COUNT)
        assert grown < 64, f"{grown} KiB kept by {TRACED} datagrams"
        assert gcs.mav.buf_len() == 0 and sensors.mav.buf_len() == 0
    finally:
        gcs.close()
        sensors.close()


def test_a_can_flood_leaves_the_master_bounded() -> None:
    """100 000 frames at a drive's master: SDO responses nobody asked for, EMCYs, heartbeats
    and random identifiers. canopen would keep every SDO response and every EMCY for ever; the
    master keeps at most SDO_QUEUE_MAX and EMCY_KEPT."""
    import logging
    import random

    import can
    import canopen
    from can_networks import virtual_network

    from firmware.io.drive_master import EMCY_KEPT, SDO_QUEUE_MAX, DriveMaster
    from robot_sim.drive import EDS_PATH

    logging.getLogger("canopen").setLevel(logging.CRITICAL)
    net = virtual_network("flood-master")
    dm = DriveMaster(net, 1, EDS_PATH)
    listener = canopen.network.MessageListener(net)
    rng = random.Random(4)
    cobs = [0x081, 0x581, 0x701, 0x181]

    def frame(k: int) -> None:
        cob = cobs[k % 4] if k % 5 else rng.randrange(0x800)
        data = (rng.randrange(1, 0xFFFF).to_bytes(2, "little") + rng.randbytes(6)) if cob == 0x081 else rng.randbytes(8)
        listener.on_message_received(can.Message(arbitration_id=cob, data=data, is_extended_id=False))

    try:
        grown = _traced_growth_kib(frame, COUNT)
        assert dm.node.sdo.responses.qsize() <= SDO_QUEUE_MAX
        assert len(dm.node.emcy.log) <= EMCY_KEPT and len(dm.node.emcy.active) <= EMCY_KEPT and len(dm.emcy_codes) <= EMCY_KEPT
        assert dm.emcy_codes  # the EMCYs were seen (and a fault would be raised by the loop)
        assert grown < 64, f"{grown} KiB kept by {TRACED} frames"
    finally:
        net.disconnect()
