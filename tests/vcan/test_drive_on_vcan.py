"""A CiA 402 drive and its master over real SocketCAN: the emulated drive on one socket, the
firmware's master on another, both on vcan0."""

import time

import canopen
import pytest

pytestmark = pytest.mark.vcan


def test_cia402_over_socketcan() -> None:
    from firmware.io.drive_master import DriveMaster
    from robot_sim.drive import EDS_PATH, EmulatedDrive
    from robot_sim.motor import Motor, MotorParams

    slave, master = canopen.Network(), canopen.Network()
    slave.connect(interface="socketcan", channel="vcan0")
    master.connect(interface="socketcan", channel="vcan0")
    motor = Motor(MotorParams(4096, 0.1))
    drive = EmulatedDrive(slave, 1, motor)
    try:
        dm = DriveMaster(master, 1, EDS_PATH)
        dm.configure(100_000, 100_000, heartbeat_ms=50)
        dm.start()
        dm.command(1234)
        time.sleep(0.2)
        drive.apply_to_motor()
        motor.step(0.01)
        dm.expect_feedback()
        master.sync.transmit()
        assert dm.wait_feedback(5.0)
        assert dm.feedback.velocity_counts_per_s == 1234 and dm.operation_enabled
    finally:
        drive.close()
        slave.disconnect()
        master.disconnect()
