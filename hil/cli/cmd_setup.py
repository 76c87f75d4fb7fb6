"""The commands around the fleet rather than of it: ``fleet keys`` (a real fleet's credentials),
``fleet gcs`` (a terminal ground station), ``fleet vcan`` and ``fleet vm`` (SocketCAN, here or in
the QEMU VM), ``fleet hosts`` (what a killed bench left), with their parsers."""

from __future__ import annotations

import argparse
import os
from pathlib import Path

from rich.table import Table

from firmware.gcs.signing import sysid_of
from firmware.runtime.config import GCS_PORT
from hil.cli.common import UsageError, err, fleet_secret_arg, id_list_arg, out, signing_key_arg


def register(sub: argparse._SubParsersAction) -> None:
    s = sub.add_parser(
        "gcs",
        help="a terminal ground station: list the fleet's vehicles, arm, set modes, send goals and missions",
        description="Actions: list | watch | arm ROBOT|all | disarm ROBOT|all | mode ROBOT|all hold|formation|guided | "
        "goal ROBOT EAST NORTH | mission ROBOT E,N [E,N ...] | params ROBOT | set ROBOT NAME VALUE. "
        "No action: interactive. ROBOT is the scenario's robot id (MAVLink sysid = id + 1); "
        "positions in metres, x east, y north.",
    )
    s.add_argument("action", nargs="*", help="the action and its arguments (none: interactive)")
    s.add_argument("--connect", default=f"udpin:127.0.0.1:{GCS_PORT}", help="pymavlink connection string (default %(default)s)")
    s.add_argument("--signing-key-file", help="file holding one MAVLink 2 signing passphrase for every vehicle")
    s.add_argument("--signing-secret-file", help="file holding the fleet secret: each vehicle's own key is derived from it")
    s.add_argument("--wait", type=float, default=2.0, help="seconds to listen for vehicles before acting (default %(default)s)")
    s.set_defaults(func=cmd_gcs)
    s = sub.add_parser("keys", help="make a real fleet's credentials: CA, robot certificates and keys, MAVLink passphrases")
    s.add_argument("out", help="directory for the files (made mode 0700; refuses one that already holds a CA)")
    s.add_argument("--robots", required=True, help="robot ids: 1-4 or 1,2,5")
    s.add_argument("--fleet", default="default", help="the fleet's name (zenoh key prefix fleet/<fleet>/...)")
    s.add_argument("--address", action="append", help="ID=ADDR[,ADDR...]: where robot ID is reached (default 127.0.0.1)")
    s.add_argument("--router", action="append", help="K=ADDR[,ADDR...]: also a zenoh router k's certificate, at these addresses")
    s.set_defaults(func=cmd_keys)
    s = sub.add_parser("vcan", help="create or delete SocketCAN vcan links (needs root and the vcan module)")
    s.add_argument("action", choices=("up", "down"), help="up: create them; down: delete every vcan link")
    s.add_argument("count", type=int, nargs="?", default=4, help="how many: vcan0 .. vcan<count-1>")
    s.set_defaults(func=cmd_vcan)
    s = sub.add_parser("hosts", help="list or remove the namespaces and links of --hosts runs whose bench is gone")
    s.add_argument("action", choices=("list", "clean"), help="list them, or remove them")
    s.set_defaults(func=cmd_hosts)
    s = sub.add_parser("vm", help="a QEMU VM with SocketCAN for kernels without it (setup, or run a command)")
    s.add_argument("action", choices=("setup", "run"), help="setup: build it (Debian packages, needs root); run: a command in it")
    s.add_argument("--rw", action="append", default=[], metavar="DIR",
                   help="run: a folder here the command may write (repeatable; the rest is read-only in the VM)")  # fmt: skip
    s.add_argument("command", nargs=argparse.REMAINDER, help="after --: the command to run in the VM (vcan0..vcan3 up)")
    s.set_defaults(func=cmd_vm)


def cmd_keys(a: argparse.Namespace) -> int:
    """A CA, every robot's (and router's) certificate and key, the MAVLink fleet secret and
    each robot's signing passphrase, for a real fleet (hil.net.keys)."""
    from hil.net import keys

    ids = id_list_arg(a.robots)
    robot_addr: dict[int, list[str]] = {}
    router_addr: dict[int, list[str]] = {}
    for text, table, what in [*((t, robot_addr, "--address") for t in a.address or []),
                              *((t, router_addr, "--router") for t in a.router or [])]:  # fmt: skip
        who, _, addrs = text.partition("=")
        if not who.isdigit() or not addrs:
            raise UsageError(f"{what} {text!r}: wants ID=ADDR[,ADDR...] (e.g. 1=10.0.0.11,robot1.local)")
        table[int(who)] = addrs.split(",")
    if unknown := sorted(set(robot_addr) - set(ids)):
        raise UsageError(f"--address for robot {unknown[0]}, which is not in --robots")
    dest = Path(a.out)
    try:
        fk = keys.make(dest, a.fleet, ids, {i: robot_addr.get(i, ["127.0.0.1"]) for i in ids}, router_addr, purpose="fleet")
    except keys.KeysError as e:
        raise UsageError(str(e)) from None
    secret = keys.write_fleet_secret(dest)
    keys.write_passphrases(dest, secret, ids)
    t = Table("file", "what", title=f"fleet {a.fleet}: keys in {dest}")
    t.add_row("ca.pem, ca.key", "the fleet CA (ca.key: keep it offline, off every robot)")
    for rid, f in fk.robots.items():
        at = ", ".join(robot_addr.get(rid, ["127.0.0.1"]))
        t.add_row(
            f"{f.cert.name}, {f.key.name}, robot{rid}.mavlink",
            f"robot {rid}: zenoh identity at {at}; MAVLink passphrase (sysid {sysid_of(rid)})",
        )
    for k, f in fk.routers.items():
        t.add_row(f"{f.cert.name}, {f.key.name}", f"zenoh router {k} at {', '.join(router_addr[k])}")
    t.add_row("fleet.secret", "derives every robot's MAVLink passphrase (the ground station's copy)")
    out.print(t)
    return 0


def cmd_vcan(a: argparse.Namespace) -> int:
    from hil.canbus.buses import BusError, vcan_down, vcan_up

    try:
        if a.action == "up":
            made = vcan_up(a.count)
            err.print(f"vcan0..vcan{a.count - 1} up ({len(made)} created)")
        else:
            gone = vcan_down()
            err.print(f"deleted {', '.join(gone) or 'no vcan links'}")
    except BusError as e:
        raise UsageError(str(e)) from None
    return 0


def cmd_hosts(a: argparse.Namespace) -> int:
    """What a bench killed before it could clean up (SIGKILL) left behind: list, or remove."""
    from hil.net.hosts import delete, leftovers

    left = leftovers()
    names = [f"{kind} {name}" for kind, names in left.items() for name in names]
    if a.action == "list" or not names:
        err.print("\n".join(names) if names else "nothing left by a bench that is gone")
        return 0
    delete([(kind, name) for kind in ("netns", "link") for name in left[kind]])
    err.print(f"removed {', '.join(names)}")
    return 0


def cmd_vm(a: argparse.Namespace) -> int:
    from hil.cli.cmd_run import VM_READY_TIMEOUT_S
    from hil.run.processes import READY_TIMEOUT_ENV
    from hil.vm import qemu

    try:
        if a.action == "setup":
            qemu.setup(log=lambda m: err.print(f"[vm] {m}"))
            err.print(f"VM ready: kernel {qemu.kernel()}")
            return 0
        if not _vm_command(a.command)[0]:
            raise UsageError("give the command to run after --, e.g. `fleet vm run -- ip link`")
        command, rw_args = _vm_command(a.command)
        if READY_TIMEOUT_ENV not in os.environ:  # the bench's start-up limit as `fleet run --vm` gives its guest
            command = ["env", f"{READY_TIMEOUT_ENV}={VM_READY_TIMEOUT_S:g}", *command]
        rw = tuple(Path(d).resolve() for d in [*a.rw, *rw_args])
        for d in rw:
            d.mkdir(parents=True, exist_ok=True)
        # Its output line by line as it comes: a test suite in the guest is minutes long.
        rc, _ = qemu.run(command, cwd=Path.cwd(), rw_dirs=rw, on_line=lambda ln: print(ln, flush=True))
        return rc
    except qemu.VmError as e:
        raise UsageError(str(e)) from None


def _vm_command(rest: list[str]) -> tuple[list[str], list[str]]:
    """(the command, the --rw folders) of `fleet vm run [--rw DIR]... -- CMD...`: argparse's
    remainder takes the options before `--` too."""
    rw = []
    while rest[:1] == ["--rw"]:
        if len(rest) < 2:
            raise UsageError("--rw needs a folder")
        rw.append(rest[1])
        rest = rest[2:]
    return (rest[1:] if rest[:1] == ["--"] else rest), rw


def cmd_gcs(a: argparse.Namespace) -> int:
    from hil.cli import gcs_cli

    if a.signing_key_file and a.signing_secret_file:
        raise UsageError("--signing-key-file (one key) or --signing-secret-file (a key per vehicle), not both")
    return gcs_cli.main(a.connect, signing_key_arg(a.signing_key_file), a.wait, a.action, fleet_secret_arg(a.signing_secret_file))
