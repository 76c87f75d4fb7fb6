"""What every ``fleet`` command shares: the consoles, the one bad-input error (``UsageError``: the
entry point prints it and exits 2, before anything has started), and the argument helpers and
option groups more than one command takes."""

from __future__ import annotations

import argparse
import errno
import ipaddress
import socket
from pathlib import Path

from rich.console import Console

from firmware.gcs.datum import DEFAULT_DATUM, Datum, parse_datum
from firmware.gcs.signing import robot_passphrase
from firmware.runtime import exits
from hil import scenario
from hil.record import run_mcap

EXIT_BAD_INPUT = exits.EXIT_BAD_INPUT  # the firmware's convention: bad input is 2
EXIT_INTERRUPTED = 130  # as a shell reports a command ended by Ctrl-C

err = Console(stderr=True)
out = Console()


class UsageError(Exception):
    """Input a command cannot take (a bad flag or file): its message says which and why. A bad
    scenario raises the loader's own ScenarioError, which the entry point takes the same way."""


def scenario_name(a: argparse.Namespace) -> str:
    """The scenario argument, with `scale --robots N` spelled as the generated `scale-N`."""
    robots = getattr(a, "robots", None)
    if a.scenario == "scale":
        if robots is None:
            raise UsageError("scale: say how many robots with --robots N (2-64), or name it scale-N")
        return f"scale-{robots}"
    if robots is not None:
        raise UsageError(f"--robots N is for the generated scenario `scale`, not {a.scenario!r}")
    return str(a.scenario)


def impaired(sc: scenario.Scenario, a: argparse.Namespace) -> scenario.Scenario:
    """--duration; --loss/--delay-ms/--jitter-ms/--seed over the scenario's [network]; --no-safety."""
    sc = scenario.with_duration(sc, getattr(a, "duration", None))
    sc = scenario.with_network(sc, a.loss, a.delay_ms, a.jitter_ms, a.seed)
    return scenario.without_safety(sc) if a.no_safety else sc


def network_options(s: argparse.ArgumentParser) -> None:
    s.add_argument("--robots", type=int, metavar="N", help="with the scenario `scale`: the generated fleet's size, 2-64")
    s.add_argument("--duration", type=float, metavar="S", help="simulated seconds to run (default: the scenario's duration_s)")
    g = s.add_argument_group("network impairment (over the scenario's [network]; docs: networks.md)")
    g.add_argument("--loss", type=float, help="probability a neighbour message is lost, 0..1")
    g.add_argument("--delay-ms", type=float, help="latency of every neighbour message [ms]")
    g.add_argument("--jitter-ms", type=float, help="extra latency, uniform in [0, J] per message [ms]")
    g.add_argument("--seed", type=int, help="seed of the losses and jitter (same seed, same messages lost)")
    s.add_argument("--no-safety", action="store_true", help="turn every robot's safety layer off (docs: safety.md), to compare")


LIVE_DEFAULT_PORT = 8765  # Foxglove's and Lichtblick's default for a WebSocket connection


def check_live_port(a: argparse.Namespace) -> int | None:
    """--live's port, checked free on --live-host before anything starts (0: any free port)."""
    port = getattr(a, "live", None)
    if port is None:
        return None
    host = a.live_host
    try:
        addr = ipaddress.ip_address(host)
    except ValueError:
        raise UsageError(f"--live-host {host}: an interface's IP address (127.0.0.1, 0.0.0.0, ::1, ...)") from None
    if not 0 <= port <= 65535:
        raise UsageError(f"--live {port}: a TCP port is 0-65535")
    # Port 0 too: the address must be one of this machine's.
    with socket.socket(socket.AF_INET6 if addr.version == 6 else socket.AF_INET) as s:
        try:
            s.bind((host, port))
        except OSError as e:
            if e.errno == errno.EADDRNOTAVAIL:
                raise UsageError(f"--live-host {host}: not an address of this machine ({e.strerror})") from None
            raise UsageError(f"--live {port}: {host}:{port} is taken ({e.strerror}); give another port, or 0") from None
    if not addr.is_loopback and not a.live_url:
        err.print(f"[yellow]warning:[/] live view on {host}: whoever reaches that interface can watch the run "
                  "(the WebSocket has no authentication)")  # fmt: skip
    return int(port)


def live_option(s: argparse.ArgumentParser) -> None:
    s.add_argument(
        "--live", nargs="?", type=int, const=LIVE_DEFAULT_PORT, metavar="PORT",
        help=f"serve the recording's channels live on ws://127.0.0.1:PORT (default {LIVE_DEFAULT_PORT}; 0: any free port)",
    )  # fmt: skip
    s.add_argument("--live-host", default=run_mcap.LIVE_HOST, metavar="ADDR",
                   help="the live view's interface (default 127.0.0.1, this machine only; 0.0.0.0: every interface)")  # fmt: skip
    # `fleet run --vm` tells the guest the URL a viewer uses on the host (QEMU forwards it there):
    # the guest's own address would only mislead.
    s.add_argument("--live-url", help=argparse.SUPPRESS)


def safety_line(rep: dict) -> str:
    """One line on what the safety layer did (report.json "safety" has the spans)."""
    if "safety" not in rep:
        return "safety layer: off"
    busy = {rid: s for rid, s in rep["safety"].items() if s["active_ticks"]}
    if not busy:
        return "safety layer: on, never had to act"
    parts = ", ".join(f"robot {rid} {s['active_s']:.2f} s in {len(s['spans'])} spans" for rid, s in busy.items())
    return f"safety layer: acted on {parts}"


def fmt(x: float | None, nd: int = 4) -> str:
    return "-" if x is None else f"{x:.{nd}f}"


def endpoint_arg(text: str) -> tuple[str, int] | None:
    """HOST:PORT, or none; exit 2 otherwise."""
    from hil.run.options import parse_endpoint

    try:
        return parse_endpoint(text)
    except ValueError as e:
        raise UsageError(str(e)) from None


def datum_arg(text: str) -> Datum:
    try:
        return parse_datum(text)
    except ValueError as e:
        raise UsageError(f"--datum: {e}") from None


def signing_key_arg(path: str | None) -> bytes | None:
    """The passphrase in a file (not on the command line, where `ps` shows it) -> the key."""
    from firmware.gcs.signing import key_from_passphrase

    if path is None:
        return None
    try:
        return key_from_passphrase(Path(path).read_text().strip())
    except (OSError, ValueError, UnicodeEncodeError) as e:
        raise UsageError(f"--signing-key-file {path}: {e}") from None


def id_list_arg(text: str) -> list[int]:
    """1,2,5 or 1-4 -> ids; exit 2 otherwise."""
    ids: list[int] = []
    try:
        for part in text.split(","):
            lo, _, hi = part.partition("-")
            ids.extend(range(int(lo), int(hi or lo) + 1))
    except ValueError:
        raise UsageError(f"--robots {text!r}: wants ids such as 1-4 or 1,2,5") from None
    if not ids or len(set(ids)) != len(ids) or min(ids) < 0 or max(ids) > 254:
        raise UsageError(f"--robots {text!r}: distinct ids 0..254 (MAVLink sysid = id + 1)")
    return ids


def fleet_secret_arg(path: str | None) -> str | None:
    """The fleet's MAVLink signing secret from a file (`fleet keys` writes fleet.secret)."""
    if path is None:
        return None
    try:
        secret = Path(path).read_text().strip()
        robot_passphrase(secret, 0)  # refuses an empty one
    except (OSError, ValueError, UnicodeDecodeError) as e:
        raise UsageError(f"--signing-secret-file {path}: {e}") from None
    return secret


def gcs_options(s: argparse.ArgumentParser, fleet: bool) -> None:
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
