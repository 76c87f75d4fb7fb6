"""MAVLink over UDP, one datagram at a time.

pymavlink's parser is made for a byte stream: what a buffer leaves unparsed stays, to be
completed by the next bytes, and its buffer is only released once it is consumed exactly. On
UDP every datagram carries whole packets (MAVProxy, QGroundControl and this firmware all send
so), so a datagram's unparsed tail is junk, never the start of the next one. Kept, it makes the
next datagram misparse, and a flood of such tails grows the buffer without bound (200 000 junk
datagrams: 26 MiB). So the parser is reset after every datagram.

No pymavlink import here (this package is pure): the link passes its parser and its error type.
"""

from __future__ import annotations

from typing import Any

MAVLINK1_HEADER_LEN = 6  # pymavlink starts each packet expecting a v1 header plus its 2-byte CRC


def parse_datagram(mav: Any, data: bytes, errors: tuple[type[Exception], ...]) -> list[Any]:
    """Every packet in one datagram (BAD_DATA ones included, as pymavlink gives them)."""
    try:
        return mav.parse_buffer(data) or []
    except errors:
        return []
    finally:
        mav.buf, mav.buf_index = bytearray(), 0
        mav.expected_length = MAVLINK1_HEADER_LEN + 2
        mav.have_prefix_error = False
