"""A u-blox receiver's own log (raw UBX as the receiver wrote it, NMEA or RTCM3 mixed in), cut
into the stretches that follow each measurement epoch.

:func:`segments` cuts the bytes at the start of every RXM-RAWX frame (sync, class 0x02, id 0x15,
a length the layout allows, a good checksum: ``drivers.gnss.ubx.framing.checksum``); each
stretch is the RAWX and every byte after it up to the next RAWX, with the RAWX's time tag (the
receiver sends an epoch's RAWX, then whatever else it has until the next epoch). The bytes
before the first RAWX go with the first stretch. Joined again the stretches are the file, byte
for byte: ``compass sim --dataset`` plays them unchanged, each at its time tag, and
``compass ttff`` feeds them to the daemon's parser (:func:`read_log`), every frame stamped with
its stretch's GPS time (as ``drivers.gnss.rinex`` stamps RINEX epochs).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from core.constants import SECONDS_PER_WEEK
from drivers.gnss import receiver_driver
from drivers.gnss.ubx.framing import HEADER_LEN, SYNC, checksum
from drivers.gnss.ubx.messages import CLS_RXM, ID_RXM_RAWX, RAWX_HEAD_STRUCT, length_possible

_RAWX_START = SYNC + bytes((CLS_RXM, ID_RXM_RAWX))


@dataclass(frozen=True)
class Segment:
    t_gps_s: float          # GPS seconds (week * 604800 + rcvTow) of the RAWX that opens it
    data: bytes             # that RAWX and every byte up to the next one


def rawx_positions(data: bytes) -> list[tuple[int, float]]:
    """(offset, GPS seconds) of every well-formed RXM-RAWX frame in ``data``."""
    out = []
    i = data.find(_RAWX_START)
    while i >= 0:
        nxt = i + 1
        if i + HEADER_LEN <= len(data):
            n = int.from_bytes(data[i + 4:i + 6], "little")
            end = i + HEADER_LEN + n + 2
            if (length_possible(CLS_RXM, ID_RXM_RAWX, n) and end <= len(data)
                    and checksum(data[i + 2:i + HEADER_LEN + n]) == data[end - 2:end]):
                tow, week = RAWX_HEAD_STRUCT.unpack_from(data, i + HEADER_LEN)[:2]
                out.append((i, week * SECONDS_PER_WEEK + tow))
                nxt = end
        i = data.find(_RAWX_START, nxt)
    return out


def segments(data: bytes) -> list[Segment]:
    """The log cut at every RAWX (module docstring); empty if it has none."""
    pos = rawx_positions(data)
    out = []
    for k, (i, t) in enumerate(pos):
        start = 0 if k == 0 else i
        end = pos[k + 1][0] if k + 1 < len(pos) else len(data)
        out.append(Segment(t, data[start:end]))
    return out


def read_log(path: str | Path, receiver_id: str) -> tuple[list[tuple[float, object]], dict]:
    """Every frame the daemon's u-blox parser (``drivers.gnss.receiver_driver("ubx").parser``)
    makes of the log, with its stretch's GPS seconds, and the parser's counters."""
    parser = receiver_driver("ubx").parser(receiver_id)
    frames = []
    for seg in segments(Path(path).read_bytes()):
        t_ns = int(round(seg.t_gps_s * 1e9))
        frames += [(seg.t_gps_s, f) for f in parser.feed(seg.data, t_ns)]
    return frames, dict(parser.counters)
