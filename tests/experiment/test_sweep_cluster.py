"""``fleet sweep`` and ``fleet tune`` as a user runs them, on a small LocalCluster: the same table
from one worker and from two, a worker SIGKILLed mid-sweep, Ctrl-C then --resume, a run whose
scenario is invalid, a bad file; a study that resumes and a tuned scenario that loads."""

from __future__ import annotations

import argparse
import json
import signal
import time
import tomllib
from pathlib import Path

import psutil
import pyarrow.parquet as pq
import pytest
from fleet_cli import fleet, fleet_popen

from hil import scenario
from hil.cli.cmd_experiment import workers_arg
from hil.cli.common import UsageError
from hil.experiment import sweep_file
from hil.experiment.errors import SweepError
from hil.experiment.journal import Journal

SWEEP = """
base = "square"
seeds = 3
metrics = ["formation_error_rms_m", "min_interrobot_distance_m"]
[set]
duration_s = 4.0
[[axes]]
path = "network.loss"
values = [0.0, 0.3, 1.5]          # 1.5: not a probability, so those runs are rows with their error
[[axes]]
path = "network.delay_ms"
values = [0, 100]
"""
RUNS = 3 * 2 * 3
TABLES = ("runs.csv", "summary.csv")


def _write(tmp: Path, text: str = SWEEP) -> Path:
    p = tmp / "s.sweep.toml"
    p.write_text(text)
    return p


@pytest.fixture(scope="module")
def one_worker(tmp_path_factory: pytest.TempPathFactory) -> Path:
    tmp = tmp_path_factory.mktemp("one")
    r = fleet("sweep", _write(tmp), "--out", tmp / "out", "--workers", 1, timeout=300)
    assert r.returncode == 0, r.stderr
    return tmp / "out"


def _rows(out: Path) -> int:
    try:
        return len((out / "runs.jsonl").read_text().splitlines()) - 1
    except OSError:
        return 0


def _wait_rows(out: Path, n: int, proc: object) -> int:
    end = time.monotonic() + 120
    while (k := _rows(out)) < n:
        assert time.monotonic() < end and proc.poll() is None, "the sweep ended or stalled before it had rows"  # type: ignore[attr-defined]
        time.sleep(0.02)
    return k


def test_one_and_two_workers_give_the_same_tables_and_the_hil_confirms_the_best(one_worker: Path, tmp_path: Path) -> None:
    r = fleet("sweep", _write(tmp_path), "--out", tmp_path / "out", "--workers", 2, "--confirm-hil", 1, timeout=300, columns=200)
    assert r.returncode == 0, r.stderr
    two = tmp_path / "out"
    for name in TABLES:
        assert (two / name).read_bytes() == (one_worker / name).read_bytes(), name
    a, b = pq.read_table(one_worker / "sweep.parquet"), pq.read_table(two / "sweep.parquet")
    assert a.num_rows == b.num_rows == RUNS
    assert a.drop_columns(["wall_s", "cpu_s", "worker"]).equals(b.drop_columns(["wall_s", "cpu_s", "worker"]))
    assert set(b.column("worker").to_pylist()) == {"0", "1"}  # both workers ran runs
    errors = [e for e in b.column("error").to_pylist() if e]
    assert len(errors) == 6 and all(e.startswith("network.loss:") for e in errors)
    rep = json.loads((two / "report.json").read_text())
    assert rep["done"] == RUNS and rep["errors"] == 6 and rep["bench"]["workers"] == 2 and rep["bench"]["runs_per_min"] > 0
    for f in rep["files"]:
        assert (two / f).stat().st_size > 0, f
    # the best point (the lowest formation error: no loss, no delay) again as a HIL lockstep fleet
    (c,) = rep["confirm_hil"]
    assert c["point"] == {"network.loss": "0.0", "network.delay_ms": "0"} and c["failure"] is None
    assert c["relative_difference"] < 0.05 and abs(c["formation_error_ratio"] - 1.0) < 0.05
    assert "formation_error_rms_m" in r.stdout  # the terminal's table


def test_a_worker_killed_mid_sweep_has_its_runs_rerun(one_worker: Path, tmp_path: Path) -> None:
    out = tmp_path / "out"
    proc = fleet_popen("sweep", _write(tmp_path), "--out", out, "--workers", 2)
    try:
        _wait_rows(out, 1, proc)
        workers = [p for p in psutil.Process(proc.pid).children(recursive=True) if "spawn_main" in " ".join(p.cmdline())]
        assert len(workers) == 2
        workers[0].send_signal(signal.SIGKILL)
        at_kill = _rows(out)
        assert proc.wait(timeout=300) == 0, proc.stderr.read() if proc.stderr else ""
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert at_kill < RUNS  # it was killed mid-sweep
    for name in TABLES:
        assert (out / name).read_bytes() == (one_worker / name).read_bytes(), name


def test_ctrl_c_keeps_the_finished_runs_and_resume_runs_only_the_rest(one_worker: Path, tmp_path: Path) -> None:
    out = tmp_path / "out"
    sweep = _write(tmp_path)
    proc = fleet_popen("sweep", sweep, "--out", out, "--workers", 1)
    try:
        _wait_rows(out, 2, proc)
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=120) == 130
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    kept = _rows(out)
    assert 2 <= kept < RUNS
    assert len((out / "runs.csv").read_text().splitlines()) == kept + 1  # the tables of what it had
    r = fleet("sweep", sweep, "--out", out, "--workers", 1, "--resume", timeout=300)
    assert r.returncode == 0, r.stderr
    rep = json.loads((out / "report.json").read_text())
    assert (rep["resumed"], rep["ran_now"], rep["done"]) == (kept, RUNS - kept, RUNS)
    for name in TABLES:
        assert (out / name).read_bytes() == (one_worker / name).read_bytes(), name
    # the same command again without --resume does not overwrite what it ran; another sweep's
    # --resume into the same directory is refused (the command's exit 2 is the test below's)
    with pytest.raises(SweepError, match="--resume to go on with it"):
        Journal(out, sweep_file.load(str(sweep)), resume=False)
    with pytest.raises(SweepError, match="another sweep's journal"):
        Journal(out, sweep_file.load(str(_write(tmp_path, SWEEP.replace("seeds = 3", "seeds = 4")))), resume=True)
    assert _rows(out) == RUNS


def test_a_bad_sweep_file_is_exit_2_naming_the_field(tmp_path: Path) -> None:
    """The command's side of bad input (the fields themselves: test_sweep_file.py)."""
    bad = SWEEP.replace('path = "network.delay_ms"', 'path = "robots.9.gains.alpha"')
    r = fleet("sweep", _write(tmp_path, bad), "--out", tmp_path / "out", columns=300)
    assert r.returncode == 2 and "axes[1].path: 'robots.9.gains.alpha': no robot with id 9" in r.stderr, r.stderr
    assert not (tmp_path / "out").exists()  # nothing ran, nothing was written
    with pytest.raises(UsageError, match="--workers"):
        workers_arg(argparse.Namespace(workers=0, scheduler=None))
    with pytest.raises(UsageError, match="--scheduler"):
        workers_arg(argparse.Namespace(workers=None, scheduler="127.0.0.1:8786"))


SPACE = """
[[params]]
path = "robots.*.gains.alpha"
low = 0.3
high = 3.0
log = true
[[params]]
path = "robots.*.gains.gamma"
low = 0.5
high = 6.0
"""


def test_tune_resumes_its_study_and_writes_a_scenario_with_the_best_values(tmp_path: Path) -> None:
    space = tmp_path / "space.toml"
    space.write_text(SPACE)
    two = ("--objective", "formation_error_rms_m", "--objective", "min_interrobot_distance_m")
    args = ("tune", "square", "--space", space, *two,
            "--under", "duration_s=3", "--under", "network.loss=0.2", "--seeds", 2, "--check-seeds", 2, "--workers", 2,
            "--out", tmp_path / "t")  # fmt: skip
    r = fleet(*args, "--trials", 4, timeout=300)
    assert r.returncode == 0, r.stderr
    r = fleet(*args, "--trials", 6, timeout=300)  # the same study, two more trials
    assert r.returncode == 0, r.stderr
    trials = (tmp_path / "t" / "trials.csv").read_text().splitlines()
    assert len(trials) == 1 + 6 and all(",COMPLETE," in t for t in trials[1:])
    rep = json.loads((tmp_path / "t" / "report.json").read_text())
    best = tomllib.loads((tmp_path / "t" / "best.toml").read_text())
    sc = scenario.parse(best, "best")
    alpha = rep["best"]["robots.*.gains.alpha"]
    assert all(r.gains.alpha == alpha for r in sc.robots if r.role == "follower") and sc.network.default.loss == 0.2
    assert set(rep["check"]["objectives"]) == {"formation_error_rms_m", "min_interrobot_distance_m"}
    assert rep["front"] and (tmp_path / "t" / "pareto.png").stat().st_size > 0


def test_an_existing_cluster_started_with_dasks_own_commands_gives_the_same_tables(one_worker: Path, tmp_path: Path) -> None:
    """``--scheduler``: a scheduler and a worker started as Dask's docs say (its ``dask`` command),
    on loopback; the sweep's runs go there and its tables are the LocalCluster's."""
    import subprocess
    import sys

    from hil.net.ports import free_ports

    (port,) = free_ports(1)
    dask = [sys.executable, "-m", "distributed.cli.dask_scheduler"]
    sched = subprocess.Popen(
        [*dask, "--host", "127.0.0.1", "--port", str(port), "--no-dashboard"], stderr=subprocess.PIPE, text=True
    )
    worker = None
    try:
        address = f"tcp://127.0.0.1:{port}"
        argv = [
            "-m",
            "distributed.cli.dask_worker",
            address,
            "--nworkers",
            "1",
            "--nthreads",
            "1",
            "--host",
            "127.0.0.1",
            "--no-dashboard",
        ]
        worker = subprocess.Popen([sys.executable, *argv], stderr=subprocess.DEVNULL)
        r = fleet("sweep", _write(tmp_path), "--out", tmp_path / "out", "--scheduler", address, timeout=300)
        assert r.returncode == 0, r.stderr
        rep = json.loads((tmp_path / "out" / "report.json").read_text())
        assert rep["scheduler"] == address and rep["bench"]["workers"] == 1
        for name in TABLES:
            assert (tmp_path / "out" / name).read_bytes() == (one_worker / name).read_bytes(), name
    finally:
        for p in (worker, sched):
            if p is not None:
                p.terminate()
                try:
                    p.wait(timeout=20)
                except subprocess.TimeoutExpired:
                    p.kill()
                    p.wait()
