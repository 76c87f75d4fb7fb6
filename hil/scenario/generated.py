"""Generated scenarios: ``scale-N``, a fleet of N robots of any size (2..64) for the questions a
fixed file cannot ask — does it hold at 16 robots, under loss, at speed.

An APF leader (id 0) drives east to a goal 45 m away past two obstacles; followers 1..N-1 hold a
grid behind it by second-order consensus, each receiving from the leader and from the follower
before it (a directed spanning tree rooted at the leader, two in-neighbours each), with DWA. They
start near their places, each moved by up to 0.8 m and turned by up to 30 degrees by a fixed
hash of its id, so they must converge (and cross) before the formation settles. The document
is built as a scenario file's dict and validated by the same parser.
"""

from __future__ import annotations

import math
import re
import zlib
from typing import Any

NAME = re.compile(r"scale-(\d+)$")
MIN_ROBOTS, MAX_ROBOTS = 2, 64
SPACING_M = 2.5  # between places in the grid
COLUMNS = 4


def _jitter(rid: int, salt: str, span: float) -> float:
    """A fixed pseudo-random value in [-span, span] for this robot (the same on every machine)."""
    return span * (2.0 * (zlib.crc32(f"{salt}{rid}".encode()) / 0xFFFFFFFF) - 1.0)


def scale_doc(n: int) -> dict[str, Any]:
    if not MIN_ROBOTS <= n <= MAX_ROBOTS:
        raise ValueError(f"scale-{n}: between {MIN_ROBOTS} and {MAX_ROBOTS} robots")
    cols = min(COLUMNS, n - 1)
    robots: list[dict[str, Any]] = [
        {"id": 0, "role": "leader", "controller": "apf", "pose": [0.0, 0.0, 0.0], "formation_offset": [0.0, 0.0],
         "gains": {"speed_mps": 1.0}}
    ]  # fmt: skip
    edges = []
    for i in range(1, n):
        row, col = divmod(i - 1, cols)
        hx, hy = -SPACING_M * (row + 1), SPACING_M * (col - (cols - 1) / 2)
        pose = [hx + _jitter(i, "x", 0.8), hy + _jitter(i, "y", 0.8), _jitter(i, "h", 30.0)]
        robots.append(
            {"id": i, "role": "follower", "controller": "consensus", "pose": pose, "formation_offset": [hx, hy], "dwa": True}
        )
        edges.append([i, 0])
        if i > 1:
            edges.append([i, i - 1])
    return {
        "name": f"scale-{n}",
        "description": f"generated: {n} robots, an APF leader and a consensus grid behind it, two obstacles",
        "dt_s": 0.01,
        "duration_s": 60.0,
        "goal": [45.0, 0.0],
        "goal_tolerance_m": 0.5,
        "physical": {"wheel_base_m": 0.5, "wheel_radius_m": 0.1, "counts_per_rev": 4096, "radius_m": 0.3,
                     "motor_time_constant_s": 0.05, "max_wheel_speed_mps": 3.0, "max_wheel_accel_mps2": 5.0},
        "sensors": {"range_sectors": 72, "range_max_m": 8.0, "range_rate_hz": 10.0},
        "graph": {"edges": edges},
        "robots": robots,
        "obstacles": [{"center": [20.0, 0.6], "radius": 1.0},
                      {"center": [32.0, -SPACING_M * math.ceil(cols / 2)], "radius": 1.0}],
    }  # fmt: skip
