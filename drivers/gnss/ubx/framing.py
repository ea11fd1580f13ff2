"""UBX framing: the frame checksum, frame building, and the incremental framer.

Frame: ``B5 62 | class | id | length U2 LE (payload only) | payload | CK_A CK_B``; the checksum
is the 8-bit Fletcher sum over class .. payload (../shared/reference/device-formats.md 1).

:class:`UbxFramer` finds the frames in a byte stream that also carries NMEA, RTCM3 or garbage.
Bytes are scanned for the sync pair with ``bytes.find``. A candidate is rejected (counted, then
the scan restarts one byte after its sync, so a good frame that starts inside it is still
found) when its class is not a UBX class, its length exceeds :data:`MAX_PAYLOAD` or does not
fit the layout of a message decoded here (``messages.length_possible``, checked before waiting
for the payload), its checksum fails, or the decoder refuses its content (``_dispatch`` returns
False). A false sync of another message with a large length holds back the frames behind it
until that many bytes have arrived (at most 8 KiB), never loses them. NMEA sentences between
frames are recognised and counted (``nmea``, :mod:`drivers.gnss.nmea_scan`), so
``skipped_bytes`` counts only bytes that are neither. It never raises: pyubx2 1.4.0's stream
reader does (``UnicodeDecodeError`` on a ``$`` + talker letter followed by non-UTF-8 bytes,
whatever ``quitonerror`` and ``protfilter`` say), which is why the stream is framed here and
pyubx2 is handed only what lies inside a checksummed frame.
"""

from __future__ import annotations

import struct

import numpy as np

from drivers.gnss import nmea_scan
from drivers.gnss.ubx.messages import UBX_CLASSES, length_possible
from drivers.parser import SkipCounter

SYNC = b"\xb5\x62"
HEADER_LEN = 6                      # sync, class, id, length
MAX_PAYLOAD = 8192                  # RAWX with 255 measurements is 8176 bytes

FRAMER_COUNTERS = ("bytes", "frames", "crc_errors", "resyncs", "skipped_bytes", "bad_class",
                   "bad_length", "nmea")

_CK_WEIGHTS = np.arange(HEADER_LEN + MAX_PAYLOAD, 0, -1, dtype=np.int64)


def checksum(body: bytes | bytearray | memoryview) -> bytes:
    """8-bit Fletcher checksum CK_A, CK_B over class, id, length and payload.

    CK_A = sum of the n bytes, CK_B = sum of the running CK_A = sum of (n - i) * byte_i (mod 256).
    """
    n = len(body)
    if n <= 64 or n > len(_CK_WEIGHTS):
        a = b = 0
        for x in body:
            a = (a + x) & 0xFF
            b = (b + a) & 0xFF
        return bytes((a, b))
    x = np.frombuffer(body, dtype=np.uint8)
    return bytes((int(x.sum()) & 0xFF, int(x @ _CK_WEIGHTS[-n:]) & 0xFF))


def encode_frame(cls: int, msg_id: int, payload: bytes) -> bytes:
    """A complete UBX frame around ``payload``."""
    if len(payload) > 0xFFFF:
        raise ValueError(f"UBX payload of {len(payload)} bytes")
    body = struct.pack("<BBH", cls, msg_id, len(payload)) + payload
    return SYNC + body + checksum(body)


class UbxFramer(SkipCounter):
    """Incremental UBX framer (the ``drivers.parser.FrameParser`` interface; module docstring).

    By itself it returns ``(cls, msg_id, payload)`` per checksummed frame; a decoder subclasses
    it, overrides :meth:`_dispatch` and passes its ``counters`` (at least :data:`FRAMER_COUNTERS`).
    """

    def __init__(self, counters: dict[str, int] | None = None):
        self._buf = bytearray()
        self._skipping = False
        self.counters = counters if counters is not None else dict.fromkeys(FRAMER_COUNTERS, 0)

    def _dispatch(self, cls: int, mid: int, payload: bytes, t_rx_ns: int, out: list) -> bool:
        """Decode one checksummed frame into ``out``; False: its content cannot be this
        message (counted ``bad_length``, and the scan resumes one byte after its sync)."""
        out.append((cls, mid, payload))
        return True

    def feed(self, data: bytes, t_rx_ns: int = 0) -> list:
        c = self.counters
        c["bytes"] += len(data)
        buf = self._buf
        buf += data
        out: list = []
        pos = 0                                   # consumed prefix, deleted once at the end
        n = len(buf)
        while True:
            i = buf.find(SYNC, pos)
            j = buf.find(b"$", pos, i if i >= 0 else n)
            if j >= 0:                            # a text sentence before the next sync?
                self._count_skip(j - pos)
                pos = j
                state, stop = nmea_scan.match(buf, j, n)
                if state == nmea_scan.NEED_MORE:
                    break
                if state == nmea_scan.OK:
                    c["nmea"] += 1
                    self._skipping = False
                    pos = stop
                else:
                    self._count_skip(1)
                    pos += 1
                continue
            if i < 0:
                keep = 1 if n > pos and buf[n - 1] == SYNC[0] else 0
                self._count_skip(n - keep - pos)
                pos = n - keep
                break
            self._count_skip(i - pos)
            pos = i
            if n - pos < HEADER_LEN:
                break
            cls, mid, length = buf[pos + 2], buf[pos + 3], buf[pos + 4] | (buf[pos + 5] << 8)
            if cls not in UBX_CLASSES:
                c["bad_class"] += 1
                self._count_skip(1)
                pos += 1
                continue
            if length > MAX_PAYLOAD or not length_possible(cls, mid, length):
                c["bad_length"] += 1
                self._count_skip(1)
                pos += 1
                continue
            end = pos + HEADER_LEN + length
            if n < end + 2:
                break
            body = memoryview(buf)[pos + 2:end]
            ok = checksum(body) == buf[end:end + 2]  # checksum-check
            if not ok:
                body.release()
                c["crc_errors"] += 1
                self._count_skip(1)
                pos += 1
                continue
            payload = bytes(body[4:])
            body.release()
            if self._dispatch(cls, mid, payload, t_rx_ns, out):
                c["frames"] += 1
                self._skipping = False
                pos = end + 2
            else:                                # known message, impossible content: not a frame
                c["bad_length"] += 1
                self._count_skip(1)
                pos += 1
        if pos:
            del buf[:pos]
        return out
