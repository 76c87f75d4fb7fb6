"""MAVLink 2 signing on the ground-station link: the key from a passphrase (as MAVProxy derives
it), each robot's passphrase from one fleet secret, the check of incoming signatures (replays
refused), and the timestamp rule a vehicle must keep."""

from __future__ import annotations

import hashlib
import hmac
import struct
import time
from collections.abc import Callable
from dataclasses import dataclass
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


def enable(mav: Any, key: bytes, counts: SignatureCounts | None = None) -> SignatureCounts:
    """Sign everything sent on ``mav`` with the vehicle's own key and refuse everything
    received that is not signed with it (or is a replay: install_verifier)."""
    if len(key) != KEY_BYTES:
        raise ValueError(f"a MAVLink 2 signing key is {KEY_BYTES} bytes")
    mav.signing.secret_key = key
    mav.signing.sign_outgoing = True
    mav.signing.allow_unsigned_callback = None  # refuse everything unsigned
    mav.signing.link_id = 0
    counts = counts if counts is not None else SignatureCounts()
    install_verifier(mav, lambda _sysid: key, counts)
    return counts


def keep_timestamp_current(mav: Any) -> None:
    """Signing timestamps must not fall behind the wall clock, or a station that met us earlier
    takes every packet for a replay; pymavlink only adds 1 per packet."""
    wall = int((time.time() - SIGNING_EPOCH_S) * 1e5)
    mav.signing.timestamp = max(mav.signing.timestamp, wall)


# A new signed stream is accepted at most this far behind our clock (the MAVLink signing spec's
# one minute, in its 10 us units).
NEW_STREAM_WINDOW = 60 * 100_000


@dataclass
class SignatureCounts:
    """Signed messages refused, by why (plus those refused unsigned, counted by the link)."""

    bad_signature: int = 0  # not signed with the key this link holds for the sender
    replayed: int = 0  # correctly signed, but not newer than the last one of its stream
    stale_stream: int = 0  # a new stream starting more than a minute behind our clock
    unknown_sender: int = 0  # a system this side holds no key for

    def total(self) -> int:
        return self.bad_signature + self.replayed + self.stale_stream + self.unknown_sender


def install_verifier(mav: Any, key_of: Callable[[int], bytes | None], counts: SignatureCounts) -> None:
    """Check incoming signatures our way, with a key per sending system (a ground station
    talking to several vehicles holds each one's key).

    pymavlink's own check records a stream's timestamp *before* it verifies the signature, so a
    single forged packet carrying a far-future timestamp would make every genuine packet after
    it look old: anyone on the link could silence the ground station. Here the signature is
    checked first, and only a genuine packet moves a stream's timestamp; a replayed one (its
    timestamp not above the stream's last) is refused, as is a new stream more than a minute
    behind our clock."""

    def check_signature(msgbuf: bytearray, src_system: int, src_component: int) -> bool:
        key = key_of(src_system)
        if key is None:
            counts.unknown_sender += 1
            return False
        if hashlib.sha256(key + bytes(msgbuf[:-6])).digest()[:6] != bytes(msgbuf[-6:]):
            counts.bad_signature += 1
            return False
        lo, hi = struct.unpack("<IH", bytes(msgbuf[-12:-6]))
        stamp = lo + (hi << 32)
        stream = (msgbuf[-13], src_system, src_component)  # (link id, system, component)
        last = mav.signing.stream_timestamps.get(stream)
        if last is not None and stamp <= last:
            counts.replayed += 1
            return False
        if last is None and stamp + NEW_STREAM_WINDOW < mav.signing.timestamp:
            counts.stale_stream += 1
            return False
        mav.signing.stream_timestamps[stream] = stamp
        mav.signing.timestamp = max(mav.signing.timestamp, stamp)
        return True

    mav.check_signature = check_signature


def fleet_keys(fleet_secret: str) -> Callable[[int], bytes | None]:
    """sysid -> that vehicle's signing key, for a ground station holding the fleet secret."""
    cache: dict[int, bytes] = {}

    def key_of(sysid: int) -> bytes | None:
        if not 1 <= sysid <= 255:
            return None
        if sysid not in cache:
            cache[sysid] = key_from_passphrase(robot_passphrase(fleet_secret, sysid - 1))
        return cache[sysid]

    return key_of
