"""The firmware's side of a CiA 402 wheel drive: CANopen master for one node, on the canopen
library (SDO, NMT, PDO maps from the drive's EDS, heartbeat consumer, EMCY consumer).

Start-up: SDO configuration (profile velocity mode, acceleration, deceleration, heartbeat), NMT
start, then the 402 state machine to *operation enabled* over SDO (controlword 0x06 -> 0x07 ->
0x0F, statusword checked after each step). In the loop only PDOs and SYNC travel.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass
from pathlib import Path

import canopen
from canopen.profiles.p402 import State402

MODE_PROFILE_VELOCITY = 3
CW_ENABLE_OPERATION = State402.CW_OPERATION_ENABLED
CW_DISABLE = State402.CW_DISABLE_VOLTAGE
CW_FAULT_RESET = 0x80
STATE_TIMEOUT_S = 1.0  # each 402 step must be reflected in the statusword within this


class DriveError(RuntimeError):
    pass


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
    tpdo_count: int = 0


class DriveMaster:
    def __init__(self, network: canopen.Network, node_id: int, eds: Path) -> None:
        self.node = canopen.RemoteNode(node_id, str(eds))
        network.add_node(self.node)
        self.node_id = node_id
        self.feedback = Feedback()
        self.emcy_codes: list[int] = []
        self._fresh = threading.Event()  # a TPDO pair arrived since the last SYNC
        self._tpdo2_seen = False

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
        self.node.tpdo[1].add_callback(self._on_tpdo1)
        self.node.tpdo[2].add_callback(self._on_tpdo2)
        self.node.emcy.add_callback(lambda err: self.emcy_codes.append(err.code))

    def start(self) -> None:
        """NMT start and the 402 state machine to operation enabled (transitions 2, 3, 4)."""
        self.node.nmt.state = "OPERATIONAL"
        sw = self.node.sdo[0x6041].raw
        if state_of(sw) == "FAULT":
            self._step(CW_FAULT_RESET, "SWITCH ON DISABLED")
        for cw, want in ((State402.CW_SHUTDOWN, "READY TO SWITCH ON"), (State402.CW_SWITCH_ON, "SWITCHED ON"), (CW_ENABLE_OPERATION, "OPERATION ENABLED")):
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
    def _on_tpdo1(self, m: canopen.pdo.PdoMap) -> None:
        self.feedback.statusword = m["Statusword"].raw
        self.feedback.position_counts = m["Position actual value"].raw
        self.feedback.stamp_s = time.monotonic()
        self.feedback.tpdo_count += 1
        if self._tpdo2_seen:
            self._fresh.set()

    def _on_tpdo2(self, m: canopen.pdo.PdoMap) -> None:
        self.feedback.velocity_counts_per_s = m["Velocity actual value"].raw
        self._tpdo2_seen = True
        self._fresh.set()

    def expect_feedback(self) -> None:
        """Call right before SYNC: ``wait_feedback`` then waits for this SYNC's answer."""
        self._fresh.clear()
        self._tpdo2_seen = False

    def wait_feedback(self, timeout_s: float) -> bool:
        return self._fresh.wait(timeout_s)

    def command(self, target_counts_per_s: int, enabled: bool = True) -> None:
        rpdo = self.node.rpdo[1]
        rpdo["Controlword"].raw = CW_ENABLE_OPERATION if enabled else CW_DISABLE
        rpdo["Target velocity"].raw = target_counts_per_s if enabled else 0
        rpdo.transmit()

    @property
    def heartbeat_age_s(self) -> float:
        """Seconds since the drive's last heartbeat (inf before the first)."""
        ts = self.node.nmt.timestamp
        return float("inf") if ts is None else time.time() - ts

    @property
    def operation_enabled(self) -> bool:
        return state_of(self.feedback.statusword) == "OPERATION ENABLED"

    def stop(self) -> None:
        try:
            self.command(0, enabled=False)
            self.node.nmt.state = "PRE-OPERATIONAL"
        except Exception:  # the bus may already be gone at shutdown; nothing left to protect
            pass
