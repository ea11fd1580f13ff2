"""Fuzzing the IMU path per device and per transport.

* Device level: arbitrary bridge frames (any sensor id, word count, words, sequence numbers,
  timestamps, host times) into :class:`ImuDecoder`: it never raises, every rejection is counted
  under its reason (checked against an independent classification of the frames), and no
  record carries an impossible value.
* Serial: good frames of all three sensors, CRC-valid but semantically bad frames (unknown
  sensor, wrong word count, repeated sequence number) and garbage (random bytes, truncated and
  corrupted frames, false sync, wrong version) in one byte stream, cut into random reads,
  through the bridge parser and the decoder, judged against the frames the generator wrote:
  the parser returns exactly those, in order, and nothing else; at every other sync pair it
  rejects for the reason the frame layout gives (version, length, CRC: this file's own CRC),
  and its byte accounting and the decoder's rejection counters add up. The only admitted
  loss is the CRC's own limit: where a damaged frame completed by the bytes after it passes the
  CRC by chance (2^-16; found by the same independent check), the written frames it overlaps
  may be lost; the long run checks how rare that is.
* CAN: good messages, random messages, mutated good messages (other prefix, unknown sensor,
  wrong DLC, remote, error frame, standard id) and malformed records, one per read as the CAN
  reader delivers them: exactly the messages sent that are valid come out, in order (good
  ones with their words), and every other message is counted under the reason an independent
  classification gives.

The default run uses hypothesis (a few hundred examples each); the slow run feeds 10^5
seeded random streams per transport and 10^5 random frames to the decoder.
"""

from __future__ import annotations

import dataclasses
import math
import random

import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings, strategies as st

from core.frames import ACC_DTYPE, FLAG_ALARM, FLAG_GAP, FLAG_OVERFLOW, FLAG_SATURATED, GYRO_DTYPE, MAG_DTYPE
from core.ring import Ring
from drivers.imu import bridge
from drivers.imu import can_bridge as cb
from drivers.imu.bridge import BridgeFrame, BridgeParser, encode_frame
from drivers.imu.decoder import ImuDecoder, ImuEncoder

KNOWN = (0x10, 0x11, 0x12, 0x20, 0x30)
WORDS = {0x10: (1, 3), 0x11: (1, 3), 0x12: (1, 3), 0x20: (3, 4), 0x30: (3, 4)}
PERIOD_US = 1e6 / 265
ALL_FLAGS = FLAG_ALARM | FLAG_GAP | FLAG_OVERFLOW | FLAG_SATURATED
MAG_MAX_UT = 2048 * 100 / 1300 + 1e-9
ACC_MAX = 4096 * 0.75e-3 * 9.80665 + 1e-9
GYRO_MAX = 8192 * 0.07326 * math.pi / 180 + 1e-9


# ---- an independent classification of what the decoder must reject --------------------------

def expected_rejections(frames) -> dict:
    """Per reason, from the spec (drivers.imu.decoder, drivers.imu.clock.SeqTracker docstrings)."""
    out = {"rejected_unknown_sensor": 0, "rejected_bad_length": 0, "rejected_stale": 0}
    last: dict[int, int] = {}
    for f in frames:
        if f.sensor_id not in KNOWN:
            out["rejected_unknown_sensor"] += 1
            continue
        lo, hi = WORDS[f.sensor_id]
        if not lo <= len(f.words) <= hi:
            out["rejected_bad_length"] += 1
            continue
        if f.sensor_id in last:
            d = (f.seq - last[f.sensor_id]) % 65536
            if d == 0 or d > 65536 - 16:
                out["rejected_stale"] += 1
                continue
        last[f.sensor_id] = f.seq
    return out


def decode_and_check(frames) -> ImuDecoder:
    rings = [Ring(512, GYRO_DTYPE), Ring(512, ACC_DTYPE), Ring(512, MAG_DTYPE)]
    dec = ImuDecoder("full", gyro_ring=rings[0], acc_ring=rings[1], mag_ring=rings[2])
    for f in frames:
        dec.feed(f)
    dec.flush()
    c = dec.counters
    exp = expected_rejections(frames)
    assert {k: c[k] for k in exp} == exp
    assert c["rejected"] == sum(exp.values()) and c["frames"] == len(frames)
    g, a, m = (r.read() for r in rings)
    for recs, field, bound in ((g, "rate_rps", GYRO_MAX), (a, "accel_mps2", ACC_MAX), (m, "field_ut", MAG_MAX_UT)):
        v = recs[field]
        assert not np.any(np.isinf(v))
        assert np.all(np.abs(v[~np.isnan(v)]) <= bound)          # -4096 is never a field value
        assert np.all((recs["flags"] & (0xFFFF ^ ALL_FLAGS)) == 0)
    assert np.all(np.isnan(m["field_ut"]).any(axis=1) == (m["flags"] & FLAG_OVERFLOW > 0))
    assert (len(g), len(a), len(m)) == (c["gyro_records"], c["acc_records"], c["mag_records"])
    return dec


# ---- stream builders (shared by hypothesis and the seeded long runs) ----------------------------

_ENCODERS: dict = {}


def good_frames(rng: random.Random, n_ticks: int) -> list[BridgeFrame]:
    words = (rng.randint(1, 3), rng.randint(3, 4), rng.randint(3, 4))
    if words not in _ENCODERS:
        _ENCODERS[words] = ImuEncoder("full", words_gyro=words[0], words_acc=words[1], words_mag=words[2])
    enc = _ENCODERS[words]
    t0, seq0 = rng.randrange(2**32), rng.randrange(2**16)
    frames = []
    for k in range(n_ticks):
        t = (t0 + round(k * PERIOD_US)) % 2**32
        frames += enc.gyro_frames(t, [rng.uniform(-11, 11) for _ in range(3)],
                                  new_data=rng.random() > 0.05, alarm=rng.random() < 0.05,
                                  diag=rng.choice((0, 0, 0, 0x0010, 0x0008)))
        frames.append(enc.acc_frame(t, [rng.uniform(-35, 35) for _ in range(3)]))
        if rng.random() < 0.3:
            frames.append(enc.mag_frame(t, [rng.uniform(-170, 170) for _ in range(3)],
                                        ready=rng.random() > 0.1))
    return [dataclasses.replace(f, seq=(f.seq + seq0) & 0xFFFF) for f in frames]


def bad_frame(rng: random.Random, last: dict) -> BridgeFrame:
    """A CRC-valid frame the decoder must reject: unknown sensor, wrong length or a repeat."""
    kind = rng.randrange(3) if last else rng.randrange(2)
    words = lambda n: tuple(rng.randrange(65536) for _ in range(n))  # noqa: E731
    if kind == 0:
        sid = rng.choice([s for s in range(256) if s not in KNOWN])
        return BridgeFrame(sid, rng.randrange(65536), rng.randrange(2**32), words(rng.randint(0, 16)))
    if kind == 1:
        sid = rng.choice(KNOWN)
        lo, hi = WORDS[sid]
        n = rng.choice([i for i in range(17) if not lo <= i <= hi])
        return BridgeFrame(sid, rng.randrange(65536), rng.randrange(2**32), words(n))
    return last[rng.choice(sorted(last))]                                # the same seq again


def garbage(rng: random.Random, pool: list[BridgeFrame]) -> bytes:
    kind = rng.randrange(5) if pool else 0
    f = rng.choice(pool) if pool else None
    raw = encode_frame(f.sensor_id, f.seq, f.t_us, f.words) if f else b""
    if kind == 0:
        return bytes(rng.randrange(256) for _ in range(rng.randint(1, 40)))
    if kind == 1:                                  # truncated before its CRC
        return raw[: rng.randint(1, len(raw) - bridge.CRC_LEN - 1)]
    if kind == 2:                                  # corrupted: 1..3 bytes changed
        b = bytearray(raw)
        for _ in range(rng.randint(1, 3)):
            b[rng.randrange(len(b))] ^= rng.randint(1, 255)
        return bytes(b) if bytes(b) != raw else b"\x00"
    if kind == 3:                                  # false sync
        return bridge.SYNC + bytes(rng.randrange(256) for _ in range(rng.randint(0, 20)))
    b = bytearray(raw)                             # wrong version
    b[2] = rng.choice([v for v in range(256) if v != bridge.VERSION])
    return bytes(b)


def crc16_ccitt_false(data: bytes) -> int:
    """Bit by bit from the definition (poly 0x1021, init 0xFFFF, no reflection, no final XOR),
    independent of the parser's ``binascii.crc_hqx``."""
    crc = 0xFFFF
    for b in data:
        crc ^= b << 8
        for _ in range(8):
            crc = (crc << 1) ^ 0x1021 if crc & 0x8000 else crc << 1
            crc &= 0xFFFF
    return crc


def serial_stream(rng: random.Random, n_ticks: int, n_bad: int, n_garbage: int):
    """(bytes, [(start, end, frame)] of every frame written whole, in order)."""
    good = good_frames(rng, n_ticks)
    pieces: list = [("frame", f) for f in good]
    for _ in range(n_garbage):
        pieces.insert(rng.randint(0, len(pieces)), ("garbage", None))
    for _ in range(n_bad):
        pieces.insert(rng.randint(0, len(pieces)), ("bad", None))
    data, written, last = bytearray(), [], {}
    for kind, f in pieces:
        if kind == "garbage":
            data += garbage(rng, good)
            continue
        if kind == "bad":
            f = bad_frame(rng, last)
        elif f.sensor_id in KNOWN:
            last[f.sensor_id] = f
        raw = encode_frame(f.sensor_id, f.seq, f.t_us, f.words)
        written.append((len(data), len(data) + len(raw), f))
        data += raw
    data += bytes(bridge.MAX_FRAME_LEN)            # flush: resolves a false sync at the end
    return bytes(data), written


def false_syncs(data: bytes, written) -> tuple[dict, list]:
    """What the parser must do at every sync pair outside the written frames, from the frame
    layout (bridge module docstring) and this file's CRC: counts per rejection reason, and the
    spans of chance frames (version 1, n <= 16 and a matching CRC by chance)."""
    inside = [(a, e) for a, e, _ in written]
    counts = {"bad_version": 0, "bad_length": 0, "crc_errors": 0}
    chance = []
    p = data.find(bridge.SYNC)
    while p >= 0:
        if not any(a <= p < e for a, e in inside):
            n = data[p + 10]
            end = p + 11 + 2 * n
            if data[p + 2] != 1:
                counts["bad_version"] += 1
            elif n > 16:
                counts["bad_length"] += 1
            elif crc16_ccitt_false(data[p + 2:end]) != data[end] | data[end + 1] << 8:
                counts["crc_errors"] += 1
            else:
                chance.append((p, end + 2))
        p = data.find(bridge.SYNC, p + 1)
    return counts, chance


def check_serial(rng: random.Random, n_ticks: int, n_bad: int, n_garbage: int) -> int:
    """Run one stream against the frames written into it; the number of chance frames in it."""
    data, written = serial_stream(rng, n_ticks, n_bad, n_garbage)
    rejections, chance = false_syncs(data, written)
    p = BridgeParser()
    got, pos, t_rx = [], 0, 10**12
    while pos < len(data):
        n = rng.randint(1, 64)
        t_rx += rng.randint(0, 3_000_000)
        got += p.feed(data[pos:pos + n], t_rx)
        pos += n
    key = lambda f: (f.sensor_id, f.seq, f.t_us, f.words)  # noqa: E731
    c = p.counters
    framed = sum(bridge.MIN_FRAME_LEN + 2 * len(f.words) for f in got)
    assert c["bytes"] == len(data) == framed + c["skipped_bytes"]     # every byte accounted for
    assert c["frames"] == len(got)
    decode_and_check(got)
    if chance:
        # a damaged frame completed to a valid one by the bytes after it (CRC match by chance):
        # only the written frames it overlaps may be lost
        safe = [key(f) for a, e, f in written if not any(a < ce and ca < e for ca, ce in chance)]
        it = iter(map(key, got))
        assert all(any(k == g for g in it) for k in safe)
        return len(chance)
    # exact: every written frame, in order, nothing else; every false sync rejected for its reason
    assert [key(g) for g in got] == [key(f) for _, _, f in written]
    assert {k: c[k] for k in rejections} == rejections
    return 0


def can_items(rng: random.Random, n_ticks: int, n_bad: int):
    """[(record bytes, expected outcome)]; outcome is a BridgeFrame for good messages or the
    name of the parser counter that must count it."""
    items: list = [(cb.message_record(cb.encode_message(f)), f) for f in good_frames(rng, n_ticks)]
    for _ in range(n_bad):
        items.insert(rng.randint(0, len(items)), random_can_item(rng))
    return items


def classify(arb_id: int, ext: bool, rtr: bool, err: bool, n: int):
    """What the CAN parser must do with a message, from the identifier map and DLC table."""
    if err:
        return "error_frames"
    if not ext or arb_id >> 24 != cb.ID_PREFIX_DEFAULT:
        return "foreign"
    if rtr:
        return "remote_frames"
    sid = (arb_id >> 16) & 0xFF
    if sid not in KNOWN:
        return "unknown_sensor"
    if n not in cb.DLC_BY_WORDS[sid].values():
        return "bad_dlc"
    return "valid"


def random_can_item(rng: random.Random):
    kind = rng.randrange(4)
    if kind == 3:                                  # not whole records, or a length > 8
        if rng.random() < 0.5:
            n = rng.choice([i for i in range(1, 48) if i % 16])
            return bytes(rng.randrange(256) for _ in range(n)), "bad_records"
        raw = bytearray(cb.encode_record(cb.can_id(0x10, 1), b"\0" * 4))
        raw[4] = rng.randint(9, 255)
        return bytes(raw), "bad_records"
    ext, rtr, err = rng.random() < 0.8, rng.random() < 0.1, rng.random() < 0.05
    if kind == 0:                                  # anything at all
        arb_id = rng.randrange(1 << 29) if ext else rng.randrange(1 << 11)
    else:                                          # our prefix, a sensor id near the real ones
        arb_id = cb.can_id(rng.choice(KNOWN + (0x13, 0x21, 0x31, 0x00, 0xFF)), rng.randrange(65536),
                           rng.choice((cb.ID_PREFIX_DEFAULT,) * 3 + (0, 2, 0x1F)))
    n = rng.randint(0, 8)
    data = bytes(rng.randrange(256) for _ in range(n))
    arb_id &= cb.CAN_EFF_MASK if ext else 0x7FF
    return cb.encode_record(arb_id, data, ext, rtr, err), classify(arb_id, ext, rtr, err, n)


def sent_key(record: bytes, outcome) -> tuple:
    """(sensor id, seq, words) of a good message; (sensor id, seq) of a random valid one, read
    from its identifier (prefix 5 bits | sensor id 8 | seq 16)."""
    if isinstance(outcome, BridgeFrame):
        return outcome.sensor_id, outcome.seq, outcome.words
    arb_id = int.from_bytes(record[:4], "little") & cb.CAN_EFF_MASK
    return (arb_id >> 16) & 0xFF, arb_id & 0xFFFF


def check_can(rng: random.Random, n_ticks: int, n_bad: int) -> None:
    items = can_items(rng, n_ticks, n_bad)
    p = cb.CanBridgeParser()
    got, t_rx = [], 10**12
    for data, _ in items:
        t_rx += rng.randint(0, 2_000_000)
        got += p.feed(data, t_rx)
    # exactly the frames sent, in order: every good message with its words, and the random
    # messages that happen to be valid (our prefix, a known sensor, its DLC) by their id
    expected = [sent_key(d, o) for d, o in items if isinstance(o, BridgeFrame) or o == "valid"]
    assert [(g.sensor_id, g.seq, g.words)[:len(e)] for g, e in zip(got, expected)] == expected
    assert len(got) == len(expected)
    c = p.counters
    for reason in ("foreign", "unknown_sensor", "bad_dlc", "remote_frames", "error_frames", "bad_records"):
        assert c[reason] == sum(1 for _, o in items if o == reason), reason
    assert c["frames"] == len(got)
    decode_and_check(got)


# ---- default run: hypothesis -------------------------------------------------------------------

frame_st = st.builds(
    BridgeFrame,
    st.one_of(st.sampled_from(KNOWN), st.integers(0, 255)),
    st.one_of(st.integers(0, 5), st.integers(0, 0xFFFF)),
    st.one_of(st.integers(0, 20_000), st.integers(0, 2**32 - 1)),
    st.lists(st.integers(0, 0xFFFF), max_size=16).map(tuple),
    st.integers(0, 2**62),
)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(frame_st, max_size=60))
def test_decoder_any_frames(frames):
    decode_and_check(frames)


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.randoms(use_true_random=False), st.integers(0, 8), st.integers(0, 6), st.integers(0, 6))
@example(random.Random(2), 8, 2, 6)          # damaged frames that only the CRC rejects
def test_serial_stream(rng, n_ticks, n_bad, n_garbage):
    check_serial(rng, n_ticks, n_bad, n_garbage)


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.randoms(use_true_random=False), st.integers(0, 8), st.integers(0, 12))
def test_can_stream(rng, n_ticks, n_bad):
    check_can(rng, n_ticks, n_bad)


def test_can_reader_thread_survives_garbage():
    """Random messages on the in-process virtual bus: the reader thread counts, never dies."""
    import can
    import time

    rng = random.Random(5)
    got = []
    reader = cb.CanReader("imu", cb.bus_factory("virtual", "fuzz_reader"), cb.CanBridgeParser(),
                          lambda f, t: got.append(f))
    reader.start()
    tx = can.Bus(interface="virtual", channel="fuzz_reader")
    good = good_frames(rng, 20)
    try:
        t_end = time.monotonic() + 10
        while reader.state != "open" and time.monotonic() < t_end:
            time.sleep(0.005)
        n = 0
        for f in good:
            for _ in range(rng.randint(0, 3)):
                ext = rng.random() < 0.7
                tx.send(can.Message(arbitration_id=rng.randrange(1 << 29 if ext else 1 << 11),
                                    data=bytes(rng.randrange(256) for _ in range(rng.randint(0, 8))),
                                    is_extended_id=ext, is_remote_frame=rng.random() < 0.1))
                n += 1
            tx.send(cb.encode_message(f))
            n += 1
        while reader.status()["reads"] < n and time.monotonic() < t_end:
            time.sleep(0.005)
    finally:
        tx.shutdown()
        reader.stop()
        reader.join(5)
    st_ = reader.status()
    assert st_["reads"] == n and st_["parser_errors"] == 0 and st_["sink_errors"] == 0
    good_keys = {(f.sensor_id, f.seq) for f in good}
    assert good_keys <= {(f.sensor_id, f.seq) for f in got}


# ---- slow run: 10^5 streams per transport, 10^5 random frames -----------------------------------

@pytest.mark.slow
def test_serial_streams_long():
    collisions = garbage_pieces = 0
    for seed in range(100_000):
        rng = random.Random(seed)
        n_garbage = rng.randint(0, 4)
        collisions += check_serial(rng, rng.randint(1, 4), rng.randint(0, 3), n_garbage)
        garbage_pieces += n_garbage
    print(f"\n10^5 serial streams: {garbage_pieces} garbage pieces, {collisions} chance CRC matches")
    assert collisions <= max(3, garbage_pieces * 2**-12)


@pytest.mark.slow
def test_can_streams_long():
    for seed in range(100_000):
        rng = random.Random(seed)
        check_can(rng, rng.randint(1, 4), rng.randint(0, 6))


@pytest.mark.slow
def test_decoder_random_frames_long():
    rng = random.Random(1)
    for _ in range(1000):
        frames = []
        for _ in range(100):
            sid = rng.choice(KNOWN) if rng.random() < 0.8 else rng.randrange(256)
            frames.append(BridgeFrame(sid, rng.randrange(65536) if rng.random() < 0.3 else rng.randrange(4),
                                      rng.randrange(2**32), tuple(rng.randrange(65536) for _ in range(rng.randint(0, 5))),
                                      rng.randrange(2**62)))
        decode_and_check(frames)
