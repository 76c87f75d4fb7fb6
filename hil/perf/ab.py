"""`fleet bench-ab`: this tree's CPU per robot-tick against another tree's, measured in turns.

This host's hour moves a robot-tick's CPU by up to 2.8x with no change of code
(docs/known-limits.md), so a figure from another day says little about a change. Measured in
turns on the same machine within minutes, the two trees meet the same host: their ratio is the
change's. Each pair runs the reference tree and this one back to back, the order swapped every
other pair (ref-this, this-ref, ...), so that a host growing slower or faster through the series
does not favour the side that always runs second.

The reference is a git revision (extracted with ``git archive`` from the repository this tree is
in) or a directory holding a tree (``--ref-tree``). It runs with this interpreter and its
packages, its own ``firmware``, ``robot_sim`` and ``hil`` first on the path (PYTHONPATH, and the
working directory for ``python -m``): a reference that needs packages this one lacks fails its
first run with its own error, which is reported. Every run is a plain ``fleet run`` in a child
process; its report.json gives the figures (hil.perf.soak.judge).

Writes ``bench-ab.json`` (each run's figures, each pair's ratio, the summary) after every run, and
``bench-ab.png``: both sides' CPU per robot-tick by pair, and the ratio.
"""

from __future__ import annotations

import io
import json
import os
import shutil
import statistics
import subprocess
import sys
import tarfile
import time
import tomllib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import hil
from hil.perf.soak import judge

SIDES = ("ref", "this")
TREE_PACKAGES = ("firmware", "robot_sim", "hil")  # what makes a directory a tree of this project
DEFAULT_ENTRY = ("hil.cli.main", "main")


class AbError(ValueError):
    """A reference that cannot be had (unknown revision, not a tree, no git)."""


@dataclass(frozen=True)
class AbPlan:
    scenario: str  # built-in name or .toml file, as `fleet run` takes it
    pairs: int
    duration_s: float | None  # None: the scenario's own
    clock: str = "realtime"
    record: bool = True
    insecure: bool = False


def this_tree() -> Path:
    """The directory this bench's own packages are imported from."""
    return Path(hil.__file__).resolve().parent.parent


def is_tree(d: Path) -> bool:
    return all((d / p / "__init__.py").is_file() for p in TREE_PACKAGES)


def _need_git() -> None:
    if shutil.which("git") is None:
        raise AbError("git is not installed: give the reference as a directory (--ref-tree)")


def repository(start: Path) -> Path:
    """The top of the git work tree ``start`` is in."""
    _need_git()
    top = subprocess.run(["git", "-C", str(start), "rev-parse", "--show-toplevel"], capture_output=True, text=True)
    if top.returncode != 0:
        raise AbError(f"{start}: not in a git repository (say where with --repo, or give --ref-tree DIR)")
    return Path(top.stdout.strip())


def extract_revision(rev: str, dest: Path, repo: Path) -> Path:
    """The tree of git revision ``rev`` of ``repo`` in ``dest`` (emptied first)."""
    _need_git()
    probe = subprocess.run(["git", "-C", str(repo), "rev-parse", "--verify", "--quiet", f"{rev}^{{commit}}"],
                           capture_output=True, text=True)  # fmt: skip
    if probe.returncode != 0:
        raise AbError(f"{rev!r}: not a revision of the repository at {repo}")
    commit = probe.stdout.strip()
    tar = subprocess.run(["git", "-C", str(repo), "archive", "--format=tar", commit], capture_output=True, check=True)
    if dest.exists():
        shutil.rmtree(dest)
    dest.mkdir(parents=True)
    with tarfile.open(fileobj=io.BytesIO(tar.stdout)) as tf:
        tf.extractall(dest, filter="data")
    if not is_tree(dest):
        raise AbError(f"{rev} ({commit[:10]}): no {', '.join(TREE_PACKAGES)} packages at its top level")
    (dest / "REVISION").write_text(commit + "\n")
    return dest


def _order(pair: int) -> tuple[str, str]:
    return SIDES if pair % 2 == 1 else (SIDES[1], SIDES[0])


def entry_point(tree: Path) -> tuple[str, str]:
    """The tree's own `fleet` (module, function), from its pyproject.toml: it has moved before."""
    try:
        spec = tomllib.loads((tree / "pyproject.toml").read_text())["project"]["scripts"]["fleet"]
    except (OSError, KeyError, tomllib.TOMLDecodeError):
        return DEFAULT_ENTRY
    module, _, func = str(spec).partition(":")
    return module, func or "main"


def _command(plan: AbPlan, tree: Path, out: Path) -> list[str]:
    """The tree's `fleet run` as its console script would call it, with this interpreter."""
    module, func = entry_point(tree)
    call = f"import sys, importlib; sys.exit(importlib.import_module({module!r}).{func}())"
    cmd = [sys.executable, "-c", call, "run", plan.scenario, "--out", str(out)]
    if plan.duration_s is not None:
        cmd += ["--duration", f"{plan.duration_s:g}"]
    if plan.clock != "realtime":
        cmd += ["--clock", plan.clock]
    if not plan.record:
        cmd.append("--no-record")
    if plan.insecure:
        cmd.append("--insecure")
    return cmd


def run_once(plan: AbPlan, tree: Path, out: Path) -> dict[str, Any]:
    """One ``fleet run`` of ``tree`` into ``out`` (absolute: the run's working directory is the
    tree): its exit code, wall time and figures."""
    if out.exists():
        shutil.rmtree(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    env = dict(os.environ)
    env["PYTHONPATH"] = str(tree) + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    t0 = time.monotonic()
    with (out.parent / f"{out.name}.log").open("w") as log:
        proc = subprocess.Popen(_command(plan, tree, out), cwd=tree, env=env, stdout=log, stderr=subprocess.STDOUT)
        try:
            code = proc.wait()
        except KeyboardInterrupt:
            proc.wait()  # Ctrl-C reached the run as well (one process group): it stops its fleet itself
            raise
    row: dict[str, Any] = {"exit_code": code, "wall_s": round(time.monotonic() - t0, 1), "started_utc": _utc(t0)}
    rep = out / "report.json"
    if not rep.is_file():
        return row | {"cpu_per_robot_tick_ms": None, "failure": f"no report.json (exit {code}, see {out.name}.log)"}
    try:
        return row | judge(json.loads(rep.read_text()))
    except (KeyError, TypeError, ValueError) as e:  # a reference whose report has another shape
        return row | {"cpu_per_robot_tick_ms": None, "failure": f"report.json unreadable here: {e!r}"}


def _utc(mono: float) -> str:
    return time.strftime("%H:%M:%S", time.gmtime(time.time() - (time.monotonic() - mono)))


def ratios(rows: list[dict[str, Any]]) -> list[float | None]:
    """Each pair's this / ref CPU per robot-tick (None where either side has no figure)."""
    out: list[float | None] = []
    for r in rows:
        a, b = r["ref"].get("cpu_per_robot_tick_ms"), r["this"].get("cpu_per_robot_tick_ms")
        out.append(None if not a or b is None else round(b / a, 4))
    return out


def summary(rows: list[dict[str, Any]], pair_ratios: list[float | None]) -> dict[str, Any]:
    """The pairs' ratios (``ratios(rows)``), their median (the figure to quote: one slow run moves
    it least) and the ratio of the two sides' means."""
    rs = [r for r in pair_ratios if r is not None]
    side = {s: [r[s]["cpu_per_robot_tick_ms"] for r in rows if r[s].get("cpu_per_robot_tick_ms")] for s in SIDES}
    means = {s: round(statistics.fmean(v), 4) if v else None for s, v in side.items()}
    return {
        "pairs": len(rows),
        "pairs_with_figures": len(rs),
        "ratio_median": round(statistics.median(rs), 4) if rs else None,
        "ratio_min": min(rs, default=None),
        "ratio_max": max(rs, default=None),
        "ratio_of_means": round(means["this"] / means["ref"], 4) if means["this"] and means["ref"] else None,
        "mean_ms": means,
        "failed_runs": sum(r[s].get("exit_code") != 0 for r in rows for s in SIDES),
    }


def bench(
    plan: AbPlan, ref_tree: Path, ref_label: str, dest: Path, progress: Callable[[int, str, dict[str, Any]], None] | None = None
) -> dict[str, Any]:
    """The pairs of runs (module doc) in dest/runs/<side>-<pair>; the result is also bench-ab.json.
    Ctrl-C ends the series (``interrupted``): the whole pairs so far are the result."""
    trees = {"ref": ref_tree, "this": this_tree()}
    rows: list[dict[str, Any]] = []
    interrupted = False
    try:
        for k in range(1, plan.pairs + 1):
            row: dict[str, Any] = {"pair": k, "order": list(_order(k))}
            for side in _order(k):
                row[side] = run_once(plan, trees[side], dest / "runs" / f"{side}-{k}")
                if progress is not None:
                    progress(k, side, row[side])
            rows.append(row)
            _write(dest, plan, ref_label, trees, rows, False)
    except KeyboardInterrupt:
        interrupted = True
    return _write(dest, plan, ref_label, trees, rows, interrupted)


def _write(dest: Path, plan: AbPlan, ref_label: str, trees: dict[str, Path], rows: list[dict[str, Any]],
           interrupted: bool) -> dict[str, Any]:  # fmt: skip
    rs = ratios(rows)
    doc = {
        "scenario": plan.scenario, "clock": plan.clock, "duration_s": plan.duration_s, "record": plan.record,
        "insecure": plan.insecure, "ref": ref_label, "ref_tree": str(trees["ref"]), "this_tree": str(trees["this"]),
        "pairs": rows, "ratios": rs, "summary": summary(rows, rs), "interrupted": interrupted,
    }  # fmt: skip
    (dest / "bench-ab.json").write_text(json.dumps(doc, indent=1))
    return doc


def plot(doc: dict[str, Any], path: Path, max_ratio: float | None = None) -> None:
    """Both sides' CPU per robot-tick by pair (the host's drift shows as both moving together),
    and each pair's ratio with the median, against 1 (the same cost) and the target if given."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = doc["pairs"]
    ks = [r["pair"] for r in rows]
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(7, 5.5), sharex=True)
    for side, style in zip(SIDES, ("o-", "s-")):
        a1.plot(ks, [r[side].get("cpu_per_robot_tick_ms") or float("nan") for r in rows], style,
                label=f"{doc['ref']}" if side == "ref" else "this tree")  # fmt: skip
    a1.set_ylabel("CPU per robot-tick [ms]")
    a1.set_ylim(bottom=0)
    a1.legend()
    a1.set_title(f"fleet bench-ab: {doc['scenario']}, {doc['clock']}, turns on one host")
    rs = [float("nan") if r is None else r for r in doc["ratios"]]
    a2.plot(ks, rs, "d-", color="k", label="this / ref")
    a2.axhline(1.0, color="grey", lw=0.8)  # the same cost: the axis starts at 0 so a ratio reads as a share
    med = doc["summary"]["ratio_median"]
    if med is not None:
        a2.axhline(med, ls="--", color="tab:green", label=f"median {med:.3f}")
    if max_ratio is not None:
        a2.axhline(max_ratio, ls=":", color="tab:red", label=f"--max-ratio {max_ratio:g}")
    top = max([1.0, max_ratio or 0.0, *(r for r in doc["ratios"] if r is not None)])
    a2.set_ylim(0, 1.1 * top)
    a2.legend(fontsize=8)
    a2.set_ylabel("this / ref")
    a2.set_xlabel("pair")
    a2.set_xticks(ks)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
