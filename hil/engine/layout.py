"""A Foxglove / Lichtblick layout for one run (``DIR/foxglove-layout.json``): the project's layout
(``hil/engine/foxglove-layout.template.json``; ``docs/foxglove-layout.json`` is it for the square, tested
to be this module's output) with its 3D camera framing this scenario —
every robot's start, the leader's route with each follower's place at its end, and the obstacles —
so that the whole fleet is in view from the first second, whatever the scene's size.

The 3D panel is top-down and orthographic; its camera ``distance`` is about 1.1 times the height
of the scene it shows (measured in Lichtblick: at 135 the square's 120 m fill the panel).
"""

from __future__ import annotations

import json
import math
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from hil.engine.recording import Recording
from hil.scenario.schema import Scenario

MARGIN_M = 10.0
DISTANCE_PER_M = 135.0 / 120.0
MIN_DISTANCE = 20.0


def _template() -> dict[str, Any]:
    return json.loads(resources.files("hil.engine").joinpath("foxglove-layout.template.json").read_text())


def extent(sc: Scenario, rec: Recording | None = None) -> tuple[float, float, float, float]:
    """(x0, y0, x1, y1) [m] of what the run shows: with its recording, where every robot went;
    before the run, where the scenario sends them (a leader without a route: its start only)."""
    xs: list[float] = []
    ys: list[float] = []
    for r in sc.robots:
        xs.append(r.pose[0])
        ys.append(r.pose[1])
    if rec is not None:
        for rid in rec.robot_ids:
            if rec.pose[rid]:
                xy = np.asarray(rec.pose[rid])[:, :2]
                xs += [float(xy[:, 0].min()), float(xy[:, 0].max())]
                ys += [float(xy[:, 1].min()), float(xy[:, 1].max())]
    leader = next((r for r in sc.robots if r.role == "leader"), None)
    for x, y in sc.waypoints:
        xs.append(x)
        ys.append(y)
        for r in sc.robots:  # each follower's place when the leader is there
            if leader is not None and r.role == "follower":
                xs.append(x - leader.formation_offset[0] + r.formation_offset[0])
                ys.append(y - leader.formation_offset[1] + r.formation_offset[1])
    for o in sc.obstacles:
        xs += [o.center[0] - o.radius, o.center[0] + o.radius]
        ys += [o.center[1] - o.radius, o.center[1] + o.radius]
    return min(xs), min(ys), max(xs), max(ys)


def for_scenario(sc: Scenario, rec: Recording | None = None) -> dict[str, Any]:
    doc = _template()
    panel = doc["configById"]["3D!fleet"]
    x0, y0, x1, y1 = extent(sc, rec)
    cx, cy = 0.5 * (x0 + x1), 0.5 * (y0 + y1)
    size = max(x1 - x0, y1 - y0) + 2 * MARGIN_M
    panel["cameraState"] |= {"targetOffset": [round(cx, 2), round(cy, 2), 0], "target": [0, 0, 0],
                             "distance": round(max(MIN_DISTANCE, DISTANCE_PER_M * size), 1)}  # fmt: skip
    step = 10 ** max(0, math.floor(math.log10(size / 3)))  # grid lines every 1, 10 or 100 m
    grid = {"position": [round(cx, 2), round(cy, 2), 0], "size": size, "divisions": max(1, round(size / step))}
    panel["layers"]["grid"] |= grid
    ids = [r.id for r in sc.robots]
    panel["topics"] = {k: v for k, v in panel["topics"].items() if not k.endswith("/scan")}
    for rid in ids:
        panel["topics"][f"/robot{rid}/scan"] = {"visible": True, "colorField": "range", "pointSize": 4}
    return doc


def write(sc: Scenario, path: Path, rec: Recording | None = None) -> None:
    path.write_text(json.dumps(for_scenario(sc, rec), indent=2) + "\n")
