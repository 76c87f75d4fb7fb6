"""`fleet run --vm` as a user runs it where the host kernel has no SocketCAN: the fleet on vcan
inside a QEMU VM with Debian's kernel (`fleet vcan up 4` there, CiA 402 drives and masters on
vcan0/vcan1), its live view reached from this host, the run's candump logs, report and recording
back on the host. The vcan suite itself (tests/vcan) runs in the VM beside the rest of `make
test`. Under CI=true the VM run must happen: it fails, never skips, when the VM cannot be set up."""

import json
import os
import subprocess
import sys
from pathlib import Path
from typing import TYPE_CHECKING

import can
import pytest

from hil.canbus.buses import kernel_has_socketcan
from hil.vm import qemu

if TYPE_CHECKING:
    from hil import scenario

# The bench (fleet_run, the reference engine, the recording's reader) is imported in the test that
# uses it: the rest of this folder's tests need none of it.
REPO = Path(__file__).resolve().parents[2]


def _assert_follows_as_the_reference(sc: "scenario.Scenario", rep: dict) -> None:
    """The fleet's processes on SocketCAN follow as the reference engine does: the paper's E
    within 20 %."""
    from hil.engine import metrics, reference

    sim_e = metrics.compute(sc, reference.run(sc))["E_m"]
    assert abs(rep["metrics"]["E_m"] - sim_e) <= 0.2 * sim_e, (rep["metrics"]["E_m"], sim_e)


@pytest.mark.minutes
def test_fleet_run_vm_brings_the_run_back(tmp_path: Path) -> None:
    """`fleet run exp3-enhanced --vm --live PORT`: the fleet on vcan0/vcan1 in the VM (lockstep by
    default there), its live view reached on this host's loopback, and its report, candump logs and
    recording in the host's --out directory."""
    import live_client
    from fleet_cli import fleet_popen

    from hil import scenario
    from hil.net.ports import free_ports
    from hil.record import mcap_read

    if kernel_has_socketcan():
        pytest.skip("the host has SocketCAN: fleet run --transport socketcan runs here directly")
    try:
        qemu.setup(log=lambda m: print(f"[vm setup] {m}", file=sys.stderr))
    except qemu.VmError as e:
        if os.environ.get("CI") == "true":
            raise
        pytest.skip(f"no VM here ({e}); CI runs it")
    # A deep --out: its path goes onto the guest kernel's command line (2048 bytes), as the command
    # once did too, which panicked the guest at boot on CI's longer paths.
    out, port = tmp_path.joinpath("d" * 100, "d" * 100, "vm-run"), free_ports(1)[0]
    log = tmp_path / "stderr.log"
    with log.open("w") as err:
        proc = fleet_popen("run", "exp3-enhanced", "--vm", "--duration", "2", "--insecure", "--gcs", "none", "--live", port,
                           "--out", out, stdout=subprocess.DEVNULL, stderr=err)  # fmt: skip
        try:
            seen = live_client.watch(port, proc, ("/tf", "/robot1/can"), timeout_s=qemu.BOOT_TIMEOUT_S)
            print(f"live view, first of each kind (s after connecting): {seen.first}", file=sys.stderr)
        except AssertionError as e:
            proc.wait(timeout=qemu.BOOT_TIMEOUT_S)
            raise AssertionError(f"{e}\n--- its stderr:\n{log.read_text()[-3000:]}") from e
        finally:
            proc.wait(timeout=qemu.BOOT_TIMEOUT_S)
    stderr = log.read_text()
    assert proc.returncode == 0, stderr[-3000:]
    assert seen.channels["/robot1/can"]["schemaName"] == "consensus_fleet.CanFrame" and seen.data["/robot1/can"] > 0
    assert seen.times == sorted(seen.times) and seen.times[0] >= 1_767_225_600 * 10**9  # lockstep: the run epoch
    assert "lockstep, because" in stderr and "t = " in stderr  # why lockstep, and the guest's progress as it came
    assert "vcan0..vcan3 up (4 created)" in stderr  # `fleet vcan up 4`, run by the guest before the fleet
    assert f"ws://127.0.0.1:{port}" in stderr and qemu.GUEST_ADDR not in stderr  # the URL a viewer here uses, only
    rep = json.loads((out / "report.json").read_text())
    assert rep["failure"] is None and rep["clock"] == "lockstep" and rep["transport"] == "socketcan"
    assert [c["bus"] for c in rep["can"].values()] == ["socketcan:vcan0", "socketcan:vcan1"]
    assert all(c["errors"] == 0 for c in rep["can"].values())
    sc = scenario.with_duration(scenario.load("exp3-enhanced"), 2.0)
    _assert_follows_as_the_reference(sc, rep)
    ids = [str(r["id"]) for r in rep["robots"]]  # 0 (the leader) and 1
    counts: dict[str, int] = {}
    frames_in_tf: set[int] = set()
    for m in mcap_read.messages(out / "run.mcap"):
        counts[m.topic] = counts.get(m.topic, 0) + 1
        if m.topic == "/tf":
            frames_in_tf.add(len(m.value.transforms))
    assert counts["/tf"] == rep["ticks"] + 1 and frames_in_tf == {len(ids)}  # one FrameTransforms a sample, every robot
    for rid, ch in zip(ids, ("vcan0", "vcan1")):
        msgs = list(can.LogReader(str(out / "can" / f"robot{rid}.log")))
        assert len(msgs) == rep["can"][rid]["frames"] == counts[f"/robot{rid}/can"] > 0 and {m.channel for m in msgs} == {ch}
    assert "matplotlib" not in stderr.lower().replace("matplotlib is building the font cache", "")


@pytest.mark.vcan
def test_vcan_links_are_up() -> None:
    """`fleet vcan up 4` (run by the VM, or by the user on a host with vcan) made working links."""
    from hil.canbus.buses import link_exists

    assert all(link_exists(f"vcan{i}") for i in range(4))
