"""Who may say what on the neighbour exchange: zenoh mutual TLS and access control.

Identity is the certificate: every link is TLS with a client certificate both ways
(``enable_mtls``), signed by the fleet's CA, and its common name says who is at the other end
(``robot<i>``, or ``router<k>`` for a host's zenoh router). zenoh's access control, keyed on
those names with ``default_permission: deny``, then lets each one publish only what it owns:

- a robot puts only on ``fleet/<f>/robot/<i>/**`` and holds only the liveliness token
  ``fleet/<f>/alive/<i>``; its *ingress* from robot j admits only robot j's keys. The ingress
  check is the defence (egress is checked by the sender, who may be hostile).
- in client mode (several hosts) a robot's only link is its host's router, so the robot trusts
  the routers it is told of for every robot's keys, and each router admits from robot j only
  robot j's keys (hil.net.zenoh_router). Routers trust each other.

zenoh drops refused messages silently (``put`` returns normally on both sides): what a robot
can count of an attack is what still arrives and fails firmware.io.plausibility. See
docs/architecture.md ("Security").
"""

from __future__ import annotations

import datetime as dt
import json
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import zenoh
from cryptography import x509
from cryptography.exceptions import InvalidSignature
from cryptography.x509.oid import NameOID


def robot_name(rid: int) -> str:
    return f"robot{rid}"


def router_name(k: int) -> str:
    return f"router{k}"


class CertificateError(ValueError):
    """A certificate this robot must not start with."""


def check_certificate(cert_path: Path, ca_path: Path, robot_id: int) -> None:
    """The robot's certificate names it, is signed by the fleet CA and is valid now: what the
    other robots will check, checked before start-up so a wrong file fails here, by name, and
    not as silence on the network."""
    try:
        cert = x509.load_pem_x509_certificate(cert_path.read_bytes())
        ca = x509.load_pem_x509_certificate(ca_path.read_bytes())
    except (OSError, ValueError) as e:
        raise CertificateError(f"{cert_path} or {ca_path}: not a PEM certificate ({e})") from None
    names = [a.value for a in cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)]
    if names != [robot_name(robot_id)]:
        raise CertificateError(f"{cert_path} is for {names or 'nobody'}, not {robot_name(robot_id)}")
    try:
        cert.verify_directly_issued_by(ca)
    except (ValueError, TypeError, InvalidSignature):
        raise CertificateError(f"{cert_path} is not signed by the CA in {ca_path}") from None
    now = dt.datetime.now(dt.UTC)
    if not cert.not_valid_before_utc <= now <= cert.not_valid_after_utc:
        raise CertificateError(
            f"{cert_path} is valid {cert.not_valid_before_utc:%Y-%m-%d} to {cert.not_valid_after_utc:%Y-%m-%d}"
        )


@dataclass(frozen=True)
class TlsFiles:
    """PEM files: the CA certificate every link is checked against, and this side's own pair."""

    ca: str
    cert: str
    key: str


def apply_tls(c: zenoh.Config, tls: TlsFiles) -> None:
    c.insert_json5(
        "transport/link/tls",
        json.dumps(
            {
                "root_ca_certificate": tls.ca,
                "enable_mtls": True,  # the listener asks the connecting side for its certificate too
                "verify_name_on_connect": True,  # and the one dialled must be named for the address dialled
                "listen_certificate": tls.cert,
                "listen_private_key": tls.key,
                "connect_certificate": tls.cert,
                "connect_private_key": tls.key,
            }
        ),
    )


def access_control(
    fleet: str, own: str, own_ids: Iterable[int] | None, publishers: Mapping[str, Iterable[int] | None]
) -> dict[str, Any]:
    """zenoh's ``access_control`` section.

    own: this side's name; own_ids: the robot ids whose keys this side may send (None: any, a
    router). publishers: certificate name -> the robot ids whose states and tokens it may bring
    in (None: any robot's, a trusted router)."""
    p = f"fleet/{fleet}"
    declares = ["declare_subscriber", "declare_liveliness_subscriber", "liveliness_query"]
    rules: list[dict[str, Any]] = [
        # Interest travels both ways for everyone: a subscriber must be declared to be fed.
        {"id": "interest", "permission": "allow", "flows": ["ingress", "egress"], "messages": declares,
         "key_exprs": [f"{p}/robot/*/state", f"{p}/alive/*", f"{p}/**"]},
        {"id": "out", "permission": "allow", "flows": ["egress"], "messages": ["put", "liveliness_token"],
         "key_exprs": _keys(p, own_ids)},
    ]  # fmt: skip
    subjects: list[dict[str, Any]] = [{"id": "any"}]
    policies: list[dict[str, Any]] = [{"rules": ["interest", "out"], "subjects": ["any"]}]
    for name, ids in sorted(publishers.items()):
        if name == own:
            continue
        rules.append({"id": f"in-{name}", "permission": "allow", "flows": ["ingress"], "messages": ["put", "liveliness_token"],
                      "key_exprs": _keys(p, ids)})  # fmt: skip
        subjects.append({"id": f"s-{name}", "cert_common_names": [name]})
        policies.append({"rules": [f"in-{name}"], "subjects": [f"s-{name}"]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects, "policies": policies}


def _keys(p: str, ids: Iterable[int] | None) -> list[str]:
    if ids is None:
        return [f"{p}/robot/**", f"{p}/alive/*"]
    return [k for i in sorted(ids) for k in (f"{p}/robot/{i}/**", f"{p}/alive/{i}")]


def apply_access_control(c: zenoh.Config, acl: dict[str, Any]) -> None:
    c.insert_json5("access_control", json.dumps(acl))


def robot_publishers(own_id: int, fleet_ids: Iterable[int], routers: Iterable[str]) -> dict[str, list[int] | None]:
    """Whom a robot hears from: each other robot for its own keys (peers), or its routers for all."""
    routers = list(routers)
    if routers:
        return {r: None for r in routers}
    return {robot_name(j): [j] for j in fleet_ids if j != own_id}
