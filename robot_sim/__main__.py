"""``python -m robot_sim --spec sim-spec.json``: the process that plays a fleet's hardware — two
CiA 402 wheel drives per robot on its CAN bus, its range sensor and pose fix over MAVLink, the
world's ground truth. The spec (robot_sim.spec, docs/robot-sim.md) is the whole world in
robot_sim's own terms; the bench writes one per run (``fleet run``), and anyone can write one
by hand. It imports nothing of the bench: no ``hil``, no ``firmware``, no plotting, no terminal
toolkit."""

from __future__ import annotations

import argparse
import sys

EXIT_BAD_INPUT = 2
EXIT_STARTUP = 1


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m robot_sim",
        description="consensus-fleet robot_sim: emulated CiA 402 drives on CAN, a range sensor and pose fix on "
        "MAVLink, and the world they move in",
        epilog="realtime: the clock starts on a line on stdin (the bench's 'go'); lockstep: the world steps as the "
        'firmwares\' RPDOs come. Prints {"ready": true} once every bus and link is open.',
    )
    p.add_argument("--spec", required=True, help="the world and its wiring (JSON; docs/robot-sim.md)")
    p.add_argument("--check", action="store_true", help="validate the spec and print it back, then exit")
    return p


def main(argv: list[str] | None = None) -> int:
    a = parser().parse_args(argv)
    from robot_sim.spec import SpecError, load, to_doc

    try:
        spec = load(a.spec)
    except SpecError as e:
        print(f"error: {e}", file=sys.stderr)
        return EXIT_BAD_INPUT
    if a.check:
        import json

        print(json.dumps(to_doc(spec), indent=1))
        return 0
    from robot_sim.server import serve

    try:
        return serve(spec.world, spec.wiring, spec.options, spec.truth)
    except OSError as e:  # a bus or port that cannot be opened: one line, for a person or the bench
        print(f"error: {e}", file=sys.stderr)
        return EXIT_STARTUP


if __name__ == "__main__":
    sys.exit(main())
