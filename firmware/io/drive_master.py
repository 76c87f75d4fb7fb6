"""The firmware's side of a CiA 402 wheel drive: CANopen master for one node, on the canopen
library (SDO, NMT, PDO maps from the drive's EDS, heartbeat consumer, EMCY consumer).

Start-up: SDO configuration (profile velocity mode, acceleration, deceleration, heartbeat), NMT
start, then the 402 state machine to *operation enabled* over SDO (controlword 0x06 -> 0x07 ->
0x0F, statusword checked after each step). In the loop only PDOs and SYNC travel.

Who reads the bus: during start-up canopen's own Network (python-can's Notifier thread: an SDO
transfer waits for its answer on another thread). For the loop, ``BusPump.take_over`` stops that
thread and the loop reads the bus itself, in its own thread, once a tick: the frames a tick
needs arrive while the loop waits for them anyway, and a reading thread cost a wake-up and an
interpreter-lock hand-over for every frame, twice per frame counting the loop's own wake-up
(docs/architecture.md §8). Each frame still goes through canopen's ``MessageListener`` to
``Network.notify``, the library's entry point for an application that reads its bus itself.
"""

from __future__ import annotations

import struct
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import can
import canopen
from canopen.profiles.p402 import State402
from canopen.sdo.exceptions import SdoError

from firmware.io.can_guard import bus_down

MODE_PROFILE_VELOCITY = 3
CW_ENABLE_OPERATION = State402.CW_OPERATION_ENABLED
CW_DISABLE = State402.CW_DISABLE_VOLTAGE
CW_FAULT_RESET = 0x80
STATE_TIMEOUT_S = 10.0
SDO_TIMEOUT_S = 10.0  # each 402 step must be reflected in the statusword within this
# Bounds on what a flooded bus can make the master hold: canopen keeps every SDO response in an
# unbounded queue and every EMCY in two unbounded lists, for as long as the process runs.
SDO_QUEUE_MAX = 16  # an SDO transfer waits for one response at a time
EMCY_KEPT = 32  # the newest EMCYs are what a fault report needs

HEARTBEAT_SEEN_AGE_MAX_S = 0.1  # a heartbeat is seen within a tick of its arrival, a stall aside


class DriveError(RuntimeError):
    pass


_STRUCT = {  # CiA 301 data types of the objects a PDO maps, as struct codes
    canopen.objectdictionary.INTEGER8: "b", canopen.objectdictionary.UNSIGNED8: "B",
    canopen.objectdictionary.INTEGER16: "h", canopen.objectdictionary.UNSIGNED16: "H",
    canopen.objectdictionary.INTEGER32: "i", canopen.objectdictionary.UNSIGNED32: "I",
}  # fmt: skip


def _layout(m: canopen.pdo.PdoMap) -> tuple[struct.Struct, list[int]]:
    """A PDO map's frame layout (little-endian, in map order) and the objects' indices, from the
    map as canopen read it from the EDS."""
    codes = []
    for v in m:
        if v.od.data_type not in _STRUCT:
            raise DriveError(f"PDO 0x{m.cob_id:03X} maps 0x{v.od.index:04X} of data type {v.od.data_type}: not an integer")
        codes.append(_STRUCT[v.od.data_type])
    return struct.Struct("<" + "".join(codes)), [v.od.index for v in m]


PUMP_MAX = 256  # frames handed to canopen per read at most: a flooded bus must not hold the tick


class BusPump:
    """The loop's own reader of a canopen Network's bus (module doc): every queued frame goes to
    the network's listeners (canopen's MessageListener), in the calling thread."""

    def __init__(self, network: canopen.Network) -> None:
        assert network.bus is not None
        self.bus: can.BusABC = network.bus
        self.listeners = list(network.listeners)
        self.subscribers = network.subscribers  # COB-ID -> callbacks: what this master listens to
        self.frames = 0
        self.foreign = 0  # frames of a COB-ID nobody here listens to: counted, handed to no one

    @classmethod
    def take_over(cls, network: canopen.Network) -> BusPump | None:
        """Stop the network's notifier thread and read its bus from here on; None for a network
        that has no bus of its own (a test's fake)."""
        if getattr(network, "bus", None) is None:
            return None
        notifier = getattr(network, "notifier", None)
        if notifier is not None:
            notifier.stop()
            network.notifier = None  # disconnect() must not stop it again
        return cls(network)

    def _hand(self, msg: can.Message) -> None:
        self.frames += 1
        if msg.arbitration_id not in self.subscribers:
            self.foreign += 1
            return
        for listener in self.listeners:
            listener.on_message_received(msg)  # canopen's own policy inside: a bad frame is logged

    def _recv(self, timeout_s: float) -> can.Message | None:
        """The next frame; BusDown (firmware.io.can_guard) if the bus went away under us."""
        try:
            return self.bus.recv(timeout_s)
        except can.CanOperationError as e:
            down = bus_down(e, getattr(self.bus, "channel", "?"))
            if down is not None:
                raise down from e
            raise

    def drain(self) -> int:
        """Every frame queued now (up to PUMP_MAX); never waits."""
        n = 0
        while n < PUMP_MAX and (msg := self._recv(0.0)) is not None:
            self._hand(msg)
            n += 1
        return n

    def until(self, done: Callable[[], bool], timeout_s: float) -> bool:
        """Read frames as they come until ``done()`` or ``timeout_s`` has passed."""
        deadline = time.monotonic() + timeout_s
        while not done():
            left = deadline - time.monotonic()
            if left <= 0:
                return False
            msg = self._recv(left)
            if msg is None:
                return done()
            self._hand(msg)
            self.drain()  # the rest of what came with it: one wake-up for a burst
        return True


def state_of(statusword: int) -> str:
    """CiA 402 state name from a statusword (canopen's mask table)."""
    for name, (mask, value) in State402.SW_MASK.items():
        if statusword & mask == value:
            return name
    return "UNKNOWN"


@dataclass
class Feedback:
    statusword: int = 0
    position_counts: int = 0
    velocity_counts_per_s: int = 0
    stamp_s: float = 0.0  # monotonic time of the last TPDO1
    tpdo_count: int = 0  # cyclic TPDOs received: one answers each SYNC
    syncs: int = 0  # SYNCs sent whose answer is expected (expect_feedback)
    malformed: int = 0  # TPDOs too short for their map: counted, and nothing of them taken

    def answers_lost(self, settled: bool) -> int:
        """SYNCs whose answer never came. ``settled``: the latest SYNC's answer had its time to come
        (the bus read after the loop's end), and the count is exact; otherwise that answer may
        still be on its way and is not counted. An answer that missed its tick and came later
        (robot_sim answering late) is never counted here, only in the loop's ``tpdo_timeouts``."""
        return max(0, self.syncs - (0 if settled else 1) - self.tpdo_count)


class DriveMaster:
    def __init__(self, network: canopen.Network, node_id: int, eds: Path) -> None:
        self.node = canopen.RemoteNode(node_id, str(eds))
        # A real drive answers an SDO in a millisecond; the emulated one may share two slow cores
        # with the whole bench (or run 17x slower in the CI's VM). Waiting longer costs nothing
        # when the answer comes.
        self.node.sdo.RESPONSE_TIMEOUT = SDO_TIMEOUT_S
        network.add_node(self.node)
        sdo = self.node.sdo
        network.unsubscribe(sdo.tx_cobid, sdo.on_response)
        network.subscribe(sdo.tx_cobid, self._on_sdo_response)
        self.node_id = node_id
        self.feedback = Feedback()
        self.emcy_codes: deque[int] = deque(maxlen=EMCY_KEPT)
        self.node.emcy.add_callback(self._on_emcy)  # from the first frame on: an EMCY at start-up counts too
        self._fresh = threading.Event()  # the cyclic TPDO arrived since the last SYNC
        self._cyclic: canopen.pdo.PdoMap | None = None
        self._rpdo_layout: tuple[int, struct.Struct, list[int]] | None = None
        self._tpdo_layouts: dict[int, tuple[struct.Struct, list[int]]] = {}  # id(PdoMap) -> its layout
        self._heartbeat_seen: float | None = None  # lockstep: the last heartbeat's receive stamp
        self._heartbeat_t = float("-inf")  # and the control time of the tick that saw it
        self._heartbeat_mono = float("-inf")  # realtime: the latest heartbeat's arrival, monotonic clock
        self._blind_mark: tuple[float | None, float] = (None, 0.0)  # (heartbeat stamp, loop's own stall total then)
        self.network = network
        self.pump: BusPump | None = None  # set once the loop reads the bus itself

    # -- start-up -------------------------------------------------------------------------
    def configure(self, accel_counts_s2: int, decel_counts_s2: int, heartbeat_ms: int) -> None:
        sdo = self.node.sdo
        self.node.nmt.state = "PRE-OPERATIONAL"
        sdo[0x6060].raw = MODE_PROFILE_VELOCITY
        sdo[0x6083].raw = accel_counts_s2
        sdo[0x6084].raw = decel_counts_s2
        sdo[0x1017].raw = heartbeat_ms
        if sdo[0x6061].raw != MODE_PROFILE_VELOCITY:
            raise DriveError(f"node {self.node_id}: drive did not accept profile velocity mode")
        # PDO maps as the EDS declares them; the drive holds the same defaults.
        self.node.tpdo.read(from_od=True)
        self.node.rpdo.read(from_od=True)
        # The TPDO sent on every SYNC (transmission type 1) marks a tick's feedback as complete.
        tpdos = self.node.tpdo.map
        assert tpdos is not None  # canopen's TPDO always has its maps (the base class allows none)
        self._cyclic = next(m for m in tpdos.values() if m.enabled and m.trans_type == 1)
        for m in tpdos.values():
            if m.enabled:
                self._tpdo_layouts[id(m)] = _layout(m)
                m.add_callback(self._on_tpdo)

    # -- what a flood must not grow (the notifier's thread) --------------------------------
    def _on_sdo_response(self, _can_id: int, data: bytearray, _timestamp: float) -> None:
        """canopen's SdoClient.on_response with a bound: a response nobody asked for beyond
        SDO_QUEUE_MAX is dropped (canopen replaces the queue when it finds strays, so the
        bound is checked on whichever queue is current)."""
        q = self.node.sdo.responses
        if q.qsize() < SDO_QUEUE_MAX:
            q.put(bytes(data))

    def _on_emcy(self, err: canopen.emcy.EmcyError) -> None:
        self.emcy_codes.append(err.code)
        emcy = self.node.emcy
        del emcy.log[:-EMCY_KEPT]
        del emcy.active[:-EMCY_KEPT]

    def bring_up(self, name: str, accel_counts_s2: int, decel_counts_s2: int, heartbeat_ms: int) -> None:
        """configure, then start. canopen's SDO errors are not DriveErrors (nor RuntimeErrors): one
        from a drive that does not answer becomes a DriveError naming the drive (which wheel, which
        node) and what canopen said, the start-up error the firmware exits with."""
        try:
            self.configure(accel_counts_s2, decel_counts_s2, heartbeat_ms)
            self.start()
        except SdoError as e:
            raise DriveError(f"{name} drive (node {self.node_id}) over SDO: {e}") from e

    def start(self) -> None:
        """NMT start and the 402 state machine to operation enabled (transitions 2, 3, 4)."""
        self.node.nmt.state = "OPERATIONAL"
        sw = self.node.sdo[0x6041].raw
        if state_of(sw) == "FAULT":
            self._step(CW_FAULT_RESET, "SWITCH ON DISABLED")
        for cw, want in (
            (State402.CW_SHUTDOWN, "READY TO SWITCH ON"),
            (State402.CW_SWITCH_ON, "SWITCHED ON"),
            (CW_ENABLE_OPERATION, "OPERATION ENABLED"),
        ):
            self._step(cw, want)

    def _step(self, cw: int, want: str) -> None:
        self.node.sdo[0x6040].raw = cw
        deadline = time.monotonic() + STATE_TIMEOUT_S
        while True:
            got = state_of(self.node.sdo[0x6041].raw)
            if got == want:
                return
            if time.monotonic() > deadline:
                raise DriveError(f"node {self.node_id}: controlword 0x{cw:02X} left the drive in {got}, wanted {want}")
            time.sleep(0.005)

    # -- loop -----------------------------------------------------------------------------
    def _on_tpdo(self, m: canopen.pdo.PdoMap) -> None:
        """Any TPDO: take the mapped objects it carries, whichever the EDS put where. Unpacked
        here by the map's layout (read once from the map: _layout) rather than through each
        variable's ``raw``: this runs twice a tick, and canopen's per-variable decoding cost
        more than the rest of the frame's handling."""
        fb = self.feedback
        layout, order = self._tpdo_layouts[id(m)]
        if len(m.data) < layout.size:
            self.feedback.malformed += 1
            return  # a short frame carries none of the map (the fuzz tests' rule: change nothing)
        for idx, value in zip(order, layout.unpack_from(bytes(m.data))):
            if idx == 0x6041:
                fb.statusword = value
            elif idx == 0x606C:
                fb.velocity_counts_per_s = value
            elif idx == 0x6064:
                fb.position_counts = value
        if m is self._cyclic:
            fb.stamp_s = time.monotonic()
            fb.tpdo_count += 1
            self._fresh.set()

    def expect_feedback(self) -> None:
        """Call right before SYNC: ``wait_feedback`` then waits for this SYNC's answer."""
        self.feedback.syncs += 1
        self._fresh.clear()

    def wait_feedback(self, timeout_s: float) -> bool:
        if self.pump is not None:
            return self.pump.until(self._fresh.is_set, timeout_s)
        return self._fresh.wait(timeout_s)

    def command(self, target_counts_per_s: int, enabled: bool = True) -> None:
        """RPDO1 with controlword and target velocity, laid out as its map (from the EDS) says.
        Packed here rather than through PdoMap.transmit: this runs every tick, and the map's
        generic encoding costs more than the rest of the send."""
        if self._rpdo_layout is None:
            rpdo = self.node.rpdo[1]
            layout, order = _layout(rpdo)
            self._rpdo_layout = (rpdo.cob_id, layout, order)
        cob, layout, order = self._rpdo_layout
        values = {0x6040: CW_ENABLE_OPERATION if enabled else CW_DISABLE, 0x60FF: target_counts_per_s if enabled else 0}
        self.network.send_message(cob, layout.pack(*(values[i] for i in order)))

    def heartbeat_age_at(self, t: float) -> float:
        """Lockstep: control time since the tick that first saw the drive's latest heartbeat
        (inf before the first). Called once a tick with that tick's time: the simulator sends
        heartbeats on its own clock, before the TPDOs of their tick, so this is exact."""
        ts = self.node.nmt.timestamp
        if ts is not None and ts != self._heartbeat_seen:
            self._heartbeat_seen, self._heartbeat_t = ts, t
        return t - self._heartbeat_t

    @property
    def heartbeat_age_s(self) -> float:
        """Seconds since the drive's last heartbeat (inf before the first), on the monotonic clock.

        A frame's stamp is wall-clock time (SocketCAN's, canopen's), and the wall clock steps (NTP;
        a VM restored from a snapshot stepped it 7 s here once, and every drive of the fleet
        looked silent). So a new heartbeat's age is read off its stamp once, when the loop first
        sees it (at most HEARTBEAT_SEEN_AGE_MAX_S: the loop reads its bus every tick), and from
        then on the monotonic clock counts."""
        ts = self.node.nmt.timestamp
        if ts is None:
            return float("inf")
        now = time.monotonic()
        if ts != self._heartbeat_seen:
            self._heartbeat_seen = ts
            self._heartbeat_mono = now - min(max(time.time() - ts, 0.0), HEARTBEAT_SEEN_AGE_MAX_S)
        return now - self._heartbeat_mono

    def silence_s(self, own_stall_s: float) -> float:
        """Realtime: the part of the drive's silence (heartbeat_age_s) this loop was running to
        see. ``own_stall_s`` is the loop's own stall total (LoopStats.own_stall_s); what it grew
        by since the latest heartbeat was seen is taken off. A loop that did not run cannot tell
        a drive that stopped beating from a machine that stopped both of them (a VM whose vCPUs
        the host took: the drives' emulator resumes after us, below our priority). Frames the
        drive sent meanwhile are still queued and are read first (Firmware._can_backlog); a drive
        that died is judged on the time since we resumed, and its own RPDO watchdog has already
        stopped its wheel."""
        age = self.heartbeat_age_s
        if self._blind_mark[0] != self._heartbeat_seen:
            self._blind_mark = (self._heartbeat_seen, own_stall_s)
        return age - (own_stall_s - self._blind_mark[1])

    @property
    def nmt_state(self) -> str:
        """The drive's NMT state as its latest heartbeat gave it (canopen's NmtMaster)."""
        return self.node.nmt.state

    @property
    def nmt_operational(self) -> bool:
        return self.node.nmt.state == "OPERATIONAL"

    @property
    def operation_enabled(self) -> bool:
        return state_of(self.feedback.statusword) == "OPERATION ENABLED"

    def stop(self) -> None:
        try:
            self.command(0, enabled=False)
            self.node.nmt.state = "PRE-OPERATIONAL"
        except Exception:  # the bus may already be gone at shutdown; nothing left to protect
            pass
