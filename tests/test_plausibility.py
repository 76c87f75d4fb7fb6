"""Defence in depth on the neighbour exchange: implausible states are refused and counted by
reason, honest ones pass, on the guard alone and through a real zenoh link."""

import math
import time

import pytest
import zenoh

from firmware.io.neighbours import NeighbourLink, loopback_config
from firmware.io.plausibility import StateGuard
from firmware.laws.geometry import Pose
from firmware.wire.neighbour_state import RobotState, encode


def _s(rid: int, seq: int, t: float, x: float, y: float = 0.0) -> RobotState:
    return RobotState(rid, seq, t, Pose(x, y, 0.0), 1.0, 0.0, "leader", (x, y), (1.0, 0.0))


def test_an_honest_sequence_passes() -> None:
    g = StateGuard(max_speed_mps=3.0)
    assert all(g.check(_s(0, k, 0.01 * k, 0.02 * k), 0, 0.01 * k) is None for k in range(500))
    assert sum(g.rejected.values()) == 0


@pytest.mark.parametrize(
    "bad, reason",
    [
        (_s(0, 11, 0.11, 42.0), "jump"),  # the forged leader of issue 10: the real state moved 42 m
        (_s(0, 9, 0.09, 0.2), "seq_back"),
        (_s(0, 10, 0.10, 0.2), "duplicate"),
        (_s(0, 11, 5.0, 0.2), "future"),
        (_s(0, 11, 0.11, math.nan), "non_finite"),
        (RobotState(0, 11, 0.11, Pose(0.2, 0.0, math.inf), 1.0, 0.0, "leader", (0.2, 0.0), (1.0, 0.0)), "non_finite"),
    ],
)
def test_implausible_states_are_refused_by_reason(bad: RobotState, reason: str) -> None:
    g = StateGuard(max_speed_mps=3.0)
    assert g.check(_s(0, 10, 0.10, 0.2), 0, 0.1) is None
    assert g.check(bad, 0, 0.11) == reason and g.rejected[reason] == 1
    assert g.check(_s(0, 11, 0.11, 0.23), 0, 0.11) is None  # the reference was not moved by it


def test_a_robot_cannot_speak_for_another_and_a_restart_is_forgiven() -> None:
    g = StateGuard()
    assert g.check(_s(0, 1, 0.0, 0.0), 3, 0.0) == "wrong_key"
    assert g.check(_s(0, 100, 1.0, 0.0), 0, 1.0) is None
    assert g.check(_s(0, 0, 1.1, 0.0), 0, 1.1) == "seq_back"
    g.forget(0)  # its liveliness went: a new process starts from 0
    assert g.check(_s(0, 0, 1.2, 0.0), 0, 1.2) is None


def test_forged_states_on_a_real_zenoh_link_are_refused() -> None:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    link = NeighbourLink("plaus", 1, [f"tcp/127.0.0.1:{port}"], [], max_speed_mps=3.0)
    forger = zenoh.open(loopback_config([], [f"tcp/127.0.0.1:{port}"]))
    try:
        time.sleep(0.5)
        put = forger.declare_publisher("fleet/plaus/robot/0/state")
        now = time.time()
        put.put(encode(_s(0, 1, now, 0.0)))  # a first, honest-looking state
        put.put(encode(_s(0, 2, now + 0.01, 42.0)))  # moved 42 m in 10 ms
        put.put(encode(_s(2, 3, now + 0.01, 0.0)))  # robot 2 on robot 0's key
        put.put(encode(_s(0, 4, now + 60.0, 0.0)))  # from the future
        deadline = time.monotonic() + 3.0
        while sum(link.stats.refused.values()) < 3 and time.monotonic() < deadline:
            link.latest()
            time.sleep(0.02)
        assert link.stats.refused["jump"] == 1 and link.stats.refused["wrong_key"] == 1 and link.stats.refused["future"] == 1
        assert link.latest()[0].pose.x == 0.0 and 2 not in link.latest()
    finally:
        forger.close()
        link.close()


@pytest.mark.fleet
def test_the_forged_leader_attack_changes_nothing(tmp_path) -> None:
    """Issue 10's attack, from outside: a process of its own opens a zenoh session to robot 1's
    listen endpoint and re-publishes every state of the leader (robot 4) moved 42 m, on the
    leader's key, and robot 2's states on robot 3's key. In lockstep the attacked run must be the
    clean run bit for bit, and the robots count what they refused."""
    import json
    import threading
    from importlib import resources

    import numpy as np

    from firmware.wire.neighbour_state import decode
    from hil import fleet_run, scenario

    text = resources.files("hil.scenarios").joinpath("square.toml").read_text().replace("duration_s = 130.0", "duration_s = 8.0")
    path = tmp_path / "sq.toml"
    path.write_text(text)
    sc = scenario.load(str(path))
    none = fleet_run.GcsOptions("none")
    clean = fleet_run.run(sc, str(path), tmp_path / "clean", "lockstep", "auto", gcs=none)
    assert clean.failure is None, clean.failure
    forged = {"leader": 0, "as_3": 0}
    stop = threading.Event()

    def attack() -> None:  # from its own thread: the bench must run in the main one (signals)
        cfg = tmp_path / "attacked" / "config" / "robot1.json"
        while not cfg.exists() and not stop.is_set():
            time.sleep(0.05)
        if stop.is_set():
            return
        last = tmp_path / "attacked" / "config" / "robot4.json"
        while not last.exists() and not stop.is_set():
            time.sleep(0.05)
        time.sleep(0.2)  # the files are written before each firmware starts; be sure they are complete
        docs = [json.loads((cfg.parent / f"robot{rid}.json").read_text()) for rid in (1, 2, 3, 4)]
        prefix = f"fleet/{docs[0]['zenoh']['fleet']}/robot"
        # connected to every robot's listen endpoint, as anyone on the network can be
        attacker = zenoh.open(loopback_config([], [ep for d in docs for ep in d["zenoh"]["listen"]]))
        remote = zenoh.Locality.REMOTE  # its own forgeries are not heard back and forged again
        pub4 = attacker.declare_publisher(f"{prefix}/4/state", allowed_destination=remote)
        pub3 = attacker.declare_publisher(f"{prefix}/3/state", allowed_destination=remote)

        def forge(sample: zenoh.Sample) -> None:
            s = decode(bytes(sample.payload.to_bytes()))
            if str(sample.key_expr).endswith("/4/state"):
                moved = Pose(s.pose.x + 42.0, s.pose.y, s.pose.heading)
                pub4.put(
                    encode(RobotState(s.robot_id, s.seq, s.stamp_s, moved, s.v, s.omega, s.role, s.ref_position, s.ref_velocity))
                )
                forged["leader"] += 1
            elif str(sample.key_expr).endswith("/2/state"):
                pub3.put(encode(s))
                forged["as_3"] += 1

        sub = attacker.declare_subscriber(f"{prefix}/*/state", forge, allowed_origin=remote)
        stop.wait()
        sub.undeclare()
        attacker.close()

    attacker = threading.Thread(target=attack)
    attacker.start()
    try:
        res = fleet_run.run(sc, str(path), tmp_path / "attacked", "lockstep", "auto", gcs=none)
    finally:
        stop.set()
        attacker.join(timeout=10)
    assert res.failure is None, res.failure
    assert forged["leader"] > 100 and forged["as_3"] > 100  # the attack did run
    a, b = np.load(tmp_path / "clean" / "truth.npz"), np.load(tmp_path / "attacked" / "truth.npz")
    for rid in (1, 2, 3, 4):
        np.testing.assert_array_equal(a[f"pose_{rid}"], b[f"pose_{rid}"])
    refused = {rid: z["refused"] for rid, z in res.report["zenoh"].items()}
    assert all(r["jump"] > 0 for rid, r in refused.items() if rid != "4")  # every robot but the leader saw it
    # robot 2's own state on robot 3's key: refused by everyone but robot 2 (which ignores its own id)
    assert all(r["wrong_key"] > 0 for rid, r in refused.items() if rid != "2"), refused
