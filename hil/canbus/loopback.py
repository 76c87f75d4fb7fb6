"""A CAN bus between processes of one machine that cannot leave it: python-can backend
``cfloop``, for kernels without vcan (this project's CI machines among them).

Each channel is a UDP multicast group joined on 127.0.0.1 only, sent with IP_MULTICAST_IF =
127.0.0.1 and IP_MULTICAST_TTL = 0, so no datagram is ever handed to a network interface other
than loopback. (python-can's own ``udp_multicast`` sends on the default interface, which is why it
is not used.) Every member of a channel sees every frame, like a real bus; a bus does not see its
own frames unless ``receive_own_messages`` is set, like SocketCAN. Classic and CAN FD frames
(up to 64 bytes, bit rate switch and error state indicator kept) travel as sent; a frame that no
bus could carry (9 bytes classic, 13 bytes FD) is refused with ``CanOperationError``.

Like SocketCAN it stamps each frame with the kernel's arrival time (SO_TIMESTAMPNS), so a reader
that takes frames in batches (the listener, robot_sim) still logs and judges them by when they
arrived; and it filters in the kernel (``can_filters``, compiled to a socket filter), so a socket
that only wants SYNC is not woken by anything else.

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


SO_TIMESTAMPNS = 35  # Linux <asm-generic/socket.h>: arrival time as a timespec (SCM_TIMESTAMPNS)
_TIMESPEC = struct.Struct("@qq")
_ANC = socket.CMSG_SPACE(_TIMESPEC.size)
# Offsets in what a socket filter sees of a UDP datagram: the UDP header (8 bytes), then ours.
_UDP = 8
_ID_AT, _FLAGS_AT = _UDP + 8, _UDP + 12  # arbitration id (u32, little-endian), flags (u8)


def _socket_filter(own_port: int | None, filters: Any) -> list[tuple[int, int, int, int]]:
    """A classic BPF program: drop datagrams from ``own_port`` (a member's own frames: multicast
    loopback hands every sender a copy), then keep a frame only if it matches one of python-can's
    ``can_filters`` (``id & mask == can_id & mask``, and the extended flag where given)."""
    ret_drop, ret_keep = (0x06, 0, 0, 0), (0x06, 0, 0, 0x40000)
    prog: list[tuple[int, int, int, int]] = []
    if own_port is not None:
        prog += [(0x28, 0, 0, 0), (0x15, 0, 1, own_port), ret_drop]  # ldh [0] (source port); jeq; ret 0
    if not filters:
        return prog + [ret_keep]
    # The arbitration id is little-endian and BPF loads big-endian: build it from its bytes.
    prog += [(0x30, 0, 0, _ID_AT + 3)]  # ldb [id+3]
    for k in (2, 1, 0):
        prog += [(0x64, 0, 0, 8), (0x07, 0, 0, 0), (0x30, 0, 0, _ID_AT + k), (0x4C, 0, 0, 0)]  # lsh 8; tax; ldb; or x
    prog += [(0x02, 0, 0, 0), (0x30, 0, 0, _FLAGS_AT), (0x54, 0, 0, _EXTENDED), (0x02, 0, 0, 1)]  # st M0; flags & EXT -> M1
    for f in filters:
        mask, want = int(f["can_mask"]), int(f["can_id"]) & int(f["can_mask"])
        test: list[tuple[int, int, int | None, int]] = []  # None: the jump to the next filter, set below
        if "extended" in f:
            test += [(0x60, 0, 0, 1), (0x15, 0, None, _EXTENDED if f["extended"] else 0)]  # ld M1; jeq (else: next filter)
        test += [(0x60, 0, 0, 0), (0x54, 0, 0, mask), (0x15, 0, None, want), ret_keep]  # ld M0; and; jeq; keep
        n = len(test)
        # the "else" of each jeq skips to the end of this filter's block (the next filter)
        prog += [(c, jt, n - i - 1 if jf is None else jf, k) for i, (c, jt, jf, k) in enumerate(test)]
    return prog + [ret_drop]


def _attach(sock: socket.socket, prog: list[tuple[int, int, int, int]]) -> Any:
    """Attach a filter program; returns its buffer (which must outlive the socket), or None
    where the kernel refuses it (then the frames are filtered in Python)."""
    buf = ctypes.create_string_buffer(b"".join(struct.pack("HBBI", *ins) for ins in prog))
    try:
        sock.setsockopt(socket.SOL_SOCKET, SO_ATTACH_FILTER, struct.pack("HL", len(prog), ctypes.addressof(buf)))
    except OSError:
        return None
    return buf


def drop_from_port(sock: socket.socket, port: int) -> Any:
    """The own-frames filter alone (see _socket_filter); None where it cannot be attached
    (then the token check filters)."""
    return _attach(sock, _socket_filter(port, None))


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
        rx.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
        self._rx, self._tx = rx, tx
        self._filter: Any = None
        self._kernel_filtered = False
        self._apply_filters(self._filters)

    def _apply_filters(self, filters: Any) -> None:
        """python-can's hook for filtering where the frames arrive (here: the kernel)."""
        if not hasattr(self, "_rx"):
            return  # BusABC.__init__ asks before the sockets exist; __init__ asks again after
        own = None if self._own else self._tx.getsockname()[1]
        self._filter = _attach(self._rx, _socket_filter(own, filters))
        self._kernel_filtered = self._filter is not None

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
            if timeout != 0:  # a read of what is already queued needs no select: one system call
                wait = None if deadline is None else max(0.0, deadline - time.monotonic())
                ready, _, _ = select.select([self._rx], [], [], wait)
                if not ready:
                    return None, False
            try:
                raw, anc, _, _ = self._rx.recvmsg(_MAX_DATAGRAM + 1, _ANC, socket.MSG_DONTWAIT)
            except BlockingIOError:
                if timeout == 0 or (deadline is not None and time.monotonic() >= deadline):
                    return None, False
                continue
            if not _HEADER.size <= len(raw) <= _MAX_DATAGRAM:
                continue  # not ours
            token, arb, flags, dlc = _HEADER.unpack_from(raw)
            if token == self._token and not self._own:
                if deadline is not None and time.monotonic() >= deadline:
                    return None, False
                continue
            stamp = time.time()
            for level, kind, data in anc:
                if level == socket.SOL_SOCKET and kind == SO_TIMESTAMPNS and len(data) >= _TIMESPEC.size:
                    sec, nsec = _TIMESPEC.unpack_from(data)
                    stamp = sec + nsec * 1e-9  # when the frame reached this socket, not when it was read
            msg = can.Message(
                timestamp=stamp,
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
            return msg, self._kernel_filtered

    def fileno(self) -> int:
        return self._rx.fileno()

    def shutdown(self) -> None:
        super().shutdown()
        self._rx.close()
        self._tx.close()
