"""The 3D scene a run's recording draws (foxglove.SceneUpdate): the obstacles, each robot's
footprint, heading and number with its place in the formation, and the digraph's live edges.
Pure builders of messages; hil.record.run_mcap logs them on their channels."""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

from foxglove.messages import (
    ArrowPrimitive,
    Color,
    CylinderPrimitive,
    LinePrimitive,
    LinePrimitiveLineType,
    Point3,
    Pose,
    SceneEntity,
    SceneUpdate,
    TextPrimitive,
    Timestamp,
    Vector3,
)

from hil.record.content import PALETTE
from hil.record.schemas import ORIGIN, UP, yaw
from hil.scenario.schema import Scenario

LABEL_PX = 18.0  # a robot's number, in screen pixels (scale invariant)
EDGE_PX = 2.0  # a live edge of the digraph, in screen pixels
WORLD = "world"

Poses = dict[int, tuple[float, float, float]]


def obstacles(sc: Scenario, ts: Timestamp) -> SceneUpdate:
    return SceneUpdate(entities=[
        SceneEntity(timestamp=ts, frame_id=WORLD, id=f"obstacle{k}",
                    cylinders=[CylinderPrimitive(pose=Pose(position=Vector3(x=o.center[0], y=o.center[1], z=0.25),
                                                           orientation=yaw(0.0)),
                                                 size=Vector3(x=2 * o.radius, y=2 * o.radius, z=0.5),
                                                 bottom_scale=1.0, top_scale=1.0, color=Color(r=0.5, g=0.5, b=0.5, a=0.8))])
        for k, o in enumerate(sc.obstacles)
    ])  # fmt: skip


def robots(ts: Timestamp, poses: Poses, desired: dict[int, Any], radius: dict[int, float], gone: set[int]) -> SceneUpdate:
    """Each robot (grey once it has left the fleet) and each follower's place in the formation."""
    ents = []
    for rid in poses:
        r = radius[rid]
        rgb = (0.4, 0.4, 0.4) if rid in gone else PALETTE[rid % len(PALETTE)]
        col = Color(r=rgb[0], g=rgb[1], b=rgb[2], a=0.6 if rid in gone else 1.0)
        # In the robot's own frame, frame-locked: a viewer moves it with /tf at the tick rate,
        # though this entity itself is sent at the scan rate.
        ents.append(SceneEntity(
            timestamp=ts, frame_id=f"robot{rid}", id=f"robot{rid}", frame_locked=True,
            cylinders=[CylinderPrimitive(pose=Pose(position=Vector3(x=0.0, y=0.0, z=0.05), orientation=UP),
                                         size=Vector3(x=2 * r, y=2 * r, z=0.1), bottom_scale=1.0, top_scale=1.0, color=col)],
            arrows=[ArrowPrimitive(pose=Pose(position=Vector3(x=0.0, y=0.0, z=0.12), orientation=UP), shaft_length=r,
                                   shaft_diameter=0.04, head_length=0.12, head_diameter=0.1, color=col)],
            # the robot's number in screen pixels, on top: a 0.8 m robot in a 100 m scene is a speck
            texts=[TextPrimitive(pose=Pose(position=Vector3(x=0.0, y=0.0, z=0.5), orientation=UP), billboard=True,
                                 font_size=LABEL_PX, scale_invariant=True, color=col, text=str(rid))],
        ))  # fmt: skip
        if rid in desired:
            dx, dy = desired[rid]
            ents.append(SceneEntity(
                timestamp=ts, frame_id=WORLD, id=f"desired{rid}",
                cylinders=[CylinderPrimitive(pose=Pose(position=Vector3(x=float(dx), y=float(dy), z=0.01), orientation=UP),
                                             size=Vector3(x=2 * r, y=2 * r, z=0.02), bottom_scale=1.0, top_scale=1.0,
                                             color=Color(r=rgb[0], g=rgb[1], b=rgb[2], a=0.25))],
            ))  # fmt: skip
    return SceneUpdate(entities=ents)


def graph(ts: Timestamp, poses: Poses, edges: Iterable[tuple[int, int]]) -> SceneUpdate:
    """The live edges (receiver, sender) as one line list, sender to receiver."""
    pts = []
    for receiver, sender in edges:
        (xs, ys, _), (xr, yr, _) = poses[sender], poses[receiver]
        pts += [Point3(x=xs, y=ys, z=0.2), Point3(x=xr, y=yr, z=0.2)]
    line = LinePrimitive(type=LinePrimitiveLineType.LineList, pose=ORIGIN, thickness=EDGE_PX, scale_invariant=True,
                         points=pts, color=Color(r=0.1, g=0.6, b=0.9, a=0.8))  # fmt: skip
    return SceneUpdate(entities=[SceneEntity(timestamp=ts, frame_id=WORLD, id="edges", lines=[line])])
