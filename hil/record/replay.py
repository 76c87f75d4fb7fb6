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
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib import animation  # noqa: E402
from matplotlib.artist import Artist  # noqa: E402
from matplotlib.collections import LineCollection  # noqa: E402
from mcap.exceptions import McapError  # noqa: E402

from hil import scenario  # noqa: E402
from hil.engine import metrics
from hil.engine.recording import Recording  # noqa: E402
from hil.record import mcap_read
from hil.record.content import live_edges  # noqa: E402
from hil.record.parts import parts  # noqa: E402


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
    if not poses or epoch is None:
        raise ReplayError(f"{path}: the recording has no poses")
    for ns in sorted(poses):
        row = poses[ns]
        if len(row) != len(ids):
            continue  # a sample cut in two by a kill
        rec.t.append((ns - epoch) / 1e9)
        for rid in ids:
            rec.pose[rid].append(row[rid])
    n = len(parts(path))
    return Run(sc, rec, scans, "run.mcap" if n <= 1 else f"run.mcap and the {n - 1} part(s) after it")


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


def _writer(out: Path, fps: int) -> animation.AbstractMovieWriter:
    suffix = out.suffix.lower()
    if suffix == ".gif":
        return animation.PillowWriter(fps=fps)
    if suffix == ".mp4":
        if not find_ffmpeg():
            raise ReplayError("an .mp4 needs ffmpeg, which is not installed here (pip install 'consensus-fleet[mp4]', "
                              "or Debian: apt-get install ffmpeg); or write a .gif (Pillow)")  # fmt: skip
        return animation.FFMpegWriter(fps=fps, bitrate=1800)
    raise ReplayError(f"{out}: write a .gif or an .mp4")


def render(run: Run, out: Path, speed: float = 1.0, fps: int = 15, progress: Callable[[int, int], None] | None = None) -> int:
    """Write the animation; returns its number of frames."""
    if speed <= 0 or fps <= 0:
        raise ReplayError("--speed and --fps must be positive")
    writer = _writer(out, fps)
    scene = _Scene(run, speed, fps)
    anim = animation.FuncAnimation(scene.fig, scene.draw, frames=len(scene.frame_idx), blit=False)
    try:
        anim.save(str(out), writer=writer, progress_callback=progress)
    finally:
        plt.close(scene.fig)
    return len(scene.frame_idx)


class _Scene:
    """The figure and its artists; ``draw(f)`` puts frame f's moment on them."""

    def __init__(self, run: Run, speed: float, fps: int) -> None:
        sc, rec = run.sc, run.rec
        self.run, self.sc, self.rec = run, sc, rec
        self.ids = ids = rec.robot_ids
        t_all = np.asarray(rec.t)
        self.frame_idx = np.searchsorted(t_all, np.arange(0.0, t_all[-1] + 1e-9, speed / fps)).clip(0, len(rec.t) - 1)
        self.xy = {rid: rec.xy(rid) for rid in ids}
        self.heading = {rid: np.asarray(rec.pose[rid])[:, 2] for rid in ids}
        self.desired = {r.id: metrics.desired_positions(sc, rec, r.id) for r in sc.robots if r.role == "follower"}
        self.gone = {f.robot: f.at_s for f in sc.faults if f.kind == "kill"}
        self.scan_t = {rid: np.asarray([s[0] for s in run.scans.get(rid, [])]) for rid in ids}
        self.inc = 2 * math.pi / sc.sensors.range_sectors
        self.fig, ax, span = self._axes()
        ax.set_title(f"{sc.name} ({run.source}), {speed:g}x", fontsize=10)
        self._artists(ax, span)

    def _axes(self) -> tuple[Any, Any, float]:
        """The world's view: every path, obstacle and waypoint in it; returns its span [m]."""
        sc = self.sc
        fig, ax = plt.subplots(figsize=(5.6, 5.6), dpi=72)
        allxy = np.concatenate(list(self.xy.values()))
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
        return fig, ax, float(max(hi - lo))

    def _artists(self, ax: Any, span: float) -> None:
        ids = self.ids
        colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
        col = {rid: colours[k % len(colours)] for k, rid in enumerate(ids)}
        # Drawn at least 1 % of the view wide: a 0.3 m robot in an 80 m square would be a dot.
        self.radius = radius = {r.id: max(r.physical.radius_m, 0.01 * span) for r in self.sc.robots}
        self.edges = LineCollection([], colors="tab:cyan", linewidths=1.0, alpha=0.7, zorder=1)
        ax.add_collection(self.edges)
        self.trail = {rid: ax.plot([], [], color=col[rid], lw=1.0, alpha=0.6)[0] for rid in ids}
        self.body = {rid: plt.Circle((0, 0), radius[rid], color=col[rid], alpha=0.9, zorder=3) for rid in ids}
        for c in self.body.values():
            ax.add_patch(c)
        self.nose = {rid: ax.plot([], [], color="k", lw=1.5, zorder=4)[0] for rid in ids}
        self.place = {
            rid: plt.Circle((0, 0), 1.5 * radius[rid], fill=False, ls="--", color=col[rid], zorder=2) for rid in self.desired
        }
        for c in self.place.values():
            ax.add_patch(c)
        self.hits = ax.scatter([], [], s=4, c="crimson", zorder=2)
        self.stamp = ax.text(0.02, 0.97, "", transform=ax.transAxes, va="top", fontsize=9, family="monospace")

    def draw(self, f: int) -> list[Artist]:
        rec, xy, ids = self.rec, self.xy, self.ids
        k = int(self.frame_idx[f])
        t = rec.t[k]
        poses = {rid: rec.pose[rid][k] for rid in ids}
        for rid in ids:
            x, y = xy[rid][k]
            self.body[rid].center = (x, y)
            self.body[rid].set_alpha(0.25 if rid in self.gone and t >= self.gone[rid] else 0.9)
            h, r = self.heading[rid][k], self.radius[rid]
            self.nose[rid].set_data([x, x + 2.5 * r * math.cos(h)], [y, y + 2.5 * r * math.sin(h)])
            k0 = max(0, k - round(10.0 / self.sc.dt_s))
            self.trail[rid].set_data(xy[rid][k0 : k + 1, 0], xy[rid][k0 : k + 1, 1])
        for rid, c in self.place.items():
            c.center = tuple(self.desired[rid][k])
        self.edges.set_segments([[xy[s][k], xy[r][k]] for r, s in live_edges(self.sc, poses, t, self.gone)])
        self.hits.set_offsets(self._scan_hits(k, t))
        self.stamp.set_text(f"t = {t:6.2f} s")
        return [self.edges, self.hits, self.stamp, *self.trail.values(), *self.body.values(), *self.nose.values(),
                *self.place.values()]  # fmt: skip

    def _scan_hits(self, k: int, t: float) -> np.ndarray:
        """Every robot's latest scan by t, as points where its rays hit."""
        pts = []
        for rid in self.ids:
            j = int(np.searchsorted(self.scan_t[rid], t + 1e-9)) - 1
            if j < 0:
                continue
            ranges = self.run.scans[rid][j][1]
            ok = np.isfinite(ranges)
            ang = self.heading[rid][k] + self.inc * np.arange(len(ranges))
            x, y = self.xy[rid][k]
            pts.append(np.stack([x + ranges[ok] * np.cos(ang[ok]), y + ranges[ok] * np.sin(ang[ok])], axis=1))
        return np.concatenate(pts) if pts else np.empty((0, 2))
