"""Several hosts: the CAN-over-UDP gateway's cannelloni framing, placement and link-partition
planning, and real fleets on network namespaces (root). Under CI=true (root there) the namespace
tests must run: they fail, never skip."""

import json
import os
import signal
import socket
import subprocess
import time
from pathlib import Path

import can
import numpy as np
import pytest
from fleet_cli import fleet_popen
from scenario_files import builtin_file

from hil import scenario
from hil.canbus.buses import BusError
from hil.canbus.gateway import FrameError, decode, encode
from hil.net.hosts import pid_of, placement
from hil.run import fleet_run
from hil.run.fault_plan import link_partitions, plan_links
from hil.run.options import GcsOptions


def test_cannelloni_framing_is_the_documented_layout() -> None:
    raw = encode(can.Message(arbitration_id=0x123, data=b"\x01\x02", is_extended_id=False), seq=7)
    assert raw == bytes([2, 0, 7, 0, 1, 0, 0, 0x01, 0x23, 2, 1, 2])  # version, DATA, seq, count; id BE, len, data
    (m,) = decode(raw)
    assert (m.arbitration_id, bytes(m.data), m.is_extended_id, m.is_fd) == (0x123, b"\x01\x02", False, False)


@pytest.mark.parametrize(
    "msg",
    [
        can.Message(arbitration_id=0x1ABCDEF0, data=b"\xff" * 8, is_extended_id=True),
        can.Message(arbitration_id=0x701, is_remote_frame=True, dlc=1, is_extended_id=False),
        can.Message(arbitration_id=0x80, data=b"", is_extended_id=False),  # SYNC: no data
        can.Message(
            arbitration_id=0x181,
            data=bytes(range(64)),
            is_fd=True,
            bitrate_switch=True,
            error_state_indicator=True,
            is_extended_id=False,
        ),  # fmt: skip
    ],
)
def test_cannelloni_round_trip(msg: can.Message) -> None:
    (back,) = decode(encode(msg, 255))
    for attr in (
        "arbitration_id",
        "is_extended_id",
        "is_remote_frame",
        "is_fd",
        "bitrate_switch",
        "error_state_indicator",
        "dlc",
    ):
        assert getattr(back, attr) == getattr(msg, attr), attr
    assert bytes(back.data) == bytes(msg.data)


@pytest.mark.parametrize(
    "raw",
    [b"", b"\x02\x00", bytes([1, 0, 0, 0, 0]), bytes([2, 1, 0, 0, 0]), bytes([2, 0, 0, 0, 1, 0, 0, 1]),
     bytes([2, 0, 0, 0, 1, 0, 0, 1, 0x23, 9]) + bytes(9), bytes([2, 0, 0, 0, 1, 0, 0, 1, 0x23, 2, 1]),
     bytes([2, 0, 0, 0, 0, 0xAA])],
)  # fmt: skip
def test_cannelloni_refuses_malformed_datagrams(raw: bytes) -> None:
    with pytest.raises(FrameError):
        decode(raw)


def test_placement_and_link_partition_plans(tmp_path: Path) -> None:
    assert placement([1, 2, 3, 4], 3) == [(1,), (2,), (3, 4)]
    with pytest.raises(BusError, match="--hosts 5"):
        placement([1, 2, 3, 4], 5)
    doc = _square_doc(
        tmp_path, 16.0, '[[network.partitions]]\nstart_s = 7.0\nend_s = 10.0\ngroups = [[1, 2], [3, 4]]\nmode = "link"\n'
    )
    sc = scenario.parse(doc, "x")
    with pytest.raises(BusError, match=r"partitions\[0\].*--hosts"):
        link_partitions(sc, "realtime", 0)
    with pytest.raises(BusError, match=r"partitions\[0\].*realtime"):
        link_partitions(sc, "lockstep", 2)
    parts = link_partitions(sc, "realtime", 2)
    assert [cut for _, cut in plan_links(parts, placement([1, 2, 3, 4], 2), [1, 2, 3, 4])] == [[1]]
    with pytest.raises(BusError, match=r"groups: host 0 \(robots \[1, 2, 3\]\) would be split"):
        plan_links(parts, [(1, 2, 3), (4,)], [1, 2, 3, 4])
    assert pid_of("cf123r0") == 123 and pid_of("cf123-h1") == 123 and pid_of("cfloop") is None


def _square_doc(tmp_path: Path, duration: float, extra: str = "") -> dict:
    import tomllib

    return tomllib.loads(builtin_file(tmp_path, "square", duration, extra).read_text())


def _needs_root() -> None:
    if os.geteuid() != 0:
        if os.environ.get("CI") == "true":
            pytest.fail("CI runs as root: the namespace tests must run there")
        pytest.skip("network namespaces need root")


def _ours(tag: str) -> list[str]:
    ns = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True).stdout
    links = subprocess.run(["ip", "-o", "link", "show"], capture_output=True, text=True).stdout
    return [line for line in (ns + links).splitlines() if tag in line]


def _write(tmp_path: Path, name: str, duration: float, extra: str = "") -> Path:
    return builtin_file(tmp_path, "square", duration, extra, file=name)


@pytest.mark.fleet
def test_three_hosts_in_lockstep_equal_one_host(tmp_path: Path) -> None:
    _needs_root()
    path = _write(tmp_path, "sq.toml", 8.0)
    sc = scenario.load(str(path))
    none = GcsOptions("none")
    one = fleet_run.run(sc, str(path), tmp_path / "one", "lockstep", "auto", gcs=none)
    # The three-host run has a ground station on loopback: the bench relays the vehicles to it.
    gcs = _GroundStation()
    three = fleet_run.run(sc, str(path), tmp_path / "three", "lockstep", "auto", gcs=GcsOptions(gcs.endpoint), hosts=3)
    gcs.stop()
    assert gcs.heartbeats == {2, 3, 4, 5}  # every vehicle (sysid = robot id + 1) reached it
    assert gcs.param_values > 0  # and the replies to its request went back to the vehicle on its host
    assert one.failure is None and three.failure is None, (one.failure, three.failure)
    ta, tb = np.load(tmp_path / "one" / "truth.npz"), np.load(tmp_path / "three" / "truth.npz")
    for rid in (1, 2, 3, 4):
        np.testing.assert_array_equal(ta[f"pose_{rid}"], tb[f"pose_{rid}"])  # the same run, bit for bit
    h = three.report["hosts"]
    assert h["n"] == 3 and sorted(sum(h["placement"].values(), [])) == [1, 2, 3, 4]
    assert all(g["refused"] == 0 and g["sent"] > 0 for g in h["gateways"])
    assert all(z["mode"] == "client" for z in _configs(tmp_path / "three"))  # each robot talks only to its router
    tag = next(iter(h["placement"])).split("-h")[0]
    assert _ours(tag) == []  # namespaces, veths and bridges gone


class _GroundStation:
    """A pymavlink ground station on 127.0.0.1: counts heartbeats per system and asks the first
    vehicle it hears for its parameter list (the answer must come back through the relay)."""

    def __init__(self) -> None:
        import threading

        from pymavlink import mavutil

        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
        sock.close()
        self.endpoint = f"127.0.0.1:{port}"
        self.conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255)
        self.heartbeats: set[int] = set()
        self.param_values = 0
        self._asked = False
        self._done = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._done.is_set():
            m = self.conn.recv_match(blocking=True, timeout=0.2)
            if m is None:
                continue
            if m.get_type() == "HEARTBEAT":
                self.heartbeats.add(m.get_srcSystem())
                if not self._asked:
                    self._asked = True
                    self.conn.mav.param_request_list_send(m.get_srcSystem(), 1)
            elif m.get_type() == "PARAM_VALUE":
                self.param_values += 1

    def stop(self) -> None:
        self._done.set()
        self._thread.join(timeout=2)
        self.conn.close()


def _configs(out: Path) -> list[dict]:
    return [json.loads(p.read_text())["zenoh"] for p in sorted((out / "config").glob("robot*.json"))]


@pytest.mark.fleet
@pytest.mark.realtime
def test_a_link_partition_takes_a_host_off_the_radio_and_heals(tmp_path: Path) -> None:
    _needs_root()
    extra = '\n[[network.partitions]]\nstart_s = 7.0\nend_s = 10.0\ngroups = [[1, 2], [3, 4]]\nmode = "link"\n'
    # 10 s after the heal: the routers' reconnection and the formation's return took 4.5 s here
    # (6 s, as this test had first, failed under load once in 15).
    path = _write(tmp_path, "sqlink.toml", 20.0, extra)
    res = fleet_run.run(scenario.load(str(path)), str(path), tmp_path / "run", "realtime", "auto",
                        gcs=GcsOptions("none"), hosts=2)  # fmt: skip
    assert res.failure is None, res.failure
    rep = res.report
    ev = rep["hosts"]["link_events"]
    assert [e["link"] for e in ev] == ["down", "up"] and ev[0]["hosts"] == [1]
    assert abs(ev[0]["sim_t_s"] - 7.0) < 0.2 and abs(ev[1]["sim_t_s"] - 10.0) < 0.2
    # Across the cut, liveliness went too (a real link, unlike the simulated radio): each robot
    # lost the other host's two robots, and got them back.
    assert all(z["lost_events"] >= 2 for z in rep["zenoh"].values())
    (part,) = rep["metrics"]["partitions"]
    assert part["reform_time_s"] is not None and rep["metrics"]["collisions"] == 0
    assert rep["metrics"]["goal_reached"] is not None
    tag = next(iter(rep["hosts"]["placement"])).split("-h")[0]
    assert _ours(tag) == []


@pytest.mark.fleet
@pytest.mark.realtime
def test_ctrl_c_with_hosts_removes_every_namespace_and_link(tmp_path: Path) -> None:
    _needs_root()
    out = tmp_path / "run"
    proc = fleet_popen("run", "square", "--hosts", "2", "--gcs", "none", "--out", out)
    tag = f"cf{proc.pid}"
    try:
        deadline = time.monotonic() + 60
        while not (out / "config").exists() and time.monotonic() < deadline:
            time.sleep(0.2)
        time.sleep(3.0)
        assert _ours(tag) != []  # it did make them
        proc.send_signal(signal.SIGINT)
        proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 1
    assert json.loads((out / "report.json").read_text())["failure"] == "interrupted (Ctrl-C)"
    assert _ours(tag) == []


@pytest.mark.realtime
def test_hosts_without_root_exit_2_and_say_so(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """As an ordinary user: the command exits 2 before anything starts. As root (CI), the same
    command with the process's euid made that of nobody, in-process (a subprocess as nobody could
    not read a checkout under /root)."""
    from hil.cli.main import main
    from hil.net import hosts

    if os.geteuid() == 0:
        monkeypatch.setattr(hosts.os, "geteuid", lambda: 65534)
    rc = main(["run", "square", "--hosts", "2", "--out", str(tmp_path / "x")])
    assert rc == 2
    assert "--hosts needs root" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()  # nothing started, nothing written
