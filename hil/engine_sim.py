"""The reference engine: the firmware's control laws on robot_sim's physics in one process, no
buses. Semantics match the HIL fleet in lockstep: on tick k each robot reads its sensors, uses
the states its neighbours published on tick k-1, commands its wheels in counts/s, publishes."""

from __future__ import annotations

import math
from collections.abc import Callable

from firmware.control.robot import RobotController
from firmware.laws.geometry import Pose
from firmware.laws.kinematics import encoder_rates_from_twist, twist_from_encoder_rates
from firmware.wire.neighbour_state import RobotState
from firmware.laws.obstacles import RangeScan
from hil.build import robot_config, world
from hil.recording import Recording
from hil.scenario import Scenario

ProgressFn = Callable[[int, int], None]


def run(sc: Scenario, progress: ProgressFn | None = None) -> Recording:
    w = world(sc)
    cfgs = {r.id: robot_config(sc, r) for r in sc.robots}
    ctrls = {rid: RobotController(cfg, Pose(*w.robots[rid].pose_tuple())) for rid, cfg in cfgs.items()}
    rec = Recording([r.id for r in sc.robots], sc.dt_s)
    published: dict[int, RobotState] = {}
    scan_every = max(1, round(1.0 / (sc.sensors.range_rate_hz * sc.dt_s)))
    inc = 2.0 * math.pi / sc.sensors.range_sectors
    avoiding = {rid: False for rid in ctrls}
    for k in range(sc.ticks + 1):
        t = k * sc.dt_s
        _sample(rec, w, t, avoiding)
        if k == sc.ticks:
            break
        outgoing: dict[int, RobotState] = {}
        for rid, ctrl in ctrls.items():
            sim = w.robots[rid]
            cfg = cfgs[rid]
            pose = Pose(*sim.pose_tuple())  # pose fix: ground truth every tick in this engine
            measured = twist_from_encoder_rates(
                sim.right.velocity_counts_per_s, sim.left.velocity_counts_per_s, cfg.geometry
            )
            if k % scan_every == 0:
                ranges = w.range_scan(rid, sc.sensors.range_sectors, sc.sensors.range_max_m)
                ctrl.observe(t, pose, RangeScan(list(ranges), 0.0, inc, sc.sensors.range_max_m), published)
            heard = {j: published[j] for j in cfg.neighbours if j in published}
            cmd = ctrl.step(t, pose, measured, heard, sc.dt_s)
            avoiding[rid] = cmd.avoiding
            n_r, n_l = encoder_rates_from_twist(cmd.v, cmd.omega, cfg.geometry)
            sim.right.target_counts_per_s, sim.left.target_counts_per_s = n_r, n_l
            outgoing[rid] = ctrl.state(t, k, pose, measured)
        published = outgoing
        w.step(sc.dt_s)
        if progress is not None and (k % 100 == 0 or k == sc.ticks - 1):
            progress(k + 1, sc.ticks)
    rec.collisions = w.collisions
    rec.path_length_m = {rid: r.path_length_m for rid, r in w.robots.items()}
    return rec


def _sample(rec: Recording, w, t: float, avoiding: dict[int, bool]) -> None:  # type: ignore[no-untyped-def]
    rec.t.append(t)
    for rid, r in w.robots.items():
        rec.pose[rid].append(r.pose_tuple())
        rec.v[rid].append(r.v)
        rec.omega[rid].append(r.omega)
        rec.clearance[rid].append(w.obstacle_clearance(rid))
        rec.avoiding[rid].append(avoiding[rid])
