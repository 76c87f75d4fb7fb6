"""A pymavlink ground station against a running fleet: every robot a vehicle, parameters synced
and tuned live (bad values refused), commands acknowledged, disarm stops the robot."""

import math
import select
import socket
import time
from pathlib import Path
from typing import Any

import pytest
from pymavlink.dialects.v20 import common as mavlink

from firmware.gcs import DEFAULT_DATUM
from firmware.params import EnhancedGains
from hil import fleet_run, scenario
from hil.fleet_run import free_ports

pytestmark = pytest.mark.fleet


class GroundStation:
    """Enough of a ground station: remembers each vehicle's address by sysid, like QGC does."""

    def __init__(self, port: int) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", port))
        self.mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
        self.addr: dict[int, tuple[str, int]] = {}
        self.seen: list[Any] = []

    def pump(self, timeout: float) -> None:
        end = time.monotonic() + timeout
        while True:
            left = end - time.monotonic()
            if left <= 0 or not select.select([self.sock], [], [], left)[0]:
                return
            data, addr = self.sock.recvfrom(4096)
            for m in self.mav.parse_buffer(data) or []:
                self.addr[m.get_srcSystem()] = addr
                self.seen.append(m)

    def wait(self, pred: Any, timeout: float = 10.0) -> Any:
        end = time.monotonic() + timeout
        start = len(self.seen)
        while time.monotonic() < end:
            self.pump(0.1)
            for m in self.seen[start:]:
                if pred(m):
                    return m
        raise AssertionError("expected message did not come")

    def send(self, sysid: int, msg: Any) -> None:
        self.sock.sendto(msg.pack(self.mav), self.addr[sysid])


def test_ground_station_sees_tunes_and_commands_the_fleet(tmp_path: Path) -> None:
    (port,) = free_ports(1)
    gcs = GroundStation(port)
    sc = scenario.load("exp3-enhanced")
    bench = fleet_run.Bench(sc, "exp3-enhanced", tmp_path, "realtime", "auto", gcs=f"127.0.0.1:{port}")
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
        start = len(gcs.seen)
        gcs.send(2, gcs.mav.param_request_list_encode(2, 1))
        gcs.pump(1.0)
        got = {m.param_id: m.param_value for m in gcs.seen[start:] if m.get_type() == "PARAM_VALUE" and m.get_srcSystem() == 2}
        assert set(got) == {"K_V", "K_OMEGA", "K_THETA", "MIN_SPEED_MPS"}
        assert got["K_V"] == pytest.approx(EnhancedGains().k_v)

        def param_set(value: float) -> float:
            gcs.send(2, gcs.mav.param_set_encode(2, 1, b"K_V", value, mavlink.MAV_PARAM_TYPE_REAL32))
            return gcs.wait(lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == "K_V").param_value

        assert param_set(5.0) == pytest.approx(5.0)  # changed live
        assert param_set(math.nan) == pytest.approx(5.0)  # refused: the old value comes back
        assert param_set(-1.0) == pytest.approx(5.0)  # out of bounds: refused

        # Every COMMAND_LONG is acknowledged; an unknown one as UNSUPPORTED.
        gcs.send(2, gcs.mav.command_long_encode(2, 1, mavlink.MAV_CMD_NAV_LAND, 0, 0, 0, 0, 0, 0, 0, 0))
        ack = gcs.wait(lambda m: m.get_type() == "COMMAND_ACK" and m.command == mavlink.MAV_CMD_NAV_LAND)
        assert ack.result == mavlink.MAV_RESULT_UNSUPPORTED

        # Disarm: acknowledged, shown in the heartbeat, and the robot stops.
        gcs.send(2, gcs.mav.command_long_encode(2, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 0, 0, 0, 0, 0, 0))
        ack = gcs.wait(lambda m: m.get_type() == "COMMAND_ACK" and m.command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM)
        assert ack.result == mavlink.MAV_RESULT_ACCEPTED
        gcs.wait(lambda m: m.get_type() == "HEARTBEAT" and m.get_srcSystem() == 2 and not m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
        time.sleep(1.0)
        lp = gcs.wait(lambda m: m.get_type() == "LOCAL_POSITION_NED" and m.get_srcSystem() == 2)
        assert math.hypot(lp.vx, lp.vy) < 0.05
        lead = gcs.wait(lambda m: m.get_type() == "LOCAL_POSITION_NED" and m.get_srcSystem() == 1)
        assert math.hypot(lead.vx, lead.vy) > 3.0  # the leader, still armed, keeps driving at 4 m/s
    finally:
        bench.stop()
        gcs.sock.close()
    # The ground-station traffic was recorded, readable by pymavlink's tools.
    from pymavlink import mavutil

    log = mavutil.mavlink_connection(str(tmp_path / "mavlink" / "robot1.tlog"))
    kinds = set()
    while (m := log.recv_match()) is not None:
        kinds.add(m.get_type())
    assert {"HEARTBEAT", "GLOBAL_POSITION_INT", "PARAM_VALUE", "PARAM_SET", "COMMAND_LONG", "COMMAND_ACK"} <= kinds
