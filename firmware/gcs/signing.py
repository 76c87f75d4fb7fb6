"""MAVLink 2 signing on the ground-station link: the key from a passphrase (as MAVProxy derives
it) and the timestamp rule a vehicle must keep."""

from __future__ import annotations

import hashlib
import hmac
import time
from typing import Any

SIGNING_EPOCH_S = 1_420_070_400  # MAVLink 2 signing timestamps count 10 us from 2015-01-01
KEY_BYTES = 32


def key_from_passphrase(passphrase: str) -> bytes:
    """The 32-byte signing key, derived as MAVProxy's `signing setup PASSPHRASE` derives it."""
    if not passphrase:
        raise ValueError("an empty signing passphrase is no key")
    return hashlib.sha256(passphrase.encode("ascii")).digest()


def sysid_of(robot_id: int) -> int:
    """A robot's MAVLink system id (0 is a broadcast address, so ids count from 1)."""
    return robot_id + 1


def robot_passphrase(fleet_secret: str, robot_id: int) -> str:
    """Robot i's signing passphrase: HMAC-SHA256(fleet secret, "consensus-fleet mavlink sysid
    <sysid>"), in hex. Each vehicle gets its own key (key_from_passphrase of this), so a key
    taken from one robot signs for that robot only; a ground station holding the fleet secret
    derives them all. Hex keeps it a plain ASCII passphrase that MAVProxy's `signing setup` takes."""
    if not fleet_secret:
        raise ValueError("an empty fleet secret is no secret")
    msg = f"consensus-fleet mavlink sysid {sysid_of(robot_id)}".encode()
    return hmac.new(fleet_secret.encode("utf-8"), msg, hashlib.sha256).hexdigest()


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
