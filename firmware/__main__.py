"""``python -m firmware --config robot.json`` (console script ``cf-firmware``): one robot's
firmware process, what a real robot runs. It imports the firmware and its field libraries
(python-can, canopen, pymavlink, zenoh, numpy) and nothing of the bench: no ``hil``, no
``robot_sim``, no plotting, no terminal toolkit."""

from __future__ import annotations

import argparse
import sys

from firmware.runtime.exits import EXIT_BAD_INPUT, EXIT_STARTUP


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="cf-firmware",
        description="consensus-fleet robot firmware: the 100 Hz control loop on CAN (CiA 402), zenoh and MAVLink",
    )
    p.add_argument("--config", required=True, help="the robot's firmware config (JSON; docs: reference/firmware-config.md)")
    p.add_argument("--check", action="store_true", help="validate the config and print it, then exit")
    return p


def main(argv: list[str] | None = None) -> int:
    a = parser().parse_args(argv)
    # Imported after parsing: `--help` stays instant, and a bad file is reported before any link opens.
    from firmware.runtime.config import ConfigError, load

    try:
        cfg = load(a.config)
    except ConfigError as e:
        print(f"error: {e}", file=sys.stderr)
        return EXIT_BAD_INPUT
    if a.check:
        sys.stdout.write(cfg.to_json())
        return 0
    from firmware.io.drive_master import DriveError
    from firmware.runtime.process import run_firmware

    try:
        return run_firmware(cfg)
    except (DriveError, RuntimeError, OSError) as e:
        # Start-up that cannot complete (a drive that will not enable, peers that never appear,
        # a bus or port that cannot be opened): one line saying what, for a person or the bench.
        print(f"error: {e}", file=sys.stderr)
        return EXIT_STARTUP


if __name__ == "__main__":
    sys.exit(main())
