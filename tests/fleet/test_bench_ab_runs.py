"""`fleet bench-ab` end to end, in lockstep (exact at any speed): a reference tree and this one run
in turns, each from its own code, and their ratio reported."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
from fleet_cli import REPO, FleetRun

from hil.perf import ab


def _marked_copy(dest: Path) -> Path:
    """This tree copied, its firmware package writing its process's argv to $CF_AB_MARK when
    imported: the proof that a reference run's robots run the reference's code, and the other
    tree's robots do not."""
    for pkg in ab.TREE_PACKAGES:
        shutil.copytree(REPO / pkg, dest / pkg, ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copy(REPO / "pyproject.toml", dest / "pyproject.toml")
    init = dest / "firmware" / "__init__.py"
    mark = 'import os as _os, sys as _sys\nopen(_os.environ["CF_AB_MARK"], "a").write(" ".join(_sys.argv) + "\\n")\n'
    init.write_text(init.read_text() + "\n" + mark)
    return dest


def test_bench_ab_runs_each_tree_from_its_own_code_and_reports_the_ratio(
    fleet: FleetRun, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    ref = _marked_copy(tmp_path / "ref")
    mark = tmp_path / "mark"
    monkeypatch.setenv("CF_AB_MARK", str(mark))  # the children inherit it
    r = fleet("bench-ab", "--ref-tree", ref, "--pairs", "1", "--duration", "2", "--clock", "lockstep",
              "--no-record", "--insecure", "--out", tmp_path / "out", timeout=600)  # fmt: skip
    assert r.returncode == 0, r.stdout[-1500:] + r.stderr[-2500:]
    doc = json.loads((tmp_path / "out" / "bench-ab.json").read_text())
    (pair,) = doc["pairs"]
    assert pair["order"] == ["ref", "this"]
    cpu = {s: pair[s]["cpu_per_robot_tick_ms"] for s in ("ref", "this")}
    assert all(pair[s]["exit_code"] == 0 and cpu[s] > 0 for s in cpu), pair
    assert doc["ratios"] == [round(cpu["this"] / cpu["ref"], 4)]
    assert doc["summary"]["ratio_median"] == doc["ratios"][0]
    robots = len(json.loads((tmp_path / "out" / "runs" / "ref-1" / "report.json").read_text())["loop"])
    lines = mark.read_text().splitlines()
    firmwares = [ln for ln in lines if "--config" in ln]
    assert len(firmwares) == robots and all("/runs/ref-1/" in ln for ln in firmwares), lines
    assert not any("/runs/this-1/" in ln for ln in lines), lines
    assert (tmp_path / "out" / "bench-ab.png").stat().st_size > 0
    assert "median ratio" in r.stdout
