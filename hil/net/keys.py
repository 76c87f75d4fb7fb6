"""The fleet's credentials: one certificate authority, a certificate and private key per robot
(and per zenoh router) for zenoh mutual TLS, and each robot's MAVLink 2 signing passphrase
derived from one fleet secret. `fleet run` makes a fresh set per run under its run directory;
`fleet keys` makes one for a real fleet.

Files in the key directory (private ones mode 0600, created so, never world-readable even for a
moment):
    ca.pem                 the CA certificate every robot trusts
    ca.key                 the CA's private key (`fleet keys` only: keep it offline; a per-run
                           CA's key is never written, so nobody can issue more for that run)
    robot<i>.pem / .key    robot i's certificate (CN=robot<i>) and key: whoever reads the key is robot i
    router<k>.pem / .key   a zenoh router's (CN=router<k>), for robots on several hosts
    fleet.secret           32 random bytes, hex: the MAVLink signing fleet secret
    robot<i>.mavlink       robot i's signing passphrase, derived from the fleet secret and its
                           MAVLink sysid (firmware.gcs.signing.robot_passphrase)

Certificates are P-256 ECDSA, valid for both TLS server and client (a peer both listens and
connects), with a subjectAltName naming every address the holder is reached at: zenoh's
``verify_name_on_connect`` refuses a certificate that does not name the address dialled.
"""

from __future__ import annotations

import datetime as dt
import ipaddress
import os
import secrets
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from firmware.gcs.signing import robot_passphrase
from firmware.io.zenoh_security import robot_name, router_name
from firmware.runtime.config import ZenohTlsSection

VALIDITY_DAYS = {"run": 2, "fleet": 825}  # a run's keys die with it; a fleet's last about two years


class KeysError(ValueError):
    """Bad input for making keys (an address that is not one, an existing directory's files)."""


@dataclass(frozen=True)
class Issued:
    cert: Path
    key: Path


def _write_private(path: Path, data: bytes) -> None:
    """Create with mode 0600 from the start (umask cannot widen O_CREAT's mode)."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    try:
        os.fchmod(fd, 0o600)  # an existing file keeps its old mode through O_TRUNC
        os.write(fd, data)
    finally:
        os.close(fd)


def _pem_key(key: ec.EllipticCurvePrivateKey) -> bytes:
    return key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8, serialization.NoEncryption())


def _san(addresses: Iterable[str]) -> x509.SubjectAlternativeName:
    names: list[x509.GeneralName] = []
    for a in addresses:
        try:
            names.append(x509.IPAddress(ipaddress.ip_address(a)))
        except ValueError:
            if not a or any(c.isspace() for c in a):
                raise KeysError(f"{a!r} is neither an IP address nor a host name") from None
            names.append(x509.DNSName(a))
    return x509.SubjectAlternativeName(names)


class Authority:
    """A CA that issues the fleet's certificates."""

    def __init__(self, directory: Path, fleet: str, purpose: str = "run") -> None:
        self.dir, self.fleet = directory, fleet
        self.days = VALIDITY_DAYS[purpose]
        self.key = ec.generate_private_key(ec.SECP256R1())
        now = dt.datetime.now(dt.UTC)
        name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, f"consensus-fleet CA {fleet}")])
        self.cert = (
            x509.CertificateBuilder()
            .subject_name(name)
            .issuer_name(name)
            .public_key(self.key.public_key())
            .serial_number(x509.random_serial_number())
            .not_valid_before(now - dt.timedelta(minutes=5))
            .not_valid_after(now + dt.timedelta(days=self.days))
            .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
            .add_extension(
                x509.KeyUsage(False, False, False, False, False, True, True, False, False), critical=True
            )  # key_cert_sign, crl_sign
            .sign(self.key, hashes.SHA256())
        )
        directory.mkdir(parents=True, exist_ok=True)
        os.chmod(directory, 0o700)
        self.ca_pem = directory / "ca.pem"
        self.ca_pem.write_bytes(self.cert.public_bytes(serialization.Encoding.PEM))

    def save_key(self) -> Path:
        path = self.dir / "ca.key"
        _write_private(path, _pem_key(self.key))
        return path

    def issue(self, common_name: str, addresses: Sequence[str]) -> Issued:
        key = ec.generate_private_key(ec.SECP256R1())
        now = dt.datetime.now(dt.UTC)
        cert = (
            x509.CertificateBuilder()
            .subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, common_name)]))
            .issuer_name(self.cert.subject)
            .public_key(key.public_key())
            .serial_number(x509.random_serial_number())
            .not_valid_before(now - dt.timedelta(minutes=5))
            .not_valid_after(now + dt.timedelta(days=self.days))
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .add_extension(_san(addresses), critical=False)
            .add_extension(
                x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]), critical=False
            )
            .sign(self.key, hashes.SHA256())
        )
        out = Issued(self.dir / f"{common_name}.pem", self.dir / f"{common_name}.key")
        out.cert.write_bytes(cert.public_bytes(serialization.Encoding.PEM))
        _write_private(out.key, _pem_key(key))
        return out


def write_fleet_secret(directory: Path) -> str:
    secret = secrets.token_hex(32)
    _write_private(directory / "fleet.secret", (secret + "\n").encode())
    return secret


def write_passphrases(directory: Path, secret: str, ids: Iterable[int]) -> dict[int, Path]:
    """Each robot's MAVLink signing passphrase file, derived from the fleet secret."""
    out = {}
    for rid in ids:
        out[rid] = directory / f"{robot_name(rid)}.mavlink"
        _write_private(out[rid], (robot_passphrase(secret, rid) + "\n").encode())
    return out


@dataclass(frozen=True)
class FleetKeys:
    dir: Path
    ca: Path
    robots: dict[int, Issued]
    routers: dict[int, Issued]


def make(
    directory: Path,
    fleet: str,
    ids: Sequence[int],
    robot_addresses: Mapping[int, Sequence[str]] | None = None,
    router_addresses: Mapping[int, Sequence[str]] | None = None,
    purpose: str = "run",
) -> FleetKeys:
    """A CA and every robot's (and router's) certificate and key in ``directory``. Addresses
    default to loopback: the bench's robots reach each other there."""
    if purpose == "fleet" and (directory / "ca.pem").exists():
        raise KeysError(f"{directory}: already holds a CA (ca.pem); a second would orphan every robot's certificate")
    ca = Authority(directory, fleet, purpose)
    if purpose == "fleet":
        ca.save_key()
    robot_addresses = robot_addresses or {}
    robots = {rid: ca.issue(robot_name(rid), robot_addresses.get(rid, ["127.0.0.1"])) for rid in ids}
    routers = {k: ca.issue(router_name(k), addrs) for k, addrs in (router_addresses or {}).items()}
    return FleetKeys(directory, ca.ca_pem, robots, routers)


def robot_tls(directory: Path, rid: int) -> ZenohTlsSection:
    """Robot rid's TLS files in a keys folder (the layout above), as its firmware config names them."""
    name = robot_name(rid)
    return ZenohTlsSection(str(directory / "ca.pem"), str(directory / f"{name}.pem"), str(directory / f"{name}.key"))
