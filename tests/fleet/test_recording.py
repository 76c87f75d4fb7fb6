"""run.mcap from both engines, read back with the `mcap` reader as a viewer would: channels and
their foxglove schemas, counts per channel against the run's ticks and CAN frames, a decoded
value against trajectories.csv, byte-identical lockstep runs; the live view through a WebSocket
client of its own; --compare's fidelity section; fleet replay; the terminal's tables."""

import csv
import json
import os
import struct
import subprocess
import sys
import time
from pathlib import Path

import live_client
import pytest
from fleet_cli import FLEET

from hil import scenario
from hil.canbus.decode import FrameDecoder
from hil.engine import reference
from hil.net.ports import free_ports
from hil.record import mcap_read
from hil.record.run_mcap import RUN_EPOCH_NS

IDS = (1, 2, 3, 4)
SCHEMAS = {
    "/tf": "foxglove.FrameTransforms",
    "/robot1/pose": "foxglove.PoseInFrame",
    "/robot1/scan": "foxglove.LaserScan",
    "/world/obstacles": "foxglove.SceneUpdate",
    "/world/robots": "foxglove.SceneUpdate",
    "/world/graph": "foxglove.SceneUpdate",
    "/formation/error": "consensus_fleet.FormationError",
    "/events": "foxglove.Log",
}


def _fleet(*args: str, env: dict[str, str] | None = None, timeout: float = 600) -> subprocess.CompletedProcess[str]:
    r = subprocess.run([*FLEET, *args], capture_output=True, text=True, timeout=timeout, env=env)
    assert r.returncode == 0, r.stderr[-3000:]
    return r


def _read(path: Path) -> tuple[dict[str, int], dict[str, str], dict[str, list]]:
    counts: dict[str, int] = {}
    schemas: dict[str, str] = {}
    values: dict[str, list] = {}
    for m in mcap_read.messages(path):
        counts[m.topic] = counts.get(m.topic, 0) + 1
        schemas[m.topic] = m.schema
        values.setdefault(m.topic, []).append(m)
    return counts, schemas, values


def _one_epoch(values: dict[str, list], duration_s: float) -> None:
    """Every message of the file on the run's one epoch: nothing before "run begins" (the epoch,
    sim time 0), nothing after its duration (and the run's end), the first /tf at the epoch."""
    begins = next(m for m in values["/events"] if m.value.message.startswith("run begins"))
    stamps = [m.log_time_ns for msgs in values.values() for m in msgs]
    assert min(stamps) == begins.log_time_ns == values["/tf"][0].log_time_ns
    assert max(stamps) - min(stamps) <= (duration_s + 1.0) * 1e9


def _csv_pose(path: Path, rid: int, k: int) -> tuple[float, float]:
    with path.open() as f:
        rows = [r for r in csv.DictReader(f) if int(r["robot_id"]) == rid]
    return float(rows[k]["x_m"]), float(rows[k]["y_m"])


def _check_common(out: Path, rep: dict, counts: dict[str, int], schemas: dict[str, str], values: dict[str, list]) -> None:
    samples = rep["ticks"] + 1
    for topic, name in SCHEMAS.items():
        assert schemas.get(topic) == name, (topic, schemas.get(topic))
    assert counts["/tf"] == samples and counts["/formation/error"] == samples
    assert all(len(m.value.transforms) == len(IDS) for m in values["/tf"])  # every robot in each: a seek finds them all
    for rid in IDS:
        assert counts[f"/robot{rid}/pose"] == samples
        assert counts[f"/robot{rid}/scan"] == rep["ticks"] // 10  # one scan every 10th tick, from tick 0
    assert counts["/world/obstacles"] == rep["ticks"] // 100 + 1  # every sim second
    assert rep["recording"]["messages"] == counts  # the report says what the file holds
    # A decoded value against the CSV: robot 2's position at sample 150 (the CSV has 6 decimals).
    x, y = _csv_pose(out / "trajectories.csv", 2, 150)
    pose = values["/robot2/pose"][150]
    assert abs(pose.value.pose.position.x - x) < 2e-6 and abs(pose.value.pose.position.y - y) < 2e-6
    assert pose.log_time_ns == pose.value.timestamp.seconds * 10**9 + pose.value.timestamp.nanos  # log_time = stamp
    scan = values["/robot1/scan"][0].value
    assert len(scan.ranges) == 72 and abs(scan.end_angle - 2 * 3.141592653589793 * 71 / 72) < 1e-9
    meta = mcap_read.metadata(out / "run.mcap")["run"]
    assert meta["scenario"] == rep["scenario"] and meta["commit"] and meta["duration_s"] == repr(rep["duration_s"])


def test_fleet_sim_records_run_mcap_identically(tmp_path: Path) -> None:
    a, b = tmp_path / "a", tmp_path / "b"
    for d in (a, b):
        r = _fleet("sim", "square", "--duration", "3", "--out", str(d))
    assert (a / "run.mcap").read_bytes() == (b / "run.mcap").read_bytes()
    rep = json.loads((a / "report.json").read_text())
    counts, schemas, values = _read(a / "run.mcap")
    _check_common(a, rep, counts, schemas, values)
    assert not any(t.endswith("/can") for t in counts)  # the reference engine has no buses
    # The formation error channel says what the report's metric is made of.
    fe = [m.value["max_m"] for m in values["/formation/error"]]
    assert abs(fe[-1] - max(rep["metrics"]["final_deviation_m"].values())) < 1e-9
    assert "recording: run.mcap" in r.stdout


@pytest.mark.fleet
def test_fleet_run_lockstep_records_can_mavlink_and_compares(tmp_path: Path) -> None:
    """Two lockstep HIL runs (one with --compare) give the same run.mcap; its CAN channels hold
    every frame the listener logged, decoded; its MAVLink channels every tlog record."""
    a, b = tmp_path / "a", tmp_path / "b"
    _fleet("run", "square", "--clock", "lockstep", "--duration", "2", "--out", str(a))
    r = _fleet("run", "square", "--clock", "lockstep", "--duration", "2", "--compare", "--out", str(b))
    assert (a / "run.mcap").read_bytes() == (b / "run.mcap").read_bytes()
    rep = json.loads((b / "report.json").read_text())
    counts, schemas, values = _read(b / "run.mcap")
    _check_common(b, rep, counts, schemas, values)
    _one_epoch(values, 2.0)
    assert values["/tf"][0].log_time_ns == RUN_EPOCH_NS  # lockstep: the fixed epoch, the same file every time
    for rid in IDS:
        assert counts[f"/robot{rid}/can"] == rep["can"][str(rid)]["frames"]
        assert schemas[f"/robot{rid}/can"] == "consensus_fleet.CanFrame"
        tlog = (b / "mavlink" / f"robot{rid}.tlog").read_bytes()
        assert counts[f"/robot{rid}/mavlink"] == _tlog_records(tlog) > 0
    frames = [m.value for m in values["/robot1/can"]]
    tpdo = [f for f in frames if f["service"] == "TPDO1"]
    assert len(tpdo) == 2 * rep["ticks"] and tpdo[-1]["state402"] == "OPERATION ENABLED"
    rpdo = [f for f in frames if f["service"] == "RPDO1"][-1]
    dec = FrameDecoder((rpdo["node"],)).decode(0x200 + rpdo["node"], bytes.fromhex(rpdo["data"]))
    assert rpdo["target_velocity"] == dec["target_velocity"] == struct.unpack("<i", bytes.fromhex(rpdo["data"])[2:6])[0]
    # Every CAN frame is stamped within the run (lockstep: the tick of the SYNC before it).
    t_end = values["/tf"][-1].log_time_ns
    assert all(m.log_time_ns <= t_end for m in values["/robot1/can"])
    assert any("OPERATIONAL" in m.value.message for m in values["/events"])
    hb = [m.value for m in values["/robot1/mavlink"] if m.value["msg"] == "HEARTBEAT"]
    assert hb and hb[0]["direction"] == "out" and hb[0]["sysid"] == 2
    # --compare: lockstep is the reference engine to the pose fix's float32 rounding.
    fid = rep["fidelity"]
    assert fid["samples"] == rep["ticks"] + 1 and set(fid["robots"]) == {str(i) for i in IDS}
    assert all(v["difference_max_m"] < 1e-3 for v in fid["robots"].values())
    assert abs(fid["formation_error_ratio"] - 1.0) < 1e-3 and (b / "fidelity.png").stat().st_size > 10_000
    assert "fidelity" in r.stdout and "\u2026" not in r.stdout  # no header cut at 80 columns (not a terminal: 80)
    assert "final deviation, robot 1" in r.stdout and '{"' not in r.stdout


def _tlog_records(data: bytes) -> int:
    n, i = 0, 0
    while i + 9 < len(data):
        b = data[i + 8 :]
        i += 8 + (12 + b[1] + (13 if b[2] & 1 else 0) if b[0] == 0xFD else 8 + b[1])
        n += 1
    return n


@pytest.mark.fleet
def test_live_view_serves_the_channels_and_sim_time(tmp_path: Path) -> None:
    """`fleet run --live PORT`: a WebSocket client (foxglove.sdk.v1, as Foxglove and Lichtblick
    speak it) is told the channels, subscribes, and receives their data and the sim time."""
    port = free_ports(1)[0]
    proc = subprocess.Popen(
        [*FLEET, "run", "square", "--clock", "lockstep", "--duration", "20", "--gcs", "none", "--live", str(port),
         "--out", str(tmp_path / "run")],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        seen = live_client.watch(port, proc, ("/tf", "/robot1/scan", "/world/robots"), timeout_s=120)
        assert seen.info["op"] == "serverInfo" and "time" in seen.info["capabilities"]
        assert seen.channels["/tf"]["schemaName"] == "foxglove.FrameTransforms"
        assert seen.channels["/robot1/scan"]["schemaName"] == "foxglove.LaserScan"
        assert seen.times == sorted(seen.times) and seen.times[-1] > seen.times[0]
        assert 1_767_225_600 * 10**9 <= seen.times[0] < (1_767_225_600 + 30) * 10**9  # the run's epoch + sim time
    finally:
        proc.wait(timeout=300)
    assert proc.returncode == 0, proc.stderr.read() if proc.stderr else ""


def test_replay_writes_a_gif_from_the_recording_or_the_csv(tmp_path: Path) -> None:
    run = tmp_path / "sim"
    _fleet("sim", "square", "--duration", "4", "--out", str(run))
    r = _fleet("replay", str(run), "--out", str(tmp_path / "a.gif"), "--speed", "2", "--fps", "5")
    from PIL import Image

    with Image.open(tmp_path / "a.gif") as im:
        assert im.n_frames == 11  # 4 s at 2x, 5 fps: frames at 0, 0.4, ... 4.0 s
    assert "from run.mcap" in r.stderr
    # A recording cut short and never finished (no reaper came): the CSV beside it serves, and it says so.
    (run / "run.mcap").write_bytes((run / "run.mcap").read_bytes()[:3000])
    r = _fleet("replay", str(run), "--out", str(tmp_path / "b.gif"), "--speed", "4", "--fps", "5")
    said = " ".join(r.stderr.split())
    assert "from trajectories.csv (run.mcap unreadable" in said and (tmp_path / "b.gif").stat().st_size > 1000
    bad = subprocess.run([*FLEET, "replay", str(tmp_path / "nowhere")], capture_output=True, text=True)
    assert bad.returncode == 2 and "no run.mcap and no trajectories.csv" in " ".join(bad.stderr.split())  # rich wraps
    # MP4 through ffmpeg: the test extra brings imageio-ffmpeg's, so this machine has one for sure.
    mp4 = _fleet("replay", str(run), "--out", str(tmp_path / "c.mp4"), "--speed", "4")
    import imageio_ffmpeg

    frames, secs = imageio_ffmpeg.count_frames_and_secs(str(tmp_path / "c.mp4"))
    assert frames == 16 and abs(secs - 16 / 15) < 0.1, (frames, secs)  # 4 s at 4x, 15 fps: 0, 4/15, ... 4.0 s
    assert "16 frames" in mp4.stderr and "c.mp4" in mp4.stderr


def test_replay_without_any_ffmpeg_says_how_to_get_one(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from hil.record import replay

    run = tmp_path / "sim"
    _fleet("sim", "square", "--duration", "1", "--out", str(run))
    monkeypatch.setattr(replay.animation.writers, "is_available", lambda name: False)  # no ffmpeg on PATH ...
    monkeypatch.setitem(sys.modules, "imageio_ffmpeg", None)  # ... and no wheel: its import fails
    with pytest.raises(replay.ReplayError, match=r"needs ffmpeg.*consensus-fleet\[mp4\].*apt-get install ffmpeg"):
        replay.render(replay.load(run), tmp_path / "d.mp4")
    assert not (tmp_path / "d.mp4").exists()


def test_live_view_refuses_a_bad_or_taken_port(tmp_path: Path) -> None:
    import socket

    bad = subprocess.run([*FLEET, "sim", "square", "--live", "70000", "--out", str(tmp_path)], capture_output=True, text=True)
    assert bad.returncode == 2 and "0-65535" in bad.stderr
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        taken = subprocess.run(
            [*FLEET, "run", "square", "--live", str(port), "--out", str(tmp_path)], capture_output=True, text=True
        )
    assert taken.returncode == 2 and "is taken" in " ".join(taken.stderr.split())
    for host, said in (("nope", "an interface's IP address"), ("192.0.2.1", "not an address of this machine")):
        r = subprocess.run([*FLEET, "sim", "square", "--live", "0", "--live-host", host, "--out", str(tmp_path)],
                           capture_output=True, text=True)  # fmt: skip
        assert r.returncode == 2 and said in " ".join(r.stderr.split()), r.stderr
    r = subprocess.run([*FLEET, "run", "square", "--vm", "--live", "0", "--live-host", "::1", "--out", str(tmp_path)],
                       capture_output=True, text=True)  # fmt: skip
    assert r.returncode == 2 and "IPv4 address" in " ".join(r.stderr.split()), r.stderr  # before any VM boots
    assert not (tmp_path / "report.json").exists()  # refused before anything started


def test_terminal_tables_fit_80_columns(tmp_path: Path) -> None:
    env = {**os.environ, "COLUMNS": "80"}
    r = _fleet("sim", "exp3-enhanced", "--duration", "5", "--out", str(tmp_path / "e"), env=env)
    assert "\u2026" not in r.stdout and all(len(ln) <= 80 for ln in r.stdout.splitlines())
    assert "final deviation, robot 1" in r.stdout and " mm" in r.stdout and "E (paper Eq. 16)" in r.stdout
    assert '{"' not in r.stdout  # no JSON strings


def test_the_docs_layout_is_the_squares_and_a_runs_layout_frames_its_scene(tmp_path: Path) -> None:
    """docs/foxglove-layout.json is what hil.engine.layout makes for the square (it cannot drift from
    the template), and a run's own layout frames every robot's path and the obstacles."""
    from hil.engine import layout

    root = Path(__file__).resolve().parents[2]
    sc = scenario.load("square")
    assert json.loads((root / "docs" / "foxglove-layout.json").read_text()) == layout.for_scenario(sc)
    rec = reference.run(scenario.with_duration(scenario.load("exp3-enhanced"), 3.0))
    cam = layout.for_scenario(scenario.load("exp3-enhanced"), rec)["configById"]["3D!fleet"]["cameraState"]
    x0, y0, x1, y1 = layout.extent(scenario.load("exp3-enhanced"), rec)
    assert y1 - y0 > 10.0  # the leader's 12 m along y, known only from the run
    cx, cy, _ = cam["targetOffset"]
    assert x0 <= cx <= x1 and y0 <= cy <= y1 and cam["distance"] >= layout.DISTANCE_PER_M * (y1 - y0)


@pytest.mark.fleet
@pytest.mark.realtime
def test_a_realtime_recording_is_on_the_runs_one_epoch(tmp_path: Path) -> None:
    """Realtime: the epoch is the wall clock at "go"; the drives' configuration before it is
    stamped at the run's start, and nothing (the "run begins" event included) sits on the
    lockstep epoch a year away, which made Lichtblick refuse the time range."""
    out = tmp_path / "rt"
    _fleet("run", "exp3-enhanced", "--duration", "3", "--gcs", "none", "--insecure", "--out", str(out))
    counts, _, values = _read(out / "run.mcap")
    _one_epoch(values, 3.0)
    assert abs(values["/tf"][0].log_time_ns / 1e9 - time.time()) < 600  # today's wall clock, not 2026-01-01
    assert counts["/robot0/can"] > 0


def _rewrite(run: Path, dest: Path, pending_max: dict[str, int]) -> bytes:
    """The run's recording written again from its files, as the reaper does; the most CAN frames
    any bus held unwritten at once into ``pending_max``."""
    from hil.record import follower, run_mcap

    sc = scenario.load("square")
    dest.mkdir()
    mc = run_mcap.open_run(sc, "square", dest, engine="hil", clock="lockstep")
    rec = follower.HilRecorder(mc, run, list(IDS), True, sc.dt_s)
    rec.open_sources(None)
    write = rec._write

    def watched(final: bool) -> None:
        pending_max["frames"] = max([pending_max.get("frames", 0), *(len(b.pending) for b in rec.buses.values())])
        write(final)

    rec._write = watched  # type: ignore[method-assign]
    rec.stop({})
    return (dest / "run.mcap").read_bytes()


@pytest.mark.fleet
def test_a_backlog_is_recorded_in_rounds_to_the_same_file(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A recorder that was away (stopped, starved) takes what piled up in rounds, each source read
    in chunks only as far as the round: what it holds is a round's worth whatever the backlog,
    and the file is the same byte for byte as one written at once."""
    from hil.record import follower

    run = tmp_path / "run"
    _fleet("run", "square", "--clock", "lockstep", "--duration", "2", "--out", str(run))
    whole_max: dict[str, int] = {}
    monkeypatch.setattr(follower, "ROUND_TICKS", 10_000)  # the whole run in one round
    monkeypatch.setattr(follower, "CHUNK_BYTES", 1 << 24)
    whole = _rewrite(run, tmp_path / "whole", whole_max)
    rounds_max: dict[str, int] = {}
    monkeypatch.setattr(follower, "ROUND_TICKS", 7)
    monkeypatch.setattr(follower, "CHUNK_BYTES", 300)  # a few frames: lines and tlog records cut across chunks
    assert _rewrite(run, tmp_path / "rounds", rounds_max) == whole
    frames = json.loads((run / "report.json").read_text())["can"]["1"]["frames"]
    assert whole_max["frames"] >= frames  # at once: every frame of the run held before it is written
    # In rounds: a round's worth (7 of 200 ticks, and a chunk), beside the drives' configuration
    # before the first SYNC, which is all at tick 0 (about a tenth of this short run's frames).
    assert rounds_max["frames"] < frames / 5
