"""A UDP relay in the bench's namespace, for a ground station that listens on loopback while
the firmwares sit on other hosts (``--hosts``): datagrams arriving at the rig address go on to the
ground station from a socket of their own per sender, and its replies come back to that sender,
so every vehicle stays one MAVLink peer with its own address, as behind a NAT."""

from __future__ import annotations

import select
import socket
import threading


class UdpRelay:
    def __init__(self, listen: tuple[str, int], target: tuple[str, int]) -> None:
        self.target = target
        self._front = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._front.bind(listen)
        self._back: dict[tuple[str, int], socket.socket] = {}  # sender -> its socket toward the target
        self._sender: dict[int, tuple[str, int]] = {}  # that socket's fd -> sender
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="gcs-relay", daemon=True)
        self.relayed = 0

    def start(self) -> None:
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            socks = [self._front, *self._back.values()]
            ready, _, _ = select.select(socks, [], [], 0.2)
            for s in ready:
                try:
                    raw, src = s.recvfrom(65535)
                except OSError:
                    continue  # e.g. ICMP port unreachable from a target not listening yet
                if s is self._front:
                    back = self._back.get(src)
                    if back is None:
                        back = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                        back.bind((self.target[0], 0))
                        self._back[src] = back
                        self._sender[back.fileno()] = src
                    back.sendto(raw, self.target)
                else:
                    self._front.sendto(raw, self._sender[s.fileno()])
                self.relayed += 1

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        for s in [self._front, *self._back.values()]:
            s.close()
