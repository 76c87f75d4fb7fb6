"""The ``fleet`` command."""

from __future__ import annotations

import argparse
import errno
import ipaddress
import json
import os
import socket
import sys
import time
from pathlib import Path
from typing import Any

from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn
from rich.table import Table

from firmware.gcs.datum import DEFAULT_DATUM, Datum, parse_datum
from firmware.gcs.signing import robot_passphrase, sysid_of
from hil import scenario
from hil.cli import terminal
from hil.engine import reference, report
from hil.engine.reproduce import reproduce
from hil.record import run_mcap

EXIT_BAD_INPUT = 2

err = Console(stderr=True)
out = Console()


def _load(name: str) -> scenario.Scenario:
    try:
        return scenario.load(name)
    except scenario.ScenarioError as e:
        err.print(f"[bold red]error:[/] {e}")
        sys.exit(EXIT_BAD_INPUT)


def _scenario_name(a: argparse.Namespace) -> str:
    """The scenario argument, with `scale --robots N` spelled as the generated `scale-N`."""
    robots = getattr(a, "robots", None)
    if a.scenario == "scale":
        if robots is None:
            err.print("[bold red]error:[/] scale: say how many robots with --robots N (2-64), or name it scale-N")
            sys.exit(EXIT_BAD_INPUT)
        return f"scale-{robots}"
    if robots is not None:
        err.print(f"[bold red]error:[/] --robots N is for the generated scenario `scale`, not {a.scenario!r}")
        sys.exit(EXIT_BAD_INPUT)
    return str(a.scenario)


def _impaired(sc: scenario.Scenario, a: argparse.Namespace) -> scenario.Scenario:
    """--duration; --loss/--delay-ms/--jitter-ms/--seed over the scenario's [network]; --no-safety."""
    try:
        sc = scenario.with_duration(sc, getattr(a, "duration", None))
        sc = scenario.with_network(sc, a.loss, a.delay_ms, a.jitter_ms, a.seed)
        return scenario.without_safety(sc) if a.no_safety else sc
    except scenario.ScenarioError as e:
        err.print(f"[bold red]error:[/] {e}")
        sys.exit(EXIT_BAD_INPUT)


def _network_options(s: argparse.ArgumentParser) -> None:
    s.add_argument("--robots", type=int, metavar="N", help="with the scenario `scale`: the generated fleet's size, 2-64")
    s.add_argument("--duration", type=float, metavar="S", help="simulated seconds to run (default: the scenario's duration_s)")
    g = s.add_argument_group("network impairment (over the scenario's [network]; docs: networks.md)")
    g.add_argument("--loss", type=float, help="probability a neighbour message is lost, 0..1")
    g.add_argument("--delay-ms", type=float, help="latency of every neighbour message [ms]")
    g.add_argument("--jitter-ms", type=float, help="extra latency, uniform in [0, J] per message [ms]")
    g.add_argument("--seed", type=int, help="seed of the losses and jitter (same seed, same messages lost)")
    s.add_argument("--no-safety", action="store_true", help="turn every robot's safety layer off (docs: safety.md), to compare")


def cmd_scenarios(_: argparse.Namespace) -> int:
    t = Table("name", "robots", "duration \\[s]", "description")
    for name in scenario.builtin_names():
        sc = scenario.load(name)
        t.add_row(name, str(len(sc.robots)), f"{sc.duration_s:g}", sc.description)
    g = scenario.load("scale-16")
    t.add_row("scale-N", "N (2-64)", f"{g.duration_s:g}", g.description.replace("16 robots", "N robots"))
    out.print(t)
    return 0


def cmd_sim(a: argparse.Namespace) -> int:
    sc = _impaired(_load(_scenario_name(a)), a)
    dest = Path(a.out or f"runs/{sc.name}-sim")
    live_port = _live_port(a)
    t0 = time.perf_counter()
    with Progress(
        TextColumn(f"[bold]{sc.name}[/] sim"),
        BarColumn(),
        TextColumn("{task.completed}/{task.total} ticks"),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
        console=err,
        transient=True,
    ) as bar:
        task = bar.add_task("run", total=sc.ticks)
        dest.mkdir(parents=True, exist_ok=True)
        mc = run_mcap.open_run(sc, _scenario_name(a), dest, engine="sim", live_port=live_port, live_host=a.live_host)
        if mc.server is not None:
            err.print(f"live view: ws://{a.live_host}:{mc.server.port} (Foxglove / Lichtblick: Open connection)")
        rec = reference.run(sc, progress=lambda k, n: bar.update(task, completed=k), on_batch=mc.feed)
        mc.deaths(rec.deaths)
    rep = report.write(sc, rec, "sim", dest, recording=mc.close())
    err.print(f"{sc.ticks} ticks in {time.perf_counter() - t0:.1f} s -> {dest}/report.json")
    out.print(terminal.metrics_table(rep["metrics"]))
    out.print(_safety_line(rep))
    out.print(terminal.recording_line(rep.get("recording")), highlight=False)
    return 0


LIVE_DEFAULT_PORT = 8765  # Foxglove's and Lichtblick's default for a WebSocket connection


def _live_port(a: argparse.Namespace) -> int | None:
    """--live's port, checked free on --live-host before anything starts (0: any free port)."""
    port = getattr(a, "live", None)
    if port is None:
        return None
    host = a.live_host
    try:
        addr = ipaddress.ip_address(host)
    except ValueError:
        err.print(f"[bold red]error:[/] --live-host {host}: an interface's IP address (127.0.0.1, 0.0.0.0, ::1, ...)")
        sys.exit(EXIT_BAD_INPUT)
    if not 0 <= port <= 65535:
        err.print(f"[bold red]error:[/] --live {port}: a TCP port is 0-65535")
        sys.exit(EXIT_BAD_INPUT)
    # Port 0 too: the address must be one of this machine's.
    with socket.socket(socket.AF_INET6 if addr.version == 6 else socket.AF_INET) as s:
        try:
            s.bind((host, port))
        except OSError as e:
            if e.errno == errno.EADDRNOTAVAIL:
                err.print(f"[bold red]error:[/] --live-host {host}: not an address of this machine ({e.strerror})")
            else:
                err.print(f"[bold red]error:[/] --live {port}: {host}:{port} is taken ({e.strerror}); give another port, or 0")
            sys.exit(EXIT_BAD_INPUT)
    if not addr.is_loopback and not a.live_url:
        err.print(f"[yellow]warning:[/] live view on {host}: whoever reaches that interface can watch the run "
                  "(the WebSocket has no authentication)")  # fmt: skip
    return int(port)


def _live_option(s: argparse.ArgumentParser) -> None:
    s.add_argument(
        "--live", nargs="?", type=int, const=LIVE_DEFAULT_PORT, metavar="PORT",
        help=f"serve the recording's channels live on ws://127.0.0.1:PORT (default {LIVE_DEFAULT_PORT}; 0: any free port)",
    )  # fmt: skip
    s.add_argument("--live-host", default=run_mcap.LIVE_HOST, metavar="ADDR",
                   help="the live view's interface (default 127.0.0.1, this machine only; 0.0.0.0: every interface)")  # fmt: skip
    # `fleet run --vm` tells the guest the URL a viewer uses on the host (QEMU forwards it there):
    # the guest's own address would only mislead.
    s.add_argument("--live-url", help=argparse.SUPPRESS)


def _safety_line(rep: dict) -> str:
    """One line on what the safety layer did (report.json "safety" has the spans)."""
    if "safety" not in rep:
        return "safety layer: off"
    busy = {rid: s for rid, s in rep["safety"].items() if s["active_ticks"]}
    if not busy:
        return "safety layer: on, never had to act"
    parts = ", ".join(f"robot {rid} {s['active_s']:.2f} s in {len(s['spans'])} spans" for rid, s in busy.items())
    return f"safety layer: acted on {parts}"


def _fmt(x: float | None, nd: int = 4) -> str:
    return "-" if x is None else f"{x:.{nd}f}"


def cmd_reproduce(a: argparse.Namespace) -> int:
    dest = Path(a.out)
    t0 = time.perf_counter()
    with err.status("running the paper's experiments") as status:
        res = reproduce(dest, progress=lambda name: status.update(f"running {name}"))
    (dest / "reproduction.json").write_text(json.dumps(res, indent=2) + "\n")
    t = Table("Table 1: V, k2", "settling distance \\[m] paper / here", "settling time \\[s] paper / here", title="Experiment 1")
    for row in res["table1"]:
        t.add_row(
            f"{row['leader_speed']:g} m/s, {row['k2']:g}",
            f"{row['paper_settling_distance_m']:.4f} / {_fmt(row['settling_distance_m'])}",
            f"{row['paper_settling_time_s']:.2f} / {_fmt(row['settling_time_s'], 2)}",
        )
    out.print(t)
    e2, e3, f6, sq = res["exp2"], res["exp3"], res["fig6"], res["square"]
    out.print(
        f"Experiment 2 (PID, eps = 3 m): settling {_fmt(e2['settling_time_s'], 2)} s, "
        f"steady-state error {_fmt(e2['steady_state_error_m'], 3)} m (paper: settled at 2.5-3 s, no error)"
    )
    out.print(
        f"Experiment 3: E enhanced {_fmt(e3['E_enhanced_m'])} m (paper {e3['paper_E_enhanced_m']}), "
        f"E PID {_fmt(e3['E_pid_m'])} m (paper {e3['paper_E_pid_m']}), "
        f"{e3['improvement_pct']:.1f} % lower (paper 57.6 %)"
    )
    out.print(
        f"Fig. 6: goal reached {f6['goal_reached']}, min clearance {_fmt(f6['min_obstacle_clearance_m'], 3)} m, "
        f"final formation error {_fmt(f6['final_formation_error_m'], 3)} m, collisions {f6['collisions']}"
    )
    out.print(
        f"Square: goal reached {sq['goal_reached']}, final deviations "
        f"{', '.join(_fmt(d, 3) for d in sq['final_deviation_m'])} m, min clearance "
        f"{_fmt(sq['min_obstacle_clearance_m'], 3)} m, min inter-robot {_fmt(sq['min_interrobot_distance_m'], 2)} m, "
        f"formation settled at {_fmt(sq['formation_settling_time_s'], 2)} s, collisions {sq['collisions']}"
    )
    err.print(f"done in {time.perf_counter() - t0:.1f} s -> {dest}/reproduction.json and one PNG per experiment")
    return 0


LOG_EVERY_S = 1.0  # fleet run's progress lines when its output is not a terminal


VM_WHY_LOCKSTEP = (
    "the VM emulates its CPUs in software (no KVM), about 15x slower than this machine: a 100 Hz realtime loop "
    "cannot keep its deadlines there, while lockstep gives the same run at any speed"
)


def _run_in_vm(a: argparse.Namespace, name: str, sc: scenario.Scenario) -> int:
    """`fleet run SCENARIO --vm`: the same command inside the QEMU VM on SocketCAN vcan, its run
    directory written straight into the host's (shared read-write with the guest)."""
    from hil.run.fleet_run import free_ports
    from hil.vm.qemu import qemu

    if a.hosts:
        err.print("[bold red]error:[/] --vm runs the fleet on one (virtual) host: leave out --hosts")
        return EXIT_BAD_INPUT
    if a.transport == "loopback":
        err.print("[bold red]error:[/] --vm is there for SocketCAN: leave out --transport loopback (or drop --vm)")
        return EXIT_BAD_INPUT
    dest = Path(a.out or f"runs/{sc.name}-hil").resolve()
    dest.mkdir(parents=True, exist_ok=True)
    clock = a.clock or "lockstep"
    if a.clock is None:
        err.print(f"--vm: lockstep, because {VM_WHY_LOCKSTEP}", highlight=False)
    inner = [sys.executable, "-m", "hil.cli", "run", *_vm_argv(sys.argv[1:]), "--out", str(dest), "--clock", clock,
             "--transport", "socketcan"]  # fmt: skip
    forward = None
    if a.live is not None:
        # The guest's server on its own NIC, and QEMU forwarding this host's port to it: the viewer
        # connects here as to any live run.
        if ":" in a.live_host:
            err.print("[bold red]error:[/] --vm forwards the live view from an IPv4 address of this host: not --live-host "
                      f"{a.live_host}")  # fmt: skip
            return EXIT_BAD_INPUT
        port = _live_port(a) or free_ports(1)[0]
        forward = (a.live_host, port)
        inner += ["--live", str(port), "--live-host", qemu.GUEST_ADDR, "--live-url", f"ws://{a.live_host}:{port}"]
        err.print(f"live view: ws://{a.live_host}:{port} (forwarded into the VM; it opens once the guest's fleet starts)",
                  highlight=False)  # fmt: skip
    try:
        rc, _ = qemu.run(inner, cwd=Path.cwd(), rw_dirs=(dest,), forward_tcp=forward,
                       on_line=lambda ln: err.print(ln, highlight=False, markup=False))  # fmt: skip
    except qemu.VmError as e:
        err.print(f"[bold red]error:[/] {e}")
        return EXIT_BAD_INPUT
    err.print(f"--vm: the run directory is here: {dest}", highlight=False)
    return rc


def _vm_argv(argv: list[str]) -> list[str]:
    """`fleet run ...`'s own arguments for the guest: without --vm, and the options the VM run
    sets itself (--out, --clock, --transport, --live, --live-host, --live-url)."""
    args = argv[argv.index("run") + 1 :]
    out, skip = [], 0
    for k, x in enumerate(args):
        if skip:
            skip -= 1
            continue
        key = x.split("=", 1)[0]
        if key in ("--vm",):
            continue
        if key in ("--out", "--clock", "--transport", "--live-host", "--live-url"):
            skip = 0 if "=" in x else 1
            continue
        if key == "--live":
            nxt = args[k + 1] if k + 1 < len(args) else ""
            skip = 1 if "=" not in x and nxt.isdigit() else 0
            continue
        out.append(x)
    return out


def cmd_run(a: argparse.Namespace) -> int:
    from rich.live import Live

    from hil.canbus.buses import BusError
    from hil.run import fleet_run

    name = _scenario_name(a)
    sc = _impaired(_load(name), a)
    if a.no_record and a.live is not None:
        err.print("[bold red]error:[/] --live serves the recording: it cannot go with --no-record")
        return EXIT_BAD_INPUT
    if a.vm:
        return _run_in_vm(a, name, sc)
    live_port = _live_port(a)
    a.clock = a.clock or "realtime"
    _endpoint(a.gcs)
    _datum(a.datum)
    _fleet_secret(a.signing_secret_file)  # bad input stops here, before any process starts
    gcs = fleet_run.GcsOptions(a.gcs, a.datum, str(Path(a.signing_secret_file).resolve()) if a.signing_secret_file else None)
    dest = Path(a.out or f"runs/{sc.name}-hil")
    t0 = time.perf_counter()

    def shown_url(bench: fleet_run.Bench) -> str | None:
        """The live view's URL as a viewer here reaches it: the host's, for a run in the VM."""
        return bench.live_url and (a.live_url or bench.live_url)

    def view(bench: fleet_run.Bench) -> Table:
        zenoh_sec = "[bold red]INSECURE zenoh[/]" if bench.insecure else "zenoh mTLS + ACL"
        t = Table(title=f"{sc.name} on the HIL fleet ({bench.clock}, {bench.transport}, {zenoh_sec})")
        t.add_column("process")
        t.add_column("status")
        prog = bench.sim_progress()
        if prog is not None:
            fe = fleet_run.formation_error_now(sc, prog)
            rate = prog["t"] / max(time.perf_counter() - t0, 1e-9)
            t.add_row(
                "robot_sim",
                f"t = {prog['t']:.2f} / {sc.duration_s:g} s ({rate:.2f}x real time), "
                f"formation error {'-' if fe is None else f'{fe:.3f} m'}, collisions {prog['collisions']}",
            )
        if shown_url(bench):
            t.add_row("live view", shown_url(bench))
        for e in list(bench.events)[-4:]:
            t.add_row("[bold red]event[/]", e)
        for c in bench.firmwares:
            last = c.marks.get("tick", {})
            health = "running" if c.proc.poll() is None else f"exited {c.proc.returncode}"
            if last:
                health += f", tick {last['tick']}, overruns {last['overruns']}, fault {last.get('fault') or 'none'}"
            t.add_row(c.name, health)
        return t

    last_line = [0.0]
    told = [False]
    events_told = [0]

    def plain(bench: fleet_run.Bench) -> None:
        """Not on a terminal (CI, a log file): a line every LOG_EVERY_S instead of a live table,
        and a fault the moment the bench hears of it."""
        if shown_url(bench) and not told[0]:
            told[0] = True
            err.print(f"live view: {shown_url(bench)} (Foxglove / Lichtblick: Open connection)", highlight=False)
        events = list(bench.events)
        for e in events[events_told[0] :] if len(events) >= events_told[0] else events:
            err.print(f"{sc.name}: {e}", highlight=False)
        events_told[0] = len(events)
        prog = bench.sim_progress()
        if prog is None or time.perf_counter() - last_line[0] < LOG_EVERY_S:
            return
        last_line[0] = time.perf_counter()
        insecure = ", INSECURE zenoh" if bench.insecure else ""
        faults = f", robots in fault {sorted(bench.faults_seen)}" if bench.faults_seen else ""
        err.print(f"{sc.name}: t = {prog['t']:.2f} / {sc.duration_s:g} s, collisions {prog['collisions']}{faults}{insecure}",
                  highlight=False)  # fmt: skip

    try:
        with Live(console=err, refresh_per_second=4, transient=True) as live:
            show = (lambda b: live.update(view(b))) if err.is_terminal else plain
            result = fleet_run.run(
                sc, name, dest, a.clock, a.transport, on_progress=show, gcs=gcs,
                on_robot_failure=a.on_robot_failure, hosts=a.hosts, insecure=a.insecure,
                live_port=live_port, compare=a.compare, record=not a.no_record, live_host=a.live_host,
            )  # fmt: skip
    except BusError as e:
        err.print(f"[bold red]error:[/] {e}")
        return EXIT_BAD_INPUT
    rep = result.report
    if result.failure:
        err.print(f"[bold red]run failed:[/] {result.failure}")
    err.print(f"done in {time.perf_counter() - t0:.1f} s -> {dest}/report.json")
    if "metrics" in rep:
        out.print(terminal.metrics_table(rep["metrics"]))
        out.print(_safety_line(rep))
        out.print(terminal.loop_table(rep))
        if "fidelity" in rep:
            out.print(terminal.fidelity_table(rep["fidelity"]))
        out.print(terminal.recording_line(rep.get("recording")), highlight=False)
    return result.exit_code


def cmd_replay(a: argparse.Namespace) -> int:
    from hil.record import replay

    run_dir = Path(a.dir)
    dest = Path(a.out) if a.out else run_dir / "replay.gif"
    try:
        run = replay.load(run_dir)
        with Progress(TextColumn(f"[bold]replay[/] {dest.name}"), BarColumn(), TextColumn("{task.completed}/{task.total} frames"),
                      TimeElapsedColumn(), console=err, transient=True) as bar:  # fmt: skip
            task = bar.add_task("frames", total=None)
            frames = replay.render(run, dest, speed=a.speed, fps=a.fps,
                                   progress=lambda i, n: bar.update(task, completed=i + 1, total=n))  # fmt: skip
    except replay.ReplayError as e:
        err.print(f"[bold red]error:[/] {e}")
        return EXIT_BAD_INPUT
    span = run.rec.t[-1]
    err.print(f"{frames} frames ({span:.1f} s of sim time at {a.speed:g}x, {a.fps} fps) from {run.source} -> {dest}",
              highlight=False)  # fmt: skip
    return 0


def cmd_firmware(a: argparse.Namespace) -> int:
    """Build the robot's firmware config from the scenario, write it, and become the firmware
    process (exec: the process a robot runs then holds nothing of the bench)."""
    from firmware.runtime import config as fwcfg
    from hil.scenario.build import Wiring, firmware_config

    sc = _load(a.scenario)  # validated before touching any bus
    if a.robot_id not in [r.id for r in sc.robots]:
        err.print(
            f"[bold red]error:[/] --robot-id {a.robot_id}: no such robot in {sc.name} "
            f"(ids: {', '.join(str(r.id) for r in sc.robots)})"
        )
        return EXIT_BAD_INPUT
    gcs = _endpoint(a.gcs)
    datum = _datum(a.datum)
    if a.signing_key_file:
        _signing_key(a.signing_key_file)  # readable and a usable passphrase, or exit 2 now
    if a.insecure == bool(a.keys):
        err.print("[bold red]error:[/] give --keys DIR (the robot's certificate, key and the fleet CA) or --insecure")
        return EXIT_BAD_INPUT
    proto = "tcp" if a.insecure else "tls"
    tls = None
    if a.keys:
        kd = Path(a.keys).resolve()
        tls = fwcfg.ZenohTlsSection(str(kd / "ca.pem"), str(kd / f"robot{a.robot_id}.pem"), str(kd / f"robot{a.robot_id}.key"))
    wiring = Wiring(
        can_interface=a.can_interface,
        can_channel=a.can_channel,
        sensor_port=a.sensor_port,
        fleet=a.fleet,
        zenoh_listen=tuple(a.zenoh_listen or ([] if a.zenoh_mode == "client" else [f"{proto}/127.0.0.1:7447"])),
        zenoh_connect=tuple(a.zenoh_connect or []),
        zenoh_mode=a.zenoh_mode,
        zenoh_tls=tls,
        zenoh_insecure=a.insecure,
        zenoh_routers=tuple(a.zenoh_router or []),
        sensor_host=a.sensor_host,
        gcs=gcs,
        datum=(datum.lat_deg, datum.lon_deg, datum.alt_m),
        signing_key_file=str(Path(a.signing_key_file).resolve()) if a.signing_key_file else None,
        tlog=str(Path(a.tlog).resolve()) if a.tlog else None,
        stats=str(Path(a.stats).resolve()) if a.stats else None,
        **({"eds": Path(a.eds).resolve()} if a.eds else {}),
    )
    try:
        cfg = firmware_config(sc, a.robot_id, wiring, a.clock, rt_priority=a.rt_priority)
    except fwcfg.ConfigError as e:
        err.print(f"[bold red]error:[/] {e}")
        return EXIT_BAD_INPUT
    path = Path(a.config_out or f"robot{a.robot_id}.json")
    path.write_text(cfg.to_json())
    err.print(f"firmware config for robot {a.robot_id} of {sc.name} -> {path}")
    if a.write_only:
        return 0
    argv = [sys.executable, "-m", "firmware", "--config", str(path)]
    sys.stdout.flush()
    os.execv(sys.executable, argv)
    return 0  # not reached


def _endpoint(text: str) -> tuple[str, int] | None:
    """HOST:PORT, or none; exit 2 otherwise."""
    from hil.run.fleet_run import parse_endpoint

    try:
        return parse_endpoint(text)
    except ValueError as e:
        err.print(f"[bold red]error:[/] {e}")
        sys.exit(EXIT_BAD_INPUT)


def _datum(text: str) -> Datum:
    try:
        return parse_datum(text)
    except ValueError as e:
        err.print(f"[bold red]error:[/] --datum: {e}")
        sys.exit(EXIT_BAD_INPUT)


def _signing_key(path: str | None) -> bytes | None:
    """The passphrase in a file (not on the command line, where `ps` shows it) -> the key."""
    from firmware.gcs.signing import key_from_passphrase

    if path is None:
        return None
    try:
        return key_from_passphrase(Path(path).read_text().strip())
    except (OSError, ValueError, UnicodeEncodeError) as e:
        err.print(f"[bold red]error:[/] --signing-key-file {path}: {e}")
        sys.exit(EXIT_BAD_INPUT)


def cmd_keys(a: argparse.Namespace) -> int:
    """A CA, every robot's (and router's) certificate and key, the MAVLink fleet secret and
    each robot's signing passphrase, for a real fleet (hil.net.keys)."""
    from hil.net import keys

    ids = _id_list(a.robots)
    robot_addr: dict[int, list[str]] = {}
    router_addr: dict[int, list[str]] = {}
    for text, table, what in [*((t, robot_addr, "--address") for t in a.address or []),
                              *((t, router_addr, "--router") for t in a.router or [])]:  # fmt: skip
        who, _, addrs = text.partition("=")
        if not who.isdigit() or not addrs:
            err.print(f"[bold red]error:[/] {what} {text!r}: wants ID=ADDR[,ADDR...] (e.g. 1=10.0.0.11,robot1.local)")
            return EXIT_BAD_INPUT
        table[int(who)] = addrs.split(",")
    if unknown := sorted(set(robot_addr) - set(ids)):
        err.print(f"[bold red]error:[/] --address for robot {unknown[0]}, which is not in --robots")
        return EXIT_BAD_INPUT
    dest = Path(a.out)
    try:
        fk = keys.make(dest, a.fleet, ids, {i: robot_addr.get(i, ["127.0.0.1"]) for i in ids}, router_addr, purpose="fleet")
    except keys.KeysError as e:
        err.print(f"[bold red]error:[/] {e}")
        return EXIT_BAD_INPUT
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


def _id_list(text: str) -> list[int]:
    """1,2,5 or 1-4 -> ids; exit 2 otherwise."""
    ids: list[int] = []
    try:
        for part in text.split(","):
            lo, _, hi = part.partition("-")
            ids.extend(range(int(lo), int(hi or lo) + 1))
    except ValueError:
        err.print(f"[bold red]error:[/] --robots {text!r}: wants ids such as 1-4 or 1,2,5")
        sys.exit(EXIT_BAD_INPUT)
    if not ids or len(set(ids)) != len(ids) or min(ids) < 0 or max(ids) > 254:
        err.print(f"[bold red]error:[/] --robots {text!r}: distinct ids 0..254 (MAVLink sysid = id + 1)")
        sys.exit(EXIT_BAD_INPUT)
    return ids


def _fleet_secret(path: str | None) -> str | None:
    """The fleet's MAVLink signing secret from a file (`fleet keys` writes fleet.secret)."""
    if path is None:
        return None
    try:
        secret = Path(path).read_text().strip()
        robot_passphrase(secret, 0)  # refuses an empty one
    except (OSError, ValueError, UnicodeDecodeError) as e:
        err.print(f"[bold red]error:[/] --signing-secret-file {path}: {e}")
        sys.exit(EXIT_BAD_INPUT)
    return secret


def cmd_gcs(a: argparse.Namespace) -> int:
    from hil.cli import gcs_cli

    if a.signing_key_file and a.signing_secret_file:
        err.print("[bold red]error:[/] --signing-key-file (one key) or --signing-secret-file (a key per vehicle), not both")
        return EXIT_BAD_INPUT
    return gcs_cli.main(a.connect, _signing_key(a.signing_key_file), a.wait, a.action, _fleet_secret(a.signing_secret_file))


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
        err.print(f"[bold red]error:[/] {e}")
        return EXIT_BAD_INPUT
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


def cmd_network_table(a: argparse.Namespace) -> int:
    from hil.perf import network_table

    names = a.scenario or None
    for n in names or []:
        _load(n)  # bad names exit 2 now
    with err.status("running") as status:
        res = network_table.run(Path(a.out), a.loss, a.delay_ms, a.jitter_ms, a.seed, a.hil, names, progress=status.update)
    out.print(network_table.markdown(res), markup=False, highlight=False, soft_wrap=True)
    err.print(f"-> {a.out}/network.json")
    failed = [f"{n} {k}" for n, runs in res["runs"].items() for k, r in runs.items() if r.get("failure")]
    if failed:
        err.print(f"[bold red]failed:[/] {', '.join(failed)}")
    return 1 if failed else 0


def cmd_bench_scale(a: argparse.Namespace) -> int:
    """`fleet bench --robots 2,4,...`: the scaling figures (hil.perf.scale_bench)."""
    from hil.perf import scale_bench

    robots = _id_list(a.robots)
    if any(not 2 <= n <= 64 for n in robots):
        err.print("[bold red]error:[/] --robots: fleet sizes between 2 and 64, e.g. 2,4,8,16,32")
        return EXIT_BAD_INPUT
    if a.realtime_s < 0 or a.lockstep_s < 0 or a.realtime_s + a.lockstep_s == 0:
        err.print("[bold red]error:[/] --realtime-s and --lockstep-s: seconds of sim time >= 0, not both 0")
        return EXIT_BAD_INPUT
    dest = Path(a.out)
    dest.mkdir(parents=True, exist_ok=True)
    with err.status("benchmarking") as status:
        res = scale_bench.run(dest, robots, a.realtime_s, a.lockstep_s, progress=lambda m: status.update(m))
    # Seven short columns: it reads at 80 columns; bench.md has every figure.
    t = Table(title=f"HIL fleet scaling (scale-N), {res['machine']['cpus']} CPUs")
    for col in ("robots", "RT overruns %", "RT p99 \\[ms]", "CPU/tick \\[ms]", "lockstep", "start \\[s]", "RSS \\[MiB]"):
        t.add_column(col, justify="right")
    f = scale_bench.figure
    for r in res["summary"]:
        t.add_row(
            str(r["robots"]),
            "failed" if r["rt_failure"] else f(r["rt_overrun_pct"], 3),
            f(r["rt_period_error_p99_ms"]),
            f(r["rt_cpu_per_robot_tick_ms"] or r["ls_cpu_per_robot_tick_ms"]),
            "failed" if r["ls_failure"] else f(r["ls_speed"], 2, "x"),
            f(r["startup_s"], 1),
            f(r["firmware_rss_mib"], 0),
        )
    out.print(t)
    for r in res["summary"]:
        for clock in ("rt", "ls"):
            if r[f"{clock}_failure"]:
                err.print(f"scale-{r['robots']} {'realtime' if clock == 'rt' else 'lockstep'}: {r[f'{clock}_failure']}")
    err.print(f"-> {dest}/bench.json, bench.png, bench.md")
    return 0


def _per_robot(values: dict[str, float] | None) -> str:
    """One line per robot ("robot 1: 5.52"), not a JSON string."""
    return "\n".join(f"robot {k}: {v:.2f}" for k, v in (values or {}).items()) or "-"


def cmd_bench(a: argparse.Namespace) -> int:
    from hil.perf import timing

    if a.robots:
        return cmd_bench_scale(a)
    dest = Path(a.out)
    with err.status("benchmarking") as status:
        res = timing.run(dest, a.scenario, progress=lambda m: status.update(m))
    t = Table("figure", "realtime", "lockstep", title=f"HIL fleet timing: {a.scenario}, {res['machine']['cpus']} CPUs")
    rt, ls = res["realtime"], res["lockstep"]

    def g(e: dict, *keys: str) -> str:
        v: object = e
        for k in keys:
            v = v.get(k) if isinstance(v, dict) else None
        return "-" if v is None else (f"{v:.4g}" if isinstance(v, float) else str(v))

    t.add_row("loop overruns", f"{g(rt, 'loop', 'overruns')} ({g(rt, 'loop', 'overrun_pct')} %)", "n/a (no deadlines)")
    t.add_row("period error p99, worst robot \\[ms]", g(rt, "loop", "period_error_p99_ms_worst_robot"), "n/a")
    t.add_row("period error max \\[ms]", g(rt, "loop", "period_error_max_ms"), "n/a")
    t.add_row(
        "compute p99, worst robot \\[ms]",
        g(rt, "loop", "compute_p99_ms_worst_robot"),
        g(ls, "loop", "compute_p99_ms_worst_robot"),
    )
    t.add_row("speed (sim s per wall s)", g(rt, "realtime_factor"), g(ls, "realtime_factor"))
    t.add_row(
        "CAN bus load per robot bus \\[%]",
        _per_robot(rt.get("can_bus_load_pct")),
        _per_robot(ls.get("can_bus_load_pct")),
    )
    t.add_row("formation error RMS \\[m]", g(rt, "formation_error_rms_m"), g(ls, "formation_error_rms_m"))
    t.add_row("recording, bench CPU per tick \\[us]", g(rt, "recording_cpu_per_tick_us"), g(ls, "recording_cpu_per_tick_us"))
    pf = rt.get("platform") or {}
    t.add_row(
        f"platform probe (FIFO {pf.get('probe_sched_fifo_priority', '-')}, does nothing): overruns",
        f"{g(pf, 'probe_overruns')} ({g(pf, 'probe_overrun_pct')} %), max late {g(pf, 'probe_late_max_ms')} ms, "
        f"steal {g(pf, 'steal_ms')} ms",
        "n/a",
    )
    t.add_row(
        "firmware stalls > 10 ms / seen by the probe too",
        f"{g(pf, 'firmware_stalls_over_10ms')} / {g(pf, 'of_which_probe_stalled_too')}",
        "n/a",
    )
    t.add_row(
        "failure / drive faults",
        f"{rt['failure'] or '-'} / {rt.get('sim_faults') or '-'}",
        f"{ls['failure'] or '-'} / {ls.get('sim_faults') or '-'}",
    )
    out.print(t)
    err.print(f"-> {dest}/bench.json")
    return 0 if not (rt["failure"] or ls["failure"]) else 1


def cmd_soak(a: argparse.Namespace) -> int:
    """`fleet soak`: a long realtime run sampled every minute, or --runs N back to back (hil.perf.soak)."""
    from hil.canbus.buses import BusError
    from hil.perf import soak
    from hil.run import fleet_run

    name = _scenario_name(a)
    sc = _load(name)
    if a.runs is not None and a.runs < 1:
        err.print("[bold red]error:[/] --runs: at least 1")
        return EXIT_BAD_INPUT
    if a.sample_every <= 0:
        err.print("[bold red]error:[/] --sample-every: seconds > 0")
        return EXIT_BAD_INPUT
    try:
        sc = scenario.with_duration(sc, a.duration)
    except scenario.ScenarioError as e:
        err.print(f"[bold red]error:[/] {e}")
        return EXIT_BAD_INPUT
    _endpoint(a.gcs)
    dest = Path(a.out or f"runs/soak-{sc.name}")
    opts = {"gcs": fleet_run.GcsOptions(a.gcs), "insecure": a.insecure, "record": not a.no_record, "transport": a.transport}
    try:
        if a.runs is not None:
            t = Table(title=f"fleet soak: {sc.name} x {a.runs}, realtime ({sc.duration_s:g} s each)")
            for col in ("run", "exit", "overruns max %", "p99 max \\[ms]", "CPU/robot-tick \\[ms]", "steal %", "within targets"):
                t.add_column(col, justify="right")

            def row(k: int, r: dict[str, Any]) -> None:
                cpu = "-" if r["cpu_per_robot_tick_ms"] is None else f"{r['cpu_per_robot_tick_ms']:.2f}"
                steal = "-" if r["host_steal_pct"] is None else f"{r['host_steal_pct']:.1f}"
                cells = [str(k), str(r["exit_code"]), f"{r['overrun_pct_max']:.3f}", f"{r['period_error_p99_ms_max']:.2f}",
                         cpu, steal, "yes" if r["within_targets"] else "NO"]  # fmt: skip
                t.add_row(*cells)
                err.print(f"run {k}/{a.runs}: exit {r['exit_code']}, overruns max {r['overrun_pct_max']:.3f} %, "
                          f"p99 max {r['period_error_p99_ms_max']:.2f} ms" + (f", {r['failure']}" if r["failure"] else ""),
                          highlight=False)  # fmt: skip

            doc = soak.runs(sc, name, dest, a.runs, progress=row, **opts)
            out.print(t)
            err.print(f"{doc['passed']} of {doc['of']} runs passed, {doc['within_targets']} within the loop targets "
                      f"(overruns <= {soak.OVERRUN_PCT_MAX} %, p99 <= {1e3 * soak.PERIOD_P99_MAX_S:g} ms) -> {dest}/runs.json",
                      highlight=False)  # fmt: skip
            return 0 if doc["passed"] == doc["of"] else 1

        def sampled(smp: dict[str, Any]) -> None:
            rss = max((p["rss_mib"] or 0.0) for p in smp["processes"].values())
            over = sum((lp.get("overruns") or 0) for lp in smp["loops"].values())
            err.print(f"soak {sc.name}: {smp['uptime_s'] / 60:.1f} / {sc.duration_s / 60:.1f} min, largest RSS {rss:.1f} MiB, "
                      f"overruns so far {over}", highlight=False)  # fmt: skip

        doc = soak.soak(sc, name, dest, a.sample_every, progress=sampled, **opts)
    except BusError as e:
        err.print(f"[bold red]error:[/] {e}")
        return EXIT_BAD_INPUT
    v = doc["verdicts"]
    t = Table(title=f"fleet soak: {sc.name}, {sc.duration_s / 60:.0f} min realtime, {len(doc['samples'])} samples")
    t.add_column("process")
    t.add_column("RssAnon at reference \\[MiB]", justify="right")
    t.add_column("at end \\[MiB]", justify="right")
    t.add_column("flat", justify="right")
    for proc, r in (v.get("rss") or {}).items():
        t.add_row(proc, f"{r['reference_mib']:.1f}", f"{r['end_mib']:.1f}", "yes" if r["flat"] else "NO")
    out.print(t)
    for rid, c in (v.get("checkpoint") or {}).items():
        out.print(
            f"robot {rid}: checkpoint p99 {c['first_p99_ms']:.2f} ms in the first window, {c['last_p99_ms']:.2f} ms in the last"
        )
    if doc["failure"]:
        err.print(f"[bold red]run failed:[/] {doc['failure']}")
    err.print(f"-> {dest}/soak.json, soak.csv, soak.png")
    flat = v.get("rss_flat", False) and v.get("checkpoint_flat", True)
    return doc["exit_code"] or (0 if flat else 1)


def cmd_flood(a: argparse.Namespace) -> int:
    """The same realtime run clean and flooded (hil.perf.flood_bench): the loop's deadlines and memory."""
    from hil.perf import flood_bench

    sc = _load(a.scenario)
    kinds = tuple(a.kind or flood_bench.KINDS)
    if bad := [k for k in kinds if k not in flood_bench.KINDS]:
        err.print(f"[bold red]error:[/] --kind {bad[0]!r}: one of {', '.join(flood_bench.KINDS)}")
        return EXIT_BAD_INPUT
    if a.count < 1 or not 0 <= a.start_s < sc.duration_s:
        err.print(f"[bold red]error:[/] --count >= 1 and --start-s within the scenario's {sc.duration_s:g} s")
        return EXIT_BAD_INPUT
    dest = Path(a.out)
    results = {}
    for label, ks in (("clean", ()), ("flooded", kinds)):
        err.print(f"{label}: {sc.name}, realtime{', floods ' + ', '.join(ks) + f' x {a.count}' if ks else ''} ...")
        results[label] = flood_bench.run(sc, a.scenario, dest / label, ks, a.count, a.start_s, a.insecure)
    (dest / "flood.json").write_text(json.dumps(results, indent=1) + "\n")
    for f in results["flooded"]["floods"]:
        out.print(f"flood {f['kind']}: {f.get('sent', 0)} sent in {f.get('seconds', '-')} s {f.get('error', '')}")
    t = Table("robot", "run", "overruns", "period err p99 \\[ms]", "compute p99 \\[ms]", "RSS growth \\[KiB]", "refused", "fault")
    for rid in results["clean"]["robots"]:
        for label in ("clean", "flooded"):
            r = results[label]["robots"].get(rid, {})
            ms = lambda v: "-" if v is None else f"{v:.3f}"  # noqa: E731
            t.add_row(rid, label, str(r.get("overruns")), ms(r.get("period_error_p99_ms")), ms(r.get("compute_p99_ms")),
                      str(r.get("rss_growth_kib", "-")), str(r.get("zenoh_refused")), str(r.get("fault") or "-"))  # fmt: skip
    out.print(t)
    for label in ("clean", "flooded"):
        r = results[label]
        out.print(
            f"{label}: formation error RMS {r['formation_error_rms_m']}, collisions {r['collisions']}, failure {r['failure']}"
        )
    err.print(f"-> {dest}/flood.json")
    return 0


def cmd_bench_security(a: argparse.Namespace) -> int:
    """Neighbour latency and CPU, plain tcp against mutual TLS + ACL (hil.perf.security_bench)."""
    from hil.perf import security_bench

    if a.messages < 10 or not 0 < a.rate <= 1000:
        err.print("[bold red]error:[/] --messages >= 10 and --rate in (0, 1000] Hz")
        return EXIT_BAD_INPUT
    rows = []
    for secure in (False, True):
        err.print(f"{'mutual TLS + ACL' if secure else 'plain tcp'}: {a.messages} states at {a.rate:g} Hz, echoed ...")
        rows.append(security_bench.measure(secure, a.messages, a.rate))
    t = Table(
        "zenoh", "round trips", "one way p50 \\[us]", "one way p99 \\[us]", "CPU \\[% of a core] (sender, echo), 10 ms polls"
    )
    for r in rows:
        cpu = ", ".join(f"{c:.1f}" for c in r["cpu_pct"] if c is not None)
        p50, p99 = r["one_way_p50_us"], r["one_way_p99_us"]
        t.add_row(r["zenoh"], str(r["messages"]), "-" if p50 is None else f"{p50:.0f}", "-" if p99 is None else f"{p99:.0f}", cpu)
    out.print(t)
    if a.out:
        Path(a.out).parent.mkdir(parents=True, exist_ok=True)
        Path(a.out).write_text(json.dumps(rows, indent=1) + "\n")
    return 0


def cmd_vm(a: argparse.Namespace) -> int:
    from hil.vm.qemu import qemu

    try:
        if a.action == "setup":
            qemu.setup(log=lambda m: err.print(f"[vm] {m}"))
            err.print(f"VM ready: kernel {qemu.kernel()}")
            return 0
        if not a.command:
            err.print("[bold red]error:[/] give the command to run after --, e.g. `fleet vm run -- ip link`")
            return EXIT_BAD_INPUT
        rc, text = qemu.run(a.command, cwd=Path.cwd())
        sys.stdout.write(text)
        return rc
    except qemu.VmError as e:
        err.print(f"[bold red]error:[/] {e}")
        return EXIT_BAD_INPUT


def _gcs_options(s: argparse.ArgumentParser, fleet: bool) -> None:
    lat, lon, alt = DEFAULT_DATUM
    s.add_argument("--datum", default=f"{lat},{lon},{alt}", help="LAT,LON,ALT of the local frame's origin (default %(default)s)")
    if fleet:
        s.add_argument(
            "--signing-secret-file",
            help="file holding the fleet's MAVLink signing secret (`fleet keys` fleet.secret): each robot signs with its "
            "own key derived from it; unsigned, badly signed and replayed messages are then refused",
        )  # fmt: skip
    else:
        s.add_argument(
            "--signing-key-file",
            help="file holding this robot's MAVLink 2 signing passphrase (`fleet keys` robot<ID>.mavlink; key = SHA-256 "
            "of it, as MAVProxy's `signing setup`); unsigned, badly signed and replayed messages are then refused",
        )  # fmt: skip


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="fleet", description="consensus-fleet: leader-follower robot fleet bench")
    sub = p.add_subparsers(dest="command", required=True)
    s = sub.add_parser("scenarios", help="list the built-in scenarios")
    s.set_defaults(func=cmd_scenarios)
    s = sub.add_parser("sim", help="run a scenario in the in-process reference engine")
    s.add_argument("scenario", help="built-in name (see `fleet scenarios`) or path to a .toml file")
    s.add_argument("--out", help="output directory (default runs/<name>-sim)")
    _live_option(s)
    _network_options(s)
    s.set_defaults(func=cmd_sim)
    s = sub.add_parser("reproduce", help="run the paper's experiments and compare with its numbers")
    s.add_argument("--out", default="runs/reproduce", help="output directory (default runs/reproduce)")
    s.set_defaults(func=cmd_reproduce)
    s = sub.add_parser("run", help="run a scenario on the HIL fleet: real processes, CAN, zenoh, MAVLink")
    s.add_argument("scenario", help="built-in name or path to a .toml file")
    s.add_argument("--out", help="output directory (default runs/<name>-hil)")
    s.add_argument("--clock", choices=("realtime", "lockstep"), help="default realtime (with --vm: lockstep)")
    s.add_argument("--transport", choices=("auto", "socketcan", "loopback"), default="auto")
    s.add_argument(
        "--hosts", type=int, default=0, metavar="N",
        help="robots on N hosts: network namespaces, a zenoh router each, joined by bridges (root; docs: hosts.md)",
    )  # fmt: skip
    s.add_argument("--gcs", default="127.0.0.1:14550", help="ground station HOST:PORT for every robot's MAVLink, or none")
    s.add_argument(
        "--on-robot-failure", choices=("continue", "stop"), default="continue",
        help="a robot whose firmware dies leaves the fleet and the run goes on (continue, default), or the run ends (stop)",
    )  # fmt: skip
    s.add_argument(
        "--insecure", action="store_true",
        help="plain, unauthenticated zenoh: no per-run CA, certificates or access control (said in the live view and report)",
    )  # fmt: skip
    _live_option(s)
    s.add_argument("--compare", action="store_true", help="also run the reference engine: report.json 'fidelity', fidelity.png")
    s.add_argument("--no-record", action="store_true", help="no run.mcap (docs: recordings.md, what recording costs)")
    s.add_argument(
        "--vm", action="store_true",
        help="run it in the QEMU VM on SocketCAN vcan (lockstep unless --clock says; the run directory comes back here)",
    )  # fmt: skip
    _gcs_options(s, fleet=True)
    _network_options(s)
    s.set_defaults(func=cmd_run)
    s = sub.add_parser("replay", help="an animation (GIF, MP4) of a run from its recording or trajectories.csv")
    s.add_argument("dir", help="the run's directory (fleet sim / fleet run --out)")
    s.add_argument("--out", help="the animation: .gif (Pillow) or .mp4 (needs ffmpeg); default DIR/replay.gif")
    s.add_argument("--speed", type=float, default=1.0, help="sim seconds per second of animation (default %(default)s)")
    s.add_argument("--fps", type=int, default=15, help="frames per second (default %(default)s)")
    s.set_defaults(func=cmd_replay)
    s = sub.add_parser("firmware", help="one robot's firmware process (what a real robot runs)")
    s.add_argument("--robot-id", type=int, required=True, help="which robot of the scenario this firmware is")
    s.add_argument("--scenario", required=True, help="gives the robot's controller, gains, neighbours")
    s.add_argument("--can-interface", default="socketcan", help="python-can interface (socketcan, cfloop)")
    s.add_argument("--can-channel", default="can0", help="the SocketCAN interface of its drives")
    s.add_argument("--clock", choices=("realtime", "lockstep"), default="realtime")
    s.add_argument("--sensor-port", type=int, default=14600, help="UDP port of the MAVLink sensor link on 127.0.0.1")
    s.add_argument("--fleet", default="default", help="zenoh key prefix fleet/<fleet>/...")
    s.add_argument("--zenoh-listen", action="append", help="zenoh endpoint to listen on (default tcp/127.0.0.1:7447)")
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
    s.add_argument("--gcs", default="127.0.0.1:14550", help="ground station HOST:PORT the vehicle's MAVLink goes to, or none")
    s.add_argument("--tlog", help="record the ground-station MAVLink traffic to this .tlog file")
    s.add_argument("--config-out", help="where to write the firmware config (default robot<ID>.json here)")
    s.add_argument(
        "--write-only", action="store_true", help="write the config and exit; run it with `python -m firmware --config FILE`"
    )
    _gcs_options(s, fleet=False)
    s.set_defaults(func=cmd_firmware)
    s = sub.add_parser(
        "gcs",
        help="a terminal ground station: list the fleet's vehicles, arm, set modes, send goals and missions",
        description="Actions: list | watch | arm ROBOT|all | disarm ROBOT|all | mode ROBOT|all hold|formation|guided | "
        "goal ROBOT EAST NORTH | mission ROBOT E,N [E,N ...] | params ROBOT | set ROBOT NAME VALUE. "
        "No action: interactive. ROBOT is the scenario's robot id (MAVLink sysid = id + 1); "
        "positions in metres, x east, y north.",
    )
    s.add_argument("action", nargs="*", help="the action and its arguments (none: interactive)")
    s.add_argument("--connect", default="udpin:127.0.0.1:14550", help="pymavlink connection string (default %(default)s)")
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
    s.add_argument("action", choices=("up", "down"))
    s.add_argument("count", type=int, nargs="?", default=4, help="how many: vcan0 .. vcan<count-1>")
    s.set_defaults(func=cmd_vcan)
    s = sub.add_parser(
        "network-table",
        help="every built-in and scale-16, ideal vs impaired network, both engines: the table of docs/networks.md",
    )
    s.add_argument("--out", default="runs/network-table", help="output directory")
    s.add_argument("--hil", action="store_true", help="also on the HIL fleet in lockstep (long: about 20 min here)")
    s.add_argument("--scenario", action="append", help="only these (repeatable); default every built-in and scale-16")
    s.add_argument("--loss", type=float, default=0.2, help="the impaired network's loss probability")
    s.add_argument("--delay-ms", type=float, default=50.0, help="... its latency [ms]")
    s.add_argument("--jitter-ms", type=float, default=10.0, help="... its jitter [ms]")
    s.add_argument("--seed", type=int, default=1, help="... the seed of its losses")
    s.set_defaults(func=cmd_network_table)
    s = sub.add_parser("hosts", help="list or remove the namespaces and links of --hosts runs whose bench is gone")
    s.add_argument("action", choices=("list", "clean"))
    s.set_defaults(func=cmd_hosts)
    s = sub.add_parser("bench", help="measure the HIL fleet: realtime loop health, lockstep speed, CAN load; --robots: scaling")
    s.add_argument("--scenario", default="square", help="built-in name or .toml file")
    s.add_argument("--out", default="runs/bench", help="output directory")
    s.add_argument(
        "--robots", help="fleet sizes, e.g. 2,4,8,16,32: the generated scale-N scenario at each (docs: benchmarks.md, Scale)"
    )
    s.add_argument("--realtime-s", type=float, default=20.0, help="with --robots: sim seconds of each realtime run (0: none)")
    s.add_argument("--lockstep-s", type=float, default=10.0, help="with --robots: sim seconds of each lockstep run (0: none)")
    s.set_defaults(func=cmd_bench)
    s = sub.add_parser(
        "soak", help="the HIL fleet for a long time (RSS and loop figures per minute, a plot), or N runs back to back"
    )
    s.add_argument("scenario", nargs="?", default="square", help="built-in name or .toml file (default square)")
    s.add_argument("--robots", type=int, metavar="N", help="with the scenario `scale`: the generated fleet's size")
    s.add_argument("--duration", type=float, metavar="S", help="seconds of each run (default: the scenario's duration_s)")
    s.add_argument("--runs", type=int, metavar="N", help="N runs back to back instead of one long one, each judged")
    s.add_argument("--sample-every", type=float, default=60.0, metavar="S", help="seconds between samples (default 60)")
    s.add_argument("--out", help="output directory (default runs/soak-<name>)")
    s.add_argument("--transport", choices=("auto", "socketcan", "loopback"), default="auto")
    s.add_argument("--gcs", default="127.0.0.1:14550", help="ground station HOST:PORT, or none")
    s.add_argument("--insecure", action="store_true", help="plain zenoh (no mutual TLS)")
    s.add_argument("--no-record", action="store_true", help="no run.mcap")
    s.set_defaults(func=cmd_soak)
    s = sub.add_parser("flood", help="a realtime run clean and flooded (zenoh, GCS, sensor link, CAN): deadlines, memory")
    s.add_argument("--scenario", default="square", help="built-in name or .toml file")
    s.add_argument("--out", default="runs/flood", help="output directory")
    s.add_argument("--kind", action="append", help="zenoh, gcs, sensor or can (repeatable; default all four at once)")
    s.add_argument("--count", type=int, default=100_000, help="messages per flood (default %(default)s)")
    s.add_argument("--start-s", type=float, default=5.0, help="sim time the floods start at (default %(default)s)")
    s.add_argument("--insecure", action="store_true", help="plain zenoh: the zenoh flood then reaches the robots")
    s.set_defaults(func=cmd_flood)
    s = sub.add_parser("bench-security", help="neighbour latency p50/p99 and CPU: plain zenoh against mutual TLS + ACL")
    s.add_argument("--messages", type=int, default=3000, help="neighbour states sent per configuration")
    s.add_argument("--rate", type=float, default=100.0, help="states per second (default %(default)s, the loop's rate)")
    s.add_argument("--out", default="runs/bench-security.json", help="the result file (JSON)")
    s.set_defaults(func=cmd_bench_security)
    s = sub.add_parser("vm", help="a QEMU VM with SocketCAN for kernels without it (setup, or run a command)")
    s.add_argument("action", choices=("setup", "run"))
    s.add_argument("command", nargs=argparse.REMAINDER, help="after --: the command to run in the VM (vcan0..vcan3 up)")
    s.set_defaults(func=cmd_vm)
    return p


def main(argv: list[str] | None = None) -> int:
    a = parser().parse_args(argv)
    prof = os.environ.get("CF_PROFILE_DIR")  # developer aid: profile every bench process
    if prof:
        import cProfile

        path = Path(prof) / f"{a.command}-{os.getpid()}.prof"
        return int(cProfile.runctx("a.func(a)", globals(), {"a": a}, str(path)) or 0)
    return int(a.func(a))


if __name__ == "__main__":
    sys.exit(main())
