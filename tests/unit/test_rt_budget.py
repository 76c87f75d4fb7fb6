"""The real-time budget: which processes of a run ran at a real-time policy, what they used, what
the kernel lets them have before it throttles them all, and the report's warning when they used
it (a 16-robot realtime fleet on two cores stopped for ~46 ms once a second)."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from hil.cli.terminal import rt_throttled
from hil.run import resources
from hil.run.resources import CpuMeter, realtime, rt_budget


def _busy_child() -> subprocess.Popen[bytes]:
    return subprocess.Popen(
        [sys.executable, "-c", "import time\nt = time.process_time()\nwhile time.process_time() - t < 0.3: pass\ntime.sleep(30)"]
    )


@pytest.mark.skipif(os.geteuid() != 0, reason="SCHED_FIFO needs root (CI and this machine run as root)")
def test_a_child_at_sched_fifo_is_counted_as_real_time_and_one_at_normal_priority_is_not() -> None:
    rt, normal = _busy_child(), _busy_child()
    try:
        os.sched_setscheduler(rt.pid, os.SCHED_FIFO, os.sched_param(1))
        meter = CpuMeter()
        meter.start([rt.pid, normal.pid], {rt.pid: "rt", normal.pid: "normal"})
        deadline = time.monotonic() + 10.0
        while min(meter.shares().get("rt", 0.0), meter.shares().get("normal", 0.0)) == 0.0 and time.monotonic() < deadline:
            time.sleep(0.05)
            meter.sample()
        assert realtime(rt.pid) is True and realtime(normal.pid) is False
        shares = meter.shares()
        assert meter.rt_share_pct() == pytest.approx(shares["rt"], abs=0.01)  # the FIFO child's, not the other's
    finally:
        for p in (rt, normal):
            p.kill()
            p.wait()
    assert realtime(rt.pid) is None  # gone


def test_the_budget_is_the_smaller_of_the_systems_and_the_root_groups(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    files = {"sys_rt": "950000", "sys_period": "1000000", "cg_rt": "900000", "cg_period": "1000000"}
    for name, text in files.items():
        (tmp_path / name).write_text(text + "\n")
    monkeypatch.setattr(resources, "RT_RUNTIME_FILES", (str(tmp_path / "sys_rt"), str(tmp_path / "cg_rt")))
    monkeypatch.setattr(resources, "RT_PERIOD_FILES", (str(tmp_path / "sys_period"), str(tmp_path / "cg_period")))
    assert rt_budget(2) == {"runtime_us": 900000, "period_us": 1000000, "pct": 180.0}
    (tmp_path / "cg_rt").write_text("-1\n")  # that group unlimited: the system's holds
    assert rt_budget(2) == {"runtime_us": 950000, "period_us": 1000000, "pct": 190.0}
    (tmp_path / "sys_rt").write_text("-1\n")
    assert rt_budget(2) is None  # no throttling at all
    monkeypatch.setattr(resources, "RT_RUNTIME_FILES", (str(tmp_path / "missing"),))
    monkeypatch.setattr(resources, "RT_PERIOD_FILES", (str(tmp_path / "sys_period"),))
    assert rt_budget(2) is None  # unreadable


def test_the_caption_warns_only_when_the_fleet_used_the_budget() -> None:
    budget = {"runtime_us": 950000, "period_us": 1000000, "pct": 190.0}
    warned = rt_throttled({"rt_cpu_pct": 188.5, "rt_budget": budget})
    assert "used 188 % of the 190 %" in warned and "up to 50 ms a second" in warned
    assert rt_throttled({"rt_cpu_pct": 120.0, "rt_budget": budget}) == ""
    assert rt_throttled({"rt_cpu_pct": 188.5, "rt_budget": None}) == ""  # unlimited
    assert rt_throttled({}) == ""  # a report from before these fields


def test_a_kernel_that_never_throttles_is_reported_as_saturation_not_throttling() -> None:
    whole = {"runtime_us": 1000000, "period_us": 1000000, "pct": 200.0}  # sched_rt_runtime_us = period
    warned = rt_throttled({"rt_cpu_pct": 195.0, "rt_budget": whole})
    assert "used 195 % of the machine's 200 %" in warned and "saturated" in warned
    assert "throttled" not in warned and "ms a second" not in warned
    assert rt_throttled({"rt_cpu_pct": 150.0, "rt_budget": whole}) == ""
