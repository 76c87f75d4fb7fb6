"""Every decoder the firmware and the bench expose to the outside, fuzzed: 3 000 cases each
(derandomised, so CI runs the same cases every time; FLEET_FUZZ_EXAMPLES=N runs N, e.g. 100 000
overnight: most of the time is Hypothesis building the cases, ~9 ms a scenario document, not the
decoders). The outcome rule: no exception but the
decoder's own refusal, no hang, and nothing non-finite gets past it."""

import math
import os
import string
import struct

import can
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mavlink

from firmware.io.plausibility import StateGuard
from firmware.io.sensors import SensorLink
from firmware.wire.neighbour_state import SCHEMA_VERSION, WIRE, MessageError, RobotState, decode
from hil.canbus.gateway import FrameError, encode
from hil.canbus.gateway import decode as can_decode
from hil.scenario.schema import ScenarioError, parse

pytestmark = pytest.mark.fuzz
EXAMPLES = int(os.environ.get("FLEET_FUZZ_EXAMPLES", "3000"))
CASES = settings(max_examples=EXAMPLES, deadline=None, derandomize=True, suppress_health_check=list(HealthCheck))
floats = st.floats(allow_nan=True, allow_infinity=True, width=64)


def _check_state(s: RobotState) -> None:
    assert s.role in ("leader", "follower")


@CASES
@given(st.binary(max_size=200))
def test_neighbour_message_random_bytes(data: bytes) -> None:
    try:
        _check_state(decode(data))
    except MessageError:
        pass


@CASES
@given(st.integers(0, 0xFFFF), st.integers(0, 0xFFFFFFFF), st.lists(floats, min_size=11, max_size=11), st.integers(0, 255))
def test_neighbour_message_random_fields(rid: int, seq: int, vals: list[float], role: int) -> None:
    """Well-formed frames with any field values: decoded or refused, and the plausibility check
    lets nothing non-finite through."""
    stamp, x, y, h, v, w, rpx, rpy, rvx, rvy = vals[:10]
    raw = WIRE.pack(SCHEMA_VERSION, rid, seq, stamp, x, y, h, v, w, role, rpx, rpy, rvx, rvy)
    try:
        s = decode(raw)
    except MessageError:
        assert role > 1
        return
    guard = StateGuard()
    if guard.check(s, rid, 1e9) is None:
        assert s.is_finite()


_ENC = mavlink.MAVLink(None, srcSystem=2, srcComponent=mavlink.MAV_COMP_ID_OBSTACLE_AVOIDANCE)


def _link() -> SensorLink:
    return SensorLink("127.0.0.1", 0)


@pytest.fixture(scope="module")
def link() -> SensorLink:
    lk = _link()
    yield lk
    lk.close()


def _assert_sane(lk: SensorLink) -> None:
    if lk.pose is not None and lk.pose.pose is not None:
        assert all(math.isfinite(c) for c in lk.pose.pose)
    if lk.scan is not None and lk.scan.scan is not None:
        sc = lk.scan.scan
        assert all(r >= 0 for r in sc.ranges_m) and math.isfinite(sc.increment_rad) and math.isfinite(sc.angle_min_rad)


@CASES
@given(data=st.binary(max_size=400))
def test_sensor_link_random_bytes(link: SensorLink, data: bytes) -> None:
    link.feed(data)
    _assert_sane(link)


f32 = st.floats(width=32, allow_nan=True, allow_infinity=True)


@CASES
@given(
    st.integers(0, 2**64 - 1), f32, f32, f32, st.lists(f32, min_size=4, max_size=4), st.integers(-128, 127), st.integers(0, 255)
)
def test_sensor_link_odometry_with_any_fields(link: SensorLink, t: int, x: float, y: float, z: float, q: list[float],
                                               quality: int, frame: int) -> None:  # fmt: skip
    m = mavlink.MAVLink_odometry_message(
        t, frame, 8, x, y, z, q, 0, 0, 0, 0, 0, 0, [math.nan] * 21, [math.nan] * 21, 0, 0, quality
    )
    link.feed(m.pack(_ENC))
    _assert_sane(link)


@CASES
@given(
    st.integers(0, 2**64 - 1),
    st.lists(st.integers(0, 65535), min_size=72, max_size=72),
    st.integers(0, 255),
    st.integers(0, 65535),
    st.integers(0, 65535),
    f32,
    f32,
    st.integers(0, 255),
)
def test_sensor_link_obstacle_distance_with_any_fields(link: SensorLink, t: int, dist: list[int], inc: int, lo: int, hi: int,
                                                        inc_f: float, offset: float, frame: int) -> None:  # fmt: skip
    m = mavlink.MAVLink_obstacle_distance_message(t, 0, dist, inc, lo, hi, inc_f, offset, frame)
    link.feed(m.pack(_ENC))
    _assert_sane(link)


@CASES
@given(st.binary(max_size=120))
def test_can_gateway_datagrams(raw: bytes) -> None:
    try:
        for m in can_decode(raw):
            assert len(m.data) <= (64 if m.is_fd else 8)
    except FrameError:
        pass


@CASES
@given(
    st.integers(0, 255), st.lists(st.tuples(st.integers(0, 2**32 - 1), st.integers(0, 255), st.binary(max_size=70)), max_size=4)
)
def test_can_gateway_structured_datagrams(count: int, frames: list[tuple[int, int, bytes]]) -> None:
    """A DATA packet whose header says ``count`` frames, with any ids, lengths and data: either
    refused, or exactly ``count`` frames, each within its kind's length and id range."""
    raw = struct.pack(">BBBH", 2, 0, 0, count) + b"".join(struct.pack(">IB", i, n) + d for i, n, d in frames)
    try:
        out = can_decode(raw)
    except FrameError:
        return
    assert len(out) == count
    for m in out:
        assert len(m.data) <= (64 if m.is_fd else 8) and (m.is_remote_frame or len(m.data) == m.dlc)
        assert 0 <= m.arbitration_id < (2**29 if m.is_extended_id else 2**11)


@CASES
@given(st.lists(st.tuples(st.integers(0, 2**29 - 1), st.booleans(), st.binary(max_size=8)), max_size=6), st.integers(0, 255))
def test_can_gateway_frames_come_back_as_they_were_sent(frames: list[tuple[int, bool, bytes]], seq: int) -> None:
    """Every classic frame the gateway encodes decodes to itself: id, kind and data."""
    msgs = [can.Message(arbitration_id=i if ext else i & 0x7FF, is_extended_id=ext, data=d) for i, ext, d in frames]
    for m in msgs:
        (back,) = can_decode(encode(m, seq))
        assert (back.arbitration_id, back.is_extended_id, bytes(back.data)) == (m.arbitration_id, m.is_extended_id, bytes(m.data))


# Scenario files: random TOML-shaped documents, with the schema's own keys often enough to get deep.
_KEYS = (
    "name description dt_s duration_s robots graph obstacles goal waypoints goal_tolerance_m physical sensors metrics "
    "network faults safety id role controller pose gains leader follow_offset formation_offset dwa edges center radius "
    "loss delay_ms jitter_ms seed links from to radio range_m partitions start_s end_s groups mode robot at_s kind drive "
    "ratio enabled barrier_gain wheel_base_m radius_m range_sectors speed_mps"
).split()
scalars = st.one_of(
    st.none(), st.booleans(), st.integers(-(2**70), 2**70), floats,
    st.sampled_from(["leader", "follower", "constant", "apf", "pid", "consensus", "kill", "link", "left", "x"]),
    st.text(string.printable, max_size=8),
)  # fmt: skip
docs = st.recursive(
    scalars,
    lambda inner: st.one_of(st.lists(inner, max_size=4), st.dictionaries(st.sampled_from(_KEYS), inner, max_size=6)),
    max_leaves=30,
)
VALID_ROBOT = {"id": 0, "role": "leader", "controller": "constant", "pose": [0, 0, 0]}


@CASES
@given(st.dictionaries(st.sampled_from(_KEYS), docs, max_size=8))
def test_scenario_random_documents(doc: dict) -> None:
    """A random document, or a valid one with random parts: a ScenarioError naming a field, or a
    scenario — never another exception."""
    for d in (doc, {"dt_s": 0.01, "duration_s": 1.0, "robots": [VALID_ROBOT]} | doc):
        try:
            parse(d, "fuzz")
        except ScenarioError as e:
            assert str(e)


# The same, shaped like the schema: every section with its own fields, values small and often
# valid, so that most documents get past the first field and the deep checks are reached.
def _fields(cls: type) -> list[str]:
    import dataclasses

    return [f.name for f in dataclasses.fields(cls)]


def _structured() -> st.SearchStrategy[dict]:
    from firmware.control.registry import laws
    from firmware.control.safety import SafetyParams
    from hil.scenario.schema import MetricsSpec, Physical, Sensors

    val = st.one_of(scalars, st.integers(-3, 8), st.floats(-5.0, 120.0), st.lists(st.integers(-1, 6), max_size=3))
    vec = st.lists(st.one_of(st.floats(-50, 50), st.integers(-5, 5), scalars), min_size=0, max_size=4)
    gain_names = sorted({f for spec in laws().values() for f in _fields(spec.gains)})

    def mostly(good: object, other: st.SearchStrategy) -> st.SearchStrategy:
        return st.integers(0, 3).flatmap(lambda k: other if k == 0 else st.just(good))

    def table(keys: list[str]) -> st.SearchStrategy[dict]:
        return st.dictionaries(st.sampled_from(keys), val, max_size=4)

    def robot_of(name: str) -> st.SearchStrategy[dict]:  # a law, its role mostly right
        return st.fixed_dictionaries(
            {"id": st.integers(-1, 5), "role": mostly(laws()[name].role, st.sampled_from(["leader", "follower", "pilot"])),
             "controller": mostly(name, st.sampled_from([*laws(), "nope"])), "pose": mostly([0.0, 0.0, 0.0], vec)},
            optional={"gains": table(gain_names), "leader": val, "follow_offset": vec, "formation_offset": vec, "dwa": val,
                      "physical": table(_fields(Physical))},
        )  # fmt: skip

    robot = st.sampled_from(sorted(laws())).flatmap(robot_of)
    groups = st.lists(st.lists(st.integers(-1, 6), max_size=3), max_size=3)
    network = st.fixed_dictionaries(
        {},
        optional={"loss": val, "delay_ms": val, "jitter_ms": val, "seed": val, "radio": table(["range_m", "near_m"]),
                  "links": st.lists(table(["from", "to", "loss", "delay_ms", "jitter_ms"]), max_size=3),
                  "partitions": st.lists(st.fixed_dictionaries({"start_s": val, "end_s": val, "groups": groups},
                                                               optional={"mode": st.sampled_from(["radio", "link", "x"])}),
                                         max_size=2)},
    )  # fmt: skip
    return st.fixed_dictionaries(
        {"dt_s": mostly(0.01, val), "duration_s": mostly(2.0, val),
         "robots": st.lists(robot, min_size=0, max_size=4)},
        optional={"graph": st.fixed_dictionaries({"edges": st.lists(st.lists(st.integers(-1, 6), max_size=3), max_size=6)}),
                  "network": network, "safety": table([*_fields(SafetyParams), "enabled"]),
                  "faults": st.lists(table(["robot", "at_s", "kind", "duration_s", "drive", "ratio"]), max_size=3),
                  "physical": table(_fields(Physical)), "sensors": table(_fields(Sensors)),
                  "metrics": table(_fields(MetricsSpec)),
                  "obstacles": st.lists(st.fixed_dictionaries({"center": vec, "radius": val}), max_size=2),
                  "goal": vec, "waypoints": st.lists(vec, max_size=2), "goal_tolerance_m": val},
    )  # fmt: skip


@CASES
@given(_structured())
def test_scenario_schema_shaped_documents(doc: dict) -> None:
    try:
        parse(doc, "fuzz")
    except ScenarioError as e:
        assert str(e)


# CAN: the emulated drive and the firmware's master, fed malformed frames the way the bus feeds
# them (canopen's MessageListener, which logs and drops what a handler refuses). Any id near the
# node's services, any length 0..8, any bytes.
def _can_frames() -> st.SearchStrategy[tuple[int, bytes]]:
    ids = st.one_of(st.sampled_from([0x000, 0x080, 0x081, 0x181, 0x281, 0x201, 0x581, 0x601, 0x701]), st.integers(0, 0x7FF))
    return st.tuples(ids, st.binary(max_size=8))


@pytest.fixture(scope="module")
def can_pair():
    import logging

    import can
    import canopen
    from can_networks import virtual_network

    from firmware.io.drive_master import DriveMaster
    from robot_sim import cia402
    from robot_sim.drive import EDS_PATH, EmulatedDrive
    from robot_sim.motor import Motor, MotorParams

    logging.getLogger("canopen").setLevel(logging.CRITICAL)  # each refusal is logged; thousands of them here
    slave, master = virtual_network("fuzz-drive"), virtual_network("fuzz-master")
    drive = EmulatedDrive(slave, 1, Motor(MotorParams(4096, 0.1)))
    drive.local.nmt.state = "OPERATIONAL"
    drive.mode = 3
    for cw in (0x06, 0x07, 0x0F):
        drive._apply_controlword(cw)
    assert drive.state == cia402.OPERATION_ENABLED
    dm = DriveMaster(master, 1, EDS_PATH)
    yield (canopen.network.MessageListener(slave), drive, canopen.network.MessageListener(master), dm, can)
    drive.close()
    slave.disconnect()
    master.disconnect()


@CASES
@given(_can_frames())
def test_drive_receiving_malformed_frames(can_pair, frame: tuple[int, bytes]) -> None:
    from robot_sim import cia402

    to_drive, drive, _, _, can = can_pair
    cob, data = frame
    before = drive.rpdo_count
    to_drive.on_message_received(can.Message(arbitration_id=cob, data=data, is_extended_id=False))
    assert drive.state in cia402.STATUSWORD
    assert -(2**31) <= drive.target_velocity < 2**31
    if cob == 0x201 and len(data) < 6:  # shorter than the RPDO's map: refused, nothing changed
        assert drive.rpdo_count == before
    drive.apply_to_motor()
    assert drive.motor.target_counts_per_s in (0, drive.target_velocity)


@CASES
@given(_can_frames())
def test_master_receiving_malformed_frames(can_pair, frame: tuple[int, bytes]) -> None:
    _, _, to_master, dm, can = can_pair
    cob, data = frame
    to_master.on_message_received(can.Message(arbitration_id=cob, data=data, is_extended_id=False))
    fb = dm.feedback
    assert isinstance(fb.statusword, int) and isinstance(fb.velocity_counts_per_s, int)


# -- the ground-station link: every common-dialect message, random fields, any target ----------
GCS_ROBOT = 4  # the vehicle under test: sysid 5, a planning leader (it takes missions)
_MESSAGES = sorted(mavlink.mavlink_map.values(), key=lambda c: c.id)
_INT_RANGES = {f"{s}int{b}_t": ((0, 2**b - 1) if s == "u" else (-(2 ** (b - 1)), 2 ** (b - 1) - 1))
               for s in ("u", "") for b in (8, 16, 32, 64)}  # fmt: skip


def _field(ftype: str, n: int) -> st.SearchStrategy:
    if ftype == "char":
        return st.binary(max_size=n) if n else st.binary(min_size=1, max_size=1)
    one = st.floats(width=32) if ftype == "float" else st.floats() if ftype == "double" else st.integers(*_INT_RANGES[ftype])
    return st.lists(one, min_size=n, max_size=n) if n else one


@st.composite
def _any_message(draw: st.DrawFn) -> object:
    cls = draw(st.sampled_from(_MESSAGES))
    length = dict(zip(cls.ordered_fieldnames, cls.array_lengths))  # in wire order, unlike fieldtypes
    m = cls(*[draw(_field(t, length[f])) for f, t in zip(cls.fieldnames, cls.fieldtypes)])
    if "target_system" in cls.fieldnames:  # mostly for this vehicle, else broadcast or someone else
        m.target_system = draw(st.sampled_from([GCS_ROBOT + 1, GCS_ROBOT + 1, 0, GCS_ROBOT + 2, 255]))
    return m


def _gcs_link(key: bytes | None = None):
    from firmware.control.controllers.apf import ApfGains
    from firmware.gcs.link import GroundStationLink
    from firmware.gcs.mission import Waypoint
    from hil.net.ports import free_ports

    (port,) = free_ports(1)  # nobody listens there: replies go nowhere
    return GroundStationLink(GCS_ROBOT, "127.0.0.1", port, ApfGains(), route=[Waypoint(20.0, 20.0)], signing_key=key)


def _gcs_state(lk) -> tuple:
    """Everything a message could change on the vehicle."""
    from dataclasses import astuple

    return (astuple(lk.vehicle), astuple(lk.gains), tuple(lk.missions.waypoints), tuple(sorted(lk.streams.interval.items())),
            lk.progress.current)  # fmt: skip


def _assert_gcs_sane(lk) -> None:
    from dataclasses import astuple

    from firmware.gcs.modes import MODES

    assert lk.vehicle.mode in MODES
    assert all(math.isfinite(g) for g in astuple(lk.gains))
    assert lk.vehicle.goal is None or all(math.isfinite(c) for c in lk.vehicle.goal)
    assert all(math.isfinite(w.x) and math.isfinite(w.y) for w in lk.missions.waypoints)
    assert all(math.isfinite(v) and v >= 0 for v in lk.streams.interval.values())


@pytest.fixture(scope="module")
def gcs_link():
    lk = _gcs_link()
    yield lk
    lk.close()


@pytest.fixture(scope="module")
def signed_gcs_link():
    from firmware.gcs.signing import key_from_passphrase

    lk = _gcs_link(key_from_passphrase("the vehicle's own key"))
    yield lk
    lk.close()


_GS = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)


@CASES
@given(st.binary(max_size=300))
def test_gcs_link_random_bytes(gcs_link, data: bytes) -> None:
    gcs_link.feed(data, 0.0)
    _assert_gcs_sane(gcs_link)


@CASES
@given(_any_message())
def test_gcs_link_every_message_with_random_fields(gcs_link, m) -> None:
    """Unsigned: the vehicle may obey a valid command, but never into a state that is not sane."""
    gcs_link.feed(m.pack(_GS), 0.0)
    for reply in gcs_link.missions.poll(0.0):
        gcs_link.send(reply)
    _assert_gcs_sane(gcs_link)


_WRONG = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
_WRONG.signing.secret_key, _WRONG.signing.sign_outgoing = b"\x07" * 32, True


@CASES
@given(_any_message(), st.booleans(), st.binary(max_size=40))
def test_signed_gcs_link_refuses_everything_not_signed_by_its_key(signed_gcs_link, m, signed: bool, tail: bytes) -> None:
    """Signed: unsigned or wrongly signed messages (random fields, any target, trailing junk)
    change nothing at all."""
    before = _gcs_state(signed_gcs_link)
    signed_gcs_link.feed(m.pack(_WRONG if signed else _GS) + tail, 0.0)
    assert _gcs_state(signed_gcs_link) == before
    assert signed_gcs_link.stats.commands == 0


finite = st.floats(allow_nan=False, allow_infinity=False)


@CASES
@given(st.floats(0, 1e6), finite, finite, finite, finite, finite, st.one_of(st.none(), finite))
def test_gcs_telemetry_of_any_finite_state(gcs_link, t: float, x: float, y: float, h: float, v: float, w: float,
                                           fe: float | None) -> None:  # fmt: skip
    """Whatever finite pose and twist the firmware's estimate holds (a localisation gone wild:
    1e9 m, 1e300 m/s), every telemetry message still packs: fields the wire cannot carry are
    clamped, never an exception that would kill the firmware."""
    from firmware.gcs.telemetry import STREAMS
    from firmware.laws.geometry import Pose

    gcs_link.telemetry(t, Pose(x, y, h), v, w, None, lambda: fe)
    for build, _ in STREAMS.values():
        if (m := build(gcs_link.mav, gcs_link.snapshot())) is not None:
            m.pack(gcs_link.mav)
