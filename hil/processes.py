"""Entry point of the bench's robot_sim process (``fleet robot-sim --spec FILE``): hil knows the
scenario schema and builds the world robot_sim plays; robot_sim gets its own plain types. (The
firmware processes need no such entry here: they run ``python -m firmware --config FILE`` on the
config hil.build writes.)"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from hil.build import scan_every, world
from hil.scenario import load, with_duration
from robot_sim.server import RobotWiring, SimOptions, serve


def run_robot_sim(spec_path: Path) -> int:
    spec: dict[str, Any] = json.loads(spec_path.read_text())
    sc = with_duration(load(spec["scenario"]), spec.get("duration_s"))
    wiring = [RobotWiring(**w) for w in spec["robots"]]
    opt = SimOptions(
        clock=spec["clock"],
        dt_s=sc.dt_s,
        ticks=sc.ticks,
        range_sectors=sc.sensors.range_sectors,
        range_max_m=sc.sensors.range_max_m,
        scan_every=scan_every(sc),
        pose_noise_m=spec.get("pose_noise_m", 0.0),
        heading_noise_rad=spec.get("heading_noise_rad", 0.0),
        lockstep_timeout_s=spec.get("lockstep_timeout_s", 10.0),
        wait_for_go=spec["clock"] == "realtime",
        faults=tuple(tuple(f) for f in spec.get("faults", [])),  # type: ignore[misc]
    )
    return serve(world(sc), wiring, opt, Path(spec["truth"]))
