"""run.mcap: one recording of a run for Foxglove, Lichtblick and PlotJuggler, written with
foxglove-sdk's built-in schemas; the same channels served live (``fleet run --live``). The
channels are this recording's contract (docs/recordings.md, docs/architecture.md §7):

| channel | schema | rate |
|---|---|---|
| /tf | foxglove.FrameTransforms (world -> robot<i>, every robot in one message) | every sample |
| /robot<i>/pose | foxglove.PoseInFrame | every sample |
| /robot<i>/scan | foxglove.LaserScan (72 sectors from the heading, CCW) | every scan |
| /world/obstacles | foxglove.SceneUpdate (cylinders) | every sim second |
| /world/robots | foxglove.SceneUpdate (footprints, heading arrows, desired places) | every scan tick |
| /world/graph | foxglove.SceneUpdate (the digraph's live edges, receiver <- sender) | every scan tick |
| /formation/error | JSON {max_m, rms_m, deviation_m: {follower: m}} | every sample |
| /robot<i>/can | JSON {id, data, service, node, decoded PDO fields} | every frame on its bus (HIL) |
| /robot<i>/mavlink | JSON {direction, type, fields} | every ground-station message (HIL) |
| /events | foxglove.Log (faults, partitions, modes, missions, deaths) | as they happen |

Every message is stamped with the run's epoch + sim time, on log_time and in its own timestamp:
the same lockstep run gives the same bytes. The writer is flushed twice a sim second, so a run
killed mid-way leaves a recording readable up to its last second (``mcap``'s StreamReader). A run
longer than SPLIT_EVERY_S is written in parts, each a whole file (hil.record.parts: why)."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import foxglove
import numpy as np
from foxglove import Channel, Context
from foxglove.channels import FrameTransformsChannel, LaserScanChannel, LogChannel, PoseInFrameChannel, SceneUpdateChannel
from foxglove.mcap import MCAPCompression, MCAPWriteOptions
from foxglove.messages import (
    FrameTransform,
    FrameTransforms,
    Log,
    Pose,
    PoseInFrame,
    Quaternion,
    Vector3,
)

from hil.engine import metrics
from hil.engine.recording import Recording
from hil.record import scene
from hil.record.content import live_edges, plan_events, run_metadata
from hil.record.parts import SPLIT_EVERY_S, part_path
from hil.record.scene import WORLD
from hil.record.schemas import CAN_SCHEMA, FORMATION_SCHEMA, LOG_LEVEL, MAVLINK_SCHEMA, json_channel, stamp, yaw
from hil.scenario.schema import Scenario, source

# 2026-01-01T00:00:00Z: the epoch of lockstep and reference-engine recordings (a clock starting at
# 0 shows 1970 in every viewer; a wall-clock start would make two identical runs differ).
# Realtime HIL runs use the wall clock at the world's start instead.
RUN_EPOCH_NS = 1_767_225_600 * 10**9
# Twice a sim second: a killed realtime run's file is readable to within about 1.5 s of the kill
# (the flush, the 0.5 s the HIL recorder stays behind the truth, its polls); once a second left it
# 2.6 s behind at times on 2 loaded cores.
FLUSH_EVERY_S = 0.5
OBSTACLES_EVERY_S = 1.0  # static, but a late live viewer must see them too
LIVE_HOST = "127.0.0.1"  # the live view's interface unless --live-host names another


def open_run(sc: Scenario, scenario_arg: str, out: Path, *, engine: str, epoch_ns: int = RUN_EPOCH_NS,
             live_port: int | None = None, live_host: str = LIVE_HOST, name: str = "run.mcap",
             split_every_s: float | None = SPLIT_EVERY_S, **meta: str) -> RunMcap:  # fmt: skip
    """DIR/run.mcap for this run (and its parts after it), the scenario's source attached."""
    return RunMcap(out / name, sc, epoch_ns=epoch_ns, meta=run_metadata(sc, engine, **meta),
                   scenario_file=source(scenario_arg), live_port=live_port, live_host=live_host,
                   split_every_s=split_every_s)  # fmt: skip


def _next_multiple(t: float, step: float) -> float:
    """The first multiple of step after t (t itself on a multiple counts as passed)."""
    return (math.floor(t / step + 1e-9) + 1) * step


@dataclass
class Counts:
    """Messages written per channel, and the CPU the recording took (thread time)."""

    messages: dict[str, int] = field(default_factory=dict)
    cpu_s: float = 0.0

    def add(self, topic: str, n: int = 1) -> None:
        self.messages[topic] = self.messages.get(topic, 0) + n


class RunMcap:
    """The recording of one run. Feed it in sim-time order, batch by batch (``samples``, then
    that batch's ``can`` / ``mavlink`` / ``event``, then ``end_batch``); calls in the same order
    give the same file. Whoever feeds it adds the CPU it took to ``counts.cpu_s`` (per batch:
    a clock read per CAN frame would cost about what the frame does)."""

    def __init__(
        self,
        path: Path,
        sc: Scenario,
        *,
        epoch_ns: int,
        meta: dict[str, str],
        scenario_file: tuple[str, bytes] | None = None,
        live_port: int | None = None,
        live_host: str = LIVE_HOST,
        split_every_s: float | None = SPLIT_EVERY_S,
    ) -> None:
        self.sc, self.path, self.epoch_ns = sc, path, epoch_ns
        self.counts = Counts()
        self._ctx = Context()  # this run's own: nothing else logged in the process reaches the file
        self._meta = meta
        self._split_every_s = split_every_s
        self._next_split_s = math.inf if split_every_s is None else split_every_s
        self.parts = [path]
        self._writer = self._open(path)
        # What is stamped at the run's start waits for the run's epoch (a realtime recorder learns
        # it at "go", after the file is open): one run, one epoch, in every record of the file.
        self._begun = False
        self._scenario_file = scenario_file
        self._begins = f"run begins: {sc.name} on {meta.get('engine', '?')}, {len(sc.robots)} robots, {sc.duration_s:g} s"
        self.server = None if live_port is None else self._serve(live_host, live_port)
        ids = [r.id for r in sc.robots]
        # Every robot's transform in one message a sample: a viewer that seeks is given the latest
        # message of each topic, and with one message per robot only the last robot had a frame.
        self._tf = FrameTransformsChannel("/tf", context=self._ctx)
        self._pose = {i: PoseInFrameChannel(f"/robot{i}/pose", context=self._ctx) for i in ids}
        self._scan = {i: LaserScanChannel(f"/robot{i}/scan", context=self._ctx) for i in ids}
        self._obstacles = SceneUpdateChannel("/world/obstacles", context=self._ctx)
        self._robots = SceneUpdateChannel("/world/robots", context=self._ctx)
        self._graph = SceneUpdateChannel("/world/graph", context=self._ctx)
        self._formation = json_channel("/formation/error", "consensus_fleet.FormationError", FORMATION_SCHEMA, self._ctx)
        self._can: dict[int, Channel] = {}
        self._mav: dict[int, Channel] = {}
        self._events = LogChannel("/events", context=self._ctx)
        self._k = 0  # next sample to write
        self._scan_i = 0  # next scan to write, in the recording given (relative: see rebase)
        self._base = 0  # the recording's first sample's index (a follower drops what is written)
        self._next_flush_s = 0.0
        self._every = max(1, round(1.0 / (sc.sensors.range_rate_hz * sc.dt_s)))
        self._radius = {r.id: r.physical.radius_m for r in sc.robots}
        self._followers = [r.id for r in sc.robots if r.role == "follower"]
        self.gone: dict[int, float] = {f.robot: f.at_s for f in sc.faults if f.kind == "kill"}  # robot -> t it left
        self._plan = plan_events(sc)
        self._plan_i = 0
        self._last_t = 0.0

    def _serve(self, host: str, port: int) -> Any:
        """The live view: foxglove-sdk's WebSocket server on this run's context. Loopback unless
        asked otherwise: the live view is for this machine's viewer (docs/recordings.md; `fleet run
        --vm` binds the guest's own NIC, forwarded to the host's loopback)."""
        try:
            return foxglove.start_server(
                name=f"consensus-fleet {self.sc.name}", host=host, port=port, context=self._ctx,
                capabilities=[foxglove.Capability.Time],
            )  # fmt: skip
        except RuntimeError as e:
            self._writer.close()
            raise RuntimeError(f"live view on {host}:{port}: {e}") from None

    def _open(self, path: Path) -> Any:
        writer = foxglove.open_mcap(
            path, allow_overwrite=True, context=self._ctx,
            writer_options=MCAPWriteOptions(compression=MCAPCompression.Zstd, compression_threads=0),
        )  # fmt: skip
        writer.write_metadata("run", self._meta)
        return writer

    def _next_part(self, t: float) -> None:
        """Close this part (its index written, its memory freed) and go on in the next one, at sim
        time t: the run's metadata, the scenario and the obstacles again, so that each part opens
        on its own (a viewer given only it draws the scene from its first message)."""
        self._writer.close()
        path = part_path(self.path, len(self.parts))
        self.parts.append(path)
        self._writer = self._open(path)
        self._writer.write_metadata("part", {"index": str(len(self.parts) - 1), "begins_s": f"{t:.6f}"})
        self._attach_scenario(self.ns(t))
        self._log_obstacles(self.ns(t))
        assert self._split_every_s is not None
        self._next_split_s = _next_multiple(t, self._split_every_s)

    def _attach_scenario(self, ns: int) -> None:
        if self._scenario_file is not None:
            name, data = self._scenario_file
            self._writer.attach(log_time=ns, create_time=ns, name=name, media_type="application/toml", data=data)

    def set_epoch(self, epoch_ns: int) -> None:
        """The run's epoch, when it is only known after the file was opened (realtime: "go")."""
        if self._begun:
            raise RuntimeError("the recording's epoch is fixed once anything is stamped with it")
        self.epoch_ns = epoch_ns

    def _begin(self) -> None:
        """The scenario file and the "run begins" event, at the epoch: before the first stamped record."""
        if self._begun:
            return
        self._begun = True
        self._attach_scenario(self.epoch_ns)
        self.event(0.0, self._begins)

    @property
    def next_sample(self) -> int:
        return self._k

    @property
    def scans_written(self) -> int:
        return self._scan_i

    def rebase(self, samples: int, scans: int) -> None:
        """The recording given from now on starts ``samples`` samples and ``scans`` scans later
        (Recording.drop_before): every index here stays the run's own."""
        self._base += samples
        self._scan_i -= scans

    def ns(self, t_s: float) -> int:
        return self.epoch_ns + round(t_s * 1e9)

    # -- samples and scans ---------------------------------------------------------------------
    def samples(self, rec: Recording, upto: int) -> None:
        """Samples self._k .. upto-1 of rec, and every scan of rec stamped before sample upto."""
        self._begin()
        k0 = self._k
        if upto > k0:
            sl = rec.window(k0 - self._base, upto - self._base)
            n, ids = upto - k0, rec.robot_ids
            devs = metrics.deviations(self.sc, sl)
            desired = {rid: metrics.desired_positions(self.sc, sl, rid) for rid in self._followers}
            # Per batch in numpy, per message only what the SDK needs: at 4 robots this is most
            # of the recording's cost (docs/recordings.md has the figure).
            dev = np.array([devs[rid] for rid in self._followers]).reshape(len(self._followers), n)
            dmax = dev.max(axis=0) if len(dev) else np.zeros(n)
            drms = np.sqrt(np.mean(np.square(dev), axis=0)) if len(dev) else np.zeros(n)
            dev_rows = dev.T.tolist()
            names = [str(rid) for rid in self._followers]
            pose = {rid: np.asarray(sl.pose[rid]) for rid in ids}
            half = {rid: (np.sin(pose[rid][:, 2] / 2).tolist(), np.cos(pose[rid][:, 2] / 2).tolist()) for rid in ids}
            xy = {rid: pose[rid][:, :2].tolist() for rid in ids}
            frames = {rid: f"robot{rid}" for rid in ids}
            per_second = round(OBSTACLES_EVERY_S / self.sc.dt_s)
            for j, t in enumerate(sl.t):
                k, ns = k0 + j, self.ns(t)
                ts = stamp(ns)
                tfs = []
                for rid in ids:
                    (x, y), q = xy[rid][j], Quaternion(x=0.0, y=0.0, z=half[rid][0][j], w=half[rid][1][j])
                    v = Vector3(x=x, y=y, z=0.0)
                    tfs.append(FrameTransform(timestamp=ts, parent_frame_id=WORLD, child_frame_id=frames[rid],
                                              translation=v, rotation=q))  # fmt: skip
                    self._pose[rid].log(
                        PoseInFrame(timestamp=ts, frame_id=WORLD, pose=Pose(position=v, orientation=q)), log_time=ns
                    )
                self._tf.log(FrameTransforms(transforms=tfs), log_time=ns)
                row = {"max_m": float(dmax[j]), "rms_m": float(drms[j]), "deviation_m": dict(zip(names, dev_rows[j]))}
                self._formation.log(row, log_time=ns)
                if k % per_second == 0:  # static, but a late live viewer must see them too
                    self._log_obstacles(ns)
                if k % self._every == 0:
                    self._log_robots(
                        ns, t, {rid: sl.pose[rid][j] for rid in ids}, {rid: desired[rid][j] for rid in self._followers}
                    )
            self.counts.add("/tf", n)
            for rid in ids:
                self.counts.add(f"/robot{rid}/pose", n)
            self.counts.add("/formation/error", n)
            self._k = upto
        t_end = rec.t[upto - 1 - self._base] if upto else 0.0
        i = self._scan_i
        while i < len(rec.scans) and rec.scans[i][0] <= t_end + 1e-9:
            i += 1
        # By robot within a tick: robot_sim senses them in the order their SYNCs came in.
        for t, rid, ranges in sorted(rec.scans[self._scan_i : i], key=lambda s: (s[0], s[1])):
            self._log_scan(t, rid, ranges)
        self._scan_i = i

    def _log_scan(self, t: float, rid: int, ranges: Any) -> None:
        n = len(ranges)
        ns = self.ns(t)
        self._scan[rid].log(
            foxglove.messages.LaserScan(
                timestamp=stamp(ns), frame_id=f"robot{rid}", pose=Pose(position=Vector3(x=0, y=0, z=0), orientation=yaw(0.0)),
                start_angle=0.0, end_angle=2 * math.pi * (n - 1) / n, ranges=[float(r) for r in ranges],
            ), log_time=ns,
        )  # fmt: skip
        self.counts.add(f"/robot{rid}/scan")

    def _log_obstacles(self, ns: int) -> None:
        self._obstacles.log(scene.obstacles(self.sc, stamp(ns)), log_time=ns)
        self.counts.add("/world/obstacles")

    def _log_robots(self, ns: int, t: float, poses: dict[int, tuple[float, float, float]], desired: dict[int, Any]) -> None:
        ts = stamp(ns)
        gone = {rid for rid, at in self.gone.items() if t >= at}
        self._robots.log(scene.robots(ts, poses, desired, self._radius, gone), log_time=ns)
        self.counts.add("/world/robots")
        self._graph.log(scene.graph(ts, poses, live_edges(self.sc, poses, t, self.gone)), log_time=ns)
        self.counts.add("/world/graph")

    # -- wires and events ----------------------------------------------------------------------
    def can(self, rid: int, t: float, message: bytes) -> None:
        """One frame of robot rid's bus, as its JSON message (hil.canbus.decode.FrameDecoder.record)."""
        self._begin()
        ch = self._can.get(rid)
        if ch is None:
            ch = self._can[rid] = json_channel(f"/robot{rid}/can", "consensus_fleet.CanFrame", CAN_SCHEMA, self._ctx)
        ch.log(message, log_time=self.ns(t))
        self.counts.add(f"/robot{rid}/can")

    def mavlink(self, rid: int, t: float, direction: str, msg: dict[str, Any]) -> None:
        self._begin()
        ch = self._mav.get(rid)
        if ch is None:
            ch = self._mav[rid] = json_channel(
                f"/robot{rid}/mavlink", "consensus_fleet.MavlinkMessage", MAVLINK_SCHEMA, self._ctx
            )
        ch.log({"direction": direction, **msg}, log_time=self.ns(t))
        self.counts.add(f"/robot{rid}/mavlink")

    def event(self, t: float, text: str, source: str = "bench", level: str = "info") -> None:
        self._begin()
        ns = self.ns(t)
        self._events.log(Log(timestamp=stamp(ns), level=LOG_LEVEL[level], message=text, name=source), log_time=ns)
        self.counts.add("/events")

    def planned_events(self, t_end: float) -> None:
        """The scenario's planned faults and partitions stamped up to t_end (the batch's end)."""
        while self._plan_i < len(self._plan) and self._plan[self._plan_i][0] <= t_end + 1e-9:
            self.event(*self._plan[self._plan_i])
            self._plan_i += 1

    def feed(self, rec: Recording, upto: int) -> None:
        """The reference engine's batch: samples and scans to upto, the plan's events, the flush."""
        c0 = time.thread_time()
        self.samples(rec, upto)
        t_end = rec.t[upto - 1]
        self.planned_events(t_end)
        self.end_batch(t_end)
        self.counts.cpu_s += time.thread_time() - c0

    def deaths(self, deaths: dict[int, dict[str, Any]]) -> None:
        """Robots that left the fleet (their fates), as events at their times; the planned kills
        are events of the plan already."""
        for rid, f in sorted(deaths.items()):
            if f.get("fate") == "killed (planned)" or f.get("t_s") is None:
                continue
            why = f": {f['why']}" if f.get("why") else ""
            self.event(float(f["t_s"]), f"robot {rid} {f['fate']}{why}", f"robot{rid}", "error")

    def end_batch(self, t: float) -> None:
        """The batch up to sim time t is written: flush every FLUSH_EVERY_S, a new part every
        split_every_s, tell live viewers the time."""
        if t >= self._next_split_s - 1e-9:
            self._next_part(t)
        elif t >= self._next_flush_s:
            self._writer.flush()
            self._next_flush_s = _next_multiple(t, FLUSH_EVERY_S)
        if self.server is not None:
            self.server.broadcast_time(self.ns(t))
        self._last_t = max(self._last_t, t)

    def close(self) -> dict[str, Any]:
        """Finish the file (summary, indexes); what report.json says of the recording."""
        c0 = time.thread_time()
        self.event(self._last_t, f"run ends at {self._last_t:.2f} s")
        self._writer.close()
        if self.server is not None:
            self.server.stop()
        self.counts.cpu_s += time.thread_time() - c0
        return self.summary()

    def summary(self) -> dict[str, Any]:
        ticks = max(self._k - 1, 1)
        per_tick = self.counts.cpu_s / ticks
        return {
            "path": self.path.name,
            "parts": [p.name for p in self.parts],
            "bytes": sum(p.stat().st_size for p in self.parts if p.exists()),
            "messages": dict(sorted(self.counts.messages.items())),
            "cpu_s": self.counts.cpu_s,
            "cpu_per_tick_us": 1e6 * per_tick,
            "share_of_period_pct": 100.0 * per_tick / self.sc.dt_s,
        }
