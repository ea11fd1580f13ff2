"""No header holds a stream hostage (issue 14): after a false header, whatever it announces,
each good frame behind it comes out with the read that completes it, for every byte-stream
parser of the daemon. UBX gives up a waiting candidate once a whole valid frame starts inside
it (drivers/gnss/ubx/framing.py); the Ashtech parser once another ``$PASHR`` header starts inside
the announced message or a ``$`` ends the text; the IMU bridge never waits longer than one
frame of 45 bytes (16 words)."""

from __future__ import annotations

from pathlib import Path

import pytest

from core.frames import GnssEpoch, SatObservation
from drivers.gnss import ashtech as A
from drivers.gnss import ubx
from drivers.imu.bridge import MAX_FRAME_LEN, BridgeParser, encode_frame

HEAD = Path(__file__).parent / "data" / "ubx_f9p_walk" / "gnss_1730_head.ubx"


def _ubx_frames() -> list[bytes]:
    return [ubx.encode_frame(c, m, p) for c, m, p in ubx.UbxFramer().feed(HEAD.read_bytes())][:6]


def _ashtech_frames() -> list[bytes]:
    out = []
    for k in range(6):
        sat = SatObservation(prn=3 + k, pseudorange_m=2.1e7 + k, carrier_phase_cyc=1.1e8, doppler_hz=-300.0,
                             cn0_dbhz=42.0, lock_time_s=5.0)
        out.append(A.encode_mca(A.mca_records_from_epoch(GnssEpoch("a", 2300, 1000.0 + k, 0, (sat,)))[0]))
    return out


def _bridge_frames() -> list[bytes]:
    return [encode_frame(0x12, k, 1000 * k, (100 + k, 200, 0)) for k in range(6)]


PARSERS = {"ubx": (lambda: ubx.UbxParser("a"), _ubx_frames),
           "ashtech": (lambda: A.AshtechParser("a"), _ashtech_frames),
           "bridge": (BridgeParser, _bridge_frames)}
HEADERS = {
    ("ubx", "undecoded UBX class, 8 KiB"): ubx.SYNC + bytes([0x0A, 0x04, 0x00, 0x20]),   # the six bytes
    ("ubx", "decodable RAWX length, 8 KiB"): ubx.SYNC + bytes([0x02, 0x15, 0xF0, 0x1F]),
    ("ubx", "RTCM3 preamble, 1023 bytes"): b"\xd3\x03\xff",
    ("ubx", "text line without end"): b"$GPGGA,123519,4807.038,N",
    ("ashtech", "SNV header"): b"$PASHR,SNV,",
    ("ashtech", "text line without end"): b"$GPGGA,123519,4807.038,N",
    ("bridge", "16 words announced"): b"\xa5\x5a\x01\x12\x00\x00\x00\x00\x00\x00\x10",
}


@pytest.mark.parametrize("kind, name", list(HEADERS))
def test_a_false_header_holds_back_no_whole_frame(kind, name):
    make, frames_of = PARSERS[kind]
    frames = frames_of()
    header = HEADERS[kind, name]
    p = make()
    p.feed(frames[0] + header)
    accepted = []                             # frames accepted by each read of one whole frame
    for f in frames[1:]:
        n0 = p.counters["frames"]
        p.feed(f)
        accepted.append(p.counters["frames"] - n0)
    if kind == "bridge":                      # held back by at most one frame length (45 bytes)
        assert len(header) + len(frames[1]) + len(frames[2]) >= MAX_FRAME_LEN
        assert sum(accepted[:2]) >= 1 and accepted[2:] == [1] * 3
    else:
        assert accepted == [1] * (len(frames) - 1)
    assert p.counters["frames"] == len(frames)
    assert p.counters["skipped_bytes"] == len(header)
    if kind == "ubx" and not name.startswith("text"):
        assert p.counters["false_headers"] == 1


def test_a_genuine_frame_arriving_in_pieces_is_not_given_up():
    big = max((ubx.encode_frame(c, m, p) for c, m, p in ubx.UbxFramer().feed(HEAD.read_bytes())), key=len)
    p = ubx.UbxParser("a")
    for k in range(0, len(big), 7):
        p.feed(big[k:k + 7])
    assert p.counters["frames"] == 1 and p.counters["false_headers"] == 0 and p.counters["skipped_bytes"] == 0
