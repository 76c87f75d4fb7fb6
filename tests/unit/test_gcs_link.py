"""One vehicle's ground-station link on loopback UDP, without a fleet: streams and their
intervals, requested messages, GUIDED goals, missions with progress, and signing. The vehicle's
loop is played by the test: it calls poll() and telemetry() with explicit time."""

import threading
from collections.abc import Iterator

import pytest
from fleet_cli import FleetRun
from pymavlink.dialects.v20 import common as M

from firmware.control.controllers.apf import ApfGains
from firmware.control.controllers.consensus import ConsensusGains
from firmware.gcs.datum import DEFAULT_DATUM, Datum
from firmware.gcs.link import CAPABILITIES, GroundStationLink
from firmware.gcs.mission import Waypoint
from firmware.gcs.signing import key_from_passphrase, robot_passphrase
from firmware.laws.geometry import Pose
from hil.gcs.client import GcsError, GroundStation
from hil.net.ports import free_ports

DATUM = Datum(*DEFAULT_DATUM)
KEY = key_from_passphrase("consensus-fleet test key")


class Vehicle:
    """The link, with a thread that answers whatever comes in (as the firmware's tick would)."""

    def __init__(self, link: GroundStationLink) -> None:
        self.link = link
        self.lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._serve, daemon=True)
        self._thread.start()

    def _serve(self) -> None:
        import select

        while not self._stop.is_set():
            if select.select([self.link.sock], [], [], 0.02)[0]:
                with self.lock:
                    self.link.poll()

    def tick(self, t: float, pose: Pose, formation_error: float | None = None) -> None:
        with self.lock:
            self.link.telemetry(t, pose, 0.0, 0.0, None, lambda: formation_error)

    def close(self) -> None:
        self._stop.set()
        self._thread.join()
        self.link.close()


def make(
    robot_id: int, gains: object, route: list[Waypoint] | None, key: bytes | None = None
) -> Iterator[tuple[GroundStation, Vehicle]]:
    (port,) = free_ports(1)
    gs = GroundStation(f"udpin:127.0.0.1:{port}", signing_key=key)
    v = Vehicle(GroundStationLink(robot_id, "127.0.0.1", port, gains, route=route, datum=DATUM, signing_key=key))
    v.tick(0.0, Pose(0.0, 0.0, 0.0))
    gs.wait_vehicles([robot_id + 1], 2.0)
    try:
        yield gs, v
    finally:
        v.close()
        gs.close()


@pytest.fixture
def leader() -> Iterator[tuple[GroundStation, Vehicle]]:
    yield from make(4, ApfGains(), [Waypoint(20.0, 20.0)])


@pytest.fixture
def follower() -> Iterator[tuple[GroundStation, Vehicle]]:
    yield from make(1, ConsensusGains(), None)


def test_first_tick_streams_and_the_origin(leader: tuple[GroundStation, Vehicle]) -> None:
    gs, v = leader
    v.tick(0.5, Pose(3.0, 4.0, 0.0))
    gs.pump(0.3)
    kinds = {m.get_type() for m in gs.messages if m.get_srcSystem() == 5}
    assert {"HEARTBEAT", "SYS_STATUS", "ATTITUDE", "LOCAL_POSITION_NED", "GLOBAL_POSITION_INT", "MISSION_CURRENT",
            "GPS_GLOBAL_ORIGIN", "HOME_POSITION"} <= kinds  # fmt: skip
    origin = next(m for m in gs.messages if m.get_type() == "GPS_GLOBAL_ORIGIN")
    assert (origin.latitude, origin.longitude) == (round(DATUM.lat_deg * 1e7), round(DATUM.lon_deg * 1e7))
    lp = [m for m in gs.messages if m.get_type() == "LOCAL_POSITION_NED"][-1]
    assert (lp.x, lp.y) == pytest.approx((4.0, 3.0))  # NED: north first
    assert "NAMED_VALUE_FLOAT" not in kinds  # the leader has no formation error to show


def test_requested_messages_and_intervals(leader: tuple[GroundStation, Vehicle]) -> None:
    gs, v = leader
    assert gs.command(5, M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION) == M.MAV_RESULT_ACCEPTED
    av = gs.wait(gs.of(5, "AUTOPILOT_VERSION"), 2.0, since=0)
    assert av.capabilities == CAPABILITIES
    assert av.capabilities & M.MAV_PROTOCOL_CAPABILITY_MAVLINK2 and av.capabilities & M.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    assert not av.capabilities & (M.MAV_PROTOCOL_CAPABILITY_FTP | M.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE)
    from importlib import metadata

    major, minor, patch = (int(x) for x in metadata.version("consensus-fleet").split(".")[:3])
    assert av.flight_sw_version == (major << 24) | (minor << 16) | (patch << 8) | 255  # the package's own version, released
    assert av.uid == 5
    assert gs.command(5, M.MAV_CMD_REQUEST_MESSAGE, 9999) == M.MAV_RESULT_DENIED

    gp = M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT
    assert gs.command(5, M.MAV_CMD_SET_MESSAGE_INTERVAL, gp, 500_000) == M.MAV_RESULT_ACCEPTED
    assert gs.command(5, M.MAV_CMD_GET_MESSAGE_INTERVAL, gp) == M.MAV_RESULT_ACCEPTED
    assert gs.wait(gs.of(5, "MESSAGE_INTERVAL"), 2.0, since=0).interval_us == 500_000
    mark = len(gs.messages)
    for k in range(1, 201):  # two seconds of a 100 Hz loop
        v.tick(k * 0.01, Pose(0.0, 0.0, 0.0))
    gs.pump(0.3)
    counts = {kind: sum(1 for m in gs.messages[mark:] if m.get_type() == kind) for kind in ("GLOBAL_POSITION_INT", "ATTITUDE")}
    assert counts == {"GLOBAL_POSITION_INT": 4, "ATTITUDE": 20}
    assert gs.command(5, M.MAV_CMD_SET_MESSAGE_INTERVAL, 9999, 1000) == M.MAV_RESULT_DENIED


def test_guided_goal_is_taken_and_echoed_only_in_guided(
    leader: tuple[GroundStation, Vehicle], follower: tuple[GroundStation, Vehicle]
) -> None:
    gs, v = leader
    ignore = 0b0000_1101_1111_1000
    gs.send(
        gs.conn.mav.set_position_target_local_ned_encode(
            0, 5, 1, M.MAV_FRAME_LOCAL_NED, ignore, 9.0, 2.0, 0, 0, 0, 0, 0, 0, 0, 0, 0
        )
    )
    gs.pump(0.3)
    with v.lock:
        assert v.link.take_route() is None  # FORMATION: a position target is not a command here
    echo = gs.goal(5, east=2.0, north=9.0)
    assert (echo.x, echo.y) == pytest.approx((9.0, 2.0))
    with v.lock:
        assert v.link.vehicle.mode == 2
        assert v.link.take_route() == [Waypoint(2.0, 9.0)]
    gs_f, _ = follower
    assert gs_f.set_mode(2, "guided") == M.MAV_RESULT_DENIED  # a follower's path is the formation's
    with pytest.raises(GcsError, match="refused GUIDED"):
        gs_f.goal(2, 1.0, 1.0)


def test_mission_upload_drives_the_route_and_reports_progress(leader: tuple[GroundStation, Vehicle]) -> None:
    gs, v = leader
    (initial,) = gs.download_mission(5)  # the scenario's route, as a station shows it
    assert DATUM.to_local(initial.x / 1e7, initial.y / 1e7) == pytest.approx((20.0, 20.0), abs=0.02)
    items = [gs.waypoint_item(5, 0, DATUM, 5.0, 0.0), gs.waypoint_item(5, 1, DATUM, 5.0, 5.0, acceptance_m=0.3)]
    assert gs.upload_mission(5, items) == M.MAV_MISSION_ACCEPTED
    with v.lock:
        route = v.link.take_route()
    assert route is not None and [(round(w.x, 2), round(w.y, 2)) for w in route] == [(5.0, 0.0), (5.0, 5.0)]
    assert [(m.x, m.y) for m in gs.download_mission(5)] == [(m.x, m.y) for m in items]
    for k, (x, y) in enumerate([(2.0, 0.0), (4.7, 0.0), (5.0, 2.0), (5.0, 4.8)]):
        v.tick(1.0 + k, Pose(x, y, 0.0))
    gs.pump(0.3)
    assert [m.seq for m in gs.messages if m.get_type() == "MISSION_ITEM_REACHED"] == [0, 1]
    cur = [m for m in gs.messages if m.get_type() == "MISSION_CURRENT"][-1]
    assert (cur.total, cur.mission_state) == (2, M.MISSION_STATE_COMPLETE)
    # Restart at item 1: the route is the rest of the mission.
    assert gs.command(5, M.MAV_CMD_DO_SET_MISSION_CURRENT, 1) == M.MAV_RESULT_ACCEPTED
    with v.lock:
        assert [(round(w.x, 2), round(w.y, 2)) for w in v.link.take_route() or []] == [(5.0, 5.0)]
    assert gs.command(5, M.MAV_CMD_DO_SET_MISSION_CURRENT, 5) == M.MAV_RESULT_DENIED


def test_followers_show_their_formation_error(follower: tuple[GroundStation, Vehicle]) -> None:
    gs, v = follower
    v.tick(1.0, Pose(0.0, 0.0, 0.0), formation_error=0.42)
    nv = gs.wait(gs.of(2, "NAMED_VALUE_FLOAT"), 2.0, since=0)
    assert nv.name == "FORM_ERR" and nv.value == pytest.approx(0.42)
    items = [gs.waypoint_item(2, 0, DATUM, 1.0, 1.0)]
    assert gs.upload_mission(2, items) == M.MAV_MISSION_UNSUPPORTED


def test_signed_link_refuses_unsigned_and_badly_signed_commands() -> None:
    for gs, v in make(4, ApfGains(), [Waypoint(20.0, 20.0)], key=KEY):
        assert gs.arm(5, False) == M.MAV_RESULT_ACCEPTED  # signed by the right key: obeyed
        ack = next(m for m in gs.messages if m.get_type() == "COMMAND_ACK")
        assert ack._signed  # and the vehicle signs what it sends
        port = gs.conn.port.getsockname()[1]
        gs.close()
        for key in (None, key_from_passphrase("not the key")):
            intruder = GroundStation(f"udpin:127.0.0.1:{port}", signing_key=key)
            v.tick(2.0, Pose(0.0, 0.0, 0.0))  # the vehicle's heartbeat tells the intruder where it is
            intruder.wait_vehicles([5], 2.0) if key is None else intruder.pump(0.5)
            with pytest.raises(GcsError):
                intruder.command(5, M.MAV_CMD_COMPONENT_ARM_DISARM, 1.0, timeout=0.4)
            intruder.close()
        with v.lock:
            assert not v.link.vehicle.armed
            assert v.link.stats.refused_unsigned >= 3 and v.link.stats.bad_signatures >= 3
        gs.conn = GroundStation(f"udpin:127.0.0.1:{port}").conn  # so make()'s cleanup closes a live socket


def test_per_robot_keys_replays_refused_and_setup_signing_never_taken() -> None:
    """Each vehicle's key derives from the fleet secret and its sysid: a ground station holding
    the secret talks to it; robot 3's key does not move robot 4. A captured signed command sent
    again is refused as a replay; a forged packet with a far-future timestamp does not lock the
    ground station out (pymavlink's own check would have let it); SETUP_SIGNING is refused."""
    import socket

    from pymavlink.dialects.v20 import common as mavlink

    secret = "0f" * 32
    own = key_from_passphrase(robot_passphrase(secret, 4))
    (port,) = free_ports(1)
    gs = GroundStation(f"udpin:127.0.0.1:{port}", fleet_secret=secret)
    v = Vehicle(GroundStationLink(4, "127.0.0.1", port, ApfGains(), route=[Waypoint(20.0, 20.0)], datum=DATUM, signing_key=own))
    raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        v.tick(0.0, Pose(0.0, 0.0, 0.0))
        gs.wait_vehicles([5], 2.0)
        vehicle_addr = ("127.0.0.1", v.link.sock.getsockname()[1])

        def signed(key: bytes, armed: float, stamp: int | None = None) -> bytes:
            mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
            mav.signing.secret_key, mav.signing.sign_outgoing = key, True
            mav.signing.timestamp = stamp if stamp is not None else gs.conn.mav.signing.timestamp + 1000
            return mav.command_long_encode(5, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, armed, 0, 0, 0, 0, 0, 0).pack(mav)

        def send_and_settle(buf: bytes) -> None:
            raw.sendto(buf, vehicle_addr)
            gs.pump(0.3)

        capture = signed(own, 1.0)
        send_and_settle(capture)
        assert v.link.vehicle.armed and v.link.stats.commands == 1
        assert gs.arm(5, False) == M.MAV_RESULT_ACCEPTED  # the owner disarms it
        send_and_settle(capture)  # the captured "arm" again, bit for bit
        assert not v.link.vehicle.armed and v.link.stats.replayed == 1 and v.link.stats.commands == 2
        send_and_settle(signed(key_from_passphrase(robot_passphrase(secret, 3)), 1.0))  # robot 3's key
        assert not v.link.vehicle.armed and v.link.stats.bad_signatures == 1
        send_and_settle(signed(b"\x01" * 32, 1.0, stamp=2**47))  # forged, far in the future
        assert v.link.stats.bad_signatures == 2
        assert gs.arm(5, True) == M.MAV_RESULT_ACCEPTED  # the owner's next, genuine command still counts

        setup = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
        setup.signing.secret_key, setup.signing.sign_outgoing = own, True
        setup.signing.timestamp = gs.conn.mav.signing.timestamp + 5000
        mark = len(gs.messages)
        send_and_settle(setup.setup_signing_encode(5, 1, b"\x02" * 32, 0).pack(setup))
        assert v.link.stats.setup_signing_refused == 1
        assert any(m.get_type() == "STATUSTEXT" and "SETUP_SIGNING refused" in m.text for m in gs.messages[mark:])
        assert v.link.mav.signing.secret_key == own and gs.arm(5, False) == M.MAV_RESULT_ACCEPTED  # the key did not change
        assert gs.signatures.total() == 0  # everything the vehicle sent was signed with its own key
    finally:
        raw.close()
        v.close()
        gs.close()


def test_fleet_gcs_interactive_prompt_reports_errors_and_quits(fleet: FleetRun) -> None:

    (port,) = free_ports(1)
    r = fleet("gcs", "--connect", f"udpin:127.0.0.1:{port}", "--wait", "0.2", input="arm 9\nmode x\nbogus\nquit\n", timeout=60)
    assert r.returncode == 0
    assert "robot 9 not heard" in r.stderr and "usage: mode ROBOT" in r.stderr and "unknown action 'bogus'" in r.stderr
    assert r.stdout.count("sysid") == 4  # the (empty) vehicle table before each prompt


def test_a_realtime_tlog_goes_to_its_sink_whole_and_in_order_never_written_by_the_loop(tmp_path) -> None:
    """A realtime link with a sink (the firmware's statistics writer) never writes its tlog on the
    loop's thread, not even past the 64 kB it gathers between two hand-overs; what the sink got,
    then what close wrote, is every record in order, as pymavlink reads it."""
    from pymavlink import mavutil

    (port,) = free_ports(1)
    tlog = tmp_path / "robot1.tlog"
    link = GroundStationLink(1, "127.0.0.1", port, ConsensusGains(), tlog=tlog)
    handed: list[tuple[object, bytes]] = []
    link.tlog_to(lambda f, data: handed.append((f, data)))
    for k in range(6000):  # 29 bytes a record: 174 kB, over TLOG_PENDING_MAX twice
        link.send(link.mav.heartbeat_encode(M.MAV_TYPE_GROUND_ROVER, M.MAV_AUTOPILOT_GENERIC, 0, k, 0))
    assert tlog.stat().st_size == 0 and len(handed) >= 2
    link.flush_tlog()
    for f, data in handed:  # the sink's writer writes what it was handed, in order
        f.write(data)
    link.send(link.mav.heartbeat_encode(M.MAV_TYPE_GROUND_ROVER, M.MAV_AUTOPILOT_GENERIC, 0, 6000, 0))
    link.close()  # the sink is dropped at close: the last record written by the link itself
    mlog = mavutil.mavlink_connection(str(tlog))
    seen = []
    while (m := mlog.recv_match(type="HEARTBEAT")) is not None:
        seen.append(m.custom_mode)
    assert seen == list(range(6001))
