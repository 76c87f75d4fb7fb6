"""`fleet gcs`: a terminal ground station for the fleet, for users without QGroundControl.

    fleet gcs                       interactive: the vehicle table, then a prompt
    fleet gcs list | watch          the table once, or live until Ctrl-C
    fleet gcs arm|disarm ROBOT|all
    fleet gcs mode ROBOT|all hold|formation|guided
    fleet gcs goal ROBOT EAST NORTH           the leader drives there (GUIDED)
    fleet gcs mission ROBOT E,N [E,N ...]     upload waypoints; the leader drives them (FORMATION)
    fleet gcs params ROBOT | set ROBOT NAME VALUE

ROBOT is the robot's id in the scenario (its MAVLink sysid is id + 1). Positions are metres in
the fleet's frame (x east, y north); missions go out as latitude/longitude through the vehicle's
own GPS_GLOBAL_ORIGIN, as a map-based station would send them.
"""

from __future__ import annotations

import shlex
import time
from collections.abc import Callable, Sequence

from pymavlink.dialects.v20 import common as M
from rich import box
from rich.console import Console
from rich.live import Live
from rich.table import Table

from firmware.gcs.datum import Datum
from hil.gcs.client import MODE_NUMBERS, RESULT_NAMES, GcsError, GroundStation

EXIT_OK, EXIT_REFUSED, EXIT_BAD_INPUT = 0, 1, 2
STALE_S = 3.0  # a vehicle not heard for this long shows as lost

out = Console()
err = Console(stderr=True)


class UsageError(ValueError):
    pass


def table(gs: GroundStation) -> Table:
    # Units on the header's second line, no vertical rules: ten columns fit 80 without a cut word.
    t = Table(box=box.SIMPLE_HEAD, show_edge=False, pad_edge=False, padding=(0, 1), collapse_padding=True)
    heads = ("robot", "sysid", "mode", "armed", "health", "east\n\\[m]", "north\n\\[m]", "speed\n\\[m/s]", "form.\nerr \\[m]")
    for head in (*heads, "mis-\nsion"):
        t.add_column(head, justify="left" if head in ("mode", "health") else "right", no_wrap=head in ("mode", "health"))
    now = time.monotonic()
    for sysid in sorted(gs.vehicles):
        v = gs.vehicles[sysid]
        lost = now - v.last_heard > STALE_S

        def f(x: float | None, nd: int = 2) -> str:
            return "-" if x is None else f"{x:.{nd}f}"

        mission = "-" if not v.mission_total else f"{min(v.mission_seq or 0, v.mission_total) + 1}/{v.mission_total}"
        t.add_row(
            str(v.robot_id), str(sysid), v.mode_name, "yes" if v.armed else "no",
            "[red]LOST[/]" if lost else (f"[red]{v.health}[/]" if v.health == "CRITICAL" else v.health),
            f(v.east, 1), f(v.north, 1), f(v.speed), f(v.formation_error), mission,
        )  # fmt: skip
    return t


def _sysids(gs: GroundStation, who: str) -> list[int]:
    if who == "all":
        if not gs.vehicles:
            raise GcsError("no vehicles heard")
        return sorted(gs.vehicles)
    try:
        sysid = int(who) + 1
    except ValueError:
        raise UsageError(f"ROBOT is a robot id or 'all', not {who!r}") from None
    if sysid not in gs.vehicles:
        heard = ", ".join(str(s - 1) for s in sorted(gs.vehicles)) or "none"
        raise GcsError(f"robot {who} not heard (heard: {heard})")
    return [sysid]


def _num(text: str, what: str) -> float:
    try:
        x = float(text)
    except ValueError:
        raise UsageError(f"{what} must be a number, not {text!r}") from None
    if x != x or abs(x) == float("inf"):
        raise UsageError(f"{what} must be finite")
    return x


def _report(sysid: int, what: str, result: int) -> bool:
    ok = result == M.MAV_RESULT_ACCEPTED
    name = RESULT_NAMES.get(result, str(result)).removeprefix("MAV_RESULT_")
    (out if ok else err).print(f"robot {sysid - 1}: {what}: {'[green]' if ok else '[red]'}{name}[/]")
    return ok


def datum_of(gs: GroundStation, sysid: int) -> Datum:
    """The vehicle's local origin, asked of it (REQUEST_MESSAGE GPS_GLOBAL_ORIGIN)."""
    mark = len(gs.messages)
    gs.command(sysid, M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN)
    o = gs.wait(gs.of(sysid, "GPS_GLOBAL_ORIGIN"), 3.0, since=mark)
    return Datum(o.latitude / 1e7, o.longitude / 1e7, o.altitude / 1e3)


def run_action(gs: GroundStation, words: Sequence[str]) -> int:
    """One action; its exit code. Raises UsageError for bad input, GcsError for a silent vehicle."""
    if not words:
        raise UsageError("no action given")
    action, args = words[0], list(words[1:])
    if action not in _ACTIONS:
        raise UsageError(f"unknown action {action!r} ({', '.join(ACTIONS)})")
    usage, need, act = _ACTIONS[action]
    if len(args) < need:
        raise UsageError(f"usage: {action} {usage}")
    return act(gs, action, args)


def _list(gs: GroundStation, action: str, args: list[str]) -> int:
    out.print(table(gs))
    return EXIT_OK if gs.vehicles else EXIT_REFUSED


def _arm(gs: GroundStation, action: str, args: list[str]) -> int:
    oks = [_report(s, action, gs.arm(s, action == "arm")) for s in _sysids(gs, args[0])]
    return EXIT_OK if all(oks) else EXIT_REFUSED


def _mode(gs: GroundStation, action: str, args: list[str]) -> int:
    mode = args[1].lower()
    if mode not in MODE_NUMBERS:
        raise UsageError(f"mode is one of {', '.join(MODE_NUMBERS)}, not {args[1]!r}")
    oks = [_report(s, f"mode {mode.upper()}", gs.set_mode(s, mode)) for s in _sysids(gs, args[0])]
    return EXIT_OK if all(oks) else EXIT_REFUSED


def _goal(gs: GroundStation, action: str, args: list[str]) -> int:
    (sysid,) = _sysids(gs, args[0])
    east, north = _num(args[1], "EAST"), _num(args[2], "NORTH")
    gs.goal(sysid, east, north)
    out.print(f"robot {sysid - 1}: GUIDED, driving to east {east:g} m, north {north:g} m")
    return EXIT_OK


def _mission(gs: GroundStation, action: str, args: list[str]) -> int:
    (sysid,) = _sysids(gs, args[0])
    points = []
    for k, p in enumerate(args[1:]):
        e, sep, n = p.partition(",")
        if not sep:
            raise UsageError(f"waypoint {k} is EAST,NORTH, not {p!r}")
        points.append((_num(e, f"waypoint {k} east"), _num(n, f"waypoint {k} north")))
    datum = datum_of(gs, sysid)
    items = [gs.waypoint_item(sysid, k, datum, e, n) for k, (e, n) in enumerate(points)]
    result = gs.upload_mission(sysid, items)
    ok = result == M.MAV_MISSION_ACCEPTED
    name = M.enums["MAV_MISSION_RESULT"][result].name if result in M.enums["MAV_MISSION_RESULT"] else str(result)
    (out if ok else err).print(f"robot {sysid - 1}: mission of {len(items)} waypoints: {name.removeprefix('MAV_MISSION_')}")
    return EXIT_OK if ok else EXIT_REFUSED


def _params(gs: GroundStation, action: str, args: list[str]) -> int:
    (sysid,) = _sysids(gs, args[0])
    t = Table("parameter", "value")
    for name, value in sorted(gs.params(sysid).items()):
        t.add_row(name, f"{value:g}")
    out.print(t)
    return EXIT_OK


def _set(gs: GroundStation, action: str, args: list[str]) -> int:
    (sysid,) = _sysids(gs, args[0])
    name, value = args[1].upper(), _num(args[2], "VALUE")
    held = gs.set_param(sysid, name, value)
    ok = held == value or abs(held - value) <= 1e-6 * max(1.0, abs(value))
    (out if ok else err).print(f"robot {sysid - 1}: {name} = {held:g}" + ("" if ok else " (refused: out of bounds)"))
    return EXIT_OK if ok else EXIT_REFUSED


# action -> (its arguments, how many it needs, what does it)
_ACTIONS: dict[str, tuple[str, int, Callable[[GroundStation, str, list[str]], int]]] = {
    "list": ("", 0, _list),
    "arm": ("ROBOT|all", 1, _arm),
    "disarm": ("ROBOT|all", 1, _arm),
    "mode": ("ROBOT|all " + "|".join(MODE_NUMBERS), 2, _mode),
    "goal": ("ROBOT EAST NORTH", 3, _goal),
    "mission": ("ROBOT E,N [E,N ...]", 2, _mission),
    "params": ("ROBOT", 1, _params),
    "set": ("ROBOT NAME VALUE", 3, _set),
}


def interactive(gs: GroundStation) -> int:
    out.print("consensus-fleet ground station: actions as on the command line; 'list' refreshes, 'quit' ends")
    while True:
        gs.pump(0.5)
        out.print(table(gs))
        try:
            line = input("gcs> ").strip()
        except EOFError:
            return EXIT_OK
        if line in ("quit", "exit", "q"):
            return EXIT_OK
        if not line or line == "list":
            continue
        try:
            run_action(gs, shlex.split(line))
        except (UsageError, GcsError) as e:
            err.print(f"[red]{e}[/]")


ACTIONS = ("list", "watch", "arm", "disarm", "mode", "goal", "mission", "params", "set")


def main(connect: str, signing_key: bytes | None, wait_s: float, words: Sequence[str], fleet_secret: str | None = None) -> int:
    if words and words[0] not in ACTIONS:
        err.print(f"[bold red]error:[/] unknown action {words[0]!r} ({', '.join(ACTIONS)})")
        return EXIT_BAD_INPUT
    try:
        gs = GroundStation(connect, signing_key=signing_key, fleet_secret=fleet_secret)
    except OSError as e:
        err.print(f"[bold red]error:[/] cannot listen on {connect}: {e}")
        return EXIT_BAD_INPUT
    try:
        gs.pump(wait_s)  # heartbeats come at 1 Hz: give every vehicle the chance to be heard
        if words and words[0] == "watch":
            try:
                with Live(table(gs), console=out, refresh_per_second=4) as live:
                    while True:
                        gs.pump(0.25)
                        live.update(table(gs))
            except KeyboardInterrupt:
                return EXIT_OK
        if not words:
            return interactive(gs)
        if not gs.vehicles:
            err.print(f"[red]no vehicles heard on {connect} within {wait_s:g} s[/] (is a fleet running? `fleet run SCENARIO`)")
            return EXIT_REFUSED
        return run_action(gs, words)
    except UsageError as e:
        err.print(f"[bold red]error:[/] {e}")
        return EXIT_BAD_INPUT
    except GcsError as e:
        err.print(f"[red]{e}[/]")
        return EXIT_REFUSED
    finally:
        gs.close()
