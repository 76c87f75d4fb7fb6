"""MAVLink 2 signing on the ground-station link: the key from a passphrase (as MAVProxy derives
it) and the timestamp rule a vehicle must keep."""

from __future__ import annotations

import hashlib
import time
from typing import Any

SIGNING_EPOCH_S = 1_420_070_400  # MAVLink 2 signing timestamps count 10 us from 2015-01-01
KEY_BYTES = 32


def key_from_passphrase(passphrase: str) -> bytes:
    """The 32-byte signing key, derived as MAVProxy's `signing setup PASSPHRASE` derives it."""
    if not passphrase:
        raise ValueError("an empty signing passphrase is no key")
    return hashlib.sha256(passphrase.encode("ascii")).digest()


def enable(mav: Any, key: bytes) -> None:
    """Sign everything sent on ``mav`` and refuse everything received unsigned."""
    if len(key) != KEY_BYTES:
        raise ValueError(f"a MAVLink 2 signing key is {KEY_BYTES} bytes")
    mav.signing.secret_key = key
    mav.signing.sign_outgoing = True
    mav.signing.allow_unsigned_callback = None  # refuse everything unsigned
    mav.signing.link_id = 0


def keep_timestamp_current(mav: Any) -> None:
    """Signing timestamps must not fall behind the wall clock, or a station that met us earlier
    takes every packet for a replay; pymavlink only adds 1 per packet."""
    wall = int((time.time() - SIGNING_EPOCH_S) * 1e5)
    mav.signing.timestamp = max(mav.signing.timestamp, wall)
