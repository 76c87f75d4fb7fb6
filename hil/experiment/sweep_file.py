"""The sweep file (docs/experiments.md): a base scenario, fixed settings, axes, seeds, metrics.

    base = "square"                     # a built-in, scale-N, or a scenario file (relative to this file)
    seeds = 20                          # network.seed 0..19 (or a list of seeds)
    metrics = ["formation_error_rms_m"] # default: every metric (hil.experiment.metric_names)
    [set]                               # fixed for every run, as dotted paths
    duration_s = 60.0
    [[axes]]
    path = "network.loss"
    values = [0.0, 0.1, 0.2]            # or range = {start, stop, step} (stop included)
    [[axes]]                            # or random = {dist, n, ...} drawn with draw_seed
    path = "robots.*.gains.alpha"
    random = { dist = "loguniform", low = 0.2, high = 5.0, n = 8 }

A problem is a SweepError whose message starts with the field's path (exit 2 at the command)."""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from hil.experiment.errors import SweepError
from hil.experiment.metric_names import METRICS

SCALE_AXIS = "scale_n"  # the size of a generated scale-N base (hil.scenario.generated)
DISTRIBUTIONS = {
    "uniform": ("low", "high"),
    "loguniform": ("low", "high"),
    "normal": ("mean", "std"),
    "integers": ("low", "high"),
}
MAX_RUNS = 1_000_000


def _fail(path: str, why: str) -> SweepError:
    return SweepError(f"{path}: {why}")


@dataclass(frozen=True)
class Axis:
    path: str
    values: tuple[Any, ...]
    labels: tuple[str, ...]  # how a value shows in tables and plots (the value itself if a number)

    @property
    def numeric(self) -> bool:
        return all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in self.values)


@dataclass(frozen=True)
class Sweep:
    base: str  # as the loader takes it: a built-in name, scale-N, or a file's path
    settings: dict[str, Any]  # dotted path -> value, for every run
    axes: tuple[Axis, ...]
    seeds: tuple[int, ...]
    metrics: tuple[str, ...]
    draw_seed: int

    @property
    def runs(self) -> int:
        return math.prod(len(a.values) for a in self.axes) * len(self.seeds)


def _flatten(d: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """``[set]`` written as nested tables (``network.loss = 0.2`` in TOML) or quoted dotted keys."""
    flat: dict[str, Any] = {}
    for k, v in d.items():
        p = f"{prefix}{k}"
        if isinstance(v, dict):
            flat |= _flatten(v, f"{p}.")
        else:
            flat[p] = v
    return flat


def _number(v: Any, path: str) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise _fail(path, f"must be a finite number, got {v!r}")
    return float(v)


def _range(d: Any, path: str) -> list[float]:
    if not isinstance(d, dict) or set(d) != {"start", "stop", "step"}:
        raise _fail(path, "must be { start = ..., stop = ..., step = ... }")
    start, stop, step = (_number(d[k], f"{path}.{k}") for k in ("start", "stop", "step"))
    if step <= 0 or stop < start:
        raise _fail(path, "needs step > 0 and stop >= start")
    n = math.floor((stop - start) / step + 1e-9) + 1
    if n > 10_000:
        raise _fail(path, f"{n} values: more than 10000")
    ints = all(isinstance(d[k], int) for k in ("start", "stop", "step"))
    return [int(start + i * step) if ints else round(start + i * step, 12) for i in range(n)]


def _random(d: Any, path: str, rng: np.random.Generator) -> list[float]:
    if not isinstance(d, dict) or d.get("dist") not in DISTRIBUTIONS:
        raise _fail(f"{path}.dist", f"one of {', '.join(DISTRIBUTIONS)}, got {d.get('dist') if isinstance(d, dict) else d!r}")
    a_name, b_name = DISTRIBUTIONS[d["dist"]]
    extra = set(d) - {"dist", "n", a_name, b_name}
    if extra:
        raise _fail(f"{path}.{sorted(extra)[0]}", f"unknown field for {d['dist']} (takes n, {a_name}, {b_name})")
    n = d.get("n")
    if isinstance(n, bool) or not isinstance(n, int) or not 1 <= n <= 10_000:
        raise _fail(f"{path}.n", f"must be an integer in 1..10000, got {n!r}")
    a, b = (_number(d.get(k), f"{path}.{k}") for k in (a_name, b_name))
    if d["dist"] == "normal":
        if b <= 0:
            raise _fail(f"{path}.std", "must be > 0")
        return [float(x) for x in rng.normal(a, b, n)]
    if b <= a or (d["dist"] == "loguniform" and a <= 0):
        raise _fail(
            f"{path}.{b_name}", f"must be above {a_name}" + (" (> 0 for loguniform)" if d["dist"] == "loguniform" else "")
        )
    if d["dist"] == "integers":
        return [int(x) for x in rng.integers(int(a), int(b), n, endpoint=True)]
    if d["dist"] == "loguniform":
        return [float(x) for x in np.exp(rng.uniform(math.log(a), math.log(b), n))]
    return [float(x) for x in rng.uniform(a, b, n)]


def _label(v: Any) -> str:
    return repr(v) if isinstance(v, (int, float)) and not isinstance(v, bool) else str(v).replace(" ", "")


def _axis(d: Any, path: str, rng: np.random.Generator) -> Axis:
    if not isinstance(d, dict):
        raise _fail(path, "must be a table ([[axes]])")
    unknown = set(d) - {"path", "values", "range", "random", "labels"}
    if unknown:
        raise _fail(f"{path}.{sorted(unknown)[0]}", "unknown field (allowed: labels, path, random, range, values)")
    p = d.get("path")
    if not isinstance(p, str) or not p:
        raise _fail(f"{path}.path", "a dotted path into the scenario (network.loss, robots.2.gains.alpha, ...)")
    given = [k for k in ("values", "range", "random") if k in d]
    if len(given) != 1:
        raise _fail(path, "give exactly one of values, range, random")
    if given[0] == "values":
        if not isinstance(d["values"], list) or not d["values"]:
            raise _fail(f"{path}.values", "must be a non-empty array")
        values = list(d["values"])
    elif given[0] == "range":
        values = _range(d["range"], f"{path}.range")
    else:
        values = _random(d["random"], f"{path}.random", rng)
    labels = d.get("labels", [_label(v) for v in values])
    if not isinstance(labels, list) or len(labels) != len(values) or not all(isinstance(x, str) for x in labels):
        raise _fail(f"{path}.labels", f"must be {len(values)} strings, one per value")
    if len(set(labels)) != len(labels):
        raise _fail(f"{path}.labels" if "labels" in d else f"{path}.values", "values must be distinct")
    return Axis(p, tuple(values), tuple(labels))


def _seeds(v: Any) -> tuple[int, ...]:
    if isinstance(v, int) and not isinstance(v, bool):
        if not 1 <= v <= 100_000:
            raise _fail("seeds", f"must be 1..100000 (network.seed 0..seeds-1), got {v}")
        return tuple(range(v))
    if isinstance(v, list) and v and all(isinstance(s, int) and not isinstance(s, bool) and s >= 0 for s in v):
        if len(set(v)) != len(v):
            raise _fail("seeds", "the same seed twice")
        return tuple(v)
    raise _fail("seeds", f"a count, or a list of integer seeds >= 0, got {v!r}")


def _base(v: Any, where: Path | None) -> str:
    if not isinstance(v, str) or not v:
        raise _fail("base", "a built-in scenario, scale-N, or a scenario file")
    if where is not None and (v.endswith(".toml") or "/" in v):
        p = where.parent / v
        return str(p) if p.exists() else v
    return v


def parse(doc: dict[str, Any], where: Path | None = None) -> Sweep:
    unknown = set(doc) - {"base", "set", "axes", "seeds", "metrics", "draw_seed"}
    if unknown:
        raise _fail(sorted(unknown)[0], "unknown field (allowed: axes, base, draw_seed, metrics, seeds, set)")
    if "base" not in doc:
        raise _fail("base", "missing (required)")
    draw_seed = doc.get("draw_seed", 0)
    if isinstance(draw_seed, bool) or not isinstance(draw_seed, int) or draw_seed < 0:
        raise _fail("draw_seed", f"must be an integer >= 0, got {draw_seed!r}")
    rng = np.random.default_rng(draw_seed)  # random axes drawn in file order: the file fixes them
    raw_axes = doc.get("axes", [])
    if not isinstance(raw_axes, list):
        raise _fail("axes", "must be an array of tables ([[axes]])")
    axes = tuple(_axis(a, f"axes[{k}]", rng) for k, a in enumerate(raw_axes))
    paths = [a.path for a in axes]
    if len(set(paths)) != len(paths):
        raise _fail("axes", "the same path on two axes")
    settings = doc.get("set", {})
    if not isinstance(settings, dict):
        raise _fail("set", "must be a table of dotted paths and values")
    metrics = doc.get("metrics", list(METRICS))
    if not isinstance(metrics, list) or not metrics:
        raise _fail("metrics", "a non-empty array of metric names")
    for k, m in enumerate(metrics):
        if m not in METRICS:
            raise _fail(f"metrics[{k}]", f"unknown metric {m!r} (known: {', '.join(METRICS)})")
    sw = Sweep(_base(doc["base"], where), _flatten(settings), axes, _seeds(doc.get("seeds", 1)), tuple(metrics), draw_seed)
    if sw.runs > MAX_RUNS:
        raise _fail("axes", f"{sw.runs} runs: more than {MAX_RUNS}")
    return sw


def read_toml(path: str, what: str) -> dict[str, Any]:
    """An experiment file's document; SweepError if it is missing or not TOML."""
    p = Path(path)
    if not p.is_file():
        raise SweepError(f"{path}: no such {what} file")
    try:
        return tomllib.loads(p.read_text())
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
        raise SweepError(f"{path}: not valid TOML: {e}") from None


def load(path: str) -> Sweep:
    return parse(read_toml(path, "sweep"), Path(path))
