"""A CAN-over-UDP gateway, as a CAN–Ethernet gateway joins a robot's bus to the HIL rig: every
frame on a local bus goes out as a UDP datagram to the gateway at the other end, and every
datagram from it goes onto the local bus. The bench runs one on each robot host and one beside
robot_sim (``--hosts``, docs/architecture.md §1.1).

The datagrams are cannelloni's UDP format, version 2 (github.com/mguentner/cannelloni,
doc/udp_format.md), so either end can be the real ``cannelloni`` tool on a SocketCAN machine:
header version u8 = 2, op code u8 (0 = DATA), sequence u8, frame count u16; then per frame the
Linux can_id u32 (EFF 0x80000000, RTR 0x40000000, ERR 0x20000000 flags), len u8 (| 0x80 for CAN
FD, then a flags u8: BRS 0x01, ESI 0x02), and len data bytes (none for a remote frame).
Everything big-endian. One frame per datagram: latency matters more here than packing.

    python -m hil.canbus.gateway --spec FILE     # FILE: [{"interface", "channel", "local", "remote"}, ...]
"""

from __future__ import annotations

import argparse
import json
import select
import signal
import socket
import struct
import sys
from dataclasses import dataclass
from typing import Any

import can

VERSION, DATA = 2, 0
_HEADER = struct.Struct(">BBBH")
_EFF, _RTR, _ERR = 0x80000000, 0x40000000, 0x20000000
_FD_MARK = 0x80
_BRS, _ESI = 0x01, 0x02


class FrameError(ValueError):
    """A datagram that is not a well-formed cannelloni DATA packet."""


def encode(msg: can.Message, seq: int) -> bytes:
    can_id = msg.arbitration_id | (_EFF if msg.is_extended_id else 0)
    can_id |= (_RTR if msg.is_remote_frame else 0) | (_ERR if msg.is_error_frame else 0)
    data = b"" if msg.is_remote_frame else bytes(msg.data)
    if msg.is_fd:
        flags = (_BRS if msg.bitrate_switch else 0) | (_ESI if msg.error_state_indicator else 0)
        body = struct.pack(">IBB", can_id, len(data) | _FD_MARK, flags) + data
    else:
        body = struct.pack(">IB", can_id, msg.dlc if msg.is_remote_frame else len(data)) + data
    return _HEADER.pack(VERSION, DATA, seq & 0xFF, 1) + body


def decode(raw: bytes, channel: str | None = None) -> list[can.Message]:
    if len(raw) < _HEADER.size:
        raise FrameError(f"{len(raw)} bytes: shorter than the header")
    version, op, _seq, count = _HEADER.unpack_from(raw)
    if version != VERSION or op != DATA:
        raise FrameError(f"version {version}, op code {op}: not a version-2 DATA packet")
    out, pos = [], _HEADER.size
    for _ in range(count):
        if pos + 5 > len(raw):
            raise FrameError("truncated frame header")
        can_id, ln = struct.unpack_from(">IB", raw, pos)
        pos += 5
        fd, flags = bool(ln & _FD_MARK), 0
        ln &= ~_FD_MARK
        if fd:
            if pos + 1 > len(raw):
                raise FrameError("truncated CAN FD flags")
            flags = raw[pos]
            pos += 1
        remote = bool(can_id & _RTR)
        if ln > (64 if fd else 8):
            raise FrameError(f"length {ln} beyond a {'CAN FD' if fd else 'classic'} frame")
        n = 0 if remote else ln
        if pos + n > len(raw):
            raise FrameError("truncated data")
        extended = bool(can_id & _EFF)
        out.append(
            can.Message(
                arbitration_id=can_id & (0x1FFFFFFF if extended else 0x7FF),
                is_extended_id=extended,
                is_remote_frame=remote,
                is_error_frame=bool(can_id & _ERR),
                is_fd=fd,
                bitrate_switch=bool(flags & _BRS),
                error_state_indicator=bool(flags & _ESI),
                dlc=ln,
                data=raw[pos : pos + n],
                channel=channel,
            )
        )
        pos += n
    if pos != len(raw):
        raise FrameError(f"{len(raw) - pos} bytes after the last frame")
    return out


@dataclass
class Tunnel:
    bus: can.BusABC
    sock: socket.socket
    remote: tuple[str, int]
    seq: int = 0
    sent: int = 0
    received: int = 0
    refused: int = 0


def serve(spec: list[dict[str, Any]]) -> None:
    """Forward both ways until SIGTERM; one thread, one select over every bus and socket."""
    tunnels: dict[int, Tunnel] = {}
    for s in spec:
        bus = can.Bus(interface=s["interface"], channel=s["channel"])
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        sock.bind(tuple(s["local"]))
        t = Tunnel(bus, sock, tuple(s["remote"]))
        tunnels[bus.fileno()] = t
        tunnels[sock.fileno()] = t
    stop = False

    def on_term(*_: object) -> None:
        nonlocal stop
        stop = True

    signal.signal(signal.SIGTERM, on_term)
    print(json.dumps({"ready": True, "tunnels": len(spec)}), flush=True)
    fds = list(tunnels)
    while not stop:
        try:
            ready, _, _ = select.select(fds, [], [], 0.5)
        except InterruptedError:
            continue
        for fd in ready:
            t = tunnels[fd]
            if fd == t.sock.fileno():
                raw = t.sock.recv(2048)
                try:
                    for msg in decode(raw):
                        t.bus.send(msg)
                        t.received += 1
                except (FrameError, can.CanError):
                    t.refused += 1
            else:
                while (frame := t.bus.recv(0)) is not None:
                    t.sock.sendto(encode(frame, t.seq), t.remote)
                    t.seq += 1
                    t.sent += 1
    seen = {id(t): t for t in tunnels.values()}
    print(json.dumps({"stats": [{"channel": t.bus.channel_info, "sent": t.sent, "received": t.received,
                                  "refused": t.refused} for t in seen.values()]}), flush=True)  # fmt: skip
    for t in seen.values():
        t.bus.shutdown()
        t.sock.close()


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m hil.canbus.gateway", description=__doc__.split("\n\n")[0])
    p.add_argument("--spec", required=True, help="JSON: a list of {interface, channel, local [addr, port], remote [addr, port]}")
    a = p.parse_args(argv)
    try:
        with open(a.spec) as f:
            spec = json.load(f)
    except (OSError, json.JSONDecodeError) as e:
        print(f"can_gateway: {a.spec}: {e}", file=sys.stderr)
        return 2
    serve(spec)
    return 0


if __name__ == "__main__":
    sys.exit(main())
