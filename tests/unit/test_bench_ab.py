"""`fleet bench-ab` (hil.perf.ab) without a fleet: the turns and their order, the ratios and their
summary, a reference extracted from git, and the bad inputs refused before anything runs."""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path
from typing import Any

import pytest

from hil.cli import main as cli_main
from hil.perf import ab


def _fake_runs(monkeypatch: pytest.MonkeyPatch, cost: dict[str, float], drift: float) -> list[str]:
    """run_once replaced: each side's cost, every run a little dearer than the last (the host's
    drift); returns the sides in the order they ran."""
    ran: list[str] = []

    def run_once(plan: ab.AbPlan, tree: Path, out: Path) -> dict[str, Any]:
        side = out.name.split("-")[0]
        ran.append(side)
        return {"exit_code": 0, "wall_s": 1.0, "cpu_per_robot_tick_ms": cost[side] * (1 + drift * len(ran))}

    monkeypatch.setattr(ab, "run_once", run_once)
    return ran


def test_pairs_swap_their_order_and_the_median_ratio_is_the_summary(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    ran = _fake_runs(monkeypatch, {"ref": 2.0, "this": 1.0}, drift=0.01)
    seen: list[tuple[int, str]] = []
    doc = ab.bench(ab.AbPlan("square", 3, 5.0), tmp_path, "abc123", tmp_path, lambda k, s, _r: seen.append((k, s)))
    assert ran == ["ref", "this", "this", "ref", "ref", "this"]
    assert seen == [(1, "ref"), (1, "this"), (2, "this"), (2, "ref"), (3, "ref"), (3, "this")]
    assert [r["order"] for r in doc["pairs"]] == [["ref", "this"], ["this", "ref"], ["ref", "this"]]
    # the drift favours whichever side runs first: the swapped pair errs the other way
    assert doc["ratios"] == [round(1.02 / 2.02, 4), round(1.03 / 2.08, 4), round(1.06 / 2.10, 4)]
    s = doc["summary"]
    assert s["ratio_median"] == round(1.06 / 2.10, 4)
    assert s["failed_runs"] == 0 and s["pairs_with_figures"] == 3
    assert json.loads((tmp_path / "bench-ab.json").read_text())["summary"] == s


def test_a_run_without_a_figure_leaves_its_pair_out_of_the_ratio(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    calls = iter([{"exit_code": 1, "wall_s": 3.0, "cpu_per_robot_tick_ms": None, "failure": "no report.json"},
                  {"exit_code": 0, "wall_s": 3.0, "cpu_per_robot_tick_ms": 1.5}])  # fmt: skip
    monkeypatch.setattr(ab, "run_once", lambda *_a: next(calls))
    doc = ab.bench(ab.AbPlan("square", 1, None), tmp_path, "old", tmp_path)
    assert doc["ratios"] == [None]
    assert doc["summary"]["ratio_median"] is None and doc["summary"]["failed_runs"] == 1
    ab.plot(doc, tmp_path / "p.png")  # a pair without a ratio still plots
    assert (tmp_path / "p.png").stat().st_size > 0


def test_ctrl_c_keeps_the_whole_pairs_before_it(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    ran = _fake_runs(monkeypatch, {"ref": 2.0, "this": 1.0}, drift=0.0)
    fake = ab.run_once

    def interrupted_third(plan: ab.AbPlan, tree: Path, out: Path) -> dict[str, Any]:
        if len(ran) == 2:
            raise KeyboardInterrupt
        return fake(plan, tree, out)

    monkeypatch.setattr(ab, "run_once", interrupted_third)
    doc = ab.bench(ab.AbPlan("square", 3, None), tmp_path, "old", tmp_path)
    assert doc["interrupted"] and len(doc["pairs"]) == 1 and doc["ratios"] == [0.5]
    assert json.loads((tmp_path / "bench-ab.json").read_text())["interrupted"] is True


def _git(repo: Path, *args: str) -> None:
    subprocess.run(["git", "-C", str(repo), *args], check=True, capture_output=True)


def test_a_revision_is_extracted_with_its_own_entry_point(tmp_path: Path) -> None:
    assert shutil.which("git"), "git is needed (.ci/run installs it)"
    repo = tmp_path / "repo"
    for pkg in ab.TREE_PACKAGES:
        (repo / pkg).mkdir(parents=True)
        (repo / pkg / "__init__.py").write_text("")
    (repo / "pyproject.toml").write_text('[project]\nname = "x"\n[project.scripts]\nfleet = "hil.cli:main"\n')
    _git(repo, "init", "-q")
    _git(repo, "add", ".")
    _git(repo, "-c", "user.name=t", "-c", "user.email=t@t", "commit", "-qm", "first")
    tree = ab.extract_revision("HEAD", tmp_path / "out", repo)
    assert ab.is_tree(tree) and len((tree / "REVISION").read_text().strip()) == 40
    assert ab.entry_point(tree) == ("hil.cli", "main")
    (tree / "pyproject.toml").unlink()
    assert ab.entry_point(tree) == ab.DEFAULT_ENTRY
    with pytest.raises(ab.AbError, match="'nosuchrev': not a revision"):
        ab.extract_revision("nosuchrev", tmp_path / "out2", repo)
    _git(repo, "rm", "-rq", "hil")
    _git(repo, "-c", "user.name=t", "-c", "user.email=t@t", "commit", "-qm", "no hil")
    with pytest.raises(ab.AbError, match="no firmware, robot_sim, hil packages"):
        ab.extract_revision("HEAD", tmp_path / "out3", repo)


@pytest.mark.parametrize(
    ("args", "says"),
    [
        ([], "give the reference once"),
        (["HEAD", "--ref-tree", "."], "give the reference once"),
        (["--ref-tree", "{tmp}"], "no firmware, robot_sim, hil packages"),
        (["HEAD", "--pairs", "0"], "--pairs: at least 1"),
        (["HEAD", "--duration", "-1"], "--duration: seconds > 0"),
        (["HEAD", "--scenario", "nosuchscenario"], "nosuchscenario"),
    ],
)
def test_bad_input_is_refused_before_anything_runs(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], args: list[str], says: str
) -> None:
    argv = ["bench-ab", *(x.replace("{tmp}", str(tmp_path)) for x in args), "--out", str(tmp_path / "out")]
    assert cli_main.main(argv) == 2
    assert says in " ".join(capsys.readouterr().err.split())  # rich wraps the line
    assert not (tmp_path / "out" / "runs").exists()
