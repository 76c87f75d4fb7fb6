"""The vcan suite (this folder, every test marked ``vcan``) where SocketCAN is: on this host if
its kernel has it (as root: it makes links, takes one down, puts a qdisc on another), else in
the QEMU VM (hil/vm/qemu.py). ``make test`` starts it beside its first
part and waits for it before the realtime part:

    python tests/vcan/suite.py start DIR   # detached; its output to DIR/out.log, its exit code to DIR/rc
    python tests/vcan/suite.py wait DIR    # waits, prints that output (pytest -v: each test by name), exits with it
    python tests/vcan/suite.py run DIR     # the same in the foreground

Under CI=true a machine where it cannot run (no SocketCAN and no VM) fails it, never skips it."""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO))

from hil.canbus.buses import kernel_has_socketcan, vcan_up  # noqa: E402
from hil.cli.cmd_run import VM_READY_TIMEOUT_S  # noqa: E402
from hil.run.processes import READY_TIMEOUT_ENV  # noqa: E402
from hil.vm import qemu  # noqa: E402

WAIT_LIMIT_S = qemu.BOOT_TIMEOUT_S + 300  # the VM's own limit, and its shutdown


def pytest_argv(base: Path) -> list[str]:
    # -v: every test by name in the output; its own tmp under DIR, which the guest may write; the
    # start-up limit `fleet run --vm` gives its guest (CPUs emulated in software start slowly).
    # One CPU for the whole suite: vcan hands each frame to its readers from the sending CPU's
    # queue, so a sender that moves between CPUs can have two of its frames read in the other
    # order (a firmware's last RPDO and the disable after it, which then moved the world's last
    # step), where a real controller's frames never cross. On one CPU every frame keeps its order.
    return ["taskset", "-c", "0", "env", f"{READY_TIMEOUT_ENV}={VM_READY_TIMEOUT_S}", sys.executable, "-m", "pytest", "-v",
            "-p", "no:cacheprovider", "-p", "no:xdist", "-m", "vcan", "--basetemp", str(base / "tmp"),
            "-o", "addopts=-ra --strict-markers --durations=10", "tests/vcan"]  # fmt: skip


def run(base: Path) -> int:
    base.mkdir(parents=True, exist_ok=True)
    log = (base / "out.log").open("w")

    def say(line: str) -> None:
        log.write(line + "\n")
        log.flush()

    try:
        if kernel_has_socketcan():
            say("vcan suite: on this host (its kernel has SocketCAN)")
            vcan_up(4)
            rc = subprocess.run(pytest_argv(base), cwd=REPO, stdout=log, stderr=subprocess.STDOUT).returncode
        else:
            say("vcan suite: in the QEMU VM (this kernel has no SocketCAN)")
            rc, _ = qemu.run(pytest_argv(base), cwd=REPO, rw_dirs=(base,), on_line=say)
    except Exception as e:  # noqa: BLE001 - whatever stopped it is the suite's failure, said in its output
        say(f"vcan suite: could not run: {type(e).__name__}: {e}")
        rc = 1
    (base / "rc").write_text(f"{rc}\n")
    return rc


def start(base: Path) -> int:
    """In the VM, beside the rest; on a host with SocketCAN, nothing yet: the suite takes links
    down and throttles them, which the first part's fleets on vcan would meet, so ``wait`` runs
    it then, after them."""
    base.mkdir(parents=True, exist_ok=True)
    for stale in ("rc", "out.log"):
        (base / stale).unlink(missing_ok=True)
    if kernel_has_socketcan():
        print("vcan suite: on this host's SocketCAN, after the first part", flush=True)
        return 0
    subprocess.Popen([sys.executable, __file__, "run", str(base)], cwd=REPO, start_new_session=True,
                     stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=(base / "runner.log").open("w"))  # fmt: skip
    print(f"vcan suite started in the background: {base}/out.log", flush=True)
    return 0


def wait(base: Path) -> int:
    if kernel_has_socketcan() and not (base / "rc").exists():
        run(base)  # here, now (start left it for after the first part)
    deadline = time.monotonic() + WAIT_LIMIT_S
    while not (base / "rc").exists():
        if time.monotonic() > deadline:
            print(f"vcan suite: no result after {WAIT_LIMIT_S:.0f} s", flush=True)
            return 1
        time.sleep(1.0)
    sys.stdout.write((base / "out.log").read_text(errors="replace"))
    runner_err = (base / "runner.log").read_text() if (base / "runner.log").exists() else ""
    if runner_err.strip():
        sys.stdout.write(runner_err)
    rc = int((base / "rc").read_text().strip() or 1)
    print(f"vcan suite: exit {rc}", flush=True)
    return rc


if __name__ == "__main__":
    if len(sys.argv) != 3 or sys.argv[1] not in ("start", "wait", "run"):
        print(__doc__, file=sys.stderr)
        sys.exit(2)
    sys.exit({"start": start, "wait": wait, "run": run}[sys.argv[1]](Path(sys.argv[2]).resolve()))
