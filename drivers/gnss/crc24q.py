"""CRC-24Q, the one implementation in the project: RTCM 3 frames (``drivers.gnss.rtcm3_scan``),
Galileo I/NAV pages and BeiDou B-CNAV1 subframes.

Generator g(x) = x^24 + x^23 + x^18 + x^17 + x^14 + x^11 + x^10 + x^7 + x^6 + x^5 + x^4 + x^3
+ x + 1 (0x1864CFB), initial value 0, no reflection, no final XOR (RTCM 10403 section 4;
Galileo OS SIS ICD 4.3.3.2, ../shared/reference/multi-gnss.md section 2). These are the
parameters of the CRC-24/LTE-A catalogue entry, whose published check value is that of the
ASCII string "123456789": 0xCDE703 (``crc24q_bytes(b"123456789")``, tests/test_rtcm3.py).

With an initial value of 0, leading zero bits do not change the remainder, so a message of any
bit length is left-padded to whole bytes and run through the same byte table (:func:`crc24q`).
"""

from __future__ import annotations

POLY = 0x864CFB                     # g(x) without the x^24 term
CHECK_VALUE = 0xCDE703              # CRC-24/LTE-A check: crc24q_bytes(b"123456789")


def _table() -> tuple[int, ...]:
    out = []
    for b in range(256):
        c = b << 16
        for _ in range(8):
            c = ((c << 1) ^ POLY) & 0xFFFFFF if c & 0x800000 else (c << 1) & 0xFFFFFF
        out.append(c)
    return tuple(out)


_TABLE = _table()


def crc24q_bytes(data: bytes | bytearray | memoryview) -> int:
    """CRC-24Q of a byte string (an RTCM 3 frame from its preamble to the end of its payload)."""
    crc, table = 0, _TABLE
    for byte in data:
        crc = ((crc << 8) & 0xFFFFFF) ^ table[(crc >> 16) ^ byte]
    return crc


def crc24q(value: int, n_bits: int) -> int:
    """CRC-24Q of the ``n_bits``-bit message ``value`` (its first bit is the most significant):
    the form of navigation-message bit fields."""
    return crc24q_bytes(value.to_bytes((n_bits + 7) // 8, "big"))
