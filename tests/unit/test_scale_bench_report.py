"""`fleet bench --robots`'s table and plot (hil.perf.scale_bench) from a result shaped as the
bench writes it: a failed realtime size is named as failed, its figures drawn apart."""

from __future__ import annotations

import copy
from pathlib import Path

from artifacts import assert_a_plot

from hil.perf import scale_bench

OK = {
    "robots": 4, "rt_overrun_pct": 0.0, "probe_overrun_pct": 0.0, "rt_period_error_p99_ms": 0.25, "rt_world_speed": 1.0,
    "rt_compute_p99_ms": 0.76, "rt_cpu_per_robot_tick_ms": 1.47, "rt_failure": None, "ls_speed": 4.95,
    "ls_wall_per_robot_tick_ms": 0.51, "ls_cpu_per_robot_tick_ms": 0.99, "ls_failure": None,
    "rt_cpu_share_pct": {"firmware (each, mean)": 10.8, "robot_sim": 11.1}, "rt_host_steal_pct": 0.0,
    "rt_rt_cpu_pct": 52.7, "rt_budget_pct": 190.0, "startup_s": 3.8, "firmware_rss_mib": 79.0,
}  # fmt: skip


def _result() -> dict:
    failed = copy.deepcopy(OK) | {"robots": 16, "rt_failure": "robot 0 ended in fault", "rt_period_error_p99_ms": 43.3,
                                  "ls_speed": 0.64, "rt_cpu_share_pct": None}  # fmt: skip
    gone = {k: None for k in OK} | {"robots": 32, "rt_failure": "a firmware's SDO timed out", "ls_speed": 0.22,
                                    "ls_failure": None, "startup_s": 18.9}  # fmt: skip
    return {"machine": {"cpus": 2, "python": "3.11.7", "platform": "Linux"}, "summary": [OK, failed, gone]}


def test_the_table_names_a_failed_size_and_the_plot_draws_every_panel(tmp_path: Path) -> None:
    r = _result()
    table = scale_bench.markdown(r).split("CPU per process")[0]  # the first table: one row per size
    rows = {line.split("|")[1].strip(): line for line in table.splitlines() if line.startswith("| ") and line[2].isdigit()}
    assert set(rows) == {"4", "16", "32"}
    assert "(failed)" in rows["16"] and "(failed)" in rows["32"] and "(failed)" not in rows["4"]
    assert "4.95x" in rows["4"] and "0.22x" in rows["32"]
    assert "| 53 (190) |" in rows["4"] and "| - |" in rows["32"]  # the real-time share beside the kernel's budget
    assert scale_bench.rt_share(OK | {"rt_budget_pct": None}) == "53 (unlimited)"
    scale_bench.plot(r, tmp_path / "bench.png")
    assert_a_plot(tmp_path / "bench.png", min_size=(1000, 700))
