"""The sweep's journal (``runs.jsonl``): a line per finished run, appended and flushed as it comes,
so Ctrl-C (or a kill) keeps every finished row and ``--resume`` runs only what is missing. Its
first line is the sweep's identity (axes, values, seeds, metrics, settings, the base and its content): a resumed
sweep must be the same sweep."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import IO, Any

from hil import scenario
from hil.experiment.sweep_file import Sweep, SweepError

NAME = "runs.jsonl"


def _base_digest(base: str) -> str:
    """The base scenario's content, not only its name: a file edited between two calls is another sweep."""
    try:
        doc, _ = scenario.document(base)
    except scenario.ScenarioError:
        return ""  # scale_n sweeps a generated base: its name is its content
    return hashlib.blake2b(json.dumps(doc, sort_keys=True).encode(), digest_size=8).hexdigest()


def identity(sw: Sweep) -> dict[str, Any]:
    return {
        "sweep": 1, "base": sw.base, "base_digest": _base_digest(sw.base), "set": {k: repr(v) for k, v in sw.settings.items()},
        "axes": [{"path": a.path, "values": [repr(v) for v in a.values]} for a in sw.axes],
        "seeds": list(sw.seeds), "metrics": list(sw.metrics),
    }  # fmt: skip


class Journal:
    def __init__(self, out: Path, sw: Sweep, resume: bool) -> None:
        self.path = out / NAME
        self.done: dict[int, dict[str, Any]] = {}
        ident = identity(sw)
        if resume and self.path.exists():
            lines = self.path.read_text().splitlines()
            if not lines or json.loads(lines[0]) != ident:
                raise SweepError(f"--resume: {self.path} is another sweep's journal (a different file, axes or seeds)")
            for line in lines[1:]:
                try:
                    row = json.loads(line)
                except json.JSONDecodeError:
                    continue  # the line a kill cut short: that run runs again
                self.done[row["index"]] = row
            self._f: IO[str] = self.path.open("a")
        else:
            if self.path.exists():  # a long sweep's results are not overwritten by a repeated command
                raise SweepError(f"{out} holds a sweep already ({NAME}): --resume to go on with it, or another --out")
            out.mkdir(parents=True, exist_ok=True)
            self._f = self.path.open("w")
            self._f.write(json.dumps(ident) + "\n")
            self._f.flush()

    def add(self, row: dict[str, Any]) -> None:
        self.done[row["index"]] = row
        self._f.write(json.dumps(row) + "\n")
        self._f.flush()

    def close(self) -> None:
        self._f.close()
