"""What a HIL run is asked for beyond its scenario, and what it gives back."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from firmware.gcs.datum import DEFAULT_DATUM, parse_datum
from firmware.runtime.config import GCS_PORT


def parse_endpoint(text: str) -> tuple[str, int] | None:
    """A ground-station endpoint HOST:PORT, or None for "none"; ValueError if it is neither."""
    if text.lower() == "none":
        return None
    host, _, port = text.rpartition(":")
    if not host or not port.isdigit():
        raise ValueError(f"--gcs wants HOST:PORT or none, got {text!r}")
    return host, int(port)


@dataclass(frozen=True)
class GcsOptions:
    """Every robot's ground-station link: endpoint HOST:PORT (or none), datum, signing (a file
    holding the fleet secret: each robot signs with its own key derived from it)."""

    endpoint: str = f"127.0.0.1:{GCS_PORT}"
    datum: str = ",".join(str(x) for x in DEFAULT_DATUM)
    signing_secret_file: str | None = None

    def endpoint_tuple(self) -> tuple[str, int] | None:
        return parse_endpoint(self.endpoint)

    def datum_tuple(self) -> tuple[float, float, float]:
        d = parse_datum(self.datum)
        return d.lat_deg, d.lon_deg, d.alt_m


@dataclass
class RunResult:
    report: dict[str, Any]
    out: Path
    failure: str | None
    # fleet run's: 0 clean, 1 failed, firmware.runtime.exits.EXIT_FAULT (3) every robot ended in
    # fault early, hil.engine.acceptance.EXIT_CHECKS_FAILED (4) it ran but a check of the scenario failed
    exit_code: int = 0
