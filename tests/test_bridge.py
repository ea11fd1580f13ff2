"""IMU bridge frame protocol v1: CRC, encoder layout, parser round trips and fuzzing."""

import struct

import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from drivers.imu import bridge
from drivers.imu.bridge import BridgeFrame, BridgeParser, encode_frame, crc16_ccitt_false
from drivers.parser import REQUIRED_COUNTERS, FrameParser


def crc_bitwise(data: bytes) -> int:
    """Independent bit-by-bit CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF)."""
    crc = 0xFFFF
    for b in data:
        crc ^= b << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) if crc & 0x8000 else (crc << 1)
            crc &= 0xFFFF
    return crc


def test_crc_check_value():
    assert crc16_ccitt_false(b"123456789") == 0x29B1
    assert crc_bitwise(b"123456789") == 0x29B1


@given(st.binary(max_size=64))
def test_crc_matches_bitwise(data):
    assert crc16_ccitt_false(data) == crc_bitwise(data)


def test_encoder_layout_byte_by_byte():
    raw = encode_frame(0x12, 0x1234, 0xDEADBEEF, [0x8001, 0x0FFF])
    assert raw[:2] == b"\xa5\x5a"
    assert raw[2] == 1                                   # version
    assert raw[3] == 0x12                                # sensor id
    assert raw[4:6] == b"\x34\x12"                       # seq, little-endian
    assert raw[6:10] == b"\xef\xbe\xad\xde"              # t_us, little-endian
    assert raw[10] == 2                                  # n words
    assert raw[11:15] == b"\x01\x80\xff\x0f"
    assert len(raw) == 13 + 2 * 2
    assert struct.unpack("<H", raw[15:])[0] == crc_bitwise(raw[2:15])


def test_encoder_wraps_and_rejects():
    raw = encode_frame(0x10, 0x10001, 2**32 + 5, [])
    (f,) = BridgeParser().feed(raw)
    assert (f.seq, f.t_us, f.words) == (1, 5, ())
    with pytest.raises(ValueError):
        encode_frame(0x10, 0, 0, [0] * 17)
    with pytest.raises(ValueError):
        encode_frame(0x10, 0, 0, [0x10000])
    with pytest.raises(ValueError):
        encode_frame(0x100, 0, 0, [])


def test_parser_protocol_and_counters():
    p = BridgeParser()
    assert isinstance(p, FrameParser)
    assert all(k in p.counters for k in REQUIRED_COUNTERS)


def test_round_trip_byte_at_a_time_keeps_rx_time():
    raw = encode_frame(0x20, 7, 123456, [1, 2, 3, 4])
    p = BridgeParser()
    got = []
    for i, b in enumerate(raw):
        got += p.feed(bytes([b]), t_rx_ns=1000 + i)
    assert got == [BridgeFrame(0x20, 7, 123456, (1, 2, 3, 4), 1000 + len(raw) - 1)]
    assert p.counters["frames"] == 1 and p.counters["bytes"] == len(raw)
    assert p.counters["resyncs"] == 0


def test_garbage_then_frame_counts_one_resync():
    raw = encode_frame(0x30, 1, 2, [5, 6, 7])
    p = BridgeParser()
    got = p.feed(b"\x00\x01\x02\xa5" + raw)
    assert [f.words for f in got] == [(5, 6, 7)]
    assert p.counters["resyncs"] == 1 and p.counters["skipped_bytes"] == 4


def test_corrupted_frame_counted_and_next_found():
    a = bytearray(encode_frame(0x10, 1, 10, [100]))
    a[12] ^= 0x40                      # flip a bit in the word
    b = encode_frame(0x10, 2, 20, [200])
    p = BridgeParser()
    got = p.feed(bytes(a) + b)
    assert [f.seq for f in got] == [2]
    assert p.counters["crc_errors"] == 1


def test_bad_version_and_length_rejected():
    good = encode_frame(0x10, 3, 30, [1])
    bad_v = bytearray(good)
    bad_v[2] = 2
    bad_n = bytearray(good)
    bad_n[10] = 17
    p = BridgeParser()
    got = p.feed(bytes(bad_v) + bytes(bad_n) + good)
    assert [f.seq for f in got] == [3]
    assert p.counters["bad_version"] == 1 and p.counters["bad_length"] == 1


def test_frame_inside_truncated_frame_is_found():
    """A truncated frame whose length field swallows the next frame: the next one still arrives."""
    long_ = encode_frame(0x20, 1, 1, list(range(16)))
    short = encode_frame(0x12, 9, 9, [42])
    p = BridgeParser()
    got = p.feed(long_[:14] + short + bytes(bridge.MAX_FRAME_LEN))
    assert [f.seq for f in got] == [9]


# ---- fuzzing -------------------------------------------------------------------------------

frames_st = st.builds(
    lambda sid, seq, t, words: (sid, seq, t, tuple(words)),
    st.integers(0, 255), st.integers(0, 0xFFFF), st.integers(0, 0xFFFFFFFF),
    st.lists(st.integers(0, 0xFFFF), max_size=bridge.MAX_WORDS))

# a piece of the stream: a good frame, random garbage, a truncated or a corrupted frame
piece_st = st.one_of(
    st.tuples(st.just("good"), frames_st),
    st.tuples(st.just("garbage"), st.binary(min_size=1, max_size=40)),
    st.tuples(st.just("truncated"), st.tuples(frames_st, st.integers(1, 100))),
    st.tuples(st.just("corrupt"), st.tuples(frames_st, st.integers(0, 10_000), st.integers(1, 255))),
)


def build_stream(pieces):
    out, good = bytearray(), []
    for kind, arg in pieces:
        if kind == "good":
            out += encode_frame(*arg)
            good.append(arg)
        elif kind == "garbage":
            out += arg
        elif kind == "truncated":
            # cut before the CRC: a frame missing only (part of) its CRC is completed by whatever
            # follows, and with one byte missing that matches by chance once in 256 (the CRC's
            # limit, not the parser's), so such a cut cannot promise anything
            raw = encode_frame(*arg[0])
            out += raw[: max(1, arg[1] % (len(raw) - bridge.CRC_LEN))]
        else:
            raw = bytearray(encode_frame(*arg[0]))
            raw[arg[1] % len(raw)] ^= arg[2]
            out += raw
    # a flush: enough non-sync bytes that a false sync near the end is resolved
    out += bytes(bridge.MAX_FRAME_LEN)
    return bytes(out), good


def check_stream(pieces, cuts):
    data, good = build_stream(pieces)
    p = BridgeParser()
    got, pos = [], 0
    for c in sorted(set(c % (len(data) + 1) for c in cuts)) + [len(data)]:
        got += p.feed(data[pos:c])
        pos = c
    assert [(f.sensor_id, f.seq, f.t_us, f.words) for f in got] == good
    assert p.counters["frames"] == len(good)
    assert p.counters["bytes"] == len(data)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(piece_st, max_size=30), st.lists(st.integers(0, 10_000), max_size=20))
def test_fuzz_no_good_frame_lost(pieces, cuts):
    check_stream(pieces, cuts)


@pytest.mark.slow
@settings(max_examples=20_000, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(piece_st, max_size=60), st.lists(st.integers(0, 10_000), max_size=40))
def test_fuzz_no_good_frame_lost_long(pieces, cuts):
    check_stream(pieces, cuts)


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=2000))
def test_fuzz_random_bytes_never_raise(data):
    p = BridgeParser()
    for i in range(0, len(data), 7):
        p.feed(data[i:i + 7])
    assert p.counters["bytes"] == len(data)
    assert len(p._buf) < bridge.MAX_FRAME_LEN
