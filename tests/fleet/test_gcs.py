"""A pymavlink ground station against a running fleet: every robot a vehicle, parameters synced
and tuned live (bad values refused), commands acknowledged, disarm stops the robot."""

import math
import socket
from pathlib import Path

import pytest
from fleet_cli import FleetRun
from pymavlink.dialects.v20 import common as mavlink

from firmware.control.controllers.enhanced import EnhancedGains
from firmware.gcs.datum import DEFAULT_DATUM, Datum
from hil import scenario
from hil.gcs.client import GroundStation
from hil.net.ports import free_ports
from hil.run import fleet_run
from hil.run.options import GcsOptions

pytestmark = pytest.mark.fleet


@pytest.mark.realtime
def test_ground_station_sees_tunes_and_commands_the_fleet(tmp_path: Path) -> None:
    (port,) = free_ports(1)
    gcs = GroundStation(f"udpin:127.0.0.1:{port}")
    sc = scenario.load("exp3-enhanced")
    bench = fleet_run.Bench(sc, "exp3-enhanced", tmp_path, "realtime", "auto", gcs=GcsOptions(f"127.0.0.1:{port}"))
    try:
        bench.start()
        # Every robot is a vehicle: sysid = id + 1, a ground rover, armed, FORMATION mode.
        for sysid in (1, 2):
            hb = gcs.wait(lambda m, s=sysid: m.get_type() == "HEARTBEAT" and m.get_srcSystem() == s)
            assert hb.type == mavlink.MAV_TYPE_GROUND_ROVER and hb.autopilot == mavlink.MAV_AUTOPILOT_GENERIC
            assert hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED and hb.custom_mode == 1
        gp = gcs.wait(lambda m: m.get_type() == "GLOBAL_POSITION_INT" and m.get_srcSystem() == 2)
        assert abs(gp.lat / 1e7 - DEFAULT_DATUM[0]) < 0.01 and abs(gp.lon / 1e7 - DEFAULT_DATUM[1]) < 0.01

        # Full parameter sync of the follower.
        got = gcs.params(2)
        assert set(got) == {"K_V", "K_OMEGA", "K_THETA", "MIN_SPEED_MPS"}
        assert got["K_V"] == pytest.approx(EnhancedGains().k_v)
        assert gcs.set_param(2, "K_V", 5.0) == pytest.approx(5.0)  # changed live
        assert gcs.set_param(2, "K_V", math.nan) == pytest.approx(5.0)  # refused: the old value comes back
        assert gcs.set_param(2, "K_V", -1.0) == pytest.approx(5.0)  # out of bounds: refused
        assert gcs.params(2)["K_V"] == pytest.approx(5.0)

        # Every COMMAND_LONG is acknowledged; an unknown one as UNSUPPORTED, a bad one DENIED.
        assert gcs.command(2, mavlink.MAV_CMD_NAV_LAND) == mavlink.MAV_RESULT_UNSUPPORTED
        assert gcs.set_mode(2, 7) == mavlink.MAV_RESULT_DENIED
        assert gcs.command(2, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0.5) == mavlink.MAV_RESULT_DENIED

        # Disarm: acknowledged, shown in the heartbeat, and the robot stops.
        assert gcs.arm(2, False) == mavlink.MAV_RESULT_ACCEPTED
        gcs.wait(
            lambda m: (
                m.get_type() == "HEARTBEAT" and m.get_srcSystem() == 2 and not m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
            )
        )
        gcs.pump(1.0)
        lp = gcs.wait(lambda m: m.get_type() == "LOCAL_POSITION_NED" and m.get_srcSystem() == 2)
        assert math.hypot(lp.vx, lp.vy) < 0.05
        lead = gcs.wait(lambda m: m.get_type() == "LOCAL_POSITION_NED" and m.get_srcSystem() == 1)
        assert math.hypot(lead.vx, lead.vy) > 3.0  # the leader, still armed, keeps driving at 4 m/s
        # Armed again, the follower drives again.
        assert gcs.arm(2, True) == mavlink.MAV_RESULT_ACCEPTED
        gcs.wait(lambda m: gcs.of(2, "LOCAL_POSITION_NED")(m) and math.hypot(m.vx, m.vy) > 1.0, 5.0)
    finally:
        bench.stop()
        gcs.close()
    # The ground-station traffic was recorded, readable by pymavlink's tools.
    from pymavlink import mavutil

    log = mavutil.mavlink_connection(str(tmp_path / "mavlink" / "robot1.tlog"))
    kinds = set()
    while (m := log.recv_match()) is not None:
        kinds.add(m.get_type())
    assert {"HEARTBEAT", "GLOBAL_POSITION_INT", "PARAM_VALUE", "PARAM_SET", "COMMAND_LONG", "COMMAND_ACK"} <= kinds


@pytest.mark.realtime
def test_signed_fleet_leader_drives_an_uploaded_mission_and_the_formation_follows(tmp_path: Path) -> None:
    secret = "a fleet's own secret"
    key_file = tmp_path / "fleet.secret"
    key_file.write_text(secret + "\n")
    (port,) = free_ports(1)
    gcs = GroundStation(f"udpin:127.0.0.1:{port}", fleet_secret=secret)  # a key per vehicle, derived
    sc = scenario.load("mission")
    datum = Datum(-33.8568, 151.2153, 5.0)  # a datum of our own: every conversion goes through it
    opts = GcsOptions(f"127.0.0.1:{port}", "-33.8568,151.2153,5.0", str(key_file))
    bench = fleet_run.Bench(sc, "mission", tmp_path, "realtime", "auto", gcs=opts)
    leader = sc.leader.id + 1  # type: ignore[union-attr]
    followers = [r.id + 1 for r in sc.robots if r.role == "follower"]
    try:
        bench.start()
        gcs.wait_vehicles([leader, *followers], 15.0)  # their heartbeats are signed, or we would not hear them
        hb = gcs.wait(gcs.of(leader, "GLOBAL_POSITION_INT"))
        assert abs(hb.lat / 1e7 - datum.lat_deg) < 1e-3 and abs(hb.lon / 1e7 - datum.lon_deg) < 1e-3

        # An unsigned command from elsewhere on the network is dropped unanswered.
        intruder = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        bad = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
        mark = len(gcs.messages)
        for addr in gcs.conn.clients:
            intruder.sendto(
                bad.command_long_encode(0, 0, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 0, 0, 0, 0, 0, 0).pack(bad), addr
            )
        intruder.close()
        gcs.pump(1.5)
        assert not [m for m in gcs.messages[mark:] if m.get_type() == "COMMAND_ACK"]
        assert all(v.armed for v in gcs.vehicles.values())

        # A follower takes no mission; the leader does, in latitude/longitude through the datum.
        wps = [(4.0, 3.0), (8.0, 3.0)]
        items = [gcs.waypoint_item(leader, k, datum, e, n) for k, (e, n) in enumerate(wps)]
        assert gcs.upload_mission(followers[0], items) == mavlink.MAV_MISSION_UNSUPPORTED
        # A gain changed live changes what the robot does: the leader's cruise speed 0.8 -> 1.2 m/s.
        assert gcs.set_param(leader, "SPEED_MPS", 1.2) == pytest.approx(1.2)
        mark = len(gcs.messages)
        assert gcs.upload_mission(leader, items) == mavlink.MAV_MISSION_ACCEPTED
        assert [(m.x, m.y) for m in gcs.download_mission(leader)] == [(m.x, m.y) for m in items]
        for seq in range(len(wps)):
            gcs.wait(lambda m, s=seq: gcs.of(leader, "MISSION_ITEM_REACHED")(m) and m.seq == s, 40.0)
        gcs.wait(lambda m: gcs.of(leader, "MISSION_CURRENT")(m) and m.mission_state == mavlink.MISSION_STATE_COMPLETE)
        speeds = [math.hypot(m.vx, m.vy) for m in gcs.messages[mark:] if gcs.of(leader, "LOCAL_POSITION_NED")(m)]
        moving = sorted(v for v in speeds if v > 0.3)
        assert moving and moving[len(moving) // 2] > 1.0  # cruising at the new 1.2 m/s, not the old 0.8
        gcs.pump(4.0)  # the formation settles behind the stopped leader
        lead = gcs.vehicles[leader]
        assert math.hypot(lead.east - wps[-1][0], lead.north - wps[-1][1]) < 0.6  # type: ignore[operator]
        for sysid in followers:
            f = gcs.vehicles[sysid]
            (hx, hy), (lx, ly) = sc.robot(sysid - 1).formation_offset, sc.leader.formation_offset  # type: ignore[union-attr]
            want = (lead.east + hx - lx, lead.north + hy - ly)  # type: ignore[operator]
            assert math.hypot(f.east - want[0], f.north - want[1]) < 0.5  # type: ignore[operator]
            assert f.formation_error is not None and f.formation_error < 0.5
    finally:
        bench.stop()
        gcs.close()
    st = fleet_run.json.loads((tmp_path / f"firmware{followers[0] - 1}.json").read_text())
    assert st["gcs"]["refused_unsigned"] >= 1 and st["gcs"]["commands"] == 0


@pytest.mark.realtime
def test_fleet_gcs_command_drives_the_fleet_from_a_terminal(fleet: FleetRun, tmp_path: Path) -> None:
    import subprocess

    (port,) = free_ports(1)
    sc = scenario.load("mission")
    bench = fleet_run.Bench(sc, "mission", tmp_path, "realtime", "auto", gcs=GcsOptions(f"127.0.0.1:{port}"))

    def fleet_gcs(*words: str) -> subprocess.CompletedProcess[str]:
        return fleet("gcs", "--connect", f"udpin:127.0.0.1:{port}", "--wait", "1.5", *words, timeout=60, columns=200)

    try:
        bench.start()
        listed = fleet_gcs("list")
        assert listed.returncode == 0, listed.stderr
        rows = [line for line in listed.stdout.splitlines() if "FORMATION" in line]
        assert len(rows) == 3 and all("ACTIVE" in r for r in rows)
        refused = fleet_gcs("mode", "1", "guided")  # a follower cannot be sent to a goal
        assert refused.returncode == 1 and "DENIED" in refused.stderr
        assert fleet_gcs("goal", "1", "x", "2").returncode == 2  # bad input: nothing sent
        assert fleet_gcs("arm", "9").returncode == 1  # no such robot
        done = fleet_gcs("goal", "3", "3", "2")
        assert done.returncode == 0, done.stderr
        gcs = GroundStation(f"udpin:127.0.0.1:{port}")
        try:
            gcs.wait(lambda m: gcs.of(4, "LOCAL_POSITION_NED")(m) and math.hypot(m.y - 3.0, m.x - 2.0) < 0.3, 20.0)
            assert gcs.vehicles[4].mode == 2  # GUIDED
        finally:
            gcs.close()
        mission = fleet_gcs("mission", "3", "4,2", "5,0")
        assert mission.returncode == 0 and "ACCEPTED" in mission.stdout, mission.stderr
        assert fleet_gcs("mode", "3", "formation").returncode == 0
        assert fleet_gcs("disarm", "all").returncode == 0
        after = fleet_gcs("list")
        assert sum(1 for line in after.stdout.splitlines() if " no " in line and "STANDBY" in line) == 3
    finally:
        bench.stop()
