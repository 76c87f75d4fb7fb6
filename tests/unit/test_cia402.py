"""The CiA 402 drive on a CAN bus, master and emulated slave, over python-can's in-process
virtual bus (the same code runs on cfloop and SocketCAN in the fleet tests)."""

import itertools
import struct
import time
from collections.abc import Iterator

import canopen
import pytest
from can_networks import virtual_network

from firmware.io import drive_master
from firmware.io.drive_master import DriveError, DriveMaster, state_of
from robot_sim import cia402
from robot_sim.drive import EDS_PATH, EMCY_RPDO_TIMEOUT, EmulatedDrive
from robot_sim.motor import Motor, MotorParams

_channels = itertools.count()


@pytest.fixture
def bench() -> Iterator[tuple[canopen.Network, canopen.Network, EmulatedDrive, Motor]]:
    ch = f"cia402-{next(_channels)}"
    slave, master = virtual_network(ch), virtual_network(ch)
    motor = Motor(MotorParams(4096, 0.1))
    drive = EmulatedDrive(slave, 1, motor)
    yield slave, master, drive, motor
    drive.close()
    slave.disconnect()
    master.disconnect()


def test_state_machine_table() -> None:
    s = cia402.SWITCH_ON_DISABLED
    s, n = cia402.next_state(s, 0x06, 0)
    assert (s, n) == (cia402.READY, 2)
    s, n = cia402.next_state(s, 0x07, 0x06)
    assert (s, n) == (cia402.SWITCHED_ON, 3)
    s, n = cia402.next_state(s, 0x0F, 0x07)
    assert (s, n) == (cia402.OPERATION_ENABLED, 4)
    assert cia402.next_state(s, 0x02, 0x0F) == (cia402.QUICK_STOP, 11)
    # Fault reset acts on the rising edge of bit 7 only.
    assert cia402.next_state(cia402.FAULT, 0x80, 0x80) == (cia402.FAULT, None)
    assert cia402.next_state(cia402.FAULT, 0x80, 0x00) == (cia402.SWITCH_ON_DISABLED, 15)
    # canopen's master-side masks agree with the statuswords the drive produces.
    for name, sw in cia402.STATUSWORD.items():
        assert state_of(sw | cia402.SW_REMOTE) == name


def _enabled(master: canopen.Network) -> DriveMaster:
    dm = DriveMaster(master, 1, EDS_PATH)
    dm.configure(100_000, 100_000, heartbeat_ms=20)
    dm.start()
    return dm


def test_startup_sync_tpdo_rpdo(bench) -> None:
    slave, master, drive, motor = bench
    dm = _enabled(master)
    assert drive.state == cia402.OPERATION_ENABLED and drive.mode == 3
    for _ in range(3):
        dm.expect_feedback()
        master.sync.transmit()
        assert dm.wait_feedback(1.0)
        dm.command(2048)
        deadline = time.monotonic() + 1.0
        while drive.target_velocity != 2048 and time.monotonic() < deadline:
            time.sleep(0.001)
        drive.apply_to_motor()
        motor.step(0.01)
    dm.expect_feedback()
    master.sync.transmit()
    assert dm.wait_feedback(1.0)
    assert dm.feedback.velocity_counts_per_s == 2048  # TPDO1 carries velocity actual
    assert dm.operation_enabled
    assert drive.rpdo_count == 3


def test_disabled_drive_does_not_turn_the_wheel(bench) -> None:
    slave, master, drive, motor = bench
    dm = _enabled(master)
    dm.command(5000, enabled=False)  # controlword "disable voltage" with a nonzero target
    time.sleep(0.05)
    drive.apply_to_motor()
    assert motor.target_counts_per_s == 0
    assert drive.state == cia402.SWITCH_ON_DISABLED


def test_rpdo_watchdog_faults_and_sends_emcy(bench) -> None:
    slave, master, drive, motor = bench
    dm = _enabled(master)
    dm.command(1000)
    time.sleep(0.05)
    # The watchdog judges by the RPDO's arrival (its stamp, on the monotonic clock), however late it is asked.
    assert drive.check_watchdog(time.monotonic()) is None
    gap = drive.check_watchdog(time.monotonic() + 0.2)  # 100 ms watchdog (0x2000) exceeded
    assert gap is not None and 0.2 < gap < 0.5
    deadline = time.monotonic() + 1.0
    while not dm.emcy_codes and time.monotonic() < deadline:
        time.sleep(0.005)
    assert list(dm.emcy_codes) == [EMCY_RPDO_TIMEOUT]
    assert drive.state == cia402.FAULT
    drive.apply_to_motor()
    assert motor.target_counts_per_s == 0
    dm.start()  # fault reset (transition 15) and back to operation enabled
    assert drive.state == cia402.OPERATION_ENABLED and drive.error_code == 0


def test_watchdog_waits_for_the_first_rpdo(bench) -> None:
    slave, master, drive, motor = bench
    _enabled(master)
    assert drive.check_watchdog(time.monotonic() + 10.0) is None


def test_a_step_of_the_wall_clock_faults_no_drive(bench) -> None:
    """The frames' stamps are wall-clock time; the wall clock steps (a VM restored from a snapshot
    stepped it 7 s on this project's machine, and every drive of a fleet faulted). An RPDO read
    just after such a step looks 7 s old by its stamp: its age is bounded by when its bus was last
    emptied, and the watchdog counts on the monotonic clock."""
    slave, master, drive, motor = bench
    dm = _enabled(master)
    dm.command(1000)
    time.sleep(0.05)
    n = drive.rpdo_count
    mono = time.monotonic()
    drive.read_clock = (time.time() + 7.0, mono, 0.011)  # the wall clock stepped 7 s; the bus was read 11 ms ago
    cob = 0x200 + drive.node_id
    slave.notify(cob, bytearray(struct.pack("<Hi", 0x000F, 1000)), time.time())  # as the world loop reads it
    drive.read_clock = None
    assert drive.rpdo_count == n + 1
    assert drive.check_watchdog(mono + 0.05) is None  # 61 ms since it arrived: within the 100 ms
    assert drive.check_watchdog(mono + 0.2) is not None  # and the watchdog still runs


def test_heartbeat_stops_when_the_drive_goes(bench) -> None:
    slave, master, drive, motor = bench
    dm = _enabled(master)
    clock = _DriveClock(drive, motor)  # robot_sim's loop produces the heartbeat (robot_sim.drive)
    try:
        time.sleep(0.1)
        assert dm.heartbeat_age_s < 0.1 and drive.heartbeats >= 3  # every 20 ms (0x1017, set by the master)
        drive.close()  # heartbeat producer stops, as when the drive loses power
        time.sleep(0.3)
        assert dm.heartbeat_age_s > 0.2
    finally:
        clock.close()


def test_the_heartbeat_keeps_its_period_and_skips_what_a_stall_missed(bench) -> None:
    """Realtime heartbeats on the wall clock, on the period's grid; after a stall one beat, not a
    burst of the missed ones (a master would read a burst as the drive's clock running fast)."""
    slave, master, drive, motor = bench
    _enabled(master)  # heartbeat 20 ms
    n0 = drive.heartbeats
    nxt = drive.send_heartbeat_at(100.0)
    assert drive.heartbeats == n0 + 1 and nxt == 100.02
    assert drive.send_heartbeat_at(100.01) == 100.02 and drive.heartbeats == n0 + 1  # not yet due
    drive.send_heartbeat_at(100.02)
    assert drive.heartbeats == n0 + 2
    assert drive.send_heartbeat_at(101.0) == 101.02 and drive.heartbeats == n0 + 3  # a 1 s stall: one beat


def test_sdo_reads_come_from_the_eds_and_live_state(bench) -> None:
    slave, master, drive, motor = bench
    node = canopen.RemoteNode(1, str(EDS_PATH))
    master.add_node(node)
    assert node.sdo[0x1000].raw == 0x00020192  # CiA 402 device
    assert node.sdo[0x2000].raw == 100  # RPDO watchdog [ms]
    motor.travel_m = 2 * motor.params.metres_per_count * 1000
    assert node.sdo[0x6064].raw == 2000
    assert struct.unpack("<I", drive.local.get_data(0x1A00, 1))[0] == 0x60410010


def test_master_reports_a_drive_that_will_not_enable(bench, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(drive_master, "STATE_TIMEOUT_S", 0.5)  # the drive is in FAULT at once: no need to wait 10 s
    slave, master, drive, motor = bench
    drive.local.add_write_callback(
        lambda index, subindex, od, data: setattr(drive, "state", cia402.FAULT) if index == 0x6040 else None
    )
    dm = DriveMaster(master, 1, EDS_PATH)
    dm.configure(1, 1, 0)
    with pytest.raises(DriveError, match="wanted"):
        dm.start()


class _DriveClock:
    """The drive's own time on a thread, as robot_sim's loop gives it: every 10 ms the RPDO
    watchdog is checked, the command goes to the motor, and the motor moves."""

    def __init__(self, drive: EmulatedDrive, motor: Motor) -> None:
        import threading

        self.drive, self.motor = drive, motor
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.wait(0.01):
            self.drive.send_heartbeat_at(time.monotonic())
            self.drive.check_watchdog()
            self.drive.apply_to_motor()
            self.motor.step(0.01)

    def close(self) -> None:
        self._stop.set()
        self._thread.join()


def _wait_until(cond, timeout_s: float = 2.0) -> bool:  # type: ignore[no-untyped-def]
    deadline = time.monotonic() + timeout_s
    while not cond():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.005)
    return True


def test_canopen_basenode402_drives_the_emulated_drive(bench) -> None:
    """canopen's own CiA 402 master, unchanged, as a user would drive a real drive with it."""
    slave, master, drive, motor = bench
    clock = _DriveClock(drive, motor)
    node = canopen.BaseNode402(1, str(EDS_PATH))
    master.add_node(node)
    master.sync.start(0.01)  # the SYNC producer: the drive's TPDOs (statusword, velocity) follow it
    try:
        node.nmt.state = "PRE-OPERATIONAL"
        node.setup_402_state_machine()  # uploads the PDO maps from the drive
        assert 0x6041 in node.tpdo_values and 0x6040 in node.rpdo_pointers
        assert node.sdo[0x6502].raw & 0x04  # supported drive modes: profile velocity
        node.op_mode = "PROFILED VELOCITY"
        assert node.op_mode == "PROFILED VELOCITY" and drive.mode == 3
        node.nmt.state = "OPERATIONAL"
        node.state = "OPERATION ENABLED"
        assert node.state == "OPERATION ENABLED" and drive.state == cia402.OPERATION_ENABLED
        # A target velocity through the drive's RPDO, sent cyclically as a master does.
        node.rpdo[1]["Target velocity"].raw = 2048
        node.rpdo[1].start(0.01)
        assert _wait_until(lambda: node.tpdo[1]["Velocity actual value"].raw == 2048)  # through its TPDO
        assert motor.velocity_counts_per_s == 2048
        # RPDO silence longer than the watchdog (0x2000 = 100 ms): fault, EMCY, wheel stopped.
        node.rpdo[1].stop()
        assert _wait_until(lambda: node.state == "FAULT")
        assert _wait_until(lambda: bool(node.emcy.active)) and node.emcy.active[-1].code == EMCY_RPDO_TIMEOUT
        assert _wait_until(lambda: motor.velocity_counts_per_s == 0)
        # The master comes back (cyclic RPDO again, target 0), and BaseNode402's own way out:
        # fault reset (transition 15) up to operation enabled. (Once started, canopen treats the
        # RPDO as periodic and only updates the cyclic task's data, so it must be running.)
        node.rpdo[1]["Target velocity"].raw = 0
        node.rpdo[1].start(0.01)
        node.state = "OPERATION ENABLED"
        assert node.state == "OPERATION ENABLED" and drive.error_code == 0
        node.rpdo[1]["Target velocity"].raw = -1024
        assert _wait_until(lambda: node.tpdo[1]["Velocity actual value"].raw == -1024)  # and it drives again
    finally:
        node.rpdo[1].stop()
        master.sync.stop()
        clock.close()


def test_identity_and_device_objects_a_master_reads(bench) -> None:
    slave, master, drive, motor = bench
    node = canopen.RemoteNode(1, str(EDS_PATH))
    master.add_node(node)
    assert node.sdo[0x1008].raw == "cf-wheel-drive"  # segmented SDO upload
    assert node.sdo[0x1005].raw == 0x80 and node.sdo[0x1018][1].raw == 0x0CF1
    assert node.sdo[0x6502].raw == 0x04


def test_the_masters_heartbeat_age_counts_on_the_monotonic_clock(bench) -> None:
    """The firmware's heartbeat consumer: a heartbeat whose wall-clock stamp looks 7 s old (the wall
    clock stepped after it came) is seen as just arrived, within the loop's tick; its age then
    grows with the monotonic clock, whatever the wall clock does."""
    from firmware.io.drive_master import HEARTBEAT_SEEN_AGE_MAX_S

    slave, master, drive, motor = bench
    dm = _enabled(master)
    dm.node.nmt.timestamp = time.time() - 7.0
    assert dm.heartbeat_age_s <= HEARTBEAT_SEEN_AGE_MAX_S + 0.05
    dm.node.nmt.timestamp = time.time()  # a new one
    first = dm.heartbeat_age_s
    assert 0.0 <= first < 0.05 and dm.heartbeat_age_s >= first  # the same heartbeat: only older


def test_the_masters_silence_leaves_out_the_loops_own_stalls(bench) -> None:
    """DriveMaster.silence_s: the heartbeat's age less what the loop's own stall total grew by since
    that heartbeat was seen; a new heartbeat starts the count again."""
    slave, master, drive, motor = bench
    dm = _enabled(master)
    dm.node.nmt.timestamp = time.time() - 0.05
    first = dm.silence_s(1.0)  # seen now, with the loop's stall total at 1.0 s
    assert 0.04 <= first < 0.1
    later = dm.silence_s(1.4)  # the loop has since slept 0.4 s that it did not plan to
    assert later < first - 0.35 and later <= dm.heartbeat_age_s - 0.4 + 1e-6
    dm.node.nmt.timestamp = time.time()  # a new heartbeat: nothing of the old stall is taken off it
    assert 0.0 <= dm.silence_s(1.4) < 0.05


def test_the_master_tells_an_answer_that_came_late_from_one_that_never_came(bench) -> None:
    """robot_sim answers a SYNC at its own world tick, which may come after the firmware's next
    SYNC (the firmware's tick then counts a timeout); a frame the bus loses never comes. Only
    the second is counted in ``answers_lost`` (report: ``loop.tpdo_lost``)."""
    slave, master, drive, motor = bench
    dm = _enabled(master)
    held: list[EmulatedDrive] = []
    drive.on_sync = held.append  # the world's tick answers them, below

    def sync() -> None:
        dm.expect_feedback()
        master.sync.transmit()

    def world_tick(answer: int) -> None:
        assert _wait_until(lambda: len(held) == answer)
        held.clear()
        for _ in range(answer):
            drive.send_tpdos()

    sync()
    world_tick(1)
    assert dm.wait_feedback(1.0)
    sync()  # its answer comes only after the next SYNC is out: late, not lost
    assert _wait_until(lambda: len(held) == 1) and not dm.wait_feedback(0.05)
    sync()
    world_tick(2)
    assert _wait_until(lambda: dm.feedback.tpdo_count == 3)
    assert dm.feedback.answers_lost(settled=True) == 0
    sync()  # this one's answer is lost on the bus
    assert _wait_until(lambda: len(held) == 1)
    held.clear()
    sync()
    assert dm.feedback.answers_lost(settled=False) == 1  # counted from the next SYNC on
    world_tick(1)
    assert _wait_until(lambda: dm.feedback.tpdo_count == 4)
    assert dm.feedback.answers_lost(settled=True) == 1
    sync()
    world_tick(1)
    assert _wait_until(lambda: dm.feedback.tpdo_count == 5)
    assert dm.feedback.answers_lost(settled=True) == 1
