"""The ``fleet`` entry point's profiling aid (CF_PROFILE_DIR): a profiled command still ends with
its own exit code, and leaves a profile pstats can read."""

from __future__ import annotations

import argparse
import pstats
from pathlib import Path

import pytest

from hil.cli import main as cli_main


def _parser_with(name: str, code: int) -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="fleet")
    sub = p.add_subparsers(dest="command", required=True)
    sub.add_parser(name).set_defaults(func=lambda _a: code)
    return p


@pytest.mark.parametrize("code", [0, 3])
def test_a_profiled_command_ends_with_its_own_exit_code(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, code: int) -> None:
    monkeypatch.setattr(cli_main, "parser", lambda: _parser_with("ends", code))
    monkeypatch.setenv("CF_PROFILE_DIR", str(tmp_path))
    assert cli_main.main(["ends"]) == code
    (prof,) = tmp_path.glob("ends-*.prof")
    assert pstats.Stats(str(prof)).total_calls > 0  # type: ignore[attr-defined]
