"""One lockstep fleet on vcan with every protection on, and what the bus saw, three ways:

- the full stack: zenoh with mutual TLS and access control, MAVLink signed with a key per robot,
  the drives on SocketCAN, the reference engine beside it (`--compare`), the scenario's checks;
- the real tool, the same log: can-utils' `candump -L` recording both buses beside the bench's
  own listener, frame for frame the same;
- foreign frames: `cansend` of frames nobody uses and of PDOs too short for their map onto a
  robot's bus mid-run changes nothing (the run still matches the reference engine) and is
  counted (by the firmware and by the bench's listener).

The run is shared by the three (module scope): it is the VM's slowest part."""

from __future__ import annotations

import signal
import socket
import subprocess
import threading
from dataclasses import dataclass
from pathlib import Path

import can
import pytest
from vcan_runs import Acted, GcsOptions, exp3_file, quiet, run_with, sh

from hil.net.ports import free_ports
from hil.run.options import RunResult

pytestmark = pytest.mark.vcan

CHECKS = """
[checks]
fidelity_difference_max_m = { max = 1e-3 }
unplanned_faults = { max = 0 }
can_errors = { max = 0 }
collisions = { max = 0 }
"""
DURATION_S = 4.0  # lockstep ticks fast even in the VM: long enough that the frames land mid-run
# Injected on robot 1's bus (vcan1; its drives are nodes 1 and 2) once the world is at 0.5 s.
FOREIGN = ["7FF#DEADBEEF", "123#R", "6A5#0102"]  # COB-IDs nobody on this bus uses (a remote frame among them)
MALFORMED = ["181#37", "201#0F"]  # TPDO1 of node 1 and RPDO1 of node 1, each too short for its map


@dataclass
class StackRun:
    res: RunResult
    injected: Acted | None
    candump: Path
    mavlink_frames: int
    mavlink_unsigned: int


class _GroundStation:
    """A UDP socket where the robots' MAVLink goes, counting the MAVLink 2 frames and the signed ones."""

    def __init__(self) -> None:
        self.port = free_ports(1)[0]
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", self.port))
        self.sock.settimeout(0.2)
        self.frames = self.unsigned = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                data = self.sock.recv(4096)
            except TimeoutError:
                continue
            if data[:1] == b"\xfd":  # MAVLink 2; incompat_flags bit 0: signed
                self.frames += 1
                self.unsigned += not data[2] & 0x01

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2)
        self.sock.close()


@pytest.fixture(scope="module")
def stack(tmp_path_factory: pytest.TempPathFactory) -> StackRun:
    tmp = tmp_path_factory.mktemp("stack")
    path = exp3_file(tmp, DURATION_S, CHECKS)
    secret = tmp / "fleet.secret"
    secret.write_text("the vcan suite's fleet secret\n")
    gs = _GroundStation()
    dump = tmp / "candump.log"
    with dump.open("w") as f:
        # -r: a receive buffer of 16 MiB (root), as the bench's listener grows its own: in the slow VM,
        # candump behind a lockstep fleet by more than the default's few hundred frames drops them.
        candump = subprocess.Popen(["candump", "-L", "-r", str(16 << 20), "vcan0", "vcan1"], stdout=f, stderr=subprocess.PIPE,
                                   text=True)  # fmt: skip
    try:

        def inject() -> None:
            for frame in FOREIGN + MALFORMED:
                sh("cansend", "vcan1", frame)

        res, at = run_with(path, tmp / "run", 0.5, inject, compare=True,
                           gcs=GcsOptions(f"127.0.0.1:{gs.port}", signing_secret_file=str(secret)))  # fmt: skip
    finally:
        quiet(dump)  # candump, slow in the VM, has written all it read
        candump.send_signal(signal.SIGINT)
        candump.wait(timeout=10)
        gs.close()
    return StackRun(res, at, dump, gs.frames, gs.unsigned)


def test_the_full_stack_runs_on_vcan_with_tls_and_signed_mavlink(stack: StackRun) -> None:
    res, rep = stack.res, stack.res.report
    assert res.failure is None and res.exit_code == 0, res.failure
    assert rep["transport"] == "socketcan" and rep["clock"] == "lockstep" and rep["ticks"] == round(DURATION_S / 0.01)
    sec = rep["security"]
    assert sec["zenoh"].startswith("mutual TLS") and sec["mavlink"].startswith("signed"), sec
    assert stack.mavlink_frames > 0 and stack.mavlink_unsigned == 0  # every frame to the ground station signed
    assert rep["checks"]["passed"], rep["checks"]
    assert [c["bus"] for c in rep["can"].values()] == ["socketcan:vcan0", "socketcan:vcan1"]


def _frames(path: Path) -> dict[str, list[tuple[int, bytes, bool]]]:
    by: dict[str, list[tuple[int, bytes, bool]]] = {}
    for m in can.LogReader(str(path)):
        by.setdefault(str(m.channel), []).append((m.arbitration_id, bytes(m.data), m.is_remote_frame))
    return by


def _injected() -> set[tuple[int, bytes, bool]]:
    out = set()
    for frame in FOREIGN + MALFORMED:
        cob, _, data = frame.partition("#")
        out.add((int(cob, 16), b"" if data == "R" else bytes.fromhex(data), data == "R"))
    return out


def _by_cob(frames: list[tuple[int, bytes, bool]]) -> dict[int, list[tuple[int, bytes, bool]]]:
    out: dict[int, list[tuple[int, bytes, bool]]] = {}
    for f in frames:
        out.setdefault(f[0], []).append(f)
    return out


def test_the_benchs_candump_log_is_can_utils_candump_frame_for_frame(stack: StackRun) -> None:
    """The same frames on each bus, and each COB-ID's in the same order. Not one order across
    COB-IDs: vcan hands a frame to its readers from the sending CPU's queue, so on a machine of
    two CPUs two readers may see two frames sent close together (by two processes, or by one that
    moved between CPUs) in either order; a COB-ID's frames, one a tick, come one after the other."""
    theirs = _frames(stack.candump)
    ours = {ch: f for rid in ("0", "1") for ch, f in _frames(stack.res.out / "can" / f"robot{rid}.log").items()}
    assert set(ours) == set(theirs) == {"vcan0", "vcan1"}
    for ch in ours:
        assert len(ours[ch]) == len(theirs[ch]) > 0, ch
        assert sorted(ours[ch]) == sorted(theirs[ch]), ch  # the very same frames
        assert _by_cob(ours[ch]) == _by_cob(theirs[ch]), ch  # each COB-ID's in the same order
    injected = _injected()
    assert sum(f in injected for f in ours["vcan1"]) == len(injected)  # each injected frame, once, in both


def test_foreign_and_malformed_frames_change_nothing_and_are_counted(stack: StackRun) -> None:
    rep = stack.res.report
    assert stack.injected is not None and stack.injected.after_s is not None, "the run ended before the frames were sent"
    # changes nothing: the HIL run is still the reference engine's, to the same 1 mm
    assert all(r["difference_max_m"] < 1e-3 for r in rep["fidelity"]["robots"].values()), rep["fidelity"]
    assert rep["loop"]["1"]["fault"] is None and rep["loop"]["1"]["ticks"] == rep["ticks"]
    # counted by the firmware: the COB-IDs it does not listen to, the TPDO too short for its map
    assert rep["loop"]["1"]["can_rx_foreign"] == len(FOREIGN) and rep["loop"]["1"]["can_rx_malformed"] == 1
    assert rep["loop"]["0"]["can_rx_foreign"] == 0 and rep["loop"]["0"]["can_rx_malformed"] == 0  # robot 0's bus had none
    # and by the bench's listener, by service
    seen = rep["can"]["1"]["frames_by_service"]
    assert seen.get("0x7FF") == 1 and seen.get("0x123") == 1 and seen.get("0x6A5") == 1
