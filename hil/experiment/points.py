"""A sweep's runs: every combination of its axes' values, times every seed, in a fixed order
(the first axis slowest, the seed fastest), each with the scenario document it runs."""

from __future__ import annotations

import copy
import functools
import itertools
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from typing import Any

from hil import scenario
from hil.experiment.doc_paths import PathError, assign
from hil.experiment.sweep_file import SCALE_AXIS, Sweep, SweepError


@dataclass(frozen=True)
class Point:
    index: int  # the run's row: its place in the sweep's order, whoever runs it and when
    values: tuple[Any, ...]  # one per axis
    labels: tuple[str, ...]
    seed: int

    def key(self) -> str:
        """The run's axes and seed as text, kept with its row in the journal for whoever reads it
        (a resumed sweep matches rows by index, after checking the journal is the same sweep)."""
        return "|".join(self.labels) + f"|seed={self.seed}"


def expand(sw: Sweep) -> Iterator[Point]:
    combos = itertools.product(*(range(len(a.values)) for a in sw.axes))
    for i, (combo, seed) in enumerate(itertools.product(combos, sw.seeds)):
        yield Point(
            i, tuple(a.values[j] for a, j in zip(sw.axes, combo)), tuple(a.labels[j] for a, j in zip(sw.axes, combo)), seed
        )


@functools.lru_cache(maxsize=16)
def _base_document(base: str) -> tuple[dict[str, Any], str]:
    """A base scenario's document, read and parsed once per process: every run of a sweep (and
    every seed of every trial) starts from a copy of it."""
    return scenario.document(base)


def edited(base: str, assignments: Iterable[tuple[str, Any]]) -> tuple[dict[str, Any], str]:
    """A copy of ``base``'s document with each (dotted path, value) set in order. ScenarioError
    (a row's error) if a path cannot be set."""
    doc, name = _base_document(base)
    doc = copy.deepcopy(doc)
    for path, value in assignments:
        try:
            assign(doc, path, value)
        except PathError as e:
            raise scenario.ScenarioError(f"{path}: {e}") from None
    return doc, name


def document(sw: Sweep, p: Point) -> tuple[dict[str, Any], str]:
    """The scenario document of run ``p``: the base (a scale-N of the axis's size), then [set],
    then the axes' values, then ``network.seed``."""
    base = sw.base
    for a, v in zip(sw.axes, p.values):
        if a.path == SCALE_AXIS:
            base = f"scale-{v}"
    axes = [(a.path, v) for a, v in zip(sw.axes, p.values) if a.path != SCALE_AXIS]
    return edited(base, [*sw.settings.items(), *axes, ("network.seed", p.seed)])


def check_paths(sw: Sweep) -> None:
    """A path that names nothing in the base is the sweep file's error, found before anything runs."""
    for where, path, value in [(f"set.{k}", k, v) for k, v in sw.settings.items()] + [
        (f"axes[{k}].path", a.path, a.values[0]) for k, a in enumerate(sw.axes)
    ]:
        if path == SCALE_AXIS:
            if not sw.base.startswith("scale-"):
                raise SweepError(f'{where}: {SCALE_AXIS} needs a generated base (base = "scale-4")')
            continue
        try:
            doc, _ = _base_document(sw.base)
            assign(copy.deepcopy(doc), path, value)
        except PathError as e:
            raise SweepError(f"{where}: {path!r}: {e}") from None
        except scenario.ScenarioError as e:
            raise SweepError(f"base: {e}") from None
