"""RTCM 3 on a u-blox port: recognised and counted, never taken for garbage or for UBX frames
with bad checksums (a false header of any of them holds nothing back: tests/test_false_headers.py).

CRC-24Q (drivers/gnss/crc24q.py) is checked against the published check value and against
pyrtcm's own implementation; the RTCM3 frames here are built by this file (its own bit-by-bit
CRC) and accepted by pyrtcm's reader, so the frame layout is not only ours. The fuzz test mixes
the real F9 excerpt's UBX frames with RTCM3 frames whole, cut short or with one byte changed,
and garbage, cut into random reads, and judges against what the generator wrote: every UBX
frame arrives, ``rtcm3`` counts exactly the whole RTCM3 frames, and every other byte is a
skipped byte. It kills the mutant of rtcm3_scan's CRC comparison (tests/mutation_probe.py).
"""

from __future__ import annotations

import random
from pathlib import Path

from hypothesis import HealthCheck, given, settings, strategies as st
from pyrtcm import RTCMReader
from pyrtcm.rtcmhelpers import calc_crc24q

from drivers.gnss import rtcm3_scan, ubx
from drivers.gnss.crc24q import CHECK_VALUE, crc24q, crc24q_bytes

HEAD = Path(__file__).parent / "data" / "ubx_f9p_walk" / "gnss_1730_head.ubx"


def crc24q_bitwise(data: bytes) -> int:
    """CRC-24Q bit by bit (RTCM 10403: polynomial 0x1864CFB, initial 0, no reflection)."""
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
    return frame + crc24q_bitwise(frame).to_bytes(3, "big")


def real_frames() -> list[bytes]:
    return [ubx.encode_frame(c, m, p) for c, m, p in ubx.UbxFramer().feed(HEAD.read_bytes())]


def test_crc24q_check_value_and_pyrtcm():
    assert crc24q_bytes(b"123456789") == CHECK_VALUE == 0xCDE703     # CRC-24/LTE-A catalogue
    assert crc24q(int.from_bytes(b"123456789", "big"), 72) == CHECK_VALUE
    assert crc24q(0b1011, 4) == crc24q_bytes(b"\x0b")               # bit strings: left-padded
    rng = random.Random(3)
    for n in (0, 1, 2, 3, 100, 1029):
        data = bytes(rng.randrange(256) for _ in range(n))
        assert crc24q_bytes(data) == calc_crc24q(data) == crc24q_bitwise(data)


def test_frames_are_rtcm3_for_pyrtcm_and_the_scanner():
    rng = random.Random(5)
    for number, size in ((1005, 17), (1077, 400), (1230, 6), (4072, 1019)):
        frame = rtcm3(number, bytes(rng.randrange(256) for _ in range(size)))
        assert calc_crc24q(frame) == 0                              # pyrtcm's frame check
        if number == 1005:                                          # a fixed layout: decodes
            assert RTCMReader.parse(frame, validate=1).identity == "1005"
        assert rtcm3_scan.message_number(frame) == number
        assert rtcm3_scan.match(frame, 0, len(frame)) == (rtcm3_scan.OK, len(frame))
        assert rtcm3_scan.match(frame, 0, len(frame) - 1)[0] == rtcm3_scan.NEED_MORE
        bad = bytearray(frame)
        bad[len(frame) // 2] ^= 0x40
        assert rtcm3_scan.match(bad, 0, len(bad))[0] == rtcm3_scan.BAD
    assert rtcm3_scan.match(b"\xd3\x04\x00", 0, 3)[0] == rtcm3_scan.BAD        # reserved bits set


def base_station_stream(seed: int = 1) -> tuple[bytes, list[bytes], list[bytes]]:
    """What an RTK base's u-blox port sends each second: UBX (the real F9 frames), then the
    RTCM3 observation and station messages (random bodies of their usual sizes)."""
    rng = random.Random(seed)
    frames, msgs, out = real_frames(), [], bytearray()
    for k, f in enumerate(frames):
        out += f
        if k % 4 == 3:
            for number, size in ((1005, 17), (1077, 380), (1087, 250), (1230, 6)):
                m = rtcm3(number, bytes(rng.randrange(256) for _ in range(size)))
                msgs.append(m)
                out += m
    return bytes(out), frames, msgs


def test_base_station_port_counts_rtcm3_not_garbage():
    data, frames, msgs = base_station_stream()
    for read in (1, 64, 4096):
        p = ubx.UbxParser("a")
        for k in range(0, len(data), read):
            p.feed(data[k:k + read])
        c = p.counters
        assert c["frames"] == len(frames) and c["rtcm3"] == len(msgs)
        assert c["rtcm3_bytes"] == sum(map(len, msgs))
        assert c["skipped_bytes"] == c["crc_errors"] == c["bad_class"] == c["bad_length"] == 0
        assert c["false_headers"] == 0 and c["bytes"] == len(data)
    print(f"\nbase-station stream: {len(data)} bytes, {len(frames)} UBX frames, {len(msgs)} RTCM3 "
          f"frames ({100 * c['rtcm3_bytes'] / len(data):.0f} % of the bytes), skipped 0, crc_errors 0")


# ---- fuzz: UBX + RTCM3 + garbage ---------------------------------------------------------------

FRAMES = real_frames()[:12]
piece = st.one_of(
    st.tuples(st.just("ubx"), st.integers(0, len(FRAMES) - 1)),
    st.tuples(st.just("rtcm3"), st.integers(1, 1023 - 2), st.integers(0, 2 ** 32)),
    st.tuples(st.just("rtcm3_cut"), st.integers(1, 300), st.floats(0.0, 0.999)),
    st.tuples(st.just("rtcm3_bad"), st.integers(1, 300), st.floats(0.0, 0.999), st.integers(1, 255)),
    st.tuples(st.just("garbage"), st.binary(min_size=1, max_size=60)),
)


def _body(size: int, seed: int) -> bytes:
    rng = random.Random(seed)
    return bytes(rng.randrange(256) for _ in range(size))


def fletcher8(body: bytes) -> bytes:
    a = b = 0
    for x in body:
        a = (a + x) & 0xFF
        b = (b + a) & 0xFF
    return bytes((a, b))


def chance_frame(data: bytes, written: set[int]) -> bool:
    """Whether a UBX or RTCM3 frame the generator did not write would pass its checksum
    somewhere (the garbage and RTCM3 bodies are random: ~2^-16 per sync pair, ~2^-24 per
    preamble); such a stream is not judged exactly."""
    p = data.find(ubx.SYNC)
    while p >= 0:
        if p not in written and p + 6 <= len(data):
            end = p + 8 + (data[p + 4] | data[p + 5] << 8)
            if end <= len(data) and fletcher8(data[p + 2:end - 2]) == data[end - 2:end]:
                return True
        p = data.find(ubx.SYNC, p + 1)
    p = data.find(b"\xd3")
    while p >= 0:
        if p not in written and p + 3 <= len(data) and not data[p + 1] & 0xFC:
            end = p + 6 + ((data[p + 1] & 3) << 8 | data[p + 2])
            if end <= len(data) and crc24q_bitwise(data[p:end - 3]) == int.from_bytes(data[end - 3:end], "big"):
                return True
        p = data.find(b"\xd3", p + 1)
    return b"*" in data and b"$" in data and b"\n" in data   # a chance sentence: not judged


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(piece, min_size=1, max_size=25), st.integers(1, 600), st.integers(0, 2 ** 16))
def test_fuzz_ubx_and_rtcm3(pieces, read, seed):
    data, ubx_frames, whole_rtcm3, starts = bytearray(), [], [], set()
    for k, e in enumerate(pieces):
        if e[0] == "ubx":
            starts.add(len(data))
            ubx_frames.append(FRAMES[e[1]])
            data += FRAMES[e[1]]
        elif e[0] == "garbage":
            data += e[1]
        else:
            m = rtcm3(1077, _body(e[1], seed + k))
            if e[0] == "rtcm3":
                starts.add(len(data))
                whole_rtcm3.append(m)
            elif e[0] == "rtcm3_cut":
                m = m[:int(e[2] * len(m))]
            else:
                m = bytearray(m)
                m[int(e[2] * len(m))] ^= e[3]
                m = bytes(m)
            data += m
    data += bytes(1100)                              # whatever a false header waits for arrives
    if chance_frame(bytes(data), starts):
        return
    p = ubx.UbxParser("a")
    got = [f for k in range(0, len(data), read) for f in p.feed(bytes(data[k:k + read]))]
    c = p.counters
    assert c["bytes"] == len(data)
    assert c["frames"] == len(ubx_frames) and c["nmea"] == 0
    assert got == ubx.UbxParser("a").feed(b"".join(ubx_frames))
    assert c["rtcm3"] == len(whole_rtcm3) and c["rtcm3_bytes"] == sum(map(len, whole_rtcm3))
    assert c["skipped_bytes"] == len(data) - sum(map(len, ubx_frames)) - c["rtcm3_bytes"]
