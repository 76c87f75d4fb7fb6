"""Where one firmware's links go (hil.scenario.build.Wiring), built one way for the bench's runs
(hil.run.fleet_run) and for ``fleet firmware`` on a robot (hil.cli.cmd_run): its bus, its sensor
link, its zenoh endpoints (a peer listening on loopback and connecting to the others, or a client
of its host's router), its credentials from a keys folder (hil.net.keys), the ground station."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from firmware.runtime.config import SENSOR_PORT
from hil.net.keys import robot_tls
from hil.scenario.build import Wiring

ZENOH_PORT = 7447  # zenoh's own default, for a robot of its own


def zenoh_proto(insecure: bool) -> str:
    """zenoh's transport: mutual TLS, or plain tcp when the run is insecure."""
    return "tcp" if insecure else "tls"


@dataclass(frozen=True)
class ZenohPlan:
    mode: str = "peer"  # peer | client
    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()
    routers: tuple[str, ...] = ()  # client mode with TLS: the router certificates' names


def peer_plan(insecure: bool, port: int, peer_ports: list[int] | tuple[int, ...] = ()) -> ZenohPlan:
    """A peer on loopback: listening on its port, connecting to each of the others'."""
    proto = zenoh_proto(insecure)
    return ZenohPlan("peer", (f"{proto}/127.0.0.1:{port}",), tuple(f"{proto}/127.0.0.1:{p}" for p in peer_ports))


def client_plan(insecure: bool, router_port: int, router_names: tuple[str, ...] = ()) -> ZenohPlan:
    """A client of the router on its own host's loopback."""
    return ZenohPlan("client", (), (f"{zenoh_proto(insecure)}/127.0.0.1:{router_port}",), () if insecure else router_names)


def robot_wiring(
    rid: int,
    can: tuple[str, str],
    zenoh: ZenohPlan,
    *,
    fleet: str,
    insecure: bool,
    keys_dir: Path | None,
    sensor: tuple[str, int] = ("127.0.0.1", SENSOR_PORT),
    gcs: tuple[str, int] | None = None,
    datum: tuple[float, float, float] | None = None,
    signing_key_file: str | None = None,
    tlog: str | None = None,
    tlog_epoch_s: float | None = None,
    stats: str | None = None,
    eds: Path | None = None,
) -> Wiring:
    """``can``: (python-can interface, channel); ``sensor``: (host, port) the sensor link arrives at;
    ``keys_dir``: where robot rid's certificate, key and the CA are (None: no TLS)."""
    given: dict[str, Any] = {}  # datum and EDS where the caller gives them; Wiring's defaults else
    if datum is not None:
        given["datum"] = datum
    if eds is not None:
        given["eds"] = eds
    return Wiring(
        can_interface=can[0],
        can_channel=can[1],
        sensor_host=sensor[0],
        sensor_port=sensor[1],
        fleet=fleet,
        zenoh_listen=zenoh.listen,
        zenoh_connect=zenoh.connect,
        zenoh_mode=zenoh.mode,
        zenoh_tls=None if keys_dir is None else robot_tls(keys_dir, rid),
        zenoh_insecure=insecure,
        zenoh_routers=zenoh.routers,
        gcs=gcs,
        signing_key_file=signing_key_file,
        tlog=tlog,
        tlog_epoch_s=tlog_epoch_s,
        stats=stats,
        **given,
    )
