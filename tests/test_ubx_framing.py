"""The UBX framer on streams that also carry RTCM3 and stray text: every UBX frame arrives.

A u-blox base station port carries UBX, NMEA and RTCM3 (``D3 | 6 bits 0 + 10-bit length |
payload | CRC-24Q``). A reader that loses sync inside an RTCM3 payload meets arbitrary bytes,
among them ``$`` followed by a talker letter and non-UTF-8 bytes. pyubx2 1.4.0's stream
reader raises ``UnicodeDecodeError`` there (its NMEA path decodes the line before any error
policy applies); the framer must count those bytes as skipped and go on.
"""

from __future__ import annotations

import io
from pathlib import Path

import pytest
from pyubx2 import ERR_IGNORE, ERR_LOG, NMEA_PROTOCOL, RTCM3_PROTOCOL, UBX_PROTOCOL, UBXReader

from core.frames import GnssEpoch, ReceiverPosition
from drivers.gnss import ubx
from drivers.gnss.crc24q import crc24q_bytes

HEAD = Path(__file__).parent / "data" / "ubx_f9p_walk" / "gnss_1730_head.ubx"


def crc24q(data: bytes) -> int:
    """CRC-24Q of RTCM 10403 (polynomial 0x1864CFB, initial 0, no reflection), bit by bit."""
    crc = 0
    for byte in data:
        crc ^= byte << 16
        for _ in range(8):
            crc <<= 1
            if crc & 0x1000000:
                crc ^= 0x1864CFB
    return crc & 0xFFFFFF


def rtcm3(message_number: int, body: bytes) -> bytes:
    payload = bytes(((message_number >> 4) & 0xFF, (message_number & 0x0F) << 4)) + body
    frame = bytes((0xD3, (len(payload) >> 8) & 0x03, len(payload) & 0xFF)) + payload
    return frame + crc24q(frame).to_bytes(3, "big")


def real_frames() -> list[bytes]:
    """The UBX frames of the real F9 excerpt, split by the framer itself."""
    return [ubx.encode_frame(cls, mid, payload) for cls, mid, payload in ubx.UbxFramer().feed(HEAD.read_bytes())]


# '$G' + 'P' + non-UTF-8 bytes + LF inside an RTCM3 payload: what a reader out of sync meets
TRAP = b"\x00\x11$GP\xff\xfe\x80\x0a" + bytes(20)


def mixed_stream(frames: list[bytes], whole: list | None = None) -> bytes:
    """The frames with RTCM3 frames (whole ones appended to ``whole``) and stray text between."""
    out = bytearray()
    for k, f in enumerate(frames):
        out += f
        if k % 3 == 0:
            out += rtcm3(1077, TRAP)                       # a whole RTCM3 frame
            if whole is not None:
                whole.append(rtcm3(1077, TRAP))
        if k % 4 == 1:
            out += rtcm3(1005, TRAP)[1:]                  # one whose first byte was lost
        if k % 5 == 2:
            out += b"$\xc3\x28\xa0\xa1\x80\x81"           # '$' then invalid UTF-8, no line end
    return bytes(out)


def test_crc24q_check_value():
    assert crc24q(b"123456789") == 0xCDE703                # the CRC-24Q catalogue check value
    assert crc24q_bytes(b"123456789") == crc24q(b"123456789")     # the project's one CRC-24Q


def test_rtcm3_mixed_stream_loses_no_ubx_frame():
    frames = real_frames()
    clean = ubx.UbxParser("a").feed(b"".join(frames))
    assert sum(isinstance(f, GnssEpoch) for f in clean) > 5 and any(isinstance(f, ReceiverPosition) for f in clean)
    whole: list[bytes] = []
    data = mixed_stream(frames, whole)
    for read in (1, 7, 4096, len(data)):
        p = ubx.UbxParser("a")
        got = [f for k in range(0, len(data), read) for f in p.feed(data[k:k + read])]
        assert got == clean
        c = p.counters
        assert c["frames"] == len(frames) and c["crc_errors"] == 0
        assert c["rtcm3"] == len(whole) and c["rtcm3_bytes"] == sum(map(len, whole))
        assert c["skipped_bytes"] == len(data) - sum(map(len, frames)) - c["rtcm3_bytes"]
    framer = ubx.UbxFramer()
    assert [ubx.encode_frame(*f) for f in framer.feed(data)] == frames


@pytest.mark.parametrize("quitonerror", [ERR_IGNORE, ERR_LOG])
@pytest.mark.parametrize("protfilter", [UBX_PROTOCOL, UBX_PROTOCOL | NMEA_PROTOCOL | RTCM3_PROTOCOL])
def test_pyubx2_stream_reader_stops_on_the_same_stream(protfilter, quitonerror):
    """Why the framer is ours (measured with pyubx2 1.4.0): with an error policy that promises
    to go on, the stream reader still raises, and the frames after that point are lost. When
    this fails, pyubx2 has learnt to read such streams: reconsider (docs/gnss-drivers.md)."""
    frames = real_frames()
    reader = UBXReader(io.BytesIO(mixed_stream(frames)), protfilter=protfilter, quitonerror=quitonerror,
                       errorhandler=lambda err: None)
    seen = 0
    with pytest.raises(UnicodeDecodeError):
        for raw, _ in reader:
            seen += raw[:2] == ubx.SYNC
    assert seen < len(frames)
