"""What ``fleet test PATH...`` runs: each argument a scenario file, a folder of them (every
``*.toml`` below it, in name order) or a built-in's name. Every one is loaded before anything
runs, so a bad file is exit 2 naming it and nothing has started."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from hil import scenario
from hil.scenario import ScenarioError


@dataclass(frozen=True)
class Case:
    arg: str  # what the run is given: an absolute path, or a built-in's name
    label: str  # unique in the set: the run directory's name and the JUnit test case's
    sc: scenario.Scenario


def cases(args: list[str], duration_s: float | None = None) -> list[Case]:
    """Every scenario the arguments name, loaded (ScenarioError names the first bad one)."""
    found: list[str] = []
    for a in args:
        p = Path(a)
        if p.is_dir():
            tomls = sorted(p.rglob("*.toml"))
            if not tomls:
                raise ScenarioError(f"{a}: a folder with no .toml scenario in it")
            found += [str(t.resolve()) for t in tomls]
        elif p.is_file():
            found.append(str(p.resolve()))
        elif a in scenario.builtin_names():
            found.append(a)
        else:
            raise ScenarioError(
                f"{a}: no such file, folder or built-in scenario (built-ins: {', '.join(scenario.builtin_names())})"
            )
    out: list[Case] = []
    labels: set[str] = set()
    for arg in dict.fromkeys(found):  # each once, in the order given
        try:
            sc = scenario.with_duration(scenario.load(arg), duration_s)
        except ScenarioError as e:
            raise ScenarioError(f"{arg}: {e}" if not str(e).startswith(arg) else str(e)) from None
        label, k = sc.name, 2
        while label in labels:
            label, k = f"{sc.name}-{k}", k + 1
        labels.add(label)
        out.append(Case(arg, label, sc))
    return out
