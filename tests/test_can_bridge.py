"""IMU bridge over CAN: identifier map, payload layout, timestamp reconstruction, rejections,
the python-can virtual bus (in-process) and the same decoders as the serial bridge."""

import dataclasses
import itertools
import threading
import time

import can
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from core.frames import ACC_DTYPE, GYRO_DTYPE, MAG_DTYPE
from core.ring import Ring
from drivers.imu import can_bridge as cb
from drivers.imu.bridge import BridgeFrame, BridgeParser
from drivers.imu.decoder import ImuDecoder, ImuEncoder, to_bridge_bytes

PERIOD_US = 1e6 / 265


def test_identifier_map():
    assert cb.can_id(0x12, 0x0102) == 0x01120102
    assert cb.can_id(0x10, 0xFFFF) == 0x0110FFFF
    assert cb.can_id(0x30, 0x10005, prefix=0x1F) == 0x1F300005       # seq taken mod 2^16
    # gyros win arbitration over the accelerometer, which wins over the magnetometer
    assert cb.can_id(0x12, 0xFFFF) < cb.can_id(0x20, 0) < cb.can_id(0x30, 0)


def test_dlc_per_word_count():
    assert cb.DLC_BY_WORDS[0x10] == {1: 4, 2: 6, 3: 7}
    assert cb.DLC_BY_WORDS[0x20] == {3: 7, 4: 8}
    assert cb.DLC_BY_WORDS[0x30] == {3: 7, 4: 8}


def test_gyro_payload_by_hand():
    # GYRO_OUT 0x8400 -> bits 0..15; TEMP_OUT 0x8064 -> value bits 11..0 = 0x064 and ND, EA
    # (bits 15, 14 = 1, 0) as field bits 12, 13: 0x064 | 0b01 << 13... = 0x2064 at bits 16..29;
    # DIAG_STAT 0x018 at bits 30..39. Packed = 0x8400 | 0x2064 << 16 | 0x18 << 30
    # = 0x06_2064_8400 -> 5 bytes little-endian 00 84 64 20 06, after t_us low 16 bits 78 56.
    data = cb.encode_payload(0x12, 0x12345678, (0x8400, 0x8064, 0x0018))
    assert data == bytes([0x78, 0x56, 0x00, 0x84, 0x64, 0x20, 0x06])
    assert cb.decode_payload(0x12, data) == (0x5678, (0x8400, 0x8064, 0x0018))


def test_acc_and_mag_payload_by_hand():
    # acc X 0x0008 (1), Y 0xFFF8 (-1 = 0x1FFF in 13 bits), Z 0x29A8 (1333 = 0x535), TEMP 260 << 5
    # packed = 1 | 0x1FFF << 13 | 0x535 << 26 | 260 << 39
    packed = 1 | 0x1FFF << 13 | 0x535 << 26 | 260 << 39
    data = cb.encode_payload(0x20, 0xABCD, (0x0008, 0xFFF8, 0x29A8, 260 << 5))
    assert data == bytes([0xCD, 0xAB]) + packed.to_bytes(6, "little")
    # mag X 100 uT (0x0514), Y -4096 (0xF000 -> 0x1000 in 13 bits), Z -1 (0x1FFF), STATUS RDY
    packed = 0x0514 | 0x1000 << 13 | 0x1FFF << 26 | 1 << 39
    data = cb.encode_payload(0x30, 0, (0x0514, 0xF000, 0xFFFF, 0x0001))
    assert data == bytes([0, 0]) + packed.to_bytes(6, "little")
    assert cb.decode_payload(0x30, data)[1] == (0x0514, 0xF000, 0xFFFF, 0x0001)


def test_bits_without_data_are_not_carried():
    # TEMP_OUT don't-care bits 13, 12; SCA3000 low 3 bits; undefined DIAG bits; a mag code
    # beyond 13 bits (the device never produces one) is sent as the overflow code -4096
    _, w = cb.decode_payload(0x10, cb.encode_payload(0x10, 0, (0x8001, 0x3FFF, 0xFFFF)))
    assert w == (0x8001, 0x0FFF, 0x03FF)
    _, w = cb.decode_payload(0x20, cb.encode_payload(0x20, 0, (0xFFFF, 7, 0x8001)))
    assert w == (0xFFF8, 0, 0x8000)
    _, w = cb.decode_payload(0x30, cb.encode_payload(0x30, 0, (0x1000, 0x7FFF, 0x8000)))
    assert w == (0xF000, 0xF000, 0xF000)
    _, w = cb.decode_payload(0x30, cb.encode_payload(0x30, 0, (0x0800, 0x0FFF, 0xEFFF)))
    assert w == (0x0800, 0x0FFF, 0xF000)                # 2048, 4095 fit; -4097 does not


def test_encode_rejects_what_has_no_layout():
    with pytest.raises(ValueError):
        cb.encode_payload(0x42, 0, (1, 2, 3))
    with pytest.raises(ValueError):
        cb.encode_payload(0x20, 0, (1, 2))


@settings(max_examples=300, deadline=None)
@given(st.sampled_from([0x10, 0x11, 0x12, 0x20, 0x30]), st.integers(0, 0xFFFF),
       st.integers(0, 2**32 - 1), st.data())
def test_device_words_round_trip_exactly(sid, seq, t_us, data):
    """Words as the device encoders make them cross CAN unchanged."""
    enc = ImuEncoder("full", words_gyro=data.draw(st.integers(1, 3)),
                     words_acc=data.draw(st.integers(3, 4)), words_mag=data.draw(st.integers(3, 4)))
    v = data.draw(st.tuples(*[st.floats(-400, 400)] * 3))
    if sid == 0x20:
        fr = enc.acc_frame(t_us, np.array(v) / 10)
    elif sid == 0x30:
        fr = enc.mag_frame(t_us, np.array(v) / 2, ready=data.draw(st.booleans()))
    else:
        fr = [f for f in enc.gyro_frames(t_us, np.radians(v), temp_c=data.draw(st.floats(-40, 85)),
                                         alarm=data.draw(st.booleans()), diag=data.draw(st.integers(0, 0x37F)))
              if f.sensor_id == sid][0]
    fr = dataclasses.replace(fr, seq=seq)
    msg = cb.encode_message(fr)
    assert msg.is_extended_id and msg.arbitration_id == cb.can_id(sid, seq) and msg.dlc <= 8
    (got,) = cb.CanBridgeParser().feed_message(msg, 77)
    assert (got.sensor_id, got.seq, got.words, got.t_rx_ns) == (sid, seq, fr.words, 77)
    assert got.t_us == t_us % 65536                    # the first frame starts the extension


# ---- timestamp reconstruction ---------------------------------------------------------------

def stream(n_ticks, t0_us=123_456, with_mag=True):
    """Frames of a full set-up at 265 Hz and a 10 Hz magnetometer, with the true u32 t_us."""
    enc = ImuEncoder("full")
    out = []
    for k in range(n_ticks):
        t = (t0_us + round(k * PERIOD_US)) % 2**32
        out += enc.gyro_frames(t, (0.01, 0.02, 0.03))
        out.append(enc.acc_frame(t, (0.0, 0.0, -9.8)))
        if with_mag and k % 26 == 0:
            out.append(enc.mag_frame(t, (20.0, 1.0, 40.0)))
    return out


def rebuilt_offsets(frames, rx_ns, parser=None):
    p = parser or cb.CanBridgeParser()
    got = [p.feed_message(cb.encode_message(f), t)[0] for f, t in zip(frames, rx_ns)]
    d = [(g.t_us - f.t_us) % 2**32 for g, f in zip(got, frames)]
    return got, d, p


def test_timestamps_across_many_wraps():
    frames = stream(265 * 5)                           # 5 s: about 76 wraps of 65.536 ms
    rx = [10**12 + int(1000 * ((f.t_us - 123_456) % 2**32)) + 300_000 for f in frames]
    got, d, p = rebuilt_offsets(frames, rx)
    assert len(set(d)) == 1 and d[0] % 65536 == 0      # one constant offset, whole wraps
    assert [g.words for g in got] == [f.words for f in frames]


def test_timestamps_survive_a_host_stall():
    """200 ms of frames queued in the kernel: the first one after the stall is 200 ms late."""
    frames = stream(265 * 2)
    rx = [10**12 + int(1000 * (f.t_us - 123_456)) for f in frames]
    k0, k1 = 265 * 4 // 5 * 4, 265 * 4 // 5 * 4 + 200   # the frames of ~50 ticks
    stall_end = rx[k1] + 1000
    rx[k0:k1] = [stall_end] * (k1 - k0)                # all read at the end of the stall
    _, d, _ = rebuilt_offsets(frames, rx)
    assert len(set(d)) == 1


def test_timestamps_after_bridge_silence():
    """The bridge sends nothing for 0.3 s (4.6 wraps) but keeps sampling: seq tells the wraps."""
    frames = stream(265 * 2, with_mag=False)
    rx = [10**12 + int(1000 * (f.t_us - 123_456)) for f in frames]
    cut = slice(4 * 200, 4 * 280)                      # ticks 200..279 lost (0.30 s)
    keep = [i for i in range(len(frames)) if not cut.start <= i < cut.stop]
    _, d, _ = rebuilt_offsets([frames[i] for i in keep], [rx[i] for i in keep])
    assert len(set(d)) == 1


def test_arbitration_reordering():
    """A gyro frame overtaking the accelerometer frame of the previous tick."""
    frames = stream(100, with_mag=False)
    for k in range(10, 90, 7):                         # swap acc(k) with gyro x(k + 1)
        i, j = 4 * k + 3, 4 * k + 4
        frames[i], frames[j] = frames[j], frames[i]
    rx = [10**12 + int(1000 * (f.t_us - 123_456)) for f in frames]
    rx = list(np.maximum.accumulate(rx))
    _, d, _ = rebuilt_offsets(frames, rx)
    assert len(set(d)) == 1


# ---- rejections -------------------------------------------------------------------------------

def test_rejections_counted_and_good_frames_kept():
    good = stream(3, with_mag=False)
    recs = [cb.message_record(cb.encode_message(f)) for f in good]
    bad = [
        cb.encode_record(0x123, b"\1\2\3", extended=False),                     # foreign std id
        cb.encode_record(0x02100000, b"\0" * 4),                                # other prefix
        cb.encode_record(cb.can_id(0x10, 1), b"", remote=True),                 # remote frame
        cb.encode_record(0x20000004, b"\0" * 8, extended=False, error=True),    # error frame
        cb.encode_record(cb.can_id(0x42, 1), b"\0" * 8),                        # unknown sensor
        cb.encode_record(cb.can_id(0x20, 1), b"\0" * 5),                        # bad DLC
        cb.encode_record(cb.can_id(0x10, 1), b"\0" * 3),                        # bad DLC
    ]
    p = cb.CanBridgeParser()
    out = []
    for g, b in itertools.zip_longest(recs, bad):
        if b is not None:
            out += p.feed(b, 1)
        out += p.feed(g, 1)
    out += p.feed(recs[0][:10], 1)                     # not a whole record
    out += p.feed(b"\0" * 4 + b"\x09" + b"\0" * 11, 1)  # length 9
    c = p.counters
    assert [f.words for f in out] == [f.words for f in good]
    assert (c["foreign"], c["remote_frames"], c["error_frames"], c["unknown_sensor"],
            c["bad_dlc"], c["bad_records"]) == (2, 1, 1, 1, 2, 2)
    assert c["frames"] == len(good)


# ---- virtual bus (in-process), reader thread, same decoders as serial ---------------------------

def wait_for(cond, timeout_s=10.0):
    t_end = time.monotonic() + timeout_s
    while not cond() and time.monotonic() < t_end:
        time.sleep(0.005)
    return cond()


def test_reader_on_the_virtual_bus_and_same_records_as_serial():
    frames = stream(265, with_mag=True)
    got = []
    lock = threading.Lock()

    def sink(frame, t_rx_ns):
        with lock:
            got.append(frame)

    records = []

    class Rec:
        def write(self, port, t_rx_ns, data):
            records.append((t_rx_ns, data))

    reader = cb.CanReader("imu", cb.bus_factory("virtual", "test_imu_reader"), cb.CanBridgeParser(),
                          sink, recorder=Rec())
    reader.start()
    assert wait_for(lambda: reader.state == "open")
    tx = can.Bus(interface="virtual", channel="test_imu_reader")
    try:
        for f in frames:
            tx.send(cb.encode_message(f))
        assert wait_for(lambda: len(got) == len(frames))
    finally:
        tx.shutdown()
        reader.stop()
        reader.join(5)
    assert reader.state == "stopped"
    assert [g.words for g in got] == [f.words for f in frames]
    assert reader.status()["frames"] == len(frames) and reader.status()["reads"] == len(frames)
    # the recording replays through the same parser
    p = cb.CanBridgeParser()
    replayed = [fr for t, data in records for fr in p.feed(data, t)]
    assert replayed == got

    # the same decoder behind both transports: identical records
    def decode(fs):
        rings = [Ring(4096, GYRO_DTYPE), Ring(4096, ACC_DTYPE), Ring(4096, MAG_DTYPE)]
        dec = ImuDecoder("full", gyro_ring=rings[0], acc_ring=rings[1], mag_ring=rings[2])
        dec.feed_all(fs)
        return [r.read() for r in rings], dec

    rx = {id(f): 10**12 + 1000 * (f.t_us - 123_456) + 250_000 for f in frames}
    serial = BridgeParser().feed(to_bridge_bytes(frames))
    serial = [dataclasses.replace(s, t_rx_ns=rx[id(f)]) for s, f in zip(serial, frames)]
    over_can = [dataclasses.replace(g, t_rx_ns=rx[id(f)]) for g, f in zip(got, frames)]
    out_s, dec_s = decode(serial)
    out_c, dec_c = decode(over_can)
    for a, b in zip(out_s, out_c):
        assert len(a) == len(b) > 0
        for name in a.dtype.names:
            assert np.array_equal(a[name], b[name], equal_nan=a[name].dtype.kind == "f")
    assert dec_s.counters == dec_c.counters


def test_reader_retries_a_bus_that_cannot_open():
    calls = []

    def factory():
        calls.append(1)
        raise OSError(97, "Address family not supported by protocol")   # no AF_CAN here

    reader = cb.CanReader("imu", factory, cb.CanBridgeParser(), lambda f, t: None,
                          backoff_s=(0.01, 0.02))
    reader.start()
    assert wait_for(lambda: len(calls) >= 3)
    st_ = reader.status()
    reader.stop()
    reader.join(5)
    assert st_["state"] in ("backoff", "connecting") and st_["open_failures"] >= 3
    assert "Address family" in st_["last_error"]


def test_pipeline_over_can_on_the_virtual_bus():
    """The daemon's IMU port with transport = "can": CAN reader -> CanBridgeParser -> the
    same ImuDecoder -> rings -> the loop. Host receive times come from an injected clock that
    follows the bridge's sample times (plus 0.3 ms), as on a real bus."""
    from service.config import from_dict
    from service.pipeline import Pipeline

    cfg = from_dict({"imu": {"transport": "can", "can_interface": "virtual",
                             "can_channel": "test_pipeline_can", "setup": "full"},
                     "gyro_yaw": {"initial_yaw_deg": 30.0}})
    p = Pipeline(cfg)
    spec = p.ports["imu"]
    assert spec.transport == "can" and spec.url == "can://virtual/test_pipeline_can"
    assert isinstance(spec.parser, cb.CanBridgeParser)
    now = [0]
    reader = cb.CanReader("imu", cb.bus_factory("virtual", "test_pipeline_can"), spec.parser,
                          spec.sink, clock=lambda: now[0])
    reader.start()
    assert wait_for(lambda: reader.state == "open")
    tx = can.Bus(interface="virtual", channel="test_pipeline_can")
    enc = ImuEncoder("full")
    n_ticks, sent = 265, 0
    try:
        for k in range(n_ticks):
            t_us = 5_000_000 + round(k * PERIOD_US)
            frames = enc.gyro_frames(t_us, np.radians((0.0, 0.0, 10.0)))
            frames.append(enc.acc_frame(t_us, (0.0, 0.0, -9.80665)))
            if k % 26 == 0:
                frames.append(enc.mag_frame(t_us, (20.0, 0.0, 45.0)))
            now[0] = 10**12 + t_us * 1000 + 300_000
            for f in frames:
                tx.send(cb.encode_message(f))
            sent += len(frames)
            assert wait_for(lambda: reader.status()["reads"] == sent)
    finally:
        tx.shutdown()
        reader.stop()
        reader.join(5)
    st = p.imu.status()
    assert (st["gyro_records"], st["acc_records"], st["mag_records"]) == (n_ticks, n_ticks, 11)
    assert st["rejected"] == 0 and st["gaps"] == 0
    out = p.step()
    assert len(out) == n_ticks
    # 137 LSB * 0.07326 = 10.03662 deg/s over 264 sample intervals of 1/265 s
    assert out[-1]["yaw_deg"] == pytest.approx(30.0 + 10.03662 * 264 / 265, abs=0.01)
    assert p.acc.read()["accel_mps2"][:, 2] == pytest.approx(-1333 * 0.75e-3 * 9.80665)
    assert p.mag.read()["field_ut"][:, 0] == pytest.approx(260 * 100 / 1300)
