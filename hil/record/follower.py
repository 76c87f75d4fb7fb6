"""The HIL fleet's recording: a thread (of the recorder process, hil.record.recorder; of the reaper
after a kill) that follows the run directory as the processes write it — robot_sim's truth and
scan journals, the CAN listener's candump logs, the firmwares' tlogs — and writes run.mcap
(hil.record.run_mcap) from them in sim-time batches. It reads only what the processes already write
for the report, so recording costs the robots nothing but the CPU of this thread: in the recorder,
at SCHED_FIFO 1, below every process of the fleet (report.json "recording").

Time. Lockstep: a CAN frame belongs to the tick of the SYNC before it (frames before the first
SYNC to tick 0), and the firmware stamps its tlog with the run's epoch + control time
(firmware.gcs.link), so a batch's contents depend on sim time only and the same run gives the
same file. A batch of ticks is written once every source has passed it: the truth journal
(minus its newest row: that tick's scans may not be flushed yet) and every live bus two SYNCs
further (a ground-station message received in tick k+1 is stamped with tick k's time).
Realtime: the epoch is the wall clock at "go", so candump and tlog stamps are used as they are,
but for what came before "go" (the drives' SDO configuration, the first heartbeats): stamped at
the run's start, so that the recording begins where its world does, with every robot's frame
(a viewer opened at the file's first instant has /tf at once); a batch is written once the truth
is 0.5 s past it."""

from __future__ import annotations

import struct
import threading
import time
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from firmware.gcs.modes import MODES
from firmware.gcs.signing import sysid_of
from hil.canbus.decode import FrameDecoder
from hil.engine.recording import Recording
from hil.record import run_files
from hil.record.content import mavlink_fields
from hil.record.run_mcap import RunMcap
from hil.scenario.build import LEFT_NODE, RIGHT_NODE

POLL_S = 0.1
BATCH_TICKS = 10
REALTIME_MARGIN_S = 0.5
KEEP_SAMPLES = 200  # what is written is dropped from memory, but for this many (a long run stays bounded)
# A backlog (the recorder, last in line at SCHED_FIFO 1, did not run for a while) is taken in
# rounds of this much sim time, each source read in chunks only as far as the round's end: what
# the recorder holds is one round's, however long it was away. Read whole, every backlog left its
# size in the process's heap for good (a 20 s stop: +12.5 MiB of RSS that never went back).
ROUND_TICKS = 100
CHUNK_BYTES = 1 << 15  # about half a second of a robot's CAN log, ten seconds of its tlog


class _Tail:
    """New whole lines (or records) of a file that another process appends to."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self._pos = 0

    def read(self) -> bytes:
        """At most CHUNK_BYTES; fewer: the file's end (for now)."""
        try:
            with self.path.open("rb") as f:
                f.seek(self._pos)
                data = f.read(CHUNK_BYTES)
        except FileNotFoundError:
            return b""
        self._pos += len(data)
        return data


def read_through(source: _Bus | _Tlog, until_t: float | None) -> None:
    """Chunks of ``source`` until its file's end or, with ``until_t``, until what it has read is
    stamped past it (the rest waits in the file for a later round)."""
    while until_t is None or not source.pending or source.pending[-1][0] <= until_t:
        if source.read_chunk() < CHUNK_BYTES:
            return


class _Bus:
    """One robot's candump log, frames stamped with sim time."""

    def __init__(self, rid: int, path: Path, lockstep: bool, epoch_s: float, dt: float) -> None:
        self.rid, self.tail, self.lockstep, self.epoch_s, self.dt = rid, _Tail(path), lockstep, epoch_s, dt
        self.syncs = 0
        self.pending: list[tuple[float, int, bytes]] = []  # (t, id, data) not yet written
        self._partial = b""

    def read_chunk(self) -> int:
        """One chunk of the log parsed into ``pending``; returns the bytes read."""
        chunk = self.tail.read()
        data = self._partial + chunk
        lines = data.split(b"\n")
        self._partial = lines.pop()  # a line still being written
        for ln in lines:
            parts = ln.split()
            if len(parts) < 3 or b"#" not in parts[2]:
                continue
            ident, _, payload = parts[2].partition(b"#")
            if payload.startswith(b"R"):
                continue  # remote frames: none in this protocol
            try:
                arb_id, data_b, ts = int(ident, 16), bytes.fromhex(payload.decode()), float(parts[0].strip(b"()"))
            except ValueError:
                continue
            if arb_id == 0x080:
                self.syncs += 1
            if self.lockstep:
                t = max(self.syncs - 1, 0) * self.dt
            else:
                t = max(0.0, ts - self.epoch_s)  # before "go" (the drives' configuration): at the run's start
            self.pending.append((t, arb_id, data_b))
        return len(chunk)

    def ready_tick(self) -> int:
        """Lockstep: the last tick whose frames (and tlog entries) are all in."""
        return self.syncs - 2


class _Tlog:
    """One firmware's tlog: (stamp µs, MAVLink packet) records."""

    def __init__(self, rid: int, path: Path, epoch_s: float) -> None:
        self.rid, self.tail, self.epoch_s = rid, _Tail(path), epoch_s
        self.sysid = sysid_of(rid)
        self.mav = mavlink.MAVLink(None)
        self.mav.robust_parsing = True
        self.pending: list[tuple[float, bytes]] = []  # (t, packet): parsed when written (take)
        self._buf = b""

    def read_chunk(self) -> int:
        """One chunk of the tlog parsed into ``pending``; returns the bytes read."""
        chunk = self.tail.read()
        buf, i = self._buf + chunk, 0
        while len(buf) - i >= 9:
            n = _packet_len(buf[i + 8 : i + 11])
            if n is None or len(buf) - i < 8 + n:
                break
            (stamp,) = struct.unpack_from(">Q", buf, i)
            self.pending.append((max(0.0, stamp / 1e6 - self.epoch_s), buf[i + 8 : i + 8 + n]))
            i += 8 + n
        self._buf = buf[i:]
        return len(chunk)

    def take(self, limit: float) -> list[tuple[float, Any]]:
        """The messages stamped before limit, parsed now, in the tlog's order: what is held
        meanwhile is the packets' bytes, not pymavlink's objects (a kilobyte each)."""
        take, self.pending = _split(self.pending, limit)
        out = []
        for t, pkt in take:
            try:
                msgs = self.mav.parse_buffer(pkt) or []
            except mavlink.MAVError:
                continue
            out += [(t, m) for m in msgs if m.get_type() != "BAD_DATA"]
        return out


def _packet_len(b: bytes) -> int | None:
    """Length of the MAVLink packet at the start of b (v2 0xFD, v1 0xFE), None if unknown yet."""
    if len(b) < 3:
        return None
    if b[0] == 0xFD:
        return 12 + b[1] + (13 if b[2] & 0x01 else 0)
    if b[0] == 0xFE:
        return 8 + b[1]
    return 1  # not a packet start: skip the byte (the parser reports it as bad data)


def _split(items: list[Any], limit: float) -> tuple[list[Any], list[Any]]:
    """(those stamped before limit, the rest): each source is in time order."""
    i = 0
    while i < len(items) and items[i][0] < limit:
        i += 1
    return items[:i], items[i:]


class HilRecorder:
    """Follows a HIL run's directory and writes its recording (see the module doc)."""

    def __init__(self, mc: RunMcap, out: Path, ids: list[int], lockstep: bool, dt: float) -> None:
        self.mc, self.out, self.ids, self.lockstep, self.dt = mc, out, ids, lockstep, dt
        self.rec = Recording(ids, dt)
        self._base = 0  # the run's index of self.rec's first sample (see KEEP_SAMPLES)
        self.truth = run_files.JournalFollower(out / "truth.journal", dt)
        self.buses: dict[int, _Bus] = {}
        self.tlogs: dict[int, _Tlog] = {}
        self.decoder = FrameDecoder((LEFT_NODE, RIGHT_NODE))
        self.finished: set[int] = set()  # robots whose firmware is gone: their buses hold nobody up
        self._nmt: dict[tuple[int, int], str] = {}
        self._mode: dict[int, int] = {}
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.error: str | None = None

    def start(self, go_wall_s: float | None) -> None:
        """go_wall_s: realtime, the wall clock at "go" (the recording's epoch); None in lockstep."""
        self.open_sources(go_wall_s)
        self._thread = threading.Thread(target=self._run, name="recorder", daemon=True)
        self._thread.start()

    def open_sources(self, go_wall_s: float | None) -> None:
        epoch_s = self.mc.epoch_ns / 1e9 if go_wall_s is None else go_wall_s
        if go_wall_s is not None:
            self.mc.set_epoch(round(go_wall_s * 1e9))
        self.buses = {rid: _Bus(rid, self.out / "can" / f"robot{rid}.log", self.lockstep, epoch_s, self.dt) for rid in self.ids}
        self.tlogs = {rid: _Tlog(rid, self.out / "mavlink" / f"robot{rid}.tlog", epoch_s) for rid in self.ids}

    def _run(self) -> None:
        try:
            while not self._stop.wait(POLL_S):
                self.poll(final=False)
        except Exception as e:  # noqa: BLE001 - the run goes on without its recording; the report says why
            self.error = f"{type(e).__name__}: {e}"

    def stop(self, deaths: dict[int, dict[str, Any]], ended: str | None = None) -> dict[str, Any]:
        """Everything has ended and every log is complete: write the rest (and the robots that
        left the fleet, as events; ended: why the run ended early) and close the file."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
        if self.error is None:
            try:
                self.poll(final=True)
                self.mc.deaths(deaths)
                if ended is not None:
                    self.mc.event(self.rec.t[-1] if self.rec.t else 0.0, ended, "bench", "error")
            except Exception as e:  # noqa: BLE001
                self.error = f"{type(e).__name__}: {e}"
        summary = self.mc.close()
        if self.error is not None:
            summary["error"] = self.error
        return summary

    def poll(self, final: bool) -> None:
        c0 = time.thread_time()
        self._poll(final)
        self.mc.counts.cpu_s += time.thread_time() - c0

    def _poll(self, final: bool) -> None:
        """Everything the sources hold now, a round (ROUND_TICKS of truth) at a time."""
        while True:
            more = self.truth.read_into(self.rec, ROUND_TICKS)
            # Every source as far as the truth read: a batch is only written once all are past it.
            until = self.rec.t[-1] + 2 * self.dt if more and self.rec.t else None
            sources: list[_Bus | _Tlog] = [*self.buses.values(), *self.tlogs.values()]
            for src in sources:
                read_through(src, until)
            self._write(final and not more)
            if not more:
                return

    def _write(self, final: bool) -> None:
        """The whole batches every source has passed (all of them with ``final``), then what was
        written dropped from memory."""
        n = self._base + len(self.rec.t)
        if final:
            upto = n
        elif self.lockstep:
            live = [b.ready_tick() for rid, b in self.buses.items() if rid not in self.finished]
            upto = min([n - 1, *(k + 1 for k in live)])
        else:
            upto = n - 1 - round(REALTIME_MARGIN_S / self.dt)
        k = self.mc.next_sample
        while k < upto:
            end = min(upto, (k // BATCH_TICKS + 1) * BATCH_TICKS)
            if end - k < BATCH_TICKS and not final:
                break  # whole batches while running: the same cut every time, the same file
            self._batch(end, last=final and end == upto)
            k = end
        written = self.mc.next_sample - self._base - KEEP_SAMPLES
        if written >= KEEP_SAMPLES:  # in chunks: a list's front is dropped by moving the rest
            self.rec.drop_before(written, self.mc.scans_written)
            self.mc.rebase(written, self.mc.scans_written)
            self._base += written

    def _batch(self, upto: int, last: bool) -> None:
        """Samples to upto, and every frame, message and event stamped before the next sample."""
        self.mc.samples(self.rec, upto)
        t_end = self.rec.t[upto - 1 - self._base]
        limit = float("inf") if last else t_end + self.dt / 2
        for rid in self.ids:
            bus = self.buses[rid]
            take, bus.pending = _split(bus.pending, limit)
            for t, arb_id, data in take:
                dec, message = self.decoder.record(arb_id, data)
                self.mc.can(rid, t, message)
                if dec["service"] in ("EMCY", "heartbeat"):
                    self._can_event(rid, t, dec)
        for rid in self.ids:
            tl = self.tlogs[rid]
            for t, m in tl.take(limit):
                self.mc.mavlink(rid, t, "out" if m.get_srcSystem() == tl.sysid else "in", mavlink_fields(m))
                self._mavlink_event(rid, t, m, tl.sysid)
        self.mc.planned_events(t_end)
        self.mc.end_batch(t_end)

    def _can_event(self, rid: int, t: float, dec: dict[str, Any]) -> None:
        if dec["service"] == "EMCY" and "error_code" in dec and dec["error_code"] != "0x0000":
            self.mc.event(t, f"robot {rid}: drive node {dec['node']} EMCY {dec['error_code']}", f"robot{rid}", "error")
        elif dec["service"] == "heartbeat" and "nmt_state" in dec:
            key = (rid, dec["node"])
            if self._nmt.get(key) != dec["nmt_state"]:
                self._nmt[key] = dec["nmt_state"]
                self.mc.event(t, f"robot {rid}: drive node {dec['node']} {dec['nmt_state']}", f"robot{rid}")

    def _mavlink_event(self, rid: int, t: float, m: Any, sysid: int) -> None:
        kind = m.get_type()
        if kind == "HEARTBEAT" and m.get_srcSystem() == sysid:
            if self._mode.get(rid) != m.custom_mode:
                if rid in self._mode:
                    self.mc.event(t, f"robot {rid}: mode {MODES.get(m.custom_mode, m.custom_mode)}", f"robot{rid}")
                self._mode[rid] = m.custom_mode
        elif kind == "MISSION_ACK" and m.get_srcSystem() == sysid:
            self.mc.event(t, f"robot {rid}: mission {'accepted' if m.type == 0 else f'refused ({m.type})'}", f"robot{rid}")
        elif kind == "MISSION_ITEM_REACHED":
            self.mc.event(t, f"robot {rid}: waypoint {m.seq} reached", f"robot{rid}")
        elif kind == "STATUSTEXT" and m.get_srcSystem() == sysid:
            self.mc.event(t, f"robot {rid}: {m.text}", f"robot{rid}", "warning" if m.severity <= 4 else "info")
