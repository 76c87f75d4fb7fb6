"""SocketCAN where the kernel has none: a QEMU VM (software emulation) booting Debian's kernel
with the host's own file system as its root, through virtme-ng (docs/architecture.md, "The machines").

``fleet vm setup`` installs what it needs (Debian packages as root, the kernel package unpacked
into a cache folder); ``fleet vm run -- CMD...`` runs a command in the VM with vcan0..vcan3 up and
returns its exit code. The tests use it to run the ``vcan`` tests when the host has no vcan.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

CACHE = Path(os.environ.get("CF_VM_CACHE", Path.home() / ".cache" / "consensus-fleet" / "vm"))
# The guest runs the host's own programs (its root is this file system): can-utils for the vcan
# suite's candump and cansend, tc (iproute2) for its qdiscs.
DEBIAN_PACKAGES = {"qemu-system-x86_64": "qemu-system-x86", "busybox": "busybox-static", "depmod": "kmod", "ip": "iproute2",
                   "tc": "iproute2", "candump": "can-utils"}  # fmt: skip
VCAN_LINKS = 4
# A TCP port forwarded into the guest (fleet run --vm --live): QEMU's user-mode network, restricted
# (the guest reaches nothing, not the host, not the outside; only the forward comes in), on a NIC
# of its own with the slirp network's usual guest address.
GUEST_ADDR = "10.0.2.15"
_GUEST_MAC = "52:54:00:cf:00:01"
BOOT_TIMEOUT_S = 1800  # software emulation is slow; the caller's own test bounds apply inside
# Linux's x86 COMMAND_LINE_SIZE is 2048 bytes, and virtme-ng puts every shared folder's path on it
# (about 80 bytes and the path each, on top of ~650 of its own). Past the limit the guest kernel
# panics before its console is up and the VM hangs: refuse long paths up front instead.
PATHS_LIMIT = 1000
# What the guest kernel prints when it dies (on its console, which run() keeps): no point waiting.
_PANICS = ("Kernel panic - not syncing", "PANIC: early exception")


class VmError(RuntimeError):
    pass


def _vng() -> str | None:
    here = Path(sys.executable).parent / "vng"
    return str(here) if here.exists() else shutil.which("vng")


def kernel() -> Path | None:
    found = sorted(CACHE.glob("root/boot/vmlinuz-*"))
    return found[-1] if found else None


def missing() -> list[str]:
    """What is not there yet, as a list of human-readable items (empty: ready)."""
    out = [f"Debian package {pkg} ({tool})" for tool, pkg in DEBIAN_PACKAGES.items() if shutil.which(tool) is None]
    if _vng() is None:
        out.append("virtme-ng (pip install virtme-ng)")
    if kernel() is None:
        out.append(f"a Debian kernel unpacked in {CACHE} (fleet vm setup)")
    return out


def _run(cmd: list[str], **kw: object) -> subprocess.CompletedProcess[str]:
    r = subprocess.run(cmd, capture_output=True, text=True, **kw)  # type: ignore[call-overload]
    if r.returncode != 0:
        raise VmError(f"{' '.join(cmd)}: {r.stderr.strip()[-500:]}")
    return r


def setup(log: Callable[[str], None] = print) -> None:
    """Install the VM's pieces. Debian packages need root (CI is root; a laptop: sudo)."""
    need = sorted({pkg for tool, pkg in DEBIAN_PACKAGES.items() if shutil.which(tool) is None})
    if need:
        if os.geteuid() != 0:
            raise VmError(f"need Debian packages {' '.join(need)}: run `sudo apt-get install {' '.join(need)}`")
        log(f"installing {' '.join(need)}")
        _run(["apt-get", "update", "-qq"])
        _run(["apt-get", "install", "-y", "-qq", *need], env={**os.environ, "DEBIAN_FRONTEND": "noninteractive"})
    if _vng() is None:
        log("installing virtme-ng")
        _run([sys.executable, "-m", "pip", "install", "-q", "virtme-ng"])
    if kernel() is None:
        CACHE.mkdir(parents=True, exist_ok=True)
        deps = _run(["apt-cache", "depends", "linux-image-amd64"]).stdout
        image = next((ln.split(":", 1)[1].strip() for ln in deps.splitlines() if "Depends: linux-image-" in ln), None)
        if image is None:
            raise VmError("apt-cache found no linux-image-amd64 dependency (run apt-get update)")
        log(f"fetching {image}")
        with tempfile.TemporaryDirectory() as tmp:
            _run(["apt-get", "download", image], cwd=tmp)
            deb = next(Path(tmp).glob("*.deb"))
            _run(["dpkg", "-x", str(deb), str(CACHE / "root")])
        version = kernel().name.removeprefix("vmlinuz-")  # type: ignore[union-attr]
        _run(["depmod", "-b", str(CACHE / "root"), version])


def run(
    command: list[str], cwd: Path, timeout_s: float = BOOT_TIMEOUT_S, rw_dirs: tuple[Path, ...] = (),
    on_line: Callable[[str], None] | None = None, forward_tcp: tuple[str, int] | None = None,
) -> tuple[int, str]:  # fmt: skip
    """Run command in the VM (vcan0..vcan3 up, as root, in cwd); (exit code, its output).
    rw_dirs: host folders the guest writes into (the rest of the host's file system is read-only
    there: what it writes elsewhere is lost). on_line: each line of output as it comes.
    forward_tcp: (host address, port) forwarded to GUEST_ADDR:port in the guest."""
    # matplotlib's cache: the guest's home is read-only, and every process would say so.
    mpl = CACHE / "mpl"
    with tempfile.TemporaryDirectory(prefix="cf-vm-") as share:
        # Every folder that goes onto the guest kernel's command line, the run's own ones too.
        rw_dirs = (Path(share), *rw_dirs, mpl)
        paths = [str(p) for p in (cwd, *rw_dirs)]
        length = sum(len(p) for p in paths)
        if length > PATHS_LIMIT:
            raise VmError(f"the folders shared with the VM have paths of {length} characters in all ({', '.join(paths)}); "
                          f"the guest kernel's command line, which carries them, has room for about {PATHS_LIMIT}: use "
                          "shorter paths (a shorter --out)")  # fmt: skip
        left = missing()
        if left:
            raise VmError("VM not set up: missing " + "; ".join(left))
        vng = _vng()
        k = kernel()
        assert vng is not None and k is not None
        inner = " ".join(_quote(c) for c in command)
        # The links come from `fleet vcan up`, so the VM exercises that command too.
        up = f"{_quote(sys.executable)} -m hil.cli vcan up {VCAN_LINKS}"
        mpl.mkdir(parents=True, exist_ok=True)
        qemu, net = _forwarding(forward_tcp)
        script = f"export MPLCONFIGDIR={_quote(str(mpl))} && modprobe vcan && {net}cd {_quote(str(cwd))} && {up} && {inner}"
        # virtme-ng's own exit status and console are not reliable: the guest writes both to a
        # shared folder instead. The script goes there too: on the kernel command line (where
        # --exec puts it, base64) it would eat the 2048 bytes that line has.
        Path(share, "cmd.sh").write_text(f"({script}) > {share}/out 2>&1; echo $? > {share}/rc\n")
        wrapped = f"sh {share}/cmd.sh"
        env = {**os.environ, "PATH": f"{Path(vng).parent}:{os.environ.get('PATH', '')}", "PYTHONDONTWRITEBYTECODE": "1"}
        rw = [a for d in rw_dirs for a in ("--rwdir", str(d))]
        # --verbose: the guest's console (its boot log) comes out, kept on the host to tell a
        # guest kernel's panic from a slow boot.
        console = Path(share, "console.log")
        with console.open("w") as con:
            proc = subprocess.Popen(
                # fmt: off
                [vng, "--verbose", "--disable-kvm", "--cpus", "2", "--memory", "2G", *rw,
                 *qemu, "--run", str(k), "--user", "root", "--exec", wrapped],
                # fmt: on
                stdout=con, stderr=subprocess.STDOUT, text=True, env=env, cwd=str(cwd),
            )  # fmt: skip
            _follow(proc, Path(share, "out"), console, timeout_s, on_line)
        out = Path(share, "out").read_text(errors="replace") if Path(share, "out").exists() else ""
        rc_file = Path(share, "rc")
        if not rc_file.exists():
            raise VmError("the VM ended without running the command (boot failed?)\n" + (out or _tail(console))[-2000:])
        return int(rc_file.read_text().strip() or 1), out


def _forwarding(forward_tcp: tuple[str, int] | None) -> tuple[list[str], str]:
    """(virtme-ng's QEMU options, the guest's shell prefix) for a TCP port forwarded into the guest."""
    if forward_tcp is None:
        return [], ""
    host, port = forward_tcp
    # One argument with "=": argparse would take a value starting with "-" for an option.
    qemu = [f"--qemu-opts=-netdev user,id=cflive,restrict=on,hostfwd=tcp:{host}:{port}-{GUEST_ADDR}:{port} "
            f"-device virtio-net-pci,netdev=cflive,mac={_GUEST_MAC}"]  # fmt: skip
    # No DHCP in the guest: the NIC (found by its MAC) gets the address by hand.
    net = (f"modprobe virtio_net; dev=$(grep -l {_GUEST_MAC} /sys/class/net/*/address | cut -d/ -f5) && "
           f"ip link set \"$dev\" up && ip addr add {GUEST_ADDR}/24 dev \"$dev\" && ")  # fmt: skip
    return qemu, net


def _follow(
    proc: subprocess.Popen[str], out: Path, console: Path, timeout_s: float, on_line: Callable[[str], None] | None,
) -> None:  # fmt: skip
    """Wait for the VM, handing on each whole line the guest writes to its output file; end it
    at once when its kernel panics (it would hang there, not exit)."""
    deadline = time.monotonic() + timeout_s
    pos, rest = 0, ""
    while True:
        done = proc.poll() is not None
        if on_line is not None and out.exists():
            with out.open(errors="replace") as f:
                f.seek(pos)
                chunk = f.read()
                pos = f.tell()
            lines = (rest + chunk).split("\n")
            rest = lines.pop()
            for ln in lines:
                on_line(ln)
        if done:
            if rest and on_line is not None:
                on_line(rest)
            return
        log = _tail(console)
        panic = next((p for p in _PANICS if p in log), None)
        if panic is not None or time.monotonic() > deadline:
            proc.kill()
            proc.wait()
            why = "its kernel panicked" if panic else f"it did not finish within {timeout_s} s"
            raise VmError(f"VM: {why}; the end of its console:\n{log[-2000:]}")
        time.sleep(0.5)


def _tail(path: Path, size: int = 8192) -> str:
    """The end of a file that may not exist yet."""
    try:
        with path.open("rb") as f:
            f.seek(max(0, f.seek(0, 2) - size))
            return f.read().decode(errors="replace")
    except FileNotFoundError:
        return ""


def _quote(s: str) -> str:
    return "'" + s.replace("'", "'\\''") + "'"
