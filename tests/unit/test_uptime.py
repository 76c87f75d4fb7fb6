"""What a loop keeps about itself is the same size after a minute and after a day: the firmware's
statistics (through its own tick, on fake links) and robot_sim's (its loop health and the truth
journal) after 1 000 and after 100 000 ticks; no per-tick figure is a growing list. And the
checkpoint text a firmware writes is the same size too."""

from __future__ import annotations

import json
import math
import os
import random
import tracemalloc
from pathlib import Path

from fake_links import follower_firmware, leader_state
from hdrh.histogram import HdrHistogram

from firmware.io.sensors import PoseFix
from firmware.laws.geometry import Pose
from firmware.runtime import perf
from firmware.runtime.perf import Perf
from firmware.runtime.stats import CPU_EVERY, LAST_STALLS, MAX_MISSING, LoopStats, PhaseTimer
from hil import scenario
from hil.scenario import build
from robot_sim.disk import DiskThread
from robot_sim.journal import Journal
from robot_sim.loop_health import CPU_EVERY as SIM_CPU_EVERY
from robot_sim.loop_health import PHASES, LoopHealth, PhaseTimes


def _run_ticks(fw, links, k0: int, k1: int) -> None:  # type: ignore[no-untyped-def]
    rng = random.Random(k0)
    for k in range(k0, k1):
        t = k * 0.01
        links.neighbours.states = [leader_state(k - 1, (k - 1) * 0.01)]
        links.sensors.pose = PoseFix(t, Pose(4.0, 4.0 * t, math.pi / 2))
        fw.run_tick(k, t, 0.01)
        # the fakes keep what they were given, for other tests' asserts: not here
        for kept in (links.neighbours.published, links.neighbours.to_fleet, links.left.commands, links.right.commands):
            kept.clear()
        # what the realtime clock records around the tick (firmware.runtime.clocks), with more
        # stalls and lost neighbours than any run has, so every ring fills in the first 1 000 ticks
        late = 0.006 + rng.random() * 0.02 if k % 15 == 0 else rng.expovariate(1 / 0.0003)
        fw.stats.started_late(late)
        if late > 0.005:
            fw.stats.stall({"wall_s": t, "tick": k, "late_ms": 1e3 * late, "prev_tick_ms": fw.phases.ms(0.001)})
        if k % 4 == 0:
            fw.stats.went_missing(t, 0)
        if k % 100 == 0:  # a checkpoint a second, windows rolled on control time
            fw.stats.roll_window(t)
            fw.stats.checkpointed(0.001, 0.0008)


def test_a_firmwares_statistics_are_the_same_size_after_1000_and_100000_ticks() -> None:
    fw, links, _ = follower_firmware("realtime")
    _run_ticks(fw, links, 1, 1_000)
    size_1k, text_1k = fw.stats.footprint, fw._stats_json()
    _run_ticks(fw, links, 1_000, 85_000)
    # Memory over the last 10 000 ticks, traced (tracing all of them would triple the time) after
    # 5 000 traced ones (so what a ring replaces was traced when it was made): what grows by a
    # few bytes a tick shows here as tens of kB.
    tracemalloc.start()
    _run_ticks(fw, links, 85_000, 90_000)
    before = tracemalloc.take_snapshot()
    _run_ticks(fw, links, 90_000, 100_000)
    after = tracemalloc.take_snapshot()
    tracemalloc.stop()
    grown = sum(s.size_diff for s in after.compare_to(before, "filename") if "/firmware/" in str(s.traceback))
    size_100k, text_100k = fw.stats.footprint, fw._stats_json()
    assert fw.stats.ticks == 99_999
    assert size_100k["perf_counts"] == size_1k["perf_counts"]
    assert size_100k["stalls"] == size_1k["stalls"] and size_100k["missing"] == size_1k["missing"] == MAX_MISSING
    assert fw.stats.stalls_total > 10 * LAST_STALLS  # the rings did fill and turn over
    # The file's text: the same records, a few more digits at most.
    doc_1k, doc_100k = json.loads(text_1k), json.loads(text_100k)
    assert len(doc_100k["loop"]["stalls"]) == len(doc_1k["loop"]["stalls"])
    assert abs(len(text_100k) - len(text_1k)) < 0.10 * len(text_1k)  # the stall records' stamps have more digits
    assert doc_100k["loop"]["window"]["ticks"] == 6000  # a whole window of 60 s
    assert grown < 16_000, f"the firmware's objects grew by {grown} bytes over the last 10 000 ticks"


def test_perf_quantiles_are_hdrhistograms_own() -> None:
    """The numpy read of the histogram gives exactly what hdrhistogram's own loop gives."""
    p = Perf()
    rng = random.Random(7)
    for _ in range(20_000):
        p.record(rng.lognormvariate(-7.5, 1.0))
    ours = p.quantiles()
    theirs = p._h.get_percentile_to_value_dict([50.0, 99.0, 99.9])
    assert ours == {q: v / 1e6 for q, v in theirs.items()}
    assert p.n == 20_000 and p.max_s >= ours[99.9] >= ours[99.0] >= ours[50.0] > 0
    p.record(float("nan"))  # a clock gone wrong is not a duration
    assert p.n == 20_000


def test_the_first_checkpoint_builds_no_table_in_the_loop() -> None:
    """The quantiles' table of highest values (about 7 ms of hdrhistogram's Python per process)
    is built when the counters are made, at start-up: a checkpoint in the loop, the first one
    included, only reads it."""
    perf._highest_values.cache_clear()
    p = Perf()  # what LoopStats makes before the first tick
    built = perf._highest_values.cache_info().misses
    assert built == 1
    p.record(0.002)
    assert p.quantiles()[50.0] > 0
    assert perf._highest_values.cache_info().misses == built


def test_robot_sims_loop_keeps_nothing_per_tick(tmp_path: Path) -> None:
    sc = scenario.load("square")
    world = build.world(sc)
    ids = sorted(world.robots)
    disk = DiskThread()
    journal = Journal(tmp_path / "truth.journal", ids, 72, disk)
    health = LoopHealth(tmp_path / "robot_sim.json", disk)
    rng = random.Random(3)
    stamps = [0.0] * (len(PHASES) + 1)

    def run(k0: int, k1: int) -> None:
        for k in range(k0, k1):
            for r in world.robots.values():
                r.left.target_counts_per_s, r.right.target_counts_per_s = 3000, 3100
            world.step(0.01)
            journal.append(world)
            late = 0.006 if k % 20 == 0 else rng.expovariate(1 / 0.0005)
            health.tick(k, late, 1.0e9 + k * 0.01, stamps)
            stamps[:] = [k * 0.01 + 1e-4 * i for i in range(len(stamps))]
            health.phases.begin(k, stamps[0])
            for i in range(1, len(stamps)):
                health.phases.mark(i, stamps[i])
            health.phases.end()

    run(0, 1_000)
    summary_1k = json.dumps(health.summary())
    run(1_000, 85_000)
    tracemalloc.start()
    run(85_000, 90_000)
    journal.flush()  # what is in flight (JOURNAL_BUF_MAX at most) written at both snapshots
    assert disk.drain()
    before = tracemalloc.take_snapshot()
    run(90_000, 100_000)
    journal.flush()
    assert disk.drain()
    after = tracemalloc.take_snapshot()
    tracemalloc.stop()
    grown = sum(s.size_diff for s in after.compare_to(before, "filename") if "/robot_sim/" in str(s.traceback))
    summary_100k = json.dumps(health.summary())
    assert health.ticks == 100_000 and health.stalls_total >= 5000
    assert len(health.summary()["stalls"]) == len(json.loads(summary_1k)["stalls"]) == 50
    assert health.summary()["stalls"][-1]["prev_tick_ms"] == dict.fromkeys(PHASES, 0.1)  # the tick before's phases
    assert abs(len(summary_100k) - len(summary_1k)) < 0.05 * len(summary_1k)
    assert health.summary()["phases"]["world_step"]["mean_ms"] == 0.1  # a sum a phase, not a sample a tick
    assert grown < 16_000, f"robot_sim's objects grew by {grown} bytes over the last 10 000 ticks"
    journal.close()
    disk.close()
    assert json.loads((tmp_path / "robot_sim.json").read_text())["ticks"] > 0  # written by the disk thread
    # The truth is on disk, every row of it, and truth.npz is written from the file.
    journal.write_npz(tmp_path / "truth.npz", {}, 1.0)
    import numpy as np

    z = np.load(tmp_path / "truth.npz")
    assert z["t"].shape == (100_000,) and z[f"pose_{ids[0]}"].shape == (100_000, 3)
    assert math.isclose(float(z["t"][-1]), world.t)


def test_a_window_of_the_loop_rolls_over_in_place() -> None:
    st = LoopStats()
    for k in range(12_000):
        st.tick_done(0.001)
        st.started_late(0.0002)
        if k % 100 == 0:
            st.roll_window(k * 0.01)
    assert st.last_window is not None and st.last_window["ticks"] == 6001 and st.window.index == 1  # ticks 0..6000


def test_robot_sims_loop_hands_its_files_over_and_never_waits_on_them() -> None:
    """The world loop is the drives' heartbeat: with the disk thread stuck in a write (here, a pipe
    nobody reads), handing over a megabyte returns at once; it is all written, in order, when
    the disk moves again. A file to replace keeps only its newest text."""
    r, w = os.pipe()
    disk = DiskThread()
    sink = os.fdopen(w, "wb", buffering=0)
    chunks = [bytes([k]) * 100_000 for k in range(10)]
    for c in chunks:  # the pipe holds 64 kB: the writer is stuck in the first write
        disk.append(sink, c)
    assert disk.waits == 0 and not disk.drain(timeout_s=0.0)
    got = bytearray()
    with os.fdopen(r, "rb", buffering=0) as src:
        while len(got) < 1_000_000:
            got += src.read(1 << 16)
    assert disk.drain() and bytes(got) == b"".join(chunks)
    sink.close()
    disk.close()


def test_robot_sims_file_to_replace_keeps_its_newest_text(tmp_path: Path) -> None:
    disk = DiskThread()
    for k in range(200):
        disk.replace(tmp_path / "robot_sim.json", f"text {k}")
    assert disk.drain()
    disk.close()
    assert (tmp_path / "robot_sim.json").read_text() == "text 199" and not list(tmp_path.glob("*.tmp"))


def test_the_firmwares_writer_takes_the_tlog_in_order_and_drops_rather_than_wait(tmp_path: Path) -> None:
    """The firmware's loop hands the tlog's second of records to its statistics writer: with the
    writer stuck (a pipe nobody reads), the hand-over returns at once, up to APPEND_BACKLOG_MAX;
    beyond it a batch is dropped and counted, never waited for."""
    from firmware.runtime.stats_file import APPEND_BACKLOG_MAX, StatsWriter

    r, w = os.pipe()
    sink = os.fdopen(w, "wb", buffering=0)
    writer = StatsWriter(tmp_path / "firmware1.json")
    batch = 100_000
    kept = [bytes([k]) * batch for k in range(APPEND_BACKLOG_MAX // batch)]
    for b in kept:
        writer.append(sink, b)
    writer.append(sink, b"x" * batch)  # over the backlog: dropped
    assert writer.dropped_bytes == batch
    writer.submit('{"loop": {}}')
    got = bytearray()
    with os.fdopen(r, "rb", buffering=0) as src:
        while len(got) < len(kept) * batch:
            got += src.read(1 << 16)
    writer.close()
    sink.close()
    assert bytes(got) == b"".join(kept)
    assert json.loads((tmp_path / "firmware1.json").read_text()) == {"loop": {}}


def test_perf_records_where_hdrhistogram_itself_records() -> None:
    """Perf.record's inline counts index is the package's own: the same counts, total, min and
    max as record_value, over every bucket's edges, zero, a negative and the clamp."""
    p, h = Perf(), HdrHistogram(1, 3_600_000_000, 2)
    values = [0, 1, 2, 127, 128, 255, 256, 1000, 12_345, 2**31, 3_600_000_000]
    values += [2**e + d for e in range(1, 32) for d in (-1, 0, 1)]
    rng = random.Random(3)
    values += [int(rng.lognormvariate(6.0, 3.0)) for _ in range(5000)]
    for us in values:
        p.record(us / 1e6)
        h.record_value(min(int(us / 1e6 * 1e6), 3_600_000_000))
    p.record(-0.5)
    h.record_value(0)
    p.record(1e9)  # clamped to an hour, as record() always did
    h.record_value(3_600_000_000)
    assert list(p._h.counts) == list(h.counts)
    assert (p._h.total_count, p._h.min_value, p._h.max_value) == (h.total_count, h.min_value, h.max_value)


def test_the_recorders_frame_cache_stays_bounded_however_many_frames_are_distinct() -> None:
    """Every TPDO carries the wheel's position, so most frames of a bus are distinct: the
    recorder's cache of decoded frames fills to SEEN_MAX and stays there (one out for one in, not
    emptied and filled again, which grew the recorder's heap in steps), the frame that recurs every
    tick (SYNC) stays a hit throughout, and a frame decodes the same from the cache and after it
    was dropped."""
    from hil.canbus.decode import SEEN_MAX, FrameDecoder
    from hil.scenario.build import LEFT_NODE

    dec = FrameDecoder((LEFT_NODE,))
    tpdo = 0x180 + LEFT_NODE
    first = dec.record(tpdo, bytes.fromhex("3700") + (0).to_bytes(4, "little", signed=True))
    sizes = []
    for k in range(1, 30_001):  # five minutes of one drive's TPDO1 at 100 Hz
        dec.record(0x080, b"")
        frame = bytes.fromhex("3700") + (k * 37).to_bytes(4, "little", signed=True)
        dec.record(tpdo, frame)
        if k % 5_000 == 0:
            sizes.append(dec.cache.currsize)
    assert sizes == [SEEN_MAX] * len(sizes)
    assert dec.cache.hits == 30_000 - 1  # every SYNC but the first
    assert dec.cache.misses == 30_000 + 2
    assert dec.record(tpdo, bytes.fromhex("3700") + (0).to_bytes(4, "little", signed=True)) == first


def test_phase_cpu_is_timed_on_every_seventh_tick_and_averaged_over_those() -> None:
    """Wall time counts whatever ran in the loop's place; the thread's CPU clock does not. It is
    read on every CPU_EVERY-th tick only (a system call per phase), and the mean is over those."""
    cpu = [0.0]
    calls: list[int] = []
    timer = PhaseTimer(cpu_clock=lambda: calls.append(1) or cpu[0])
    for k in range(10 * CPU_EVERY):
        timer.start(float(k))
        cpu[0] += 0.0002 * (1 + k % 2)  # odd ticks cost twice the CPU in "law"
        timer.mark("law", k + 0.003)  # and 3 ms of wall time each: preempted
        cpu[0] += 0.0001
        timer.mark("outputs", k + 0.004)
    assert len(calls) == 10 * 3  # a start and two marks on each of the ten sampled ticks
    law, outputs = timer.summary()["law"], timer.summary()["outputs"]
    assert law["mean_ms"] == 3.0 and outputs["mean_ms"] == 1.0
    assert law["cpu_mean_ms"] == 0.3  # sampled ticks 0, 7, 14, ...: half of them odd
    assert outputs["cpu_mean_ms"] == 0.1


def test_robot_sims_phases_are_timed_on_the_cpu_clock_every_seventh_tick() -> None:
    """robot_sim's counterpart of the firmware's PhaseTimer: wall time every tick, the loop
    thread's CPU on every CPU_EVERY-th (a system call per mark), each phase's mean over those."""
    cpu = [0.0]
    calls: list[int] = []
    ph = PhaseTimes(cpu_clock=lambda: calls.append(1) or cpu[0])
    n = len(PHASES)
    for k in range(10 * SIM_CPU_EVERY):
        ph.begin(k, float(k))
        for i in range(1, n + 1):
            # serve_buses: 2 ms of wall time, preempted; its CPU 0.3 ms on even ticks, 0.1 on odd
            cpu[0] += (0.0003 if k % 2 == 0 else 0.0001) if i == 1 else 0.00005
            ph.mark(i, k + 0.002 + 0.0001 * (i - 1))
        ph.end()
    assert len(calls) == 10 * (n + 1)  # a start and every mark, on the ten sampled ticks only
    summary = ph.summary()
    assert list(summary) == list(PHASES)
    assert summary["serve_buses"]["mean_ms"] == 2.0 and summary["serve_buses"]["max_ms"] == 2.0
    assert summary["serve_buses"]["cpu_mean_ms"] == 0.2  # sampled ticks 0, 7, 14, ...: half of them odd
    assert summary["world_step"] == {"mean_ms": 0.1, "max_ms": 0.1, "cpu_mean_ms": 0.05}
