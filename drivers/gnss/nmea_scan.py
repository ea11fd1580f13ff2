"""Recognising NMEA-style text sentences inside a binary receiver stream.

u-blox and Ashtech receivers interleave text sentences (``$GNRMC,...*hh``, ``$GNTXT``,
``$PASHR,ACK*3D``) with their binary frames. The binary parsers use :func:`match` to tell such
a sentence (counted, not garbage) from a stray ``$`` byte. A sentence is ``$``, printable ASCII
other than ``$`` (the start delimiter; two sentences glued together must not pass as one, their
XOR checksums could cancel) up to ``*``, two hex digits of the XOR of the bytes between ``$`` and ``*``, then CR LF (a bare
LF is accepted). Lines longer than :data:`MAX_LEN` bytes are not sentences.
"""

from __future__ import annotations

import re
from functools import reduce
from operator import xor

MAX_LEN = 256
NEED_MORE, BAD, OK = 0, 1, 2

_SENTENCE = re.compile(rb"\$([\x20-\x23\x25-\x29\x2b-\x7e]*)\*([0-9A-Fa-f]{2})\r?\n")
_PREFIX = re.compile(rb"\$[\x20-\x23\x25-\x7e]*\r?")


def checksum(body: bytes) -> int:
    """XOR of the bytes between ``$`` and ``*``."""
    return reduce(xor, body, 0)


def match(buf: bytes | bytearray, start: int, end: int) -> tuple[int, int]:
    """Classify the text starting at ``buf[start] == b"$"`` (``end`` = bytes available).

    Returns ``(OK, stop)`` with ``stop`` just after the LF of a valid sentence, ``(NEED_MORE, 0)``
    while what has arrived could still become one, else ``(BAD, 0)``.
    """
    limit = min(end, start + MAX_LEN)
    nl = buf.find(b"\n", start, limit)
    if nl < 0:
        if end - start < MAX_LEN and _PREFIX.fullmatch(buf, start, end):
            return NEED_MORE, 0
        return BAD, 0
    m = _SENTENCE.fullmatch(buf, start, nl + 1)
    if m is None or checksum(m.group(1)) != int(m.group(2), 16):  # checksum-check
        return BAD, 0
    return OK, nl + 1
