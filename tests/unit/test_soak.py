"""`fleet soak`'s verdicts (hil.perf.soak), on samples shaped as the soak takes them."""

from __future__ import annotations

from pathlib import Path

import pytest
from fleet_cli import FleetRun

from hil.perf import soak

REPO = Path(__file__).resolve().parents[2]


def _sample(minute: float, anon: float, rss: float, ckpt_s: float) -> dict:
    win = {"ticks": 6000, "overruns": 0, "checkpoint_p99_s": ckpt_s, "period_error_p99_s": 1e-4}
    return {
        "uptime_s": 60.0 * minute,
        "sim_t_s": 60.0 * minute,
        "processes": {"robot_sim": {"rss_mib": rss, "anon_mib": anon, "cpu_pct": 12.0}},
        "loops": {"1": {"ticks": int(6000 * minute), "overruns": 1, "fault": None, "window": win}},
        "robot_sim": {},
    }


def test_memory_is_judged_by_what_a_leak_grows_against_the_fifth_minute() -> None:
    # robot_sim maps its journal at the end (VmRSS 91 -> 176 MiB): file pages, not a leak
    samples = [_sample(m, 60.0, 91.0, 0.0006) for m in range(1, 60)] + [_sample(60, 60.2, 176.0, 0.0006)]
    v = soak.verdicts(samples)
    assert v["reference_uptime_s"] == 300.0 and v["rss"]["robot_sim"]["growth_mib"] == 0.2 and v["rss_flat"]
    assert v["loops"]["1"] == {"ticks": 360000, "overruns": 1, "overrun_pct": 0.0003, "fault": None}
    leaking = samples[:-1] + [_sample(60, 66.0, 97.0, 0.0006)]
    assert not soak.verdicts(leaking)["rss_flat"]


def test_memory_at_the_worlds_last_tick_is_the_wrap_up_not_the_uptime() -> None:
    """The hour's last sample falls on the world's last tick, while robot_sim turns its journal
    into truth.npz (RssAnon 30.1 -> 45.6 MiB in a soak of d6df2d7): judged by the last sample of
    the running world. A leak that was there before the end still shows."""
    samples = [_sample(m, 30.1, 56.5, 0.0006) for m in range(1, 60)] + [_sample(60, 45.6, 154.4, 0.0006)]
    v = soak.verdicts(samples, 3600.0)
    assert v["rss_flat"] and v["end_uptime_s"] == 59 * 60.0 and v["rss"]["robot_sim"]["end_mib"] == 30.1
    assert v["loops"]["1"]["ticks"] == 360000  # the loops' figures are still the last sample's
    assert not soak.verdicts(samples)["rss_flat"]  # without the duration: the very last sample
    leaking = [_sample(m, 30.1 + 0.2 * m, 56.5, 0.0006) for m in range(1, 60)] + [_sample(60, 45.6, 154.4, 0.0006)]
    assert not soak.verdicts(leaking, 3600.0)["rss_flat"]


def test_a_checkpoint_that_grows_with_uptime_is_not_flat() -> None:
    samples = [_sample(m, 60.0, 91.0, 0.0006 * (1 + m / 10)) for m in range(1, 61)]
    v = soak.verdicts(samples)
    assert v["checkpoint"]["1"]["reference_p99_ms"] == 0.9 and not v["checkpoint_flat"]  # at minute 5
    assert soak.verdicts([_sample(m, 60.0, 91.0, 0.0006) for m in range(1, 61)])["checkpoint_flat"]


def test_the_checkpoint_is_judged_against_minute_five_not_the_first_minutes_start_up() -> None:
    """As today's hour drew it: the first window's checkpoint cheaper than any after (0.71 ms,
    then ~1.0-1.5 ms for the rest of the hour). A checkpoint that grows with uptime still fails."""
    samples = [_sample(m, 30.1, 56.5, 0.00071 if m == 1 else 0.00100) for m in range(1, 60)]
    samples.append(_sample(60, 30.1, 56.5, 0.00146))
    v = soak.verdicts(samples, 3600.0)
    c = v["checkpoint"]["1"]
    assert c["first_p99_ms"] == 0.71 and c["reference_p99_ms"] == 1.0 and c["last_p99_ms"] == 1.46 and v["checkpoint_flat"]
    growing = [_sample(m, 30.1, 56.5, 0.0005 * (1 + m / 5)) for m in range(1, 61)]
    assert not soak.verdicts(growing, 3600.0)["checkpoint_flat"]


def test_fleet_soak_refuses_bad_input_before_anything_runs(fleet: FleetRun) -> None:
    for args in (["--runs", "0"], ["--sample-every", "0"], ["--duration", "-5"], ["no-such-scenario"]):
        p = fleet("soak", *args)
        assert p.returncode == 2, (args, p.stdout, p.stderr)
        assert "error" in p.stderr.lower()


def test_ctrl_c_ends_the_series_of_runs_not_only_the_run(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    """`fleet soak --runs N`: a Ctrl-C during run 2 stops there (run 3 never starts); the runs so
    far are judged and written."""
    from hil.run import fleet_run
    from hil.run.options import RunResult
    from hil.scenario import load

    started: list[Path] = []
    loop = {"1": {"ticks": 13000, "overruns": 0, "period_error_p99_s": 2e-4, "fault": None}}

    def fake_run(sc: object, arg: str, out: Path, clock: str, transport: str, **_kw: object) -> RunResult:
        started.append(out)
        failure = fleet_run.INTERRUPTED if len(started) == 2 else None
        return RunResult({"loop": loop, "failure": failure}, out, failure, 0 if failure is None else 1)

    monkeypatch.setattr(fleet_run, "run", fake_run)
    doc = soak.runs(load("square"), "square", tmp_path, 5)
    assert [p.name for p in started] == ["run1", "run2"]
    assert doc["interrupted"] and doc["passed"] == 1 and len(doc["runs"]) == 2
    assert [r["within_targets"] for r in doc["runs"]] == [True, False]


def test_the_sampler_writes_each_sample_as_it_comes_and_keeps_none(tmp_path: Path) -> None:
    """A day's soak must not grow the bench by its own record: each sample goes to soak.jsonl as
    it is taken, none is held, and they are read back at the end (a kill's cut last line
    dropped). Sampled here is this process, as a fleet's only child."""
    import os
    from types import SimpleNamespace

    me = SimpleNamespace(name="firmware 1", proc=SimpleNamespace(pid=os.getpid()))
    bench = SimpleNamespace(children=[me], listener=None, recorder=None, infra=[], ids=[1], sim_progress=lambda: {"t": 1.0})
    seen: list[dict] = []
    sampler = soak.Sampler(0.0, tmp_path, on_sample=seen.append)
    for _ in range(4):  # the first call starts its clock, each after it samples (every 0 s)
        sampler(bench)  # type: ignore[arg-type]
    assert sampler.taken == 3 and not any(isinstance(v, list) and v for v in vars(sampler).values())
    path = tmp_path / "soak.jsonl"
    with path.open("a") as f:
        f.write('{"uptime_s": 9')  # a kill in the middle of a line
    back = soak.read_samples(path)
    assert back == seen and [set(s["processes"]) for s in back] == [{"firmware 1", "bench"}] * 3
    assert all(s["processes"]["bench"]["anon_mib"] > 0 and s["sim_t_s"] == 1.0 for s in back)


def _drifting(minute: float, ckpt_s: float, compute_s: float) -> dict:
    s = _sample(minute, 30.1, 56.5, ckpt_s)
    s["loops"]["1"]["window"]["compute_p50_s"] = compute_s
    return s


def test_a_checkpoint_is_judged_less_the_hosts_own_drift() -> None:
    """The host slower by 1.4x at the end (the tick's fixed work, compute p50, with it): a
    checkpoint at 2.2x its minute 5 is the host's, at 4x it grew by itself; with the host as it
    was, 2.2x is growth."""
    base = [_drifting(m, 0.0010, 0.00030) for m in range(1, 60)]
    v = soak.verdicts([*base, _drifting(60, 0.0022, 0.00042)], 3600.0)
    c = v["checkpoint"]["1"]
    assert (c["ratio"], c["host_ratio"], c["ratio_less_host"]) == (2.2, 1.4, 1.571) and v["checkpoint_flat"]
    assert not soak.verdicts([*base, _drifting(60, 0.0040, 0.00042)], 3600.0)["checkpoint_flat"]
    assert not soak.verdicts([*base, _drifting(60, 0.0022, 0.00030)], 3600.0)["checkpoint_flat"]
    faster = soak.verdicts([*base, _drifting(60, 0.0022, 0.00020)], 3600.0)  # a faster host excuses nothing
    assert faster["checkpoint"]["1"]["ratio_less_host"] == 3.3 and not faster["checkpoint_flat"]
