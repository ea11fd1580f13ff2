"""Recognising RTCM 3 frames inside a binary receiver stream.

A u-blox port of an RTK base (or a rover fed corrections on the same UART) carries RTCM 3 beside
UBX and NMEA. A frame (RTCM 10403, section 4) is the preamble ``0xD3``, 6 reserved bits (0), a
10-bit payload length (0..1023 bytes), the payload, and a CRC-24Q over everything before it
(:mod:`drivers.gnss.crc24q`). The binary parsers use :func:`match` to tell such a frame (counted,
not garbage, and never searched for UBX sync pairs) from a stray ``0xD3`` byte; like
:func:`drivers.gnss.nmea_scan.match`, it only classifies, the caller counts.
"""

from __future__ import annotations

from drivers.gnss.crc24q import crc24q_bytes

PREAMBLE = 0xD3
HEADER_LEN = 3
CRC_LEN = 3
MAX_PAYLOAD = 1023
NEED_MORE, BAD, OK = 0, 1, 2


def message_number(frame: bytes | bytearray) -> int:
    """The 12-bit message number (DF002) at the start of a frame's payload (1005, 1077 ...)."""
    return (frame[HEADER_LEN] << 4) | (frame[HEADER_LEN + 1] >> 4)


def match(buf: bytes | bytearray, start: int, end: int) -> tuple[int, int]:
    """Classify the bytes at ``buf[start] == 0xD3`` (``end`` = bytes available).

    Returns ``(OK, stop)`` with ``stop`` just after the CRC of a valid frame, ``(NEED_MORE, 0)``
    while what has arrived could still become one, else ``(BAD, 0)``.
    """
    if end - start < 2:
        return NEED_MORE, 0
    if buf[start + 1] & 0xFC:                              # the 6 reserved bits are 0
        return BAD, 0
    if end - start < HEADER_LEN:
        return NEED_MORE, 0
    length = ((buf[start + 1] & 0x03) << 8) | buf[start + 2]
    body_end = start + HEADER_LEN + length
    stop = body_end + CRC_LEN
    if end < stop:
        return NEED_MORE, 0
    crc = int.from_bytes(buf[body_end:stop], "big")
    if crc24q_bytes(buf[start:body_end]) != crc:  # checksum-check
        return BAD, 0
    return OK, stop
