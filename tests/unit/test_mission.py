"""The mission as the leader drives it, and the vehicle side of the MAVLink mission protocol,
message intervals and the datum: pure pieces, driven message by message with explicit time."""

import math
import random
from typing import Any

import pytest
from pymavlink.dialects.v20 import common as M

from firmware.gcs.datum import DEFAULT_DATUM, Datum, parse_datum
from firmware.gcs.mission import MissionProgress, Waypoint, reached
from firmware.gcs.mission_protocol import ITEM_RETRIES, ITEM_TIMEOUT_S, MissionServer
from firmware.gcs.streams import Streams
from firmware.laws.geometry import Pose

DATUM = Datum(*DEFAULT_DATUM)
GCS = (255, 190)


def test_datum_round_trip_and_scale() -> None:
    for east, north in [(0.0, 0.0), (80.0, 80.0), (-250.0, 431.5)]:
        lat, lon = DATUM.to_global(east, north)
        e2, n2 = DATUM.to_local(lat, lon)
        assert e2 == pytest.approx(east, abs=1e-9) and n2 == pytest.approx(north, abs=1e-9)
    lat, _ = DATUM.to_global(0.0, 111.32)  # ~1 mdeg of latitude is ~111 m
    assert lat - DATUM.lat_deg == pytest.approx(1e-3, rel=2e-3)
    assert parse_datum("47.1,8.5,400") == Datum(47.1, 8.5, 400.0)
    with pytest.raises(ValueError, match="LAT,LON,ALT"):
        parse_datum("47.1,8.5")
    with pytest.raises(ValueError, match="not a place"):
        Datum(95.0, 0.0, 0.0)


def test_waypoint_reached_within_radius_or_when_passed() -> None:
    wp = Waypoint(10.0, 0.0, 0.5)
    assert not reached(Pose(5.0, 0.0, 0.0), (0.0, 0.0), wp)
    assert reached(Pose(9.6, 0.1, 0.0), (0.0, 0.0), wp)
    assert reached(Pose(10.1, 2.0, 0.0), (0.0, 0.0), wp)  # cut the corner by 2 m: passed it
    assert not reached(Pose(9.0, 2.0, 0.0), (0.0, 0.0), wp)


def test_progress_reports_each_item_once_in_order() -> None:
    p = MissionProgress([Waypoint(5.0, 0.0), Waypoint(5.0, 5.0)])
    assert p.update(Pose(5.0, 0.0, 0.0)) == []  # not started
    p.restart(Pose(0.0, 0.0, 0.0))
    assert p.update(Pose(2.0, 0.0, 0.0)) == []
    assert p.update(Pose(4.8, 0.0, 0.0)) == [0]
    assert p.update(Pose(4.8, 0.0, 0.0)) == []
    assert p.update(Pose(5.0, 5.1, 0.0)) == [1] and p.complete
    with pytest.raises(ValueError):
        p.restart(Pose(0, 0, 0), 3)


class Harness:
    def __init__(self, accepts: bool = True) -> None:
        self.mav = M.MAVLink(None, srcSystem=5, srcComponent=1)
        self.gcs = M.MAVLink(None, srcSystem=GCS[0], srcComponent=GCS[1])
        self.got: list[list[Waypoint]] = []
        self.server = MissionServer(self.mav, DATUM, accepts, self.got.append)

    def send(self, msg: Any, now: float = 0.0) -> list[Any]:
        """Through the wire format both ways, so what is tested is what a station would see."""
        (m,) = self.mav.parse_buffer(msg.pack(self.gcs))
        return [self.gcs.parse_buffer(r.pack(self.mav))[0] for r in self.server.handle(m, now)]

    def item(
        self, seq: int, east: float, north: float, command: int = M.MAV_CMD_NAV_WAYPOINT, frame: int = M.MAV_FRAME_GLOBAL_INT
    ) -> Any:
        lat, lon = DATUM.to_global(east, north)
        return self.gcs.mission_item_int_encode(
            5, 1, seq, frame, command, 0, 1, 0, 0.8, 0, math.nan, round(lat * 1e7), round(lon * 1e7), 0
        )


def test_mission_upload_then_download_returns_the_same_items() -> None:
    h = Harness()
    (r,) = h.send(h.gcs.mission_count_encode(5, 1, 2))
    assert r.get_type() == "MISSION_REQUEST_INT" and r.seq == 0 and r.get_srcSystem() == 5
    (r,) = h.send(h.item(0, 6.0, 4.0))
    assert r.get_type() == "MISSION_REQUEST_INT" and r.seq == 1
    (r,) = h.send(h.item(0, 6.0, 4.0))  # a duplicate: asked again for the one still missing
    assert r.get_type() == "MISSION_REQUEST_INT" and r.seq == 1
    (r,) = h.send(h.item(1, 10.0, -3.0))
    assert r.get_type() == "MISSION_ACK" and r.type == M.MAV_MISSION_ACCEPTED
    (wps,) = h.got
    # degE7 is ~1 cm: the leader drives to within a centimetre of the points meant
    assert [c for w in wps for c in (w.x, w.y, w.acceptance_m)] == pytest.approx([6.0, 4.0, 0.8, 10.0, -3.0, 0.8], abs=0.01)

    (c,) = h.send(h.gcs.mission_request_list_encode(5, 1))
    assert c.get_type() == "MISSION_COUNT" and c.count == 2
    (it,) = h.send(h.gcs.mission_request_int_encode(5, 1, 1))
    sent = h.item(1, 10.0, -3.0)
    assert (it.seq, it.frame, it.command, it.x, it.y) == (1, sent.frame, sent.command, sent.x, sent.y)
    (old,) = h.send(h.gcs.mission_request_encode(5, 1, 0))  # the deprecated float form
    assert old.get_type() == "MISSION_ITEM" and old.x == pytest.approx(h.item(0, 6.0, 4.0).x / 1e7)
    (bad,) = h.send(h.gcs.mission_request_int_encode(5, 1, 7))
    assert bad.get_type() == "MISSION_ACK" and bad.type == M.MAV_MISSION_INVALID_SEQUENCE
    (fence,) = h.send(h.gcs.mission_request_list_encode(5, 1, M.MAV_MISSION_TYPE_FENCE))
    assert fence.count == 0


@pytest.mark.parametrize(
    ("command", "frame", "lat_e7", "expected"),
    [
        (M.MAV_CMD_NAV_LAND, M.MAV_FRAME_GLOBAL_INT, None, M.MAV_MISSION_UNSUPPORTED),
        (M.MAV_CMD_NAV_WAYPOINT, M.MAV_FRAME_BODY_FRD, None, M.MAV_MISSION_UNSUPPORTED_FRAME),
        (M.MAV_CMD_NAV_WAYPOINT, M.MAV_FRAME_GLOBAL_INT, 950_000_000, M.MAV_MISSION_INVALID_PARAM5_X),
    ],
)
def test_a_bad_item_refuses_the_whole_upload_and_keeps_the_old_mission(
    command: int, frame: int, lat_e7: Any, expected: int
) -> None:
    h = Harness()
    h.server.load([Waypoint(1.0, 1.0)])
    h.send(h.gcs.mission_count_encode(5, 1, 2))
    h.send(h.item(0, 3.0, 3.0))
    bad = h.item(1, 4.0, 4.0, command, frame)
    if lat_e7 is not None:
        bad.x = lat_e7
    (r,) = h.send(bad)
    assert r.get_type() == "MISSION_ACK" and r.type == expected
    assert h.got == [] and len(h.server.items) == 1 and h.server.refused == 1
    assert h.send(h.item(1, 4.0, 4.0)) == []  # the upload is over: a late item is ignored


def test_upload_timeouts_re_request_then_give_up() -> None:
    h = Harness()
    h.send(h.gcs.mission_count_encode(5, 1, 3), now=0.0)
    assert h.server.poll(ITEM_TIMEOUT_S / 2) == []
    t = 0.0
    for _ in range(ITEM_RETRIES):
        t += ITEM_TIMEOUT_S
        (r,) = h.server.poll(t)
        assert r.get_type() == "MISSION_REQUEST_INT" and r.seq == 0
    (r,) = h.server.poll(t + ITEM_TIMEOUT_S)
    assert r.get_type() == "MISSION_ACK" and r.type == M.MAV_MISSION_OPERATION_CANCELLED
    assert h.server.poll(t + 10 * ITEM_TIMEOUT_S) == []


def test_follower_refuses_missions_clear_and_empty_upload() -> None:
    f = Harness(accepts=False)
    (r,) = f.send(f.gcs.mission_count_encode(5, 1, 1))
    assert r.get_type() == "MISSION_ACK" and r.type == M.MAV_MISSION_UNSUPPORTED
    h = Harness()
    h.server.load([Waypoint(1.0, 1.0)])
    (r,) = h.send(h.gcs.mission_clear_all_encode(5, 1))
    assert r.type == M.MAV_MISSION_ACCEPTED and h.server.items == [] and h.got == [[]]
    (r,) = h.send(h.gcs.mission_count_encode(5, 1, 10_000))
    assert r.type == M.MAV_MISSION_NO_SPACE


def test_message_intervals() -> None:
    s = Streams({1: 0.1, 2: 1.0, 3: 0.0})
    ticks = [k * 0.01 for k in range(100)]
    counts = {1: 0, 2: 0, 3: 0}
    for t in ticks:
        for m in s.due(t):
            counts[m] += 1
    assert counts == {1: 10, 2: 1, 3: 0}
    assert s.interval_us(1) == 100_000 and s.interval_us(3) == -1
    assert s.set_interval(1, 500_000) and s.interval_us(1) == 500_000
    assert s.set_interval(2, -1) and s.interval_us(2) == -1 and 2 not in s.due(5.0)
    assert s.set_interval(2, 0) and s.interval_us(2) == 1_000_000
    assert s.set_interval(3, 200_000) and 3 in s.due(6.0)
    assert not s.set_interval(99, 1000) and not s.set_interval(1, math.nan)
    assert s.set_interval(1, 1) and s.interval_us(1) == 10_000  # capped at the loop's rate


def _plain_due(interval: dict[int, float], nxt: dict[int, float], now: float) -> list[int]:
    """The schedule without the earliest-due shortcut: every stream looked at on every ask."""
    out = []
    for msg_id, s in interval.items():
        if s <= 0:
            continue
        n = nxt.get(msg_id)
        if n is None or now + 1e-6 >= n:
            nxt[msg_id] = now + s if n is None or now - n > s else n + s
            out.append(msg_id)
    return out


def test_message_intervals_shortcut_answers_as_every_stream_looked_at() -> None:
    """``due`` answers most ticks from the earliest next due time alone: over random rate
    changes (SET_MESSAGE_INTERVAL mid-run, stops, defaults), late ticks and jumps in time it
    says what looking at every stream says, tick for tick."""
    rng = random.Random(7)
    defaults = {1: 0.1, 2: 1.0, 3: 0.0, 4: 0.5, 5: 10.0}
    s = Streams(defaults)
    interval, nxt = dict(defaults), {}
    t = 0.0
    for _ in range(20_000):
        t += rng.choice((0.01, 0.01, 0.01, 0.02, 0.013, 0.3, 2.5))
        if rng.random() < 0.01:
            msg_id, us = rng.choice(list(defaults)), rng.choice((0, -1, 10_000, 50_000, 250_000, 2_000_000))
            assert s.set_interval(msg_id, us)
            interval[msg_id] = defaults[msg_id] if us == 0 else 0.0 if us < 0 else max(0.01, us * 1e-6)
            nxt.pop(msg_id, None)
        assert s.due(t) == _plain_due(interval, nxt, t), t
