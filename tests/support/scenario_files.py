"""A built-in scenario as a file a test can hand to ``fleet`` or a bench (whose child processes
read the scenario by its path): its duration changed, and TOML tables appended. The duration is
set through the TOML document (tomllib), not by editing text: a change of the built-in's layout
cannot make it silently wrong, and the file is loaded once here to check it."""

from __future__ import annotations

import re
import tomllib
from importlib import resources
from pathlib import Path

from hil import scenario


def builtin_file(
    tmp_path: Path, name: str, duration_s: float | None = None, extra: str = "", file: str | None = None,
    keep_checks: bool = False,
) -> Path:  # fmt: skip
    """The built-in as a file. Its [checks] (the file's last table) are left out unless
    keep_checks: they were written for its own duration, and a test that changes it is about
    something else (tests/unit/test_acceptance.py and tests/fleet/test_fleet_test.py judge them)."""
    text = resources.files("hil.scenario.builtins").joinpath(f"{name}.toml").read_text()
    if not keep_checks:
        text = re.split(r"(?m)^\[checks\]", text)[0]
    if duration_s is not None:
        # the top-level key, whatever its value or spacing; exactly one such line
        text, n = re.subn(r"(?m)^duration_s\s*=\s*[^\n#]+", f"duration_s = {float(duration_s)!r}", text)
        assert n == 1, f"{name}.toml: {n} top-level duration_s lines"
    text += "\n" + extra if extra else ""
    doc = tomllib.loads(text)
    assert duration_s is None or doc["duration_s"] == duration_s
    path = tmp_path / (file or f"{name}.toml")
    path.write_text(text)
    scenario.load(str(path))  # the file the test means: a bad `extra` fails here, named
    return path
