"""An emulated CiA 402 single-axis wheel drive on a CAN bus, in profile velocity mode.

Built on canopen's LocalNode for what it does fully (SDO server on the EDS's object dictionary,
NMT slave) and, on python-can frames, for what it does not: SYNC-triggered TPDOs, RPDO reception,
the 402 state machine, the RPDO watchdog and EMCY. The heartbeat (0x1017) is produced by
robot_sim's own loop, not by a timer thread per drive (canopen's producer): on the simulator's
clock in lockstep, on the wall clock in realtime.

The RPDO watchdog judges by when each RPDO *reached the bus socket* (the frame's kernel
timestamp), not when robot_sim got round to reading it: a gap robot_sim caused by not reading its
bus (a stall of its own) is not the master's silence, and faults nothing. It counts on the
monotonic clock, as a drive's own timer does: the stamps are wall-clock time, and the wall clock
steps (NTP; this project's VM, restored from a snapshot, stepped it 7 s and every drive faulted).
A frame's age when read is taken from its stamp, bounded by how long ago the bus was last read
(``read_clock``): it cannot have arrived before that read emptied the socket.
"""

from __future__ import annotations

import struct
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import canopen
from canopen.objectdictionary import ODVariable

from robot_sim import cia402
from robot_sim.motor import Motor

EDS_PATH = Path(str(resources.files("robot_sim").joinpath("eds/cf-wheel-drive.eds")))

MODE_PROFILE_VELOCITY = 3
EMCY_RPDO_TIMEOUT = 0x8250  # CiA 301: RPDO timeout
EMCY_HEARTBEAT = 0x8130  # CiA 301: life guard / heartbeat error
ERROR_REGISTER_COMMUNICATION = 0x10  # 0x1001 bit 4
NMT_OPERATIONAL = 0x05
SYNC_COB_ID = 0x080


_NMT_CODE = {name: code for code, name in canopen.nmt.NMT_STATES.items()}  # "OPERATIONAL" -> 5, as the heartbeat carries it


@dataclass(frozen=True)
class _Mapped:
    index: int
    subindex: int
    fmt: str  # struct format of the field


_FMT = {(True, 8): "b", (False, 8): "B", (True, 16): "h", (False, 16): "H", (True, 32): "i", (False, 32): "I"}


class EmulatedDrive:
    """One drive node. Thread-safe: CAN callbacks arrive on the CAN reading thread while the
    simulator reads the target and writes the feedback on its own."""

    def __init__(
        self, network: canopen.Network, node_id: int, motor: Motor, eds: Path = EDS_PATH, sim_clock: bool = False
    ) -> None:
        self.node_id = node_id
        self.motor = motor
        self.network = network
        self.local = canopen.LocalNode(node_id, str(eds))
        network.add_node(self.local)
        self.od = self.local.object_dictionary
        self._lock = threading.Lock()
        self.state = cia402.SWITCH_ON_DISABLED
        self.controlword = 0
        self.target_velocity = 0  # [counts/s] as commanded over the RPDO
        self.mode = 0
        self.error_code = 0
        self.last_rpdo_s = time.monotonic()  # arrival of the latest RPDO, monotonic clock (module doc)
        # (wall, monotonic, the longest a frame read now can have waited) of the read under way
        self.read_clock: tuple[float, float, float] | None = None
        self.rpdo_count = 0
        # The RPDO watchdog starts with the first RPDO in operation enabled (as drives do): the
        # master may enable the drive over SDO some time before its cyclic traffic begins.
        self._watchdog_armed = False
        # The wheel stopped while robot_sim.watchdog_judge waits to know whether an expiry was the
        # machine's (then it drives on) or the master's (then it faults).
        self.hold = False
        self._maps: dict[int, list[_Mapped]] = {}
        self._structs: dict[int, struct.Struct] = {}
        self._cobs: dict[int, tuple[int, int]] = {}
        self._sync_count = 0
        # (RPDO number, running, target) of the last few RPDOs: lockstep applies exactly the
        # k-th, even if a later one (the master's shutdown "disable") is already in.
        self._by_number: deque[tuple[int, bool, int]] = deque(maxlen=8)
        self.on_sync: Callable[[EmulatedDrive], None] | None = None  # None: answer SYNC at once
        self.lose: Callable[[], bool] | None = None  # a planned lossy bus: True drops this frame
        self._heartbeat_ms = 0
        self._next_heartbeat = 0.0
        self.heartbeats = 0
        # The heartbeat producer is robot_sim's loop (module doc): lockstep calls
        # send_heartbeat_if_due each tick (time there is the simulator's: a loaded machine that
        # stretches the wall clock must not look like a silent drive), realtime send_heartbeat_at.
        self.local.nmt.start_heartbeat = self._start_heartbeat  # type: ignore[method-assign]
        self.local.nmt.stop_heartbeat = lambda: self._start_heartbeat(0)  # type: ignore[method-assign]
        self._values = {
            0x6041: lambda: self.statusword,
            0x6040: lambda: self.controlword,
            0x6061: lambda: self.mode,
            0x6060: lambda: self.mode,
            0x6064: lambda: self.motor.position_counts,
            0x606C: lambda: self.motor.velocity_counts_per_s,
            0x60FF: lambda: self.target_velocity,
            0x603F: lambda: self.error_code,
            0x1001: lambda: ERROR_REGISTER_COMMUNICATION if self.error_code else 0,
        }
        # The watchdog time (0x2000, ms), asked every tick: kept here, and changed by an SDO write
        self._watchdog_ms = struct.unpack("<H", self.local.get_data(0x2000, 0))[0]
        self.local.add_read_callback(self._sdo_read)
        self.local.add_write_callback(self._sdo_write)
        network.subscribe(SYNC_COB_ID, self._sync)
        network.subscribe(0x200 + node_id, self._rpdo)
        # Power-on: boot-up message, then pre-operational (heartbeat per 0x1017 from here on).
        network.send_message(0x700 + node_id, b"\x00")
        self.local.nmt.state = "PRE-OPERATIONAL"

    def _start_heartbeat(self, heartbeat_time_ms: int) -> None:
        self._heartbeat_ms = heartbeat_time_ms
        self._next_heartbeat = 0.0  # the first one at once, as canopen's producer sends it

    def _beat(self) -> None:
        self.heartbeats += 1
        self.network.send_message(0x700 + self.node_id, bytes((_NMT_CODE[self.local.nmt.state],)))

    def send_heartbeat_if_due(self, tick: int, dt_s: float) -> None:
        """Lockstep: send the heartbeat (0x700 + node, NMT state) if tick k is on its period."""
        every = round(self._heartbeat_ms / (1000.0 * dt_s))
        if every > 0 and tick % every == 0:
            self._beat()

    def send_heartbeat_at(self, now_s: float) -> float:
        """Realtime: send the heartbeat if its period has come round by now_s (monotonic);
        returns when the next one is due (inf: none configured)."""
        if self._heartbeat_ms <= 0:
            return float("inf")
        period = self._heartbeat_ms / 1000.0
        if now_s >= self._next_heartbeat:
            self._beat()
            # on the period's grid; after a stall, from now (one beat, no burst of missed ones)
            nxt = self._next_heartbeat + period
            self._next_heartbeat = nxt if nxt > now_s else now_s + period
        return self._next_heartbeat

    # -- SDO ------------------------------------------------------------------------------
    def _sdo_read(self, index: int, subindex: int, od: ODVariable) -> int | None:
        get = self._values.get(index)
        if get is None:
            return None
        with self._lock:
            return get()

    def _sdo_write(self, index: int, subindex: int, od: ODVariable, data: bytes | bytearray) -> None:
        if 0x1400 <= index <= 0x1BFF:
            self._maps.clear()
            self._cobs.clear()
            self._structs.clear()
        value = od.decode_raw(bytes(data))  # canopen hands a bytearray (its stub says bytes)
        if index == 0x2000:
            self._watchdog_ms = int(value)
        with self._lock:
            if index == 0x6040:
                self._apply_controlword(int(value))
            elif index == 0x6060:
                self.mode = int(value)
            elif index == 0x60FF:
                self.target_velocity = int(value)

    # -- PDOs -----------------------------------------------------------------------------
    def _mapping(self, map_index: int) -> list[_Mapped]:
        """The PDO mapping as the object dictionary holds it now; cached until an SDO write
        touches a PDO object (a drive re-reads its maps on such writes, not on every SYNC)."""
        cached = self._maps.get(map_index)
        if cached is not None:
            return cached
        self._maps[map_index] = self._read_mapping(map_index)
        return self._maps[map_index]

    def _read_mapping(self, map_index: int) -> list[_Mapped]:
        count = struct.unpack("<B", self.local.get_data(map_index, 0))[0]
        out = []
        for k in range(1, count + 1):
            entry = struct.unpack("<I", self.local.get_data(map_index, k))[0]
            idx, sub, bits = entry >> 16, (entry >> 8) & 0xFF, entry & 0xFF
            entry_obj = self.od[idx]
            obj = entry_obj if isinstance(entry_obj, ODVariable) else entry_obj[sub]
            signed = obj.data_type in (
                canopen.objectdictionary.INTEGER8,
                canopen.objectdictionary.INTEGER16,
                canopen.objectdictionary.INTEGER32,
            )
            out.append(_Mapped(idx, sub, _FMT[(signed, bits)]))
        return out

    def _struct(self, map_index: int, fields: list[_Mapped]) -> struct.Struct:
        """The map's frame layout, compiled once per mapping (cleared with it)."""
        got = self._structs.get(map_index)
        if got is None:
            got = self._structs[map_index] = struct.Struct("<" + "".join(f.fmt for f in fields))
        return got

    def _pack(self, map_index: int) -> bytes:
        fields = self._mapping(map_index)
        with self._lock:
            values = [0 if (get := self._values.get(f.index)) is None else get() for f in fields]
        return self._struct(map_index, fields).pack(*values)

    def send_tpdos(self) -> None:
        """Send TPDO2 and TPDO1 with the current feedback (on SYNC, or when lockstep releases it).
        TPDO1 last: it is the one sent on every SYNC, which the master's tick waits for, so
        whatever else this SYNC brings is on the bus before the master answers. The other way
        round, a TPDO2 raced the master's RPDOs, and a lockstep run's CAN log (and run.mcap) was
        not the same twice on a busy machine."""
        if self.local.nmt.state != "OPERATIONAL":
            return
        self._sync_count += 1
        for comm, mapping in ((0x1801, 0x1A01), (0x1800, 0x1A00)):
            cob, every = self._comm(comm)
            # Transmission type 1..240: every n-th SYNC (CiA 301), counted from the first.
            if 1 <= every <= 240 and (self._sync_count - 1) % every == 0:
                if self.lose is not None and self.lose():
                    continue
                self.network.send_message(cob, self._pack(mapping))

    def _comm(self, comm: int) -> tuple[int, int]:
        """(COB-ID, transmission type) of a TPDO, cached like the maps."""
        got = self._cobs.get(comm)
        if got is None:
            cob = struct.unpack("<I", self.local.get_data(comm, 1))[0] & 0x7FF
            kind = struct.unpack("<B", self.local.get_data(comm, 2))[0]
            got = self._cobs[comm] = (cob, kind)
        return got

    def _sync(self, can_id: int, data: bytearray, timestamp: float) -> None:
        if self.on_sync is not None:
            self.on_sync(self)
        else:
            self.send_tpdos()

    def _rpdo(self, can_id: int, data: bytearray, timestamp: float) -> None:
        if self.local.nmt.state != "OPERATIONAL" or (self.lose is not None and self.lose()):
            return
        fields = self._mapping(0x1600)
        layout = self._struct(0x1600, fields)
        if len(data) < layout.size:
            return
        values = layout.unpack_from(bytes(data))
        with self._lock:
            for f, v in zip(fields, values):
                if f.index == 0x6040:
                    self._apply_controlword(v)
                elif f.index == 0x60FF:
                    self.target_velocity = v
            self.last_rpdo_s = self._arrival(timestamp)  # when it arrived (module doc), whenever it is read
            self.rpdo_count += 1
            self._by_number.append((self.rpdo_count, self._running(), self.target_velocity))
            self._watchdog_armed = self.state == cia402.OPERATION_ENABLED

    def _arrival(self, stamp_wall: float) -> float:
        """A frame's arrival on the monotonic clock, from its wall-clock stamp (module doc)."""
        if self.read_clock is None:  # the bus reader thread (start-up, the hold after the end)
            wall, mono, max_age = time.time(), time.monotonic(), 1.0
        else:
            wall, mono, max_age = self.read_clock
        return mono - min(max(wall - stamp_wall, 0.0), max_age)

    # -- 402 ------------------------------------------------------------------------------
    def _apply_controlword(self, cw: int) -> None:
        self.state, _ = cia402.next_state(self.state, cw, self.controlword)
        if self.state == cia402.SWITCH_ON_DISABLED and self.error_code:
            self.error_code = 0  # fault reset clears the error
        self.controlword = cw

    @property
    def statusword(self) -> int:
        return cia402.STATUSWORD[self.state] | cia402.SW_REMOTE

    def _running(self) -> bool:
        return self.state == cia402.OPERATION_ENABLED and self.mode == MODE_PROFILE_VELOCITY

    def apply_to_motor(self, rpdo_number: int | None = None) -> None:
        """Hand the commanded velocity to the motor: only in operation enabled and velocity mode;
        every other state brakes the wheel to zero. With ``rpdo_number``, the command as it stood
        after that RPDO (lockstep)."""
        with self._lock:
            running, target = self._running(), self.target_velocity
            if rpdo_number is not None and self.state != cia402.FAULT:
                for number, was_running, was_target in self._by_number:
                    if number == rpdo_number:
                        running, target = was_running, was_target
            self.motor.target_counts_per_s = target if running and not self.hold else 0

    def watchdog_gap(self, now_s: float | None = None) -> float | None:
        """The gap [s] since the last RPDO arrived, if it is past the watchdog time (0x2000, ms)
        and the watchdog is armed; else None. ``now_s`` is monotonic time; the caller has read
        the bus first, so every RPDO that came is counted."""
        now = time.monotonic() if now_s is None else now_s
        limit_ms = self._watchdog_ms
        with self._lock:
            if self.state != cia402.OPERATION_ENABLED or limit_ms == 0 or not self._watchdog_armed:
                return None
            gap = now - self.last_rpdo_s
            return gap if gap > limit_ms / 1000.0 else None

    @property
    def watchdog_s(self) -> float:
        return self._watchdog_ms / 1000.0

    def check_watchdog(self, now_s: float | None = None) -> float | None:
        """Fault the drive (EMCY 0x8250) when the watchdog has expired: the gap, else None."""
        gap = self.watchdog_gap(now_s)
        if gap is not None:
            self.fault(EMCY_RPDO_TIMEOUT)
        return gap

    def fault(self, code: int) -> None:
        with self._lock:
            self.state = cia402.FAULT
            self._watchdog_armed = False
            self.error_code = code
            self.target_velocity = 0
        self.network.send_message(0x80 + self.node_id, struct.pack("<HB5x", code, ERROR_REGISTER_COMMUNICATION))

    def close(self) -> None:
        self._start_heartbeat(0)
