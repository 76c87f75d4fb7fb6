"""The VM runner's own failures, without booting a VM: paths the guest kernel's command line
cannot carry are refused up front, and a guest kernel that panics ends the run at once with its
console instead of hanging until the timeout (the VM does not exit on an early panic)."""

import subprocess
import time
from pathlib import Path

import pytest
from fleet_cli import FleetRun

from hil.vm import qemu

REPO = Path(__file__).resolve().parents[2]


def test_paths_too_long_for_the_kernel_command_line_are_refused_before_booting(tmp_path: Path) -> None:
    deep = tmp_path.joinpath(*["d" * 200] * 5)
    with pytest.raises(qemu.VmError, match="shorter --out"):
        qemu.run(["true"], cwd=tmp_path, rw_dirs=(deep,))


def test_fleet_run_vm_with_an_out_path_the_guest_cannot_take_exits_2_and_says_so(fleet: FleetRun, tmp_path: Path) -> None:
    deep = tmp_path.joinpath(*["d" * 200] * 5)
    r = fleet("run", "exp3-enhanced", "--vm", "--duration", "1", "--out", deep, timeout=120)
    assert r.returncode == 2, r.stderr
    assert "shorter --out" in " ".join(r.stderr.split()) and "Traceback" not in r.stderr


def test_a_guest_kernel_panic_ends_the_vm_at_once_with_its_console(tmp_path: Path) -> None:
    console = tmp_path / "console.log"
    console.write_text("[    0.10] RIP: 0010:fortify_panic+0xf/0x11\nPANIC: early exception 0x06 IP 10:ffffffffba024489\n")
    stand_in = subprocess.Popen(["sleep", "600"])  # a VM that would never end by itself
    t0 = time.monotonic()
    try:
        with pytest.raises(qemu.VmError, match="kernel panicked") as e:
            qemu._follow(stand_in, tmp_path / "out", console, timeout_s=600, on_line=None)
    finally:
        if stand_in.poll() is None:
            stand_in.kill()
            stand_in.wait()
    assert "fortify_panic" in str(e.value)  # the console's end, for whoever reads the error
    assert stand_in.returncode is not None and time.monotonic() - t0 < 60


def test_the_guests_command_is_built_from_the_parsed_arguments() -> None:
    """`fleet run --vm` passes on every option the user gave, in its long form, whatever way it was
    written; it drops what the VM run sets itself (--vm, --out, --clock, --transport, --live...)."""
    from hil.cli.cmd_run import guest_argv
    from hil.cli.main import parser

    for argv in (
        ["run", "square", "--vm", "--duration", "5", "--loss=0.1", "--live", "9000", "--insecure", "--gcs", "none",
         "--out", "x", "--clock", "lockstep", "--transport", "socketcan", "--on-robot-failure", "stop"],
        ["run", "--insecure", "--gcs=none", "square", "--loss", "0.1", "--live", "--vm", "--duration=5.0",
         "--on-robot-failure=stop", "--live-host", "127.0.0.1"],
    ):  # fmt: skip
        a = parser().parse_args(argv)
        assert guest_argv(a, a.run_parser) == [
            "square", "--gcs", "none", "--on-robot-failure", "stop", "--insecure", "--duration", "5.0", "--loss", "0.1",
        ]  # fmt: skip
    a = parser().parse_args(["run", "scale", "--robots", "8", "--vm", "--no-safety", "--seed", "3"])
    assert guest_argv(a, a.run_parser) == ["scale", "--robots", "8", "--seed", "3", "--no-safety"]
