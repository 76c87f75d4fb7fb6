"""A CAN bus between processes of one machine that cannot leave it: python-can backend
``cfloop``, for kernels without vcan (this project's CI machines among them).

Each channel is a UDP multicast group joined on 127.0.0.1 only, sent with IP_MULTICAST_IF =
127.0.0.1 and IP_MULTICAST_TTL = 0, so no datagram is ever handed to a network interface other
than loopback. (python-can's own ``udp_multicast`` sends on the default interface, which is why it
is not used.) Every member of a channel sees every frame, like a real bus; a bus does not see its
own frames unless ``receive_own_messages`` is set, like SocketCAN. Classic and CAN FD frames
(up to 64 bytes, bit rate switch and error state indicator kept) travel as sent; a frame that no
bus could carry (9 bytes classic, 13 bytes FD) is refused with ``CanOperationError``.

Registered as the python-can interface ``cfloop`` (entry point in pyproject.toml), so
``can.Bus(interface="cfloop", channel="robot0")`` and canopen's ``Network.connect`` work with it.
"""

from __future__ import annotations

import ctypes
import os
import select
import socket
import struct
import time
import zlib
from typing import Any

import can

LOOPBACK = "127.0.0.1"
# A datagram: sender token, arbitration id, flags, dlc, then the payload (0..8 bytes classic,
# up to 64 for CAN FD). The dlc travels apart from the payload: a remote frame has a dlc and no data.
_HEADER = struct.Struct("<QIBB")
_EXTENDED, _REMOTE, _ERROR, _FD, _BRS, _ESI = 1, 2, 4, 8, 16, 32
FD_LENGTHS = frozenset((*range(9), 12, 16, 20, 24, 32, 48, 64))  # ISO 11898-1 CAN FD payload sizes
_MAX_DATAGRAM = _HEADER.size + 64
SO_ATTACH_FILTER = 26  # Linux <asm-generic/socket.h>


def drop_from_port(sock: socket.socket, port: int) -> Any:
    """Attach a classic BPF filter so the kernel drops datagrams sent from UDP source ``port``:
    a member's own frames (multicast loopback hands every sender a copy) never wake its receive
    thread. Without this each frame sent cost a wake-up, a GIL hand-over and a parse just to be
    thrown away — in lockstep most of robot_sim's time. Returns the program's buffer, which must
    outlive the socket; None where the filter cannot be attached (then the token check filters)."""
    prog = [
        (0x28, 0, 0, 0),  # ldh [0]: for a UDP socket the filter sees the packet from the UDP header: source port
        (0x15, 0, 1, port),  # jeq #port ? next : skip one
        (0x06, 0, 0, 0),  # ret 0: drop
        (0x06, 0, 0, 0x40000),  # ret: accept the whole datagram
    ]
    buf = ctypes.create_string_buffer(b"".join(struct.pack("HBBI", *ins) for ins in prog))
    try:
        sock.setsockopt(socket.SOL_SOCKET, SO_ATTACH_FILTER, struct.pack("HL", len(prog), ctypes.addressof(buf)))
    except OSError:
        return None
    return buf


def channel_address(channel: str) -> tuple[str, int]:
    """(multicast group, UDP port) of a channel name; stable across processes."""
    h = zlib.crc32(channel.encode())
    return f"239.255.{67 + (h >> 24) % 8}.{1 + (h >> 8) % 254}", 40000 + h % 10000


class LoopbackMulticastBus(can.BusABC):
    def __init__(self, channel: Any, receive_own_messages: bool = False, **kwargs: Any) -> None:
        super().__init__(channel=channel, **kwargs)
        self.channel_info = f"cfloop {channel} (loopback multicast)"
        self._channel_name = str(channel)  # in received messages: a candump log wants no spaces
        self._own = receive_own_messages
        self._token = (os.getpid() << 24) ^ (id(self) & 0xFFFFFF) ^ int(time.monotonic_ns() & 0xFFFF)
        group, port = channel_address(str(channel))
        self._dest = (group, port)
        rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM, socket.IPPROTO_UDP)
        rx.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        rx.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 1)
        rx.bind((group, port))  # bound to the group: only this channel's datagrams arrive
        rx.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP, socket.inet_aton(group) + socket.inet_aton(LOOPBACK))
        rx.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM, socket.IPPROTO_UDP)
        tx.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, socket.inet_aton(LOOPBACK))
        tx.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, 0)
        tx.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_LOOP, 1)
        tx.bind((LOOPBACK, 0))  # a known source port, for the filter below
        self._filter = None if receive_own_messages else drop_from_port(rx, tx.getsockname()[1])
        self._rx, self._tx = rx, tx

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        """Sends classic and CAN FD frames as they are (length, BRS and ESI kept); a frame no
        CAN bus could carry is refused with CanOperationError, never cut to fit."""
        data = bytes(msg.data)
        if msg.is_fd:
            if len(data) not in FD_LENGTHS or msg.is_remote_frame:
                raise can.CanOperationError(
                    f"cfloop: a CAN FD frame carries 0-8, 12, 16, 20, 24, 32, 48 or 64 bytes and no RTR; got {len(data)}"
                )
        elif len(data) > 8 or msg.dlc > 8:
            raise can.CanOperationError(
                f"cfloop: a classic CAN frame carries at most 8 bytes, got {max(len(data), msg.dlc)} (send it with is_fd=True)"
            )
        flags = (_EXTENDED if msg.is_extended_id else 0) | (_REMOTE if msg.is_remote_frame else 0)
        flags |= (_ERROR if msg.is_error_frame else 0) | (_FD if msg.is_fd else 0)
        flags |= (_BRS if msg.bitrate_switch else 0) | (_ESI if msg.error_state_indicator else 0)
        payload = b"" if msg.is_remote_frame else data
        self._tx.sendto(_HEADER.pack(self._token, msg.arbitration_id, flags, msg.dlc) + payload, self._dest)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            wait = None if deadline is None else max(0.0, deadline - time.monotonic())
            ready, _, _ = select.select([self._rx], [], [], wait)
            if not ready:
                return None, False
            raw = self._rx.recv(_MAX_DATAGRAM + 1)
            if not _HEADER.size <= len(raw) <= _MAX_DATAGRAM:
                continue  # not ours
            token, arb, flags, dlc = _HEADER.unpack_from(raw)
            if token == self._token and not self._own:
                if deadline is not None and time.monotonic() >= deadline:
                    return None, False
                continue
            msg = can.Message(
                timestamp=time.time(),
                arbitration_id=arb,
                is_extended_id=bool(flags & _EXTENDED),
                is_remote_frame=bool(flags & _REMOTE),
                is_error_frame=bool(flags & _ERROR),
                is_fd=bool(flags & _FD),
                bitrate_switch=bool(flags & _BRS),
                error_state_indicator=bool(flags & _ESI),
                dlc=dlc,
                data=raw[_HEADER.size :],
                channel=self._channel_name,
                is_rx=token != self._token,
            )
            return msg, False

    def fileno(self) -> int:
        return self._rx.fileno()

    def shutdown(self) -> None:
        super().shutdown()
        self._rx.close()
        self._tx.close()
