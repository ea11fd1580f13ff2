"""UBX framing: the frame checksum, frame building, and the incremental framer.

Frame: ``B5 62 | class | id | length U2 LE (payload only) | payload | CK_A CK_B``; the checksum
is the 8-bit Fletcher sum over class .. payload (../shared/reference/device-formats.md 1).

:class:`UbxFramer` finds the frames in a byte stream that also carries NMEA, RTCM3 or garbage.
The scan looks for the next UBX sync pair, ``$`` or RTCM3 preamble ``0xD3``. A UBX candidate is
rejected (counted, then the scan restarts one byte after its sync, so a good frame that starts
inside it is still found) when its class is not a UBX class (``bad_class``), its length exceeds
:data:`MAX_PAYLOAD` or breaks the rule of its message (``messages.LENGTH_RULES``, checked
before waiting for the payload: ``bad_length``), its checksum fails (``crc_errors``), or the
decoder refuses its content (``_dispatch`` returns False: ``bad_length``). NMEA sentences
(:mod:`drivers.gnss.nmea_scan`, counted ``nmea``) and RTCM3 frames (:mod:`drivers.gnss.rtcm3_scan`,
counted ``rtcm3``, their bytes ``rtcm3_bytes``) between frames are recognised, so
``skipped_bytes`` counts only bytes that are none of the three and ``crc_errors`` only UBX
frames whose checksum failed.

No header holds the stream hostage: a candidate still waiting for the bytes its header
announces (a false sync of an undecoded message with a large length, a false RTCM3 preamble, a
``$`` of a line that never ends) is given up as soon as a complete valid frame or sentence of
any of the three protocols starts after its first byte (counted ``false_headers``), and the scan
resumes one byte after it; so the frames behind a false header come out the moment the first
of them is whole, never one epoch later. (A genuine frame whose payload held a complete,
checksummed frame of its own would be given up the same way: a chance of about 2^-16 per sync
pair in a payload, times the class and length rules.) It never raises: pyubx2 1.4.0's stream
reader does (``UnicodeDecodeError`` on a ``$`` + talker letter followed by non-UTF-8 bytes,
whatever ``quitonerror`` and ``protfilter`` say), which is why the stream is framed here and
pyubx2 is handed only what lies inside a checksummed frame.
"""

from __future__ import annotations

import struct

import numpy as np

from drivers.gnss import nmea_scan, rtcm3_scan
from drivers.gnss.ubx.messages import UBX_CLASSES, length_possible
from drivers.parser import SkipCounter

SYNC = b"\xb5\x62"
HEADER_LEN = 6                      # sync, class, id, length
MAX_PAYLOAD = 8192                  # RAWX with 255 measurements is 8176 bytes

FRAMER_COUNTERS = ("bytes", "frames", "crc_errors", "resyncs", "skipped_bytes", "bad_class",
                   "bad_length", "false_headers", "nmea", "rtcm3", "rtcm3_bytes")

NEED_MORE, BAD, OK = 0, 1, 2                # candidate states (as nmea_scan / rtcm3_scan)
_UBX, _NMEA, _RTCM3 = 0, 1, 2               # candidate kinds
_DOLLAR, _D3 = ord("$"), rtcm3_scan.PREAMBLE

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
            q, kind = _next_candidate(buf, pos, n)
            if q < 0:
                keep = 1 if n > pos and buf[n - 1] == SYNC[0] else 0
                self._count_skip(n - keep - pos)
                pos = n - keep
                break
            self._count_skip(q - pos)
            pos = q
            state, stop, why = _classify(buf, q, n, kind)
            if state == NEED_MORE:
                if not _valid_after(buf, q + 1, n):
                    break
                c["false_headers"] += 1          # a whole frame starts inside what it announces
                state, why = BAD, ""
            if state == BAD:
                if why:
                    c[why] += 1
                self._count_skip(1)
                pos += 1
                continue
            if kind == _NMEA:
                c["nmea"] += 1
                self._skipping = False
                pos = stop
            elif kind == _RTCM3:
                c["rtcm3"] += 1
                c["rtcm3_bytes"] += stop - q
                self._skipping = False
                pos = stop
            else:
                body = memoryview(buf)[q + 2:stop - 2]
                payload = bytes(body[4:])
                body.release()
                if self._dispatch(buf[q + 2], buf[q + 3], payload, t_rx_ns, out):
                    c["frames"] += 1
                    self._skipping = False
                    pos = stop
                else:                            # known message, impossible content: not a frame
                    c["bad_length"] += 1
                    self._count_skip(1)
                    pos += 1
        if pos:
            del buf[:pos]
        return out


def _next_candidate(buf: bytearray, pos: int, n: int) -> tuple[int, int]:
    """The first place at or after ``pos`` where a UBX frame, a sentence or an RTCM3 frame may
    start, and which; (-1, -1) if none (a trailing first sync byte is left to the caller)."""
    i = buf.find(SYNC, pos)
    lim = i if i >= 0 else n
    j = buf.find(b"$", pos, lim)
    if j >= 0:
        lim = j
    k = buf.find(b"\xd3", pos, lim)
    if k >= 0:
        return k, _RTCM3
    if j >= 0:
        return j, _NMEA
    return (i, _UBX) if i >= 0 else (-1, -1)


def _classify(buf: bytearray, q: int, n: int, kind: int) -> tuple[int, int, str]:
    """(state, end, counter) of the candidate at ``q``: NEED_MORE, BAD with the counter of the
    rejection ("" for a stray ``$`` or ``0xD3``), or OK with the end of the frame. Counts nothing."""
    if kind == _NMEA:
        state, stop = nmea_scan.match(buf, q, n)
        return state, stop, ""
    if kind == _RTCM3:
        state, stop = rtcm3_scan.match(buf, q, n)
        return state, stop, ""
    if n - q < HEADER_LEN:
        return NEED_MORE, 0, ""
    cls, mid, length = buf[q + 2], buf[q + 3], buf[q + 4] | (buf[q + 5] << 8)
    if cls not in UBX_CLASSES:
        return BAD, 0, "bad_class"
    if length > MAX_PAYLOAD or not length_possible(cls, mid, length):
        return BAD, 0, "bad_length"
    end = q + HEADER_LEN + length
    if n < end + 2:
        return NEED_MORE, 0, ""
    body = memoryview(buf)[q + 2:end]
    ok = checksum(body) == buf[end:end + 2]  # checksum-check
    body.release()
    if not ok:
        return BAD, 0, "crc_errors"
    return OK, end + 2, ""


def _valid_after(buf: bytearray, start: int, n: int) -> bool:
    """Whether a complete valid UBX frame, sentence or RTCM3 frame starts at or after ``start``
    (the proof that an incomplete candidate before it was a false header)."""
    pos = start
    while True:
        q, kind = _next_candidate(buf, pos, n)
        if q < 0:
            return False
        if _classify(buf, q, n, kind)[0] == OK:
            return True
        pos = q + 1
