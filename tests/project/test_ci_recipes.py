"""The CI recipes of docs/testing-your-scenarios.md (docs/examples/ci/): each parses as what its
CI reads, and its `fleet test` line runs here and passes, on the transport this machine has."""

import shlex
from pathlib import Path

import pytest
import yaml
from junitparser import JUnitXml

from hil.canbus.buses import kernel_has_socketcan

ROOT = Path(__file__).resolve().parents[2]
CI = ROOT / "docs" / "examples" / "ci"


def _scripts(doc: object) -> list[str]:
    """Every shell line of a GitHub workflow (steps' run) or a GitLab file (jobs' script)."""
    out: list[str] = []
    if isinstance(doc, dict):
        for k, v in doc.items():
            if k in ("run", "script", "before_script") and isinstance(v, str):
                out += v.splitlines()
            elif k in ("script", "before_script") and isinstance(v, list):
                out += [str(x) for x in v]
            else:
                out += _scripts(v)
    elif isinstance(doc, list):
        for v in doc:
            out += _scripts(v)
    return out


def _fleet_test_lines() -> dict[str, list[str]]:
    lines = {}
    for p in sorted(CI.iterdir()):
        text = p.read_text()
        if p.suffix == ".yml":
            doc = yaml.safe_load(text)
            found = _scripts(doc)
        else:
            found = text.splitlines()
        lines[p.name] = [ln for ln in found if "fleet test " in ln and not ln.lstrip().startswith("#")]
    return lines


def test_the_recipes_parse_as_their_ci_reads_them() -> None:
    gh = yaml.safe_load((CI / "github-actions.yml").read_text())
    steps = gh["jobs"]["scenarios"]["steps"]
    assert gh["jobs"]["scenarios"]["runs-on"].startswith("ubuntu")
    assert any("linux-modules-extra-$(uname -r)" in s.get("run", "") for s in steps)
    assert any("modprobe vcan" in s.get("run", "") for s in steps) and any("vcan up" in s.get("run", "") for s in steps)
    gl = yaml.safe_load((CI / "gitlab-ci.yml").read_text())
    assert gl["scenarios"]["artifacts"]["reports"]["junit"] == "fleet-junit.xml"
    assert "fleet vm setup" in " ".join(gl["scenarios-vcan"]["script"])
    assert all(lines for lines in _fleet_test_lines().values()), _fleet_test_lines()


def _here(line: str) -> tuple[str, ...]:
    """The recipe's `fleet test ...` as this machine runs it: from `test` on (the VM wrapper of
    the GitLab job left out: the VM's own suite is tests/vcan), vcan swapped for cfloop where
    this kernel has no SocketCAN, --junit and --out by their file names (the test puts them)."""
    argv = shlex.split(line)
    k = next(k for k, a in enumerate(argv[:-1]) if a.endswith("fleet") and argv[k + 1] == "test")
    argv = argv[k + 1 :]
    if not kernel_has_socketcan():
        argv = [("loopback" if a == "socketcan" else a) for a in argv]
    for opt in ("--junit", "--out"):
        k = argv.index(opt)
        argv[k + 1] = Path(argv[k + 1]).name
    return tuple(argv)


@pytest.mark.fleet
def test_each_recipes_fleet_test_line_runs_here(fleet, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    runs: dict[tuple[str, ...], list[str]] = {}  # the same command in several recipes runs once
    for name, lines in _fleet_test_lines().items():
        for k, line in enumerate(lines):
            runs.setdefault(_here(line), []).append(f"{name}:{k}")
    assert len(runs) >= 2  # cfloop and auto (or vcan) at least
    for j, (cmd, who) in enumerate(runs.items()):
        out = tmp_path / f"r{j}"
        argv = list(cmd)
        for opt in ("--junit", "--out"):
            argv[argv.index(opt) + 1] = str(out / argv[argv.index(opt) + 1])
        r = fleet(*argv, timeout=600)
        assert r.returncode == 0, (who, r.stdout[-2000:], r.stderr[-2000:])
        suite = next(iter(JUnitXml.fromfile(argv[argv.index("--junit") + 1])))
        assert suite.tests == 2 and suite.failures == 0 and suite.errors == 0, who
