"""The import rules of docs/architecture.md §1 and §2.1, read from the source: what a folder name
promises (laws and the tick have no clock and no I/O; firmware and robot_sim never import each
other, nor the bench; the bench's layers import one way; no module takes another's private
names)."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
IO_AND_CLOCKS = {"can", "canopen", "zenoh", "pymavlink", "socket", "select", "threading", "time", "subprocess", "signal"}

# package -> first-party prefixes it may import (anything else first-party is a violation)
ALLOWED = {
    "firmware.laws": ("firmware.laws",),
    "firmware.wire": ("firmware.wire", "firmware.laws.geometry", "firmware.laws.frozen"),  # the contracts: poses, records
    "firmware.control": ("firmware.control", "firmware.laws", "firmware.wire"),
    "firmware.io": ("firmware.io", "firmware.laws", "firmware.wire", "firmware.control.params"),
    "firmware.gcs": ("firmware.gcs", "firmware.laws", "firmware.wire", "firmware.control.params"),
    "firmware.runtime": ("firmware",),
    "firmware": ("firmware",),  # firmware/__main__.py
    "robot_sim": ("robot_sim",),
}
PURE = ("firmware.laws", "firmware.control", "firmware.wire")
# The bench's layers, lowest first: each may import its own, those below it, firmware and robot_sim.
HIL_LAYERS = ("scenario", "engine", "canbus", "net", "record", "gcs", "vm", "run", "experiment", "perf", "suite", "cli")


def _modules(top: str) -> list[tuple[str, Path]]:
    out = []
    for path in sorted((ROOT / top).rglob("*.py")):
        rel = path.relative_to(ROOT).with_suffix("")
        parts = rel.parts[:-1] if rel.name == "__init__" else rel.parts
        out.append((".".join(parts), path))
    return out


def _imports(path: Path) -> set[str]:
    names = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
            names.update(f"{node.module}.{a.name}" for a in node.names)
    return names


def _package(module: str) -> str:
    return next(p for p in sorted(ALLOWED, key=len, reverse=True) if module == p or module.startswith(p + "."))


@pytest.mark.parametrize("module, path", _modules("firmware") + _modules("robot_sim"), ids=lambda x: str(x))
def test_import_rules(module: str, path: Path) -> None:
    pkg = _package(module)
    first_party = {n for n in _imports(path) if n.split(".")[0] in ("firmware", "robot_sim", "hil")}
    # `from firmware.gcs import commands` names the module firmware.gcs.commands: judge the deepest name
    bad = {n for n in first_party if not any(n == a or n.startswith(a + ".") for a in ALLOWED[pkg])}
    bad = {n for n in bad if not any(m.startswith(n + ".") and m not in bad for m in first_party)}
    assert not bad, f"{module} ({pkg}) imports {sorted(bad)}"
    if pkg in PURE:
        roots = {n.split(".")[0] for n in _imports(path)}
        assert not roots & IO_AND_CLOCKS, f"{module} is pure but imports {sorted(roots & IO_AND_CLOCKS)}"


def _hil_layer(module: str) -> int:
    parts = module.split(".")
    assert len(parts) >= 2 and parts[1] in HIL_LAYERS, f"{module}: every hil module lives in one of {HIL_LAYERS}"
    return HIL_LAYERS.index(parts[1])


@pytest.mark.parametrize("module, path", [m for m in _modules("hil") if m[0] != "hil"], ids=lambda x: str(x))
def test_hil_layers_import_one_way(module: str, path: Path) -> None:
    mine = _hil_layer(module)
    up = {n for n in _imports(path) if n.startswith("hil.") and _hil_layer(n) > mine}
    assert not up, f"{module} ({HIL_LAYERS[mine]}) imports from layers above it: {sorted(up)}"


@pytest.mark.parametrize(
    "module, path", _modules("firmware") + _modules("robot_sim") + _modules("hil") + _modules("tests"), ids=lambda x: str(x)
)
def test_no_module_imports_anothers_private_names(module: str, path: Path) -> None:
    taken = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.split(".")[0] in ("firmware", "robot_sim", "hil"):
            taken += [f"{node.module}.{a.name}" for a in node.names if a.name.startswith("_")]
    assert not taken, f"{module} imports private names: {taken}"


def test_the_layer_rules_catch_an_upward_import(tmp_path: Path) -> None:
    """The rule itself, on a module that breaks it: the reference engine reaching for the run."""
    bad = tmp_path / "bad.py"
    bad.write_text("from hil.run.fleet_run import Bench\n")
    assert any(_hil_layer(n) > _hil_layer("hil.engine.reference") for n in _imports(bad) if n.startswith("hil."))


MODULE_LINES_MAX, FUNCTION_LINES_MAX = 400, 60  # hil/: a module says one thing, a function does one


def test_the_bench_keeps_modules_and_functions_small() -> None:
    """No module in hil/ over 400 lines and no function over 60: the bench grew one 978-line CLI
    module and a 620-line class before this was checked."""
    too_long = []
    for path in sorted((ROOT / "hil").rglob("*.py")):
        text = path.read_text()
        rel = path.relative_to(ROOT)
        if (n := text.count("\n")) > MODULE_LINES_MAX:
            too_long.append(f"{rel}: {n} lines")
        for node in ast.walk(ast.parse(text)):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                n = (node.end_lineno or node.lineno) - node.lineno + 1
                if n > FUNCTION_LINES_MAX:
                    too_long.append(f"{rel}:{node.lineno} {node.name}: {n} lines")
    assert not too_long, too_long


def test_the_fleet_command_starts_without_plotting() -> None:
    """`fleet`'s parser, which every command builds, imports no plotting library: matplotlib was
    most of a second of every command's start-up here (`fleet vcan up`, `fleet gcs list` too) and
    most of a minute in the VM's software-emulated CPUs. The commands that plot import it."""
    r = subprocess.run([sys.executable, "-X", "importtime", "-m", "hil.cli", "--help"], capture_output=True, text=True,
                       timeout=60, cwd=ROOT)  # fmt: skip
    assert r.returncode == 0 and "usage: fleet" in r.stdout, r.stderr[-2000:]
    imported = {line.rsplit("|", 1)[-1].strip() for line in r.stderr.splitlines() if line.startswith("import time:")}
    assert "hil.cli.main" in imported and not {m for m in imported if m.split(".")[0] in ("matplotlib", "PIL", "scipy")}
