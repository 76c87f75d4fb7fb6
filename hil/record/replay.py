"""`fleet replay DIR`: an animation of a run — robots with their headings and trails, obstacles,
range returns, the communication graph's live edges, the formation's desired places, the sim
time — from the run's recording (DIR/run.mcap) or, without one, its trajectories.csv (no range
returns then). matplotlib's animation writers: Pillow for .gif, ffmpeg for .mp4 (the system's, or
the one the imageio-ffmpeg wheel ships: extra ``mp4``)."""

from __future__ import annotations

import csv
import json
import math
import struct
import tomllib
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib import animation  # noqa: E402
from matplotlib.collections import LineCollection  # noqa: E402
from mcap.exceptions import McapError  # noqa: E402

from hil import scenario  # noqa: E402
from hil.engine import metrics
from hil.engine.recording import Recording  # noqa: E402
from hil.record import mcap_read
from hil.record.content import live_edges  # noqa: E402


class ReplayError(ValueError):
    """The directory holds nothing to replay, or the output cannot be written (the message says why)."""


@dataclass
class Run:
    sc: scenario.Scenario
    rec: Recording
    scans: dict[int, list[tuple[float, np.ndarray]]] = field(default_factory=dict)  # per robot, in time order
    source: str = ""


def load(run_dir: Path) -> Run:
    mc = run_dir / "run.mcap"
    unreadable = None
    if mc.exists():
        try:
            return _from_mcap(mc)
        except (McapError, EOFError, struct.error, OSError) as e:
            unreadable = f"{type(e).__name__}: {e}"
    if (run_dir / "trajectories.csv").exists():
        run = _from_csv(run_dir)
        if unreadable is not None:
            run.source = f"trajectories.csv (run.mcap unreadable: {unreadable[:80]})"
        return run
    if unreadable is not None:
        raise ReplayError(f"{mc}: not a readable recording ({unreadable[:200]}), and no trajectories.csv beside it")
    raise ReplayError(f"{run_dir}: no run.mcap and no trajectories.csv (is it a run directory of fleet sim or fleet run?)")


def _scenario_of(path: Path) -> scenario.Scenario:
    """The scenario as the recording attached it (its file), at the run's duration."""
    from mcap.reader import make_reader

    meta = mcap_read.metadata(path).get("run", {})
    with path.open("rb") as f:
        att = next(iter(make_reader(f).iter_attachments()), None)
    if att is not None:
        doc = json.loads(att.data) if att.name.endswith(".json") else tomllib.loads(att.data.decode())
        sc = scenario.parse(doc, meta.get("scenario", Path(att.name).stem))
    else:
        sc = scenario.load(meta["scenario"])
    return scenario.with_duration(sc, float(meta["duration_s"])) if "duration_s" in meta else sc


def _from_mcap(path: Path) -> Run:
    try:
        sc = _scenario_of(path)
    except (KeyError, ValueError, scenario.ScenarioError) as e:
        raise ReplayError(f"{path}: no scenario in the recording ({e})") from None
    ids = [r.id for r in sc.robots]
    rec = Recording(ids, sc.dt_s)
    scans: dict[int, list[tuple[float, np.ndarray]]] = {rid: [] for rid in ids}
    epoch = None
    poses: dict[int, dict[int, tuple[float, float, float]]] = {}
    topics = {f"/robot{i}/pose" for i in ids} | {f"/robot{i}/scan" for i in ids}
    for m in mcap_read.messages(path, topics):
        epoch = m.log_time_ns if epoch is None else epoch
        rid = int(m.topic.split("/")[1].removeprefix("robot"))
        if m.topic.endswith("/pose"):
            p, q = m.value.pose.position, m.value.pose.orientation
            poses.setdefault(m.log_time_ns, {})[rid] = (p.x, p.y, 2 * math.atan2(q.z, q.w))
        else:
            scans[rid].append(((m.log_time_ns - epoch) / 1e9, np.asarray(m.value.ranges)))
    if not poses:
        raise ReplayError(f"{path}: the recording has no poses")
    for ns in sorted(poses):
        row = poses[ns]
        if len(row) != len(ids):
            continue  # a sample cut in two by a kill
        rec.t.append((ns - epoch) / 1e9)
        for rid in ids:
            rec.pose[rid].append(row[rid])
    return Run(sc, rec, scans, "run.mcap")


def _from_csv(run_dir: Path) -> Run:
    try:
        name = json.loads((run_dir / "report.json").read_text())["scenario"]
        sc = scenario.load(name)
    except (OSError, KeyError, ValueError, scenario.ScenarioError) as e:
        raise ReplayError(f"{run_dir}: trajectories.csv, but no scenario to draw it in ({e})") from None
    ids = [r.id for r in sc.robots]
    rec = Recording(ids, sc.dt_s)
    with (run_dir / "trajectories.csv").open() as f:
        for row in csv.DictReader(f):
            rid, t = int(row["robot_id"]), float(row["t_s"])
            if not rec.t or rec.t[-1] != t:
                rec.t.append(t)
            rec.pose[rid].append((float(row["x_m"]), float(row["y_m"]), float(row["heading_rad"])))
    return Run(sc, rec, {}, "trajectories.csv")


def find_ffmpeg() -> bool:
    """An ffmpeg for matplotlib's writer: the system's (on PATH), else imageio-ffmpeg's static
    binary, which matplotlib is then pointed at. False: neither is here."""
    if animation.writers.is_available("ffmpeg"):
        return True
    try:
        import imageio_ffmpeg
    except ImportError:
        return False
    matplotlib.rcParams["animation.ffmpeg_path"] = imageio_ffmpeg.get_ffmpeg_exe()
    return animation.writers.is_available("ffmpeg")


def render(run: Run, out: Path, speed: float = 1.0, fps: int = 15, progress: Callable[[int, int], None] | None = None) -> int:
    """Write the animation; returns its number of frames."""
    if speed <= 0 or fps <= 0:
        raise ReplayError("--speed and --fps must be positive")
    suffix = out.suffix.lower()
    if suffix == ".gif":
        writer: animation.AbstractMovieWriter = animation.PillowWriter(fps=fps)
    elif suffix == ".mp4":
        if not find_ffmpeg():
            raise ReplayError("an .mp4 needs ffmpeg, which is not installed here (pip install 'consensus-fleet[mp4]', "
                              "or Debian: apt-get install ffmpeg); or write a .gif (Pillow)")  # fmt: skip
        writer = animation.FFMpegWriter(fps=fps, bitrate=1800)
    else:
        raise ReplayError(f"{out}: write a .gif or an .mp4")
    sc, rec = run.sc, run.rec
    ids = rec.robot_ids
    n = len(rec.t)
    t_all = np.asarray(rec.t)
    frame_idx = np.searchsorted(t_all, np.arange(0.0, t_all[-1] + 1e-9, speed / fps)).clip(0, n - 1)
    xy = {rid: rec.xy(rid) for rid in ids}
    heading = {rid: np.asarray(rec.pose[rid])[:, 2] for rid in ids}
    desired = {r.id: metrics.desired_positions(sc, rec, r.id) for r in sc.robots if r.role == "follower"}
    gone = {f.robot: f.at_s for f in sc.faults if f.kind == "kill"}

    fig, ax = plt.subplots(figsize=(5.6, 5.6), dpi=72)
    allxy = np.concatenate(list(xy.values()))
    lo, hi = allxy.min(axis=0) - 1.5, allxy.max(axis=0) + 1.5
    for o in sc.obstacles:
        ax.add_patch(plt.Circle(o.center, o.radius, color="0.55", alpha=0.8))
        lo, hi = np.minimum(lo, np.asarray(o.center) - o.radius), np.maximum(hi, np.asarray(o.center) + o.radius)
    for wp in sc.waypoints:
        ax.plot(*wp, "*", color="gold", mec="k", ms=11)
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_aspect("equal")
    ax.grid(alpha=0.25)
    ax.set_xlabel("x (east) [m]")
    ax.set_ylabel("y (north) [m]")
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    col = {rid: colours[k % len(colours)] for k, rid in enumerate(ids)}
    # Drawn at least 1 % of the view wide: a 0.3 m robot in an 80 m square would be a dot.
    span = float(max(hi - lo))
    radius = {r.id: max(r.physical.radius_m, 0.01 * span) for r in sc.robots}
    edges = LineCollection([], colors="tab:cyan", linewidths=1.0, alpha=0.7, zorder=1)
    ax.add_collection(edges)
    trail = {rid: ax.plot([], [], color=col[rid], lw=1.0, alpha=0.6)[0] for rid in ids}
    body = {rid: plt.Circle((0, 0), radius[rid], color=col[rid], alpha=0.9, zorder=3) for rid in ids}
    for c in body.values():
        ax.add_patch(c)
    nose = {rid: ax.plot([], [], color="k", lw=1.5, zorder=4)[0] for rid in ids}
    place = {rid: plt.Circle((0, 0), 1.5 * radius[rid], fill=False, ls="--", color=col[rid], zorder=2) for rid in desired}
    for c in place.values():
        ax.add_patch(c)
    hits = ax.scatter([], [], s=4, c="crimson", zorder=2)
    stamp = ax.text(0.02, 0.97, "", transform=ax.transAxes, va="top", fontsize=9, family="monospace")
    ax.set_title(f"{sc.name} ({run.source}), {speed:g}x", fontsize=10)
    scan_t = {rid: np.asarray([s[0] for s in run.scans.get(rid, [])]) for rid in ids}
    inc = 2 * math.pi / sc.sensors.range_sectors

    def draw(f: int) -> list[object]:
        k = int(frame_idx[f])
        t = rec.t[k]
        poses = {rid: rec.pose[rid][k] for rid in ids}
        for rid in ids:
            x, y = xy[rid][k]
            body[rid].center = (x, y)
            body[rid].set_alpha(0.25 if rid in gone and t >= gone[rid] else 0.9)
            h, r = heading[rid][k], radius[rid]
            nose[rid].set_data([x, x + 2.5 * r * math.cos(h)], [y, y + 2.5 * r * math.sin(h)])
            k0 = max(0, k - round(10.0 / sc.dt_s))
            trail[rid].set_data(xy[rid][k0 : k + 1, 0], xy[rid][k0 : k + 1, 1])
        for rid, c in place.items():
            c.center = tuple(desired[rid][k])
        edges.set_segments([[xy[s][k], xy[r][k]] for r, s in live_edges(sc, poses, t, gone)])
        pts = []
        for rid in ids:
            st = scan_t[rid]
            j = int(np.searchsorted(st, t + 1e-9)) - 1
            if j < 0:
                continue
            ranges = run.scans[rid][j][1]
            ok = np.isfinite(ranges)
            ang = heading[rid][k] + inc * np.arange(len(ranges))
            x, y = xy[rid][k]
            pts.append(np.stack([x + ranges[ok] * np.cos(ang[ok]), y + ranges[ok] * np.sin(ang[ok])], axis=1))
        hits.set_offsets(np.concatenate(pts) if pts else np.empty((0, 2)))
        stamp.set_text(f"t = {t:6.2f} s")
        return [edges, hits, stamp, *trail.values(), *body.values(), *nose.values(), *place.values()]

    anim = animation.FuncAnimation(fig, draw, frames=len(frame_idx), blit=False)
    try:
        anim.save(str(out), writer=writer, progress_callback=progress)
    finally:
        plt.close(fig)
    return len(frame_idx)
