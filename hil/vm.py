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
from collections.abc import Callable
from pathlib import Path

CACHE = Path(os.environ.get("CF_VM_CACHE", Path.home() / ".cache" / "consensus-fleet" / "vm"))
DEBIAN_PACKAGES = {"qemu-system-x86_64": "qemu-system-x86", "busybox": "busybox-static", "depmod": "kmod", "ip": "iproute2"}
VCAN_LINKS = 4
BOOT_TIMEOUT_S = 1800  # software emulation is slow; the caller's own test bounds apply inside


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


def run(command: list[str], cwd: Path, timeout_s: float = BOOT_TIMEOUT_S) -> tuple[int, str]:
    """Run command in the VM (vcan0..vcan3 up, as root, in cwd); (exit code, its output)."""
    left = missing()
    if left:
        raise VmError("VM not set up: missing " + "; ".join(left))
    vng = _vng()
    k = kernel()
    assert vng is not None and k is not None
    with tempfile.TemporaryDirectory(prefix="cf-vm-") as share:
        inner = " ".join(_quote(c) for c in command)
        # The links come from `fleet vcan up`, so the VM exercises that command too.
        up = f"{_quote(sys.executable)} -m hil.cli vcan up {VCAN_LINKS}"
        script = f"modprobe vcan && cd {_quote(str(cwd))} && {up} && {inner}"
        # virtme-ng's own exit status and console are not reliable: the guest writes both to a
        # shared folder instead.
        wrapped = f"(sh -c {_quote(script)}) > {share}/out 2>&1; echo $? > {share}/rc"
        env = {**os.environ, "PATH": f"{Path(vng).parent}:{os.environ.get('PATH', '')}", "PYTHONDONTWRITEBYTECODE": "1"}
        try:
            subprocess.run(
                # fmt: off
                [vng, "--disable-kvm", "--cpus", "2", "--memory", "2G", "--rwdir", share,
                 "--run", str(k), "--user", "root", "--exec", wrapped],
                # fmt: on
                capture_output=True, text=True, timeout=timeout_s, env=env, cwd=str(cwd),
            )  # fmt: skip
        except subprocess.TimeoutExpired as e:
            raise VmError(f"VM did not finish within {timeout_s} s") from e
        out = Path(share, "out").read_text(errors="replace") if Path(share, "out").exists() else ""
        rc_file = Path(share, "rc")
        if not rc_file.exists():
            raise VmError("the VM ended without running the command (boot failed?)\n" + out[-2000:])
        return int(rc_file.read_text().strip() or 1), out


def _quote(s: str) -> str:
    return "'" + s.replace("'", "'\\''") + "'"
