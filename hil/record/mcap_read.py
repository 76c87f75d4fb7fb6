"""Reading a run.mcap back (``fleet replay``, the tests): with the ``mcap`` reader, protobuf
messages through mcap-protobuf-support and JSON ones through a decoder of our own (``mcap``
has none). A finished file is read through its index; one cut short by a kill is read as a
stream, up to the last whole chunk. A recording is named by its first file (run.mcap): what is
read of it is read from every part (hil.record.parts)."""

from __future__ import annotations

import heapq
import json
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from mcap.decoder import DecoderFactory as McapDecoderFactory
from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.records import Channel, Message, Schema
from mcap.stream_reader import StreamReader
from mcap_protobuf.decoder import DecoderFactory as ProtobufDecoderFactory

from hil.record.parts import parts


class _JsonDecoderFactory(McapDecoderFactory):
    def decoder_for(self, message_encoding: str, schema: Schema | None) -> Callable[[bytes], Any] | None:
        return json.loads if message_encoding == "json" else None


@dataclass(frozen=True)
class Msg:
    topic: str
    schema: str
    log_time_ns: int
    value: Any  # a protobuf message (foxglove.*) or the JSON object


def messages(path: Path, topics: set[str] | None = None) -> Iterator[Msg]:
    """Every message of a finished recording (all its parts) in log-time order."""
    files = parts(path) or [path]  # a missing file: open() says so
    yield from heapq.merge(*(_messages(p, topics) for p in files), key=lambda m: m.log_time_ns)


def _messages(path: Path, topics: set[str] | None) -> Iterator[Msg]:
    with path.open("rb") as f:
        r = make_reader(f, decoder_factories=[ProtobufDecoderFactory(), _JsonDecoderFactory()])
        for sch, ch, m, value in r.iter_decoded_messages(topics=list(topics) if topics else None, log_time_order=True):
            yield Msg(ch.topic, sch.name if sch else "", m.log_time, value)


def metadata(path: Path) -> dict[str, dict[str, str]]:
    with path.open("rb") as f:
        return {m.name: dict(m.metadata) for m in make_reader(f).iter_metadata()}


def salvage(path: Path) -> tuple[dict[str, int], int | None]:
    """A recording that may have been cut off (its writer killed): (messages per topic, last
    log time) of everything up to the last whole chunk of its last part, read as streams."""
    counts: dict[str, int] = {}
    ends: list[int] = []
    for p in parts(path) or [path]:
        c, _, end = salvage_span(p)
        for topic, n in c.items():
            counts[topic] = counts.get(topic, 0) + n
        if end is not None:
            ends.append(end)
    return counts, max(ends, default=None)


def salvage_span(path: Path) -> tuple[dict[str, int], int | None, int | None]:
    """One file's salvage(), and its first sample's log time (the first /tf: of run.mcap, the
    run's epoch + 0)."""
    counts: dict[str, int] = {}
    topics: dict[int, str] = {}
    last = first = None
    with path.open("rb") as f:
        try:
            for rec in StreamReader(f, skip_magic=False).records:
                if isinstance(rec, Channel):
                    topics[rec.id] = rec.topic
                elif isinstance(rec, Message):
                    topic = topics[rec.channel_id]
                    counts[topic] = counts.get(topic, 0) + 1
                    last = rec.log_time if last is None else max(last, rec.log_time)
                    if topic == "/tf" and first is None:
                        first = rec.log_time
        except (McapError, EOFError, ValueError):
            pass  # the cut: a chunk the writer had not finished
    return counts, first, last
