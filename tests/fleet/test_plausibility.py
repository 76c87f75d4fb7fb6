"""Defence in depth on the neighbour exchange: implausible states are refused and counted by
reason, honest ones pass, on the guard alone and through a real zenoh link."""

from __future__ import annotations

import dataclasses
import json
import math
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import zenoh
from scenario_files import builtin_file

from firmware.io.neighbours import NeighbourLink, loopback_config
from firmware.io.plausibility import StateGuard
from firmware.io.zenoh_security import TlsFiles, apply_tls
from firmware.laws.geometry import Pose
from firmware.wire.neighbour_state import RobotState, decode, encode
from hil.run.options import GcsOptions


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
        (_s(0, 9, 0.09, 0.2), "older"),
        (_s(0, 11, 0.09, 0.2), "older"),  # numbered ahead, stamped before: a replay all the same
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


def test_a_robot_cannot_speak_for_another_and_a_restart_is_heard_at_once() -> None:
    g = StateGuard()
    assert g.check(_s(0, 1, 0.0, 0.0), 3, 0.0) == "wrong_key"
    assert g.check(_s(0, 100, 1.0, 0.0), 0, 1.0) is None
    assert g.check(_s(0, 0, 1.1, 0.0), 0, 1.1) is None  # restarted: its sequence from 0, its clock on
    assert g.check(_s(0, 5000, 1.2, 1e4), 0, 1.2) == "jump"  # but its position is still checked
    assert g.check(_s(0, 1, 1.2, 0.0), 0, 1.2) is None
    assert g.check(_s(0, 1, 1.2, 0.0), 0, 1.3) == "duplicate"


def test_a_forgery_that_beats_a_robots_first_state_is_refused_by_where_it_starts() -> None:
    """The race CI lost once: the forged leader (moved 42 m) reached robot 1 before the leader's
    first real state. With nothing accepted yet it was taken, and every real state after it
    refused (then as going back in sequence): robot 1 lost its leader for the whole run."""
    forged = _s(4, 0, 0.0, 42.0)
    real = [_s(4, k, 0.01 * k, 0.001 * k) for k in range(50)]
    blind = StateGuard(max_speed_mps=3.0)
    assert blind.check(forged, 4, 0.0) is None  # no reference: taken
    assert [blind.check(s, 4, s.stamp_s) for s in real] == ["duplicate"] + ["jump"] * 49
    g = StateGuard(max_speed_mps=3.0)
    g.anchor(4, 0.0, 0.0, 0.0)  # robot 4 starts at the origin; the receiver listens from t = 0
    assert g.check(forged, 4, 0.0) == "jump"
    assert all(g.check(s, 4, s.stamp_s) is None for s in real)
    assert g.rejected["jump"] == 1 and sum(g.rejected.values()) == 1


def test_a_copy_numbered_ahead_does_not_lock_the_real_robot_out() -> None:
    """An unmoved copy of a real state, numbered far ahead, is where the robot is, so the checks
    take it when it wins a race. Ordered by sequence number, every real state after it would be
    refused as going back; ordered by stamp, it costs the one state it copied."""
    g = StateGuard(max_speed_mps=3.0)
    real = [_s(4, k, 0.01 * k, 0.01 * k) for k in range(20)]
    assert g.check(real[0], 4, 0.0) is None
    ahead = dataclasses.replace(real[1], seq=real[1].seq + AHEAD)
    assert g.check(ahead, 4, 0.01) is None  # it beat real[1] here
    assert g.check(real[1], 4, 0.01) == "duplicate"
    assert all(g.check(s, 4, s.stamp_s) is None for s in real[2:])
    assert g.check(dataclasses.replace(real[5], seq=AHEAD), 4, 0.2) == "older"  # late, it is a replay


def test_in_lockstep_a_renumbered_state_is_no_state() -> None:
    """Lockstep stamps tick k at k x dt: a copy under any other number is refused outright."""
    g = StateGuard(max_speed_mps=3.0, tick_s=0.01)
    assert g.check(_s(4, 7, 7 * 0.01, 0.0), 4, 0.07) is None
    assert g.check(_s(4, 8 + AHEAD, 8 * 0.01, 0.0), 4, 0.08) == "wrong_tick"
    assert g.check(_s(4, 9, 8 * 0.01, 0.0), 4, 0.08) == "wrong_tick"
    assert g.check(_s(4, 8, 8 * 0.01, 0.0), 4, 0.08) is None


def test_a_late_receiver_takes_a_neighbour_once_the_reach_from_its_start_covers_it() -> None:
    """A receiver started long after its fleet (a restarted firmware): the neighbour is 20 m from
    its start, so it is refused until 3 m/s x the time since the receiver began listening, plus
    the slack, reaches that far; from then on it is heard as ever."""
    g = StateGuard(max_speed_mps=3.0)
    g.anchor(2, 0.0, 0.0, 100.0)
    at = [_s(2, 9000 + k, 100.0 + 0.5 * k, 20.0 + 0.5 * k) for k in range(40)]  # 1 m/s on, away
    verdicts = [g.check(s, 2, s.stamp_s) for s in at]
    first = verdicts.index(None)
    assert set(verdicts[:first]) == {"jump"} and all(v is None for v in verdicts[first:])
    reach = [3.0 * (s.stamp_s - 100.0) + 0.5 for s in at]
    assert first > 0 and at[first - 1].pose.x > reach[first - 1] and at[first].pose.x <= reach[first]


def test_forged_states_on_a_real_zenoh_link_are_refused() -> None:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    # robot 0 starts at the origin (robot.fleet_start): a first state far from it is no reference
    link = NeighbourLink("plaus", 1, [f"tcp/127.0.0.1:{port}"], [], max_speed_mps=3.0, starts={0: (0.0, 0.0)})
    forger = zenoh.open(loopback_config([], [f"tcp/127.0.0.1:{port}"]))
    try:
        time.sleep(0.5)
        put = forger.declare_publisher("fleet/plaus/robot/0/state")
        now = time.time()
        put.put(encode(_s(0, 0, now, 42.0)))  # robot 0's first state, spoken for it first: 42 m off
        put.put(encode(_s(0, 1, now, 0.0)))  # its first honest-looking state
        put.put(encode(_s(0, 2, now + 0.01, 42.0)))  # moved 42 m in 10 ms
        put.put(encode(_s(2, 3, now + 0.01, 0.0)))  # robot 2 on robot 0's key
        put.put(encode(_s(0, 4, now + 60.0, 0.0)))  # from the future
        put.put(encode(_s(0, 1_000_005, now + 0.02, 0.0)))  # not moved, numbered far ahead: taken
        put.put(encode(_s(0, 6, now + 0.03, 0.01)))  # and the robot's own next state is still heard
        deadline = time.monotonic() + 3.0
        while (sum(link.stats.refused.values()) < 4 or link.stats.received < 3) and time.monotonic() < deadline:
            link.latest()
            time.sleep(0.02)
        assert link.stats.refused["jump"] == 2 and link.stats.refused["wrong_key"] == 1 and link.stats.refused["future"] == 1
        assert link.stats.received == 3 and sum(link.stats.refused.values()) == 4
        assert (link.latest()[0].seq, link.latest()[0].pose.x) == (6, 0.01) and 2 not in link.latest()
    finally:
        forger.close()
        link.close()


def _short_square(tmp_path: Path) -> tuple[Any, Path]:

    from hil import scenario

    path = builtin_file(tmp_path, "square", 8.0)
    return scenario.load(str(path)), path


AHEAD = 1_000_000  # the forged leader's sequence numbers: beyond any the real one reaches in a test


class Forger:
    """Issue 10's attack from outside: a process of its own opens a zenoh session to every
    robot's listen endpoint (read from the run's config files, as anyone on the network could
    find the ports) and re-publishes every state of the leader (robot 4) moved 42 m, on the
    leader's key, and robot 2's states on robot 3's key. The forged leader is numbered far ahead
    of the real one; in lockstep, where tick k is stamped k x dt, that alone refuses it
    (wrong_tick). Before the leader's first state it also speaks for it first: the leader's
    first state (sequence 0, stamp 0), its start moved 42 m, again and again until the real
    leader is heard (the race CI once lost, made likely: only the receivers the forger is already
    connected to get these): with nothing accepted yet, only the jump from where the leader starts
    refuses that. ``creds``: None (plain tcp), "none" (TLS without a certificate), or a robot id
    whose stolen certificate and key it uses."""

    def __init__(self, run_dir: Path, creds: int | str | None) -> None:
        self.run_dir, self.creds = run_dir, creds
        self.heard = 0
        self.forged = {"leader": 0, "as_3": 0, "first": 0}
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._attack)  # its own thread: the bench needs the main one

    def _config(self, docs: list[dict[str, Any]]) -> zenoh.Config:
        eps = [ep for d in docs for ep in d["zenoh"]["listen"]]
        if self.creds is None:
            return loopback_config([], [e.replace("tls/", "tcp/") for e in eps])
        c = loopback_config([], eps)
        k = self.run_dir / "keys"
        if self.creds == "none":  # TLS, trusting the fleet's CA, but with no certificate of its own
            c.insert_json5("transport/link/tls", json.dumps({"root_ca_certificate": str(k / "ca.pem")}))
        else:
            apply_tls(c, TlsFiles(str(k / "ca.pem"), str(k / f"robot{self.creds}.pem"), str(k / f"robot{self.creds}.key")))
        return c

    def _attack(self) -> None:
        cfg = self.run_dir / "config"
        while not (cfg / "robot4.json").exists() and not self.stop.is_set():
            time.sleep(0.05)
        if self.stop.is_set():
            return
        time.sleep(0.2)  # the files are written before each firmware starts; be sure they are complete
        docs = [json.loads((cfg / f"robot{rid}.json").read_text()) for rid in (1, 2, 3, 4)]
        prefix = f"fleet/{docs[0]['zenoh']['fleet']}/robot"
        attacker = zenoh.open(self._config(docs))
        remote = zenoh.Locality.REMOTE  # its own forgeries are not heard back and forged again
        pub4 = attacker.declare_publisher(f"{prefix}/4/state", allowed_destination=remote)
        pub3 = attacker.declare_publisher(f"{prefix}/3/state", allowed_destination=remote)

        def forge(sample: zenoh.Sample) -> None:
            self.heard += 1
            s = decode(bytes(sample.payload.to_bytes()))
            if str(sample.key_expr).endswith("/4/state"):
                moved = Pose(s.pose.x + 42.0, s.pose.y, s.pose.heading)
                pub4.put(encode(dataclasses.replace(s, seq=s.seq + AHEAD, pose=moved)))
                self.forged["leader"] += 1
            elif str(sample.key_expr).endswith("/2/state"):
                pub3.put(encode(s))
                self.forged["as_3"] += 1

        sub = attacker.declare_subscriber(f"{prefix}/*/state", forge, allowed_origin=remote)
        x, y, h = docs[3]["robot"]["pose"]
        first = RobotState(4, 0, 0.0, Pose(x + 42.0, y, h), 0.0, 0.0, "leader", (x + 42.0, y), (0.0, 0.0))
        while self.forged["leader"] == 0 and not self.stop.wait(0.01):  # until the real leader speaks
            pub4.put(encode(first))
            self.forged["first"] += 1
        self.stop.wait()
        sub.undeclare()
        attacker.close()

    def __enter__(self) -> Forger:
        self.thread.start()
        return self

    def __exit__(self, *_: object) -> None:
        self.stop.set()
        self.thread.join(timeout=10)


def _same_trajectories(a_dir: Path, b_dir: Path) -> None:
    a, b = np.load(a_dir / "truth.npz"), np.load(b_dir / "truth.npz")
    for rid in (1, 2, 3, 4):
        np.testing.assert_array_equal(a[f"pose_{rid}"], b[f"pose_{rid}"])


@pytest.mark.fleet
def test_the_forged_leader_attack_changes_nothing(tmp_path) -> None:
    """With --insecure anyone can publish, and the plausibility checks are all that stands: in
    lockstep the attacked run must be the clean (secure) run bit for bit, and the robots count
    what they refused."""
    from hil.run import fleet_run

    sc, path = _short_square(tmp_path)
    none = GcsOptions("none")
    clean = fleet_run.run(sc, str(path), tmp_path / "clean", "lockstep", "auto", gcs=none)
    assert clean.failure is None, clean.failure
    assert clean.report["security"]["zenoh"].startswith("mutual TLS")
    with Forger(tmp_path / "attacked", None) as forger:
        res = fleet_run.run(sc, str(path), tmp_path / "attacked", "lockstep", "auto", gcs=none, insecure=True)
    assert res.failure is None, res.failure
    assert res.report["security"]["zenoh"].startswith("insecure")
    assert forger.forged["leader"] > 100 and forger.forged["as_3"] > 100 and forger.forged["first"] > 0  # the attack did run
    _same_trajectories(tmp_path / "clean", tmp_path / "attacked")
    refused = {rid: z["refused"] for rid, z in res.report["zenoh"].items()}
    # Every robot but the leader refused the renumbered copies as no tick's state. The forged first
    # states are refused as jumps by those they reach before the real one; which those are is the
    # forger's connections' race with the fleet's start (test_forged_states_on_a_real_zenoh_link_
    # are_refused runs it without the race), so they are not counted here.
    assert all(r["wrong_tick"] > 0 for rid, r in refused.items() if rid != "4"), refused
    # robot 2's own state on robot 3's key: refused by everyone who hears that key (robot 3's
    # out-neighbours: firmware.io.neighbours) but robot 2, which ignores its own id
    hears_3 = {str(r.id) for r in sc.robots if 3 in sc.in_neighbours(r.id) and r.id != 2}
    assert hears_3 and all(refused[rid]["wrong_key"] > 0 for rid in hears_3), refused

    # Secure (the default): an outsider on plain tcp and one on TLS without a certificate do not
    # get in at all; one holding robot 2's stolen key gets in as robot 2, hears the fleet, but
    # every robot's access control drops its puts on robot 4's and robot 3's keys before they
    # are decoded, so nothing reaches even the plausibility checks.
    with Forger(tmp_path / "secure", None) as plain, Forger(tmp_path / "secure", "none") as anon, \
            Forger(tmp_path / "secure", 2) as insider:  # fmt: skip
        sec = fleet_run.run(sc, str(path), tmp_path / "secure", "lockstep", "auto", gcs=none)
    assert sec.failure is None, sec.failure
    assert plain.heard == 0 and anon.heard == 0
    assert insider.forged["leader"] > 100 and insider.forged["as_3"] > 100
    _same_trajectories(tmp_path / "clean", tmp_path / "secure")
    assert all(sum(z["refused"].values()) == 0 and z["rejected"] == 0 for z in sec.report["zenoh"].values())
    assert all(z["received"] == clean.report["zenoh"][rid]["received"] for rid, z in sec.report["zenoh"].items())
