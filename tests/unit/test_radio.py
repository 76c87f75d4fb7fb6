"""The simulated radio (firmware.io.radio) and the scenario's [network]: deterministic losses,
delays in ticks, range, partitions, the newest state kept; and the reference engine under it."""

from __future__ import annotations

import copy
import math
import re

import pytest

from firmware.io.radio import Inbox, LinkQuality, NetworkModel, Partition, RadioRange
from firmware.laws.geometry import Pose
from firmware.wire.neighbour_state import RobotState, fleet_tick
from hil import scenario
from hil.engine import metrics, reference
from hil.scenario.schema import ScenarioError, parse

DT = 0.01


def _state(rid: int, seq: int, x: float = 0.0) -> RobotState:
    return RobotState(rid, seq, seq * DT, Pose(x, 0.0, 0.0), 0.0, 0.0, "leader", (x, 0.0), (0.0, 0.0))


def _run(model: NetworkModel, ticks: int, sender_x: float = 0.0) -> list[dict[int, RobotState]]:
    """Sender 0 publishes every tick; what receiver 1 (at the origin) has at each tick."""
    box, out = Inbox(model, 1), []
    for k in range(ticks):
        out.append(box.deliver(k * DT, Pose(0.0, 0.0, 0.0)))
        box.offer(_state(0, k, sender_x), k * DT + DT)
    return out


def test_ideal_radio_hands_out_the_previous_ticks_state() -> None:
    got = _run(NetworkModel(), 5)
    assert got[0] == {} and [g[0].seq for g in got[1:]] == [0, 1, 2, 3]


def test_delay_in_ticks_and_jitter_within_its_bound() -> None:
    got = _run(NetworkModel(default=LinkQuality(delay_s=0.05)), 20)
    assert all(0 not in g for g in got[:6]) and got[6][0].seq == 0 and got[19][0].seq == 13  # 5 ticks late
    jittery = _run(NetworkModel(seed=3, default=LinkQuality(delay_s=0.02, jitter_s=0.03)), 200)
    ages = [k - 1 - g[0].seq for k, g in enumerate(jittery) if 0 in g]
    assert min(ages) >= 2 and max(ages) <= 5 and len(set(ages)) > 1


def test_loss_is_seeded_and_about_the_asked_rate() -> None:
    model = NetworkModel(seed=7, default=LinkQuality(loss=0.2))
    box = Inbox(model, 1)
    for k in range(5000):
        box.offer(_state(0, k), k * DT + DT)
    box.deliver(1e9, None)
    assert 900 <= box.stats.dropped <= 1100  # 20 % of 5000, a fixed draw for this seed
    again = Inbox(model, 1)
    for k in reversed(range(5000)):  # the order messages arrive in does not matter
        again.offer(_state(0, k), k * DT + DT)
    again.deliver(1e9, None)
    assert again.stats.dropped == box.stats.dropped
    other = Inbox(NetworkModel(seed=8, default=LinkQuality(loss=0.2)), 1)
    for k in range(5000):
        other.offer(_state(0, k), k * DT + DT)
    other.deliver(1e9, None)
    assert other.stats.dropped != box.stats.dropped


def test_a_late_old_state_never_replaces_a_newer_one() -> None:
    box = Inbox(NetworkModel(default=LinkQuality(jitter_s=0.5), seed=1), 1)
    for k in range(50):
        box.offer(_state(0, k), k * DT + DT)
    seqs = [box.deliver(k * DT, None).get(0) for k in range(200)]
    seen = [s.seq for s in seqs if s is not None]
    assert seen == sorted(seen) and seen[-1] == 49


def test_range_and_partitions_cut_links() -> None:
    radio = NetworkModel(radio=RadioRange(range_m=30.0, near_m=10.0))
    assert radio.fate(0, 1, 0, 0.0, 5.0) == 0.0 and radio.fate(0, 1, 0, 0.0, 31.0) is None
    assert _run(radio, 10, sender_x=40.0)[-1] == {}
    assert _run(radio, 10, sender_x=5.0)[-1][0].seq == 8
    far, near, mid = Inbox(radio, 1), Inbox(radio, 1), Inbox(radio, 1)
    for k in range(400):
        far.offer(_state(0, k, 40.0), k * DT + DT)
        near.offer(_state(0, k, 5.0), k * DT + DT)
        mid.offer(_state(0, k, 25.0), k * DT + DT)  # 3/4 of the way from near_m to range_m: 75 % lost
    for box in (far, near, mid):
        box.deliver(1e9, Pose(0.0, 0.0, 0.0))
    assert far.stats.summary()["edge_up"] == {"0": 0.0} and near.stats.summary()["edge_up"] == {"0": 1.0}
    assert 0.17 < mid.stats.edge_up["0"] < 0.33
    part = NetworkModel(partitions=(Partition(0.03, 0.06, (frozenset({0}), frozenset({1}))),))
    got = _run(part, 12)
    # Inside the window the sender is not handed out at all (nothing crosses, liveliness
    # included); after it, the newest state from before it, then seqs 3-5 (sent inside) never come.
    assert [g[0].seq if 0 in g else None for g in got[1:]] == [0, 1, None, None, None, 2, 6, 7, 8, 9, 10]
    box = Inbox(part, 1)
    for k in range(12):
        box.deliver(k * DT, None)
        box.offer(_state(0, k, 0.0), k * DT + DT)
    assert box.stats.cut_off == 1 and box.stats.partitioned == 3
    assert not part.partitioned(0, 1, 0.06) and part.partitioned(2, 3, 0.04) is False  # both in no group


SQUARE = scenario.load("square")


@pytest.mark.parametrize(
    "network, field",
    [
        ({"loss": 1.5}, "network.loss"),
        ({"delay_ms": -1}, "network.delay_ms"),
        ({"links": [{"from": 1, "to": 9}]}, "network.links[0].to"),
        ({"links": [{"from": 1, "to": 1}]}, "network.links[0]"),
        ({"radio": {"range_m": 10, "near_m": 20}}, "network.radio.near_m"),
        ({"partitions": [{"start_s": 5, "end_s": 2, "groups": [[1]]}]}, "network.partitions[0].end_s"),
        ({"partitions": [{"start_s": 1, "end_s": 2, "groups": [[1, 2], [2, 3]]}]}, "network.partitions[0].groups[1]"),
        ({"partitions": [{"start_s": 1, "end_s": 2, "groups": [[7]]}]}, "network.partitions[0].groups[0]"),
        ({"bandwidth": 3}, "network.bandwidth"),
    ],
)
def test_bad_network_tables_name_their_field(network: dict, field: str) -> None:
    import tomllib
    from importlib import resources

    doc = tomllib.loads(resources.files("hil.scenario.builtins").joinpath("square.toml").read_text())
    doc = copy.deepcopy(doc) | {"network": network}
    with pytest.raises(ScenarioError, match="^" + re.escape(field) + ":"):
        parse(doc, "square")


def test_reference_engine_under_loss_delay_and_jitter_keeps_the_square() -> None:
    sc = scenario.with_network(SQUARE, 0.2, 50.0, 10.0, 1)
    rec = reference.run(sc)
    m = metrics.compute(sc, rec)
    assert m["goal_reached"] and m["collisions"] == 0
    assert m["formation_error_rms_m"] < 1.2 * metrics.compute(SQUARE, reference.run(SQUARE))["formation_error_rms_m"]
    drops = [v["dropped"] for v in rec.network.values()]
    # What went on the air: each in-neighbour's every state, every other robot's every 10th
    # (the fleet rate, firmware.io.neighbours); a fifth of it lost.
    fleet = sum(fleet_tick(k, 10, sc.ticks) for k in range(sc.ticks))
    ids = [r.id for r in sc.robots]
    sent = sum(sc.ticks if j in sc.in_neighbours(r) else fleet for r in ids for j in ids if j != r)
    assert all(d > 0 for d in drops) and math.isclose(sum(drops) / sent, 0.2, abs_tol=0.02)
    again = reference.run(sc)
    assert again.pose == rec.pose  # seeded: the same run twice


def test_a_partition_hurts_the_formation_and_the_report_says_how_long_it_took_to_reform() -> None:
    import dataclasses

    base = scenario.load("exp3-enhanced")  # the follower keeps 2 m to the leader's right at 4 m/s
    cut = Partition(3.0, 4.0, (frozenset({0}), frozenset({1})))
    sc = dataclasses.replace(base, network=NetworkModel(partitions=(cut,)))
    m = metrics.compute(sc, reference.run(sc))
    (p,) = m["partitions"]
    ideal = metrics.compute(base, reference.run(base))
    assert "partitions" not in ideal
    # Deaf to its leader the follower stops (its leader's state goes stale after 0.3 s) and falls behind...
    assert p["formation_error_rms_m"] > 1.0
    # ...and catches up once the link is back.
    assert p["reform_time_s"] is not None and 0.0 < p["reform_time_s"] < 6.0
    assert m["collisions"] == 0
