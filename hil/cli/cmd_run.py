"""``fleet run`` (the HIL fleet, here or in the QEMU VM) and ``fleet firmware`` (one robot's
firmware process, as a real robot runs it), with their parsers."""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING

from firmware.runtime.config import CLOCKS, GCS_PORT, SENSOR_PORT
from hil import scenario
from hil.cli import terminal
from hil.cli.common import (
    UsageError,
    check_live_port,
    datum_arg,
    endpoint_arg,
    err,
    fleet_secret_arg,
    gcs_options,
    impaired,
    live_option,
    network_options,
    out,
    safety_line,
    scenario_name,
    signing_key_arg,
)
from hil.run.options import GcsOptions

if TYPE_CHECKING:
    from hil.scenario.build import Wiring

VM_WHY_LOCKSTEP = (
    "the VM emulates its CPUs in software (no KVM), about 15x slower than this machine: a 100 Hz realtime loop "
    "cannot keep its deadlines there, while lockstep gives the same run at any speed"
)
# The children's start-up limit in the guest (hil.run.processes.READY_TIMEOUT_ENV): the fleet there
# took 53 s from its live server's hello to its first tick on an idle host, and more than 120 s
# beside CI's other tests (its viewer waited that long for a message at 70f41aa).
VM_READY_TIMEOUT_S = 900
# What `fleet run --vm` sets for the guest itself rather than passing on (and the parser's own).
GUEST_SETS = frozenset({"vm", "out", "clock", "transport", "live", "live_host", "live_url", "help"})


def register(sub: argparse._SubParsersAction) -> None:
    s = sub.add_parser("run", help="run a scenario on the HIL fleet: real processes, CAN, zenoh, MAVLink")
    s.add_argument("scenario", help="built-in name or path to a .toml file")
    s.add_argument("--out", help="output directory (default runs/<name>-hil)")
    s.add_argument("--clock", choices=CLOCKS, help="default realtime (with --vm: lockstep)")
    s.add_argument("--transport", choices=("auto", "socketcan", "loopback"), default="auto",
                   help="the CAN buses: SocketCAN vcan if the kernel has it, else the cfloop loopback (auto)")  # fmt: skip
    s.add_argument(
        "--hosts", type=int, default=0, metavar="N",
        help="robots on N hosts: network namespaces, a zenoh router each, joined by bridges (root; docs: hosts.md)",
    )  # fmt: skip
    s.add_argument("--gcs", default=f"127.0.0.1:{GCS_PORT}", help="ground station HOST:PORT for every robot's MAVLink, or none")
    s.add_argument(
        "--on-robot-failure", choices=("continue", "stop"), default="continue",
        help="a robot whose firmware dies leaves the fleet and the run goes on (continue, default), or the run ends (stop)",
    )  # fmt: skip
    s.add_argument(
        "--insecure", action="store_true",
        help="plain, unauthenticated zenoh: no per-run CA, certificates or access control (said in the live view and report)",
    )  # fmt: skip
    live_option(s)
    s.add_argument("--compare", action="store_true", help="also run the reference engine: report.json 'fidelity', fidelity.png")
    s.add_argument("--no-record", action="store_true", help="no run.mcap (docs: recordings.md, what recording costs)")
    s.add_argument(
        "--vm", action="store_true",
        help="run it in the QEMU VM on SocketCAN vcan (lockstep unless --clock says; the run directory comes back here)",
    )  # fmt: skip
    gcs_options(s, fleet=True)
    network_options(s)
    s.set_defaults(func=cmd_run, run_parser=s)
    _register_firmware(sub)


def _register_firmware(sub: argparse._SubParsersAction) -> None:
    s = sub.add_parser("firmware", help="one robot's firmware process (what a real robot runs)")
    s.add_argument("--robot-id", type=int, required=True, help="which robot of the scenario this firmware is")
    s.add_argument("--scenario", required=True, help="gives the robot's controller, gains, neighbours")
    s.add_argument("--can-interface", default="socketcan", help="python-can interface (socketcan, cfloop)")
    s.add_argument("--can-channel", default="can0", help="the SocketCAN interface of its drives")
    s.add_argument("--clock", choices=CLOCKS, default="realtime", help="who owns time (architecture §5)")
    s.add_argument("--sensor-port", type=int, default=SENSOR_PORT, help="UDP port of the MAVLink sensor link on 127.0.0.1")
    s.add_argument("--fleet", default="default", help="zenoh key prefix fleet/<fleet>/...")
    s.add_argument("--zenoh-listen", action="append", help="zenoh endpoint to listen on (default tls/127.0.0.1:7447)")
    s.add_argument("--zenoh-connect", action="append", help="zenoh endpoint of a peer or router (repeatable)")
    s.add_argument(
        "--zenoh-mode", choices=("peer", "client"), default="peer", help="client: talk only to the router(s) connected to"
    )
    s.add_argument("--sensor-host", default="127.0.0.1", help="address the MAVLink sensor link arrives at (default 127.0.0.1)")
    s.add_argument("--keys", help="the directory from `fleet keys`: ca.pem, robot<ID>.pem, robot<ID>.key (mode 0600)")
    s.add_argument("--insecure", action="store_true", help="plain, unauthenticated zenoh (no --keys)")
    s.add_argument("--zenoh-router", action="append", help="client mode: a router certificate name to trust (repeatable)")
    s.add_argument("--eds", help="the drives' EDS file (default: the bundled cf-wheel-drive.eds)")
    s.add_argument("--stats", help="write loop and zenoh statistics here at exit (JSON)")
    s.add_argument("--rt-priority", type=int, default=0, help="SCHED_FIFO priority 1-99 (needs root); 0 = normal")
    s.add_argument(
        "--gcs", default=f"127.0.0.1:{GCS_PORT}", help="ground station HOST:PORT the vehicle's MAVLink goes to, or none"
    )
    s.add_argument("--tlog", help="record the ground-station MAVLink traffic to this .tlog file")
    s.add_argument("--config-out", help="where to write the firmware config (default robot<ID>.json here)")
    s.add_argument(
        "--write-only", action="store_true", help="write the config and exit; run it with `python -m firmware --config FILE`"
    )
    gcs_options(s, fleet=False)
    s.set_defaults(func=cmd_firmware)


# -- fleet run -----------------------------------------------------------------------------------
def cmd_run(a: argparse.Namespace) -> int:
    from rich.live import Live

    from hil.canbus.buses import BusError
    from hil.cli.run_view import RunView
    from hil.run import fleet_run

    name = scenario_name(a)
    sc = impaired(scenario.load(name), a)
    if a.no_record and a.live is not None:
        raise UsageError("--live serves the recording: it cannot go with --no-record")
    if a.vm:
        return run_in_vm(a, sc)
    live_port = check_live_port(a)
    a.clock = a.clock or "realtime"
    endpoint_arg(a.gcs)
    datum_arg(a.datum)
    fleet_secret_arg(a.signing_secret_file)  # bad input stops here, before any process starts
    gcs = GcsOptions(a.gcs, a.datum, str(Path(a.signing_secret_file).resolve()) if a.signing_secret_file else None)
    dest = Path(a.out or f"runs/{sc.name}-hil")
    view = RunView(sc, a.live_url)
    try:
        with Live(console=err, refresh_per_second=4, transient=True) as live:
            show = (lambda b: live.update(view.table(b))) if err.is_terminal else view.lines
            result = fleet_run.run(
                sc, name, dest, a.clock, a.transport, on_progress=show, gcs=gcs,
                on_robot_failure=a.on_robot_failure, hosts=a.hosts, insecure=a.insecure,
                live_port=live_port, compare=a.compare, record=not a.no_record, live_host=a.live_host,
            )  # fmt: skip
    except BusError as e:
        raise UsageError(str(e)) from None
    rep = result.report
    if result.failure:
        err.print(f"[bold red]run failed:[/] {result.failure}")
    err.print(f"done in {time.perf_counter() - view.t0:.1f} s -> {dest}/report.json")
    if "metrics" in rep:
        out.print(terminal.metrics_table(rep["metrics"]))
        out.print(safety_line(rep))
        out.print(terminal.loop_table(rep))
        if "fidelity" in rep:
            out.print(terminal.fidelity_table(rep["fidelity"]))
        out.print(terminal.recording_line(rep.get("recording")), highlight=False)
    if "checks" in rep:
        out.print(terminal.checks_table(rep["checks"]))
    return result.exit_code


def guest_argv(a: argparse.Namespace, run_parser: argparse.ArgumentParser) -> list[str]:
    """`fleet run`'s arguments for the guest, built from the parsed ones: every option the user
    gave that the VM run does not set itself (GUEST_SETS), in its long form."""
    argv = [a.scenario]
    for act in run_parser._actions:  # argparse's own record of the options (as its --help reads)
        if not act.option_strings or act.dest in GUEST_SETS:
            continue
        value = getattr(a, act.dest, None)
        if value is None or value == act.default:
            continue
        flag = max(act.option_strings, key=len)
        if isinstance(act, argparse._StoreTrueAction):
            argv.append(flag)
        elif isinstance(act, argparse._AppendAction):
            argv += [x for v in value for x in (flag, str(v))]
        else:
            argv += [flag, str(value)]
    return argv


def run_in_vm(a: argparse.Namespace, sc: scenario.Scenario) -> int:
    """`fleet run SCENARIO --vm`: the same command inside the QEMU VM on SocketCAN vcan, its run
    directory written straight into the host's (shared read-write with the guest)."""
    from hil.net.ports import free_ports
    from hil.run.processes import READY_TIMEOUT_ENV, ready_timeout_s
    from hil.vm import qemu

    if a.hosts:
        raise UsageError("--vm runs the fleet on one (virtual) host: leave out --hosts")
    if a.transport == "loopback":
        raise UsageError("--vm is there for SocketCAN: leave out --transport loopback (or drop --vm)")
    # The guest's start-up limit: this host's, if set; else one for CPUs emulated in software.
    try:
        limit = ready_timeout_s() if READY_TIMEOUT_ENV in os.environ else VM_READY_TIMEOUT_S
    except ValueError as e:
        raise UsageError(str(e)) from None
    dest = Path(a.out or f"runs/{sc.name}-hil").resolve()
    dest.mkdir(parents=True, exist_ok=True)
    clock = a.clock or "lockstep"
    if a.clock is None:
        err.print(f"--vm: lockstep, because {VM_WHY_LOCKSTEP}", highlight=False)
    inner = ["env", f"{READY_TIMEOUT_ENV}={limit:g}", sys.executable, "-m", "hil.cli", "run", *guest_argv(a, a.run_parser),
             "--out", str(dest), "--clock", clock, "--transport", "socketcan"]  # fmt: skip
    forward = None
    if a.live is not None:
        # The guest's server on its own NIC, and QEMU forwarding this host's port to it: the viewer
        # connects here as to any live run.
        if ":" in a.live_host:
            raise UsageError(f"--vm forwards the live view from an IPv4 address of this host: not --live-host {a.live_host}")
        port = check_live_port(a) or free_ports(1)[0]
        forward = (a.live_host, port)
        inner += ["--live", str(port), "--live-host", qemu.GUEST_ADDR, "--live-url", f"ws://{a.live_host}:{port}"]
        err.print(f"live view: ws://{a.live_host}:{port} (forwarded into the VM; it opens once the guest's fleet starts)",
                  highlight=False)  # fmt: skip
    try:
        rc, _ = qemu.run(inner, cwd=Path.cwd(), rw_dirs=(dest,), forward_tcp=forward,
                         on_line=lambda ln: err.print(ln, highlight=False, markup=False))  # fmt: skip
    except qemu.VmError as e:
        raise UsageError(str(e)) from None
    err.print(f"--vm: the run directory is here: {dest}", highlight=False)
    return rc


# -- fleet firmware ------------------------------------------------------------------------------
def cmd_firmware(a: argparse.Namespace) -> int:
    """Build the robot's firmware config from the scenario, write it, and become the firmware
    process (exec: the process a robot runs then holds nothing of the bench)."""
    from firmware.runtime import config as fwcfg
    from hil.scenario.build import firmware_config

    sc = scenario.load(a.scenario)  # validated before touching any bus
    if a.robot_id not in [r.id for r in sc.robots]:
        raise UsageError(f"--robot-id {a.robot_id}: no such robot in {sc.name} (ids: {', '.join(str(r.id) for r in sc.robots)})")
    if a.signing_key_file:
        signing_key_arg(a.signing_key_file)  # readable and a usable passphrase, or exit 2 now
    if a.insecure == bool(a.keys):
        raise UsageError("give --keys DIR (the robot's certificate, key and the fleet CA) or --insecure")
    try:
        cfg = firmware_config(sc, a.robot_id, _wiring(a), a.clock, rt_priority=a.rt_priority)
    except fwcfg.ConfigError as e:
        raise UsageError(str(e)) from None
    path = Path(a.config_out or f"robot{a.robot_id}.json")
    path.write_text(cfg.to_json())
    err.print(f"firmware config for robot {a.robot_id} of {sc.name} -> {path}")
    if a.write_only:
        return 0
    sys.stdout.flush()
    os.execv(sys.executable, [sys.executable, "-m", "firmware", "--config", str(path)])
    return 0  # not reached


def _wiring(a: argparse.Namespace) -> Wiring:
    """Where this robot's links go, from the command line (hil.net.wiring, as the bench's runs)."""
    from hil.net.wiring import ZENOH_PORT, ZenohPlan, peer_plan, robot_wiring

    default_listen = () if a.zenoh_mode == "client" else peer_plan(a.insecure, ZENOH_PORT).listen
    plan = ZenohPlan(a.zenoh_mode, tuple(a.zenoh_listen or default_listen), tuple(a.zenoh_connect or ()),
                     tuple(a.zenoh_router or ()))  # fmt: skip
    datum = datum_arg(a.datum)
    return robot_wiring(
        a.robot_id, (a.can_interface, a.can_channel), plan, fleet=a.fleet, insecure=a.insecure,
        keys_dir=Path(a.keys).resolve() if a.keys else None,
        sensor=(a.sensor_host, a.sensor_port),
        gcs=endpoint_arg(a.gcs),
        datum=(datum.lat_deg, datum.lon_deg, datum.alt_m),
        signing_key_file=str(Path(a.signing_key_file).resolve()) if a.signing_key_file else None,
        tlog=str(Path(a.tlog).resolve()) if a.tlog else None,
        stats=str(Path(a.stats).resolve()) if a.stats else None,
        eds=Path(a.eds).resolve() if a.eds else None,
    )  # fmt: skip
