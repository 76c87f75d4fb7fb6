"""A long run's recording in parts (hil.record.parts): each part a whole MCAP file that opens on
its own, and the parts read together the same messages as one file of the same run. Written
from the reference engine in this process, so the parts are a few sim seconds each."""

from pathlib import Path

from mcap.reader import make_reader

from hil import scenario
from hil.engine import reference
from hil.record import mcap_read, run_mcap
from hil.record.parts import part_path, parts, replace_parts


def _record(out: Path, split_every_s: float | None) -> run_mcap.RunMcap:
    sc = scenario.with_duration(scenario.load("square"), 3.2)
    out.mkdir()
    mc = run_mcap.open_run(sc, "square", out, engine="sim", split_every_s=split_every_s)
    reference.run(sc, on_batch=mc.feed)
    mc.close()
    return mc


def _key(m: mcap_read.Msg) -> tuple:
    value = m.value if isinstance(m.value, dict) else m.value.SerializeToString()
    return m.topic, m.log_time_ns, value


def test_parts_read_as_the_one_file_of_the_same_run_and_each_opens_alone(tmp_path: Path) -> None:
    whole = _record(tmp_path / "whole", None)
    split = _record(tmp_path / "split", 1.0)
    first = tmp_path / "split" / "run.mcap"
    assert whole.parts == [tmp_path / "whole" / "run.mcap"]
    assert split.parts == parts(first) == [first, *(tmp_path / "split" / f"run-00{i}.mcap" for i in (1, 2, 3))]
    assert split.summary()["parts"] == ["run.mcap", "run-001.mcap", "run-002.mcap", "run-003.mcap"]
    assert split.summary()["bytes"] == sum(p.stat().st_size for p in split.parts)
    # the same messages, and each later part's obstacles at its start (the scene from its first message)
    got, want = list(mcap_read.messages(first)), list(mcap_read.messages(whole.path))
    static = "/world/obstacles"
    assert [_key(m) for m in got if m.topic != static] == [_key(m) for m in want if m.topic != static]
    begins = [float(mcap_read.metadata(p)["part"]["begins_s"]) for p in split.parts[1:]]
    obstacles = sorted([m.log_time_ns for m in want if m.topic == static] + [split.ns(t) for t in begins])
    assert [m.log_time_ns for m in got if m.topic == static] == obstacles
    assert split.counts.messages == whole.counts.messages | {static: whole.counts.messages[static] + 3}
    for i, p in enumerate(split.parts):  # each part alone: what a viewer given only it needs
        meta = mcap_read.metadata(p)
        assert meta["run"] == mcap_read.metadata(whole.path)["run"]
        assert (meta["part"]["index"] == str(i)) if i else ("part" not in meta)
        topics = {m.topic for m in mcap_read._messages(p, None)}
        assert {"/tf", "/robot1/pose", "/world/obstacles", "/world/robots", "/formation/error"} <= topics, (p, topics)
        times = [m.log_time_ns for m in mcap_read._messages(p, None)]
        lo, hi = run_mcap.RUN_EPOCH_NS + i * 10**9, run_mcap.RUN_EPOCH_NS + (i + 1) * 10**9
        assert lo <= min(times) and (max(times) <= hi + 10**7 or i == 3), (i, min(times) - lo, max(times) - hi)
        with p.open("rb") as f:  # the scenario attached to every part, not only the first
            assert [a.name for a in make_reader(f).iter_attachments()] == ["square.toml"]


def test_a_rewritten_recording_replaces_every_part_and_leaves_none_stale(tmp_path: Path) -> None:
    dest = tmp_path / "run.mcap"
    for i in range(4):
        part_path(dest, i).write_bytes(b"cut %d" % i)
    src = tmp_path / "tmp" / "run.mcap"
    src.parent.mkdir()
    for i in range(2):
        part_path(src, i).write_bytes(b"whole %d" % i)
    moved = replace_parts(src, dest)
    assert moved == [dest, tmp_path / "run-001.mcap"] == parts(dest)
    assert [p.read_bytes() for p in moved] == [b"whole 0", b"whole 1"]
    assert not part_path(dest, 2).exists() and not part_path(dest, 3).exists() and parts(src) == []
