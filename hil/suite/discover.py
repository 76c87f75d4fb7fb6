"""What ``fleet test PATH...`` runs: each argument a scenario file, a folder of them (every
``*.toml`` below it with a ``[[robots]]`` table, in name order: a sweep or project file beside
them is passed over, and said) or a scenario's name (a built-in, ``scale-N``). Every one is
loaded before anything runs, so a bad file is exit 2 naming it and nothing has started."""

from __future__ import annotations

import re
import tomllib
from dataclasses import dataclass
from pathlib import Path

from hil import scenario
from hil.scenario import ScenarioError


@dataclass(frozen=True)
class Case:
    arg: str  # what the run is given: an absolute path, or a scenario's name
    label: str  # unique in the set, safe as a file name: the run directory's and the JUnit test case's
    sc: scenario.Scenario


def _is_scenario(path: Path) -> bool:
    """A TOML file with robots: a scenario (a bad one is then the loader's to name)."""
    try:
        return "robots" in tomllib.loads(path.read_text())
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError):
        return True  # not TOML at all: let the loader say so, naming it


def _label(name: str) -> str:
    """A scenario's name as a directory name under --out: no separators, no leading dot."""
    safe = re.sub(r"[^A-Za-z0-9._+-]+", "_", re.sub(r"\.{2,}", "_", name))
    return re.sub(r"_+", "_", safe).strip("._") or "scenario"


def cases(args: list[str], duration_s: float | None = None, passed_over: list[Path] | None = None) -> list[Case]:
    """Every scenario the arguments name, loaded (ScenarioError names the first bad one);
    ``passed_over`` gets the folders' TOML files that are not scenarios."""
    found: list[str] = []
    for a in args:
        p = Path(a)
        if p.is_dir():
            tomls = sorted(p.rglob("*.toml"))
            picked = [t for t in tomls if _is_scenario(t)]
            if passed_over is not None:
                passed_over += [t for t in tomls if t not in picked]
            if not picked:
                raise ScenarioError(f"{a}: a folder with no scenario file (*.toml with [[robots]]) in it")
            found += [str(t.resolve()) for t in picked]
        else:
            found.append(str(p.resolve()) if p.is_file() else a)  # a name: the loader knows it or says so
    out: list[Case] = []
    labels: set[str] = set()
    for arg in dict.fromkeys(found):  # each once, in the order given
        try:
            sc = scenario.with_duration(scenario.load(arg), duration_s)
        except ScenarioError as e:
            raise ScenarioError(str(e) if str(e).startswith(arg) else f"{arg}: {e}") from None
        label = base = _label(sc.name)
        k = 2
        while label in labels:
            label, k = f"{base}-{k}", k + 1
        labels.add(label)
        out.append(Case(arg, label, sc))
    return out
