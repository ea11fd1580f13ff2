"""IMU bridge frame protocol v1: parser and encoder.

The SPI/I2C sensors sit behind a microcontroller that reads their output registers on each
sample tick and forwards the raw 16-bit register words over a serial line, one frame per
sensor chip per tick. All multi-byte fields are little-endian.

Frame layout (``n`` = number of register words, 0..16; total length 13 + 2n bytes)::

    offset  size  field
    0       1     sync 0xA5
    1       1     sync 0x5A
    2       1     protocol version, 0x01
    3       1     sensor id (see below)
    4       2     sequence counter, u16, +1 per frame of this sensor id, wraps 0xFFFF -> 0
    6       4     microcontroller timestamp of the sample, u32 microseconds, wraps (~71.6 min)
    10      1     n, number of register words that follow (0..16)
    11      2n    raw register words, u16 each, exactly as read from the chip
    11+2n   2     CRC-16/CCITT-FALSE over bytes 2 .. 10+2n (version through the last word)

CRC-16/CCITT-FALSE: polynomial 0x1021, initial value 0xFFFF, no reflection, no final XOR;
the check value of the ASCII string "123456789" is 0x29B1 (``binascii.crc_hqx(data, 0xFFFF)``).

Sensor ids and their words (one frame per chip; all chips sampled on a tick carry the same
``t_us``). Each chip module owns its ids and words (``SENSOR_IDS``, ``WORDS``; the chips are
the rows of ``drivers.imu.CHIPS``); those of the chips the bridge carries today:

    0x10, 0x11, 0x12  ADIS16255 gyroscope on sensor axis x, y, z: GYRO_OUT[, TEMP_OUT[, DIAG_STAT]]
    0x20              SCA3000 accelerometer: X, Y, Z[, TEMP]
    0x30              HMC5843 magnetometer: X, Y, Z[, STATUS]

The protocol itself is generic: the parser returns every well-formed frame whatever its
sensor id; decoding the words is the job of the chip modules (``drivers.imu.decoder``).

Parser behaviour (``drivers.parser.FrameParser``): bytes are scanned for the sync pair. A
candidate whose version is not 1, whose ``n`` exceeds 16 or whose CRC does not match is
counted and the scan restarts one byte after its sync, so a good frame starting inside a bad
one is still found. A run of skipped bytes counts one resync. A false sync may hold back the
frames after it until at most one maximum frame length (45 bytes) more has arrived.
The CRC's own limit: a frame cut short inside its CRC is completed by the bytes that follow
and, with one CRC byte missing, passes by chance once in 256; that false frame takes the next
frame's first sync byte and with it that frame.
"""

from __future__ import annotations

import binascii
import struct
from dataclasses import dataclass

from drivers.parser import SkipCounter

SYNC = b"\xa5\x5a"
VERSION = 1
MAX_WORDS = 16
HEADER_LEN = 11                 # sync .. n
CRC_LEN = 2
MIN_FRAME_LEN = HEADER_LEN + CRC_LEN
MAX_FRAME_LEN = HEADER_LEN + 2 * MAX_WORDS + CRC_LEN

_HEAD = struct.Struct("<2sBBHIB")
_CRC = struct.Struct("<H")


def crc16_ccitt_false(data: bytes, crc: int = 0xFFFF) -> int:
    """CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF); ``crc16_ccitt_false(b"123456789") == 0x29B1``."""
    return binascii.crc_hqx(data, crc)


@dataclass(frozen=True, slots=True)
class BridgeFrame:
    sensor_id: int
    seq: int                    # u16 sequence counter of this sensor id
    t_us: int                   # u32 microcontroller timestamp, microseconds (wraps)
    words: tuple[int, ...]      # raw u16 register words
    t_rx_ns: int = 0            # host monotonic time of the read that completed the frame


def encode_frame(sensor_id: int, seq: int, t_us: int, words) -> bytes:
    """Bytes of one v1 frame. ``seq`` and ``t_us`` are taken modulo their field width."""
    words = tuple(int(w) for w in words)
    if not 0 <= sensor_id <= 0xFF:
        raise ValueError(f"sensor id {sensor_id} outside 0..255")
    if len(words) > MAX_WORDS:
        raise ValueError(f"{len(words)} words, at most {MAX_WORDS}")
    if any(not 0 <= w <= 0xFFFF for w in words):
        raise ValueError("register words must be 0..0xFFFF")
    body = _HEAD.pack(SYNC, VERSION, sensor_id, seq & 0xFFFF, t_us & 0xFFFFFFFF, len(words))
    body += struct.pack(f"<{len(words)}H", *words)
    return body + _CRC.pack(crc16_ccitt_false(body[2:]))


class BridgeParser(SkipCounter):
    """Incremental parser of bridge v1 frames (see the module docstring)."""

    def __init__(self):
        self._buf = bytearray()
        self._skipping = False      # inside a run of skipped bytes (counted once as a resync)
        self.counters = {"bytes": 0, "frames": 0, "crc_errors": 0, "resyncs": 0,
                         "skipped_bytes": 0, "bad_version": 0, "bad_length": 0}

    def _skip(self, n: int) -> None:
        if n <= 0:
            return
        del self._buf[:n]
        self._count_skip(n)

    def feed(self, data: bytes, t_rx_ns: int = 0) -> list[BridgeFrame]:
        c = self.counters
        c["bytes"] += len(data)
        buf = self._buf
        buf += data
        out: list[BridgeFrame] = []
        while True:
            i = buf.find(SYNC)
            if i < 0:
                # keep a trailing first sync byte: its partner may come with the next read
                self._skip(len(buf) - (1 if buf.endswith(SYNC[:1]) else 0))
                break
            self._skip(i)
            if len(buf) < HEADER_LEN:
                break
            _, version, sensor_id, seq, t_us, n = _HEAD.unpack_from(buf, 0)
            if version != VERSION:
                c["bad_version"] += 1
                self._skip(1)
                continue
            if n > MAX_WORDS:
                c["bad_length"] += 1
                self._skip(1)
                continue
            end = HEADER_LEN + 2 * n
            if len(buf) < end + CRC_LEN:
                break
            (crc,) = _CRC.unpack_from(buf, end)
            if crc != crc16_ccitt_false(bytes(buf[2:end])):  # checksum-check
                c["crc_errors"] += 1
                self._skip(1)
                continue
            words = struct.unpack_from(f"<{n}H", buf, HEADER_LEN)
            out.append(BridgeFrame(sensor_id, seq, t_us, words, t_rx_ns))
            del buf[:end + CRC_LEN]
            self._skipping = False
            c["frames"] += 1
        return out
