"""A live-view client as Foxglove and Lichtblick are one: the foxglove.sdk.v1 WebSocket protocol
(serverInfo, advertise, subscribe; binary message data and time), by hand with `websockets`, so
the tests meet the server the way a viewer does, not through the SDK that serves it."""

from __future__ import annotations

import json
import struct
import subprocess
import time
from dataclasses import dataclass, field

from websockets.exceptions import ConnectionClosed, WebSocketException
from websockets.sync.client import ClientConnection, connect

OP_MESSAGE_DATA, OP_TIME = 1, 2


@dataclass
class Seen:
    """What a viewer was told and sent: serverInfo, the channels by topic, data messages per
    subscribed topic, the broadcast times (ns), and when each kind of message first came (s after
    the connection opened: what a timeout's message shows)."""

    info: dict = field(default_factory=dict)
    channels: dict[str, dict] = field(default_factory=dict)
    data: dict[str, int] = field(default_factory=dict)
    times: list[int] = field(default_factory=list)
    first: dict[str, float] = field(default_factory=dict)


def _connect(url: str, proc: subprocess.Popen, deadline: float) -> ClientConnection:
    """Until the server answers (it opens some time after the process starts)."""
    while True:
        assert proc.poll() is None, f"the run ended ({proc.returncode}) before its live server answered"
        assert time.monotonic() < deadline, "the live server never came up"
        try:
            return connect(url, subprotocols=["foxglove.sdk.v1"], open_timeout=5)
        # Refused; or, through QEMU's forward, accepted and closed mid-handshake while nothing
        # listens in the guest yet.
        except (OSError, TimeoutError, EOFError, WebSocketException):
            time.sleep(0.5)


def watch(port: int, proc: subprocess.Popen, topics: tuple[str, ...], timeout_s: float) -> Seen:
    """Connect to ws://127.0.0.1:port, subscribe to topics once all are advertised, and return
    when each has sent data and three times have been broadcast; all of it within timeout_s.

    One deadline for the whole exchange, not one per message: a viewer waits as long as the run
    takes to start, and a fleet in a software-emulated VM can take minutes between its server's
    hello and its first tick (its processes start then)."""
    seen = Seen()
    deadline = time.monotonic() + timeout_s
    with _connect(f"ws://127.0.0.1:{port}", proc, deadline) as ws:
        opened = time.monotonic()

        def recv(kind: str) -> str | bytes:
            try:
                msg = ws.recv(timeout=max(0.0, deadline - time.monotonic()))
            except TimeoutError:
                raise AssertionError(f"no {kind} within {timeout_s} s; what came, s after the connection: {seen.first}") from None
            except ConnectionClosed as e:
                raise AssertionError(f"the server closed ({e}) before {kind}; what came: {seen.first}") from None
            key = json.loads(msg)["op"] if isinstance(msg, str) else {OP_MESSAGE_DATA: "data", OP_TIME: "time"}.get(msg[0], "?")
            seen.first.setdefault(key, round(time.monotonic() - opened, 1))
            return msg

        seen.info = json.loads(recv("serverInfo"))
        while not set(topics) <= set(seen.channels):
            msg = recv(f"advertise of {topics}")
            if isinstance(msg, str) and json.loads(msg)["op"] == "advertise":
                seen.channels |= {c["topic"]: c for c in json.loads(msg)["channels"]}
        subs = [{"id": k, "channelId": seen.channels[t]["id"]} for k, t in enumerate(topics)]
        ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
        while len(seen.times) < 3 or set(seen.data) != set(topics):
            msg = recv(f"data on each of {topics} and three times")
            if isinstance(msg, bytes) and msg[0] == OP_MESSAGE_DATA:  # subscription id, log time, payload
                sub_id, _log_time = struct.unpack_from("<IQ", msg, 1)
                seen.data[topics[sub_id]] = seen.data.get(topics[sub_id], 0) + 1
            elif isinstance(msg, bytes) and msg[0] == OP_TIME:
                seen.times.append(struct.unpack_from("<Q", msg, 1)[0])
    return seen
