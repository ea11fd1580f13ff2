"""ImuDecoder: bridge frames -> calibrated body-frame records; set-ups, flags, counters."""

import dataclasses
import json
import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from core.frames import (ACC_DTYPE, FLAG_ALARM, FLAG_GAP, FLAG_OVERFLOW, FLAG_SATURATED,
                         GYRO_DTYPE, MAG_DTYPE)
from core.params import ParamError
from core.ring import Ring
from drivers.imu import adis16255, hmc5843
from drivers.imu.bridge import BridgeFrame, BridgeParser
from drivers.imu.decoder import (AccCalibration, AccSettings, GyroCalibration, GyroSettings, ImuDecoder,
                         ImuEncoder, MagCalibration, MagSettings, SETUPS, axis_map_matrix,
                         to_bridge_bytes)

DEG = math.pi / 180
G = 9.80665
T_RX0 = 5 * 10**12


def make(setup="full", **kw):
    rings = dict(gyro_ring=Ring(1024, GYRO_DTYPE), acc_ring=Ring(1024, ACC_DTYPE),
                 mag_ring=Ring(1024, MAG_DTYPE))
    return ImuDecoder(setup, **kw, **rings), rings


def frame(sid, seq, t_us, *words):
    return BridgeFrame(sid, seq, t_us, tuple(words), T_RX0 + t_us * 1000)


def tick(dec, seq, t_us, gx=0x8000, gy=0x8000, gz=0x8000, extra=()):
    for sid, w in ((0x10, gx), (0x11, gy), (0x12, gz)):
        if w is not None:
            dec.feed(frame(sid, seq, t_us, w, *extra))


def nan_pattern(v):
    return tuple(bool(math.isnan(x)) for x in v)


# ---- hand-computed values through the decoder ----------------------------------------------

def test_gyro_hand_computed():
    dec, r = make("full")
    # z chip 0x8400: 1024 LSB * 0.07326 = 75.01824 deg/s = 75.01824 * pi / 180 = 1.309315 rad/s
    # y chip 0xBFFF: ND, -1 LSB = -0.07326 deg/s = -0.0012786 rad/s; x chip 0x8000 = 0
    # TEMP_OUT 0x8064 = 100 LSB -> 25 + 14.53 = 39.53 degC
    tick(dec, 0, 1000, 0x8000, 0xBFFF, 0x8400, extra=(0x8064,))
    (rec,) = r["gyro_ring"].read()
    assert rec["rate_rps"] == pytest.approx([0.0, -0.07326 * DEG, 75.01824 * DEG])
    assert rec["rate_rps"][2] == pytest.approx(1.309315, abs=1e-6)
    assert rec["temp_c"] == pytest.approx([39.53] * 3)
    assert rec["flags"] == 0 and rec["seq"] == 0
    assert rec["t_ns"] == T_RX0 + 1000 * 1000           # read at once: the read time itself


def test_acc_and_mag_hand_computed():
    dec, r = make("full")
    # acc: 0x29A8 = 1333 << 3 -> 1333 * 0.75 mg * 9.80665 = 9.8042 m/s^2; 0xD658 = -1333;
    # 0x0008 = +1 LSB = 0.0073550 m/s^2; TEMP 260 << 5: (260 - 214.6) * 0.555556 = 25.222 degC
    dec.feed(frame(0x20, 0, 1000, 0x0008, 0x29A8, 0xD658, 260 << 5))
    (a,) = r["acc_ring"].read()
    assert a["accel_mps2"] == pytest.approx([0.75e-3 * G, 1333 * 0.75e-3 * G, -1333 * 0.75e-3 * G])
    assert dec.status()["acc_temp_c"] == pytest.approx(25.22, abs=0.01)
    # mag: 0x0514 = 1300 counts / 1300 counts/G = 1 G = 100 uT; 0xFAEC = -1300 -> -100 uT;
    # 0x0041 = 65 counts = 5 uT
    dec.feed(frame(0x30, 0, 1000, 0x0514, 0xFAEC, 0x0041, 0x0001))
    (m,) = r["mag_ring"].read()
    assert m["field_ut"] == pytest.approx([100.0, -100.0, 5.0])
    assert m["flags"] == 0


def test_mag_gain_setting():
    dec, r = make("full", mag=MagSettings(options=hmc5843.Options(gain_counts_per_gauss=970)))
    dec.feed(frame(0x30, 0, 1000, 485, 0, 0))          # 485 / 970 G = 0.5 G = 50 uT
    assert r["mag_ring"].read()[0]["field_ut"][0] == pytest.approx(50.0)


def test_gyro_range_setting():
    dec, r = make("full", gyro=GyroSettings(options=adis16255.Options(range_dps=160, dps_per_lsb_160=0.04)))
    tick(dec, 0, 0, gz=0x8000 | 100)                   # 100 LSB * 0.04 = 4 deg/s (configured)
    assert r["gyro_ring"].read()[0]["rate_rps"][2] == pytest.approx(4.0 * DEG)
    with pytest.raises(ParamError):
        adis16255.Options(range_dps=100)


# ---- set-ups (paper Table 1) ------------------------------------------------------------------

@pytest.mark.parametrize("setup, gyro_nan, acc_nan, n_acc", [
    ("full", (False, False, False), (False, False, False), 1),
    ("leveled", (True, False, False), (False, True, False), 1),
    ("yaw_only", (True, True, False), None, 0),
])
def test_setups(setup, gyro_nan, acc_nan, n_acc):
    dec, r = make(setup)
    tick(dec, 0, 0, 0x8001, 0x8002, 0x8003)
    dec.feed(frame(0x20, 0, 0, 8, 16, 24))
    (g,) = r["gyro_ring"].read()
    assert nan_pattern(g["rate_rps"]) == gyro_nan
    acc = r["acc_ring"].read()
    assert len(acc) == n_acc
    if n_acc:
        assert nan_pattern(acc[0]["accel_mps2"]) == acc_nan
    ignored = {"full": 0, "leveled": 1, "yaw_only": 3}[setup]   # x chip; x, y chips + acc
    assert dec.counters["ignored"] == ignored


def test_leveled_emits_without_waiting_for_the_absent_chip():
    dec, r = make("leveled")
    dec.feed(frame(0x11, 0, 0, 0x8001))
    assert len(r["gyro_ring"]) == 0
    dec.feed(frame(0x12, 0, 0, 0x8001))                 # y and z: the tick is complete
    assert len(r["gyro_ring"]) == 1


def test_missing_chip_is_nan_when_the_next_tick_starts():
    dec, r = make("full")
    tick(dec, 0, 0, gy=None)                            # y frame lost
    assert len(r["gyro_ring"]) == 0
    tick(dec, 1, 3774)
    recs = r["gyro_ring"].read()
    assert len(recs) == 2
    assert nan_pattern(recs[0]["rate_rps"]) == (False, True, False)
    assert nan_pattern(recs[1]["rate_rps"]) == (False, False, False)


def test_frames_of_a_tick_in_any_order_and_flush():
    dec, r = make("full")
    for sid in (0x12, 0x10, 0x11):
        dec.feed(frame(sid, 0, 0, 0x8001))
    assert len(r["gyro_ring"]) == 1
    dec.feed(frame(0x10, 1, 3774, 0x8001))
    dec.flush()
    rec = r["gyro_ring"].read()[-1]
    assert nan_pattern(rec["rate_rps"]) == (False, True, True)


# ---- calibration --------------------------------------------------------------------------------

def test_axis_map_matrix():
    a = axis_map_matrix(("x", "-y", "-z"))
    assert a.tolist() == [[1, 0, 0], [0, -1, 0], [0, 0, -1]]
    a = axis_map_matrix(("y", "-z", "x"))        # sensor x -> body y, sensor y -> -body z ...
    assert (a @ np.array([1.0, 2.0, 3.0])).tolist() == [3.0, 1.0, -2.0]


def test_gyro_axis_map_bias_and_matrix_by_hand():
    cal = GyroCalibration(axes=("x", "-y", "-z"), bias_dps=(0.0, 1.0, 0.0),
                          matrix=((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.02, 1.01)))
    dec, r = make("full", gyro=GyroSettings(calibration=cal))
    # chips: x 0, y +137 LSB = 10.03662 deg/s, z -137 LSB = -10.03662 deg/s
    tick(dec, 0, 0, 0x8000, adis16255.encode_gyro_out(10.0), adis16255.encode_gyro_out(-10.0))
    (rec,) = r["gyro_ring"].read()
    w = 137 * 0.07326                                   # 10.03662
    # A s = (0, -w, +w); minus bias (0, 1, 0) -> (0, -w - 1, w)
    # M: y' = -w - 1 = -11.03662; z' = 0.02 * (-w - 1) + 1.01 * w = -0.2207324 + 10.1369862
    expect = [0.0, -w - 1.0, 0.02 * (-w - 1.0) + 1.01 * w]
    assert rec["rate_rps"] == pytest.approx([v * DEG for v in expect])
    assert expect[2] == pytest.approx(9.9162538)


def test_acc_axis_map_and_bias():
    cal = AccCalibration(axes=("y", "x", "-z"), bias_mps2=(0.1, 0.0, -0.2))
    dec, r = make("full", acc=AccSettings(calibration=cal))
    lsb = 0.75e-3 * G
    dec.feed(frame(0x20, 0, 0, 100 << 3, 200 << 3, 1333 << 3))   # sensor x, y, z counts
    # body = (sensor y, sensor x, -sensor z) - bias
    expect = [200 * lsb - 0.1, 100 * lsb, -1333 * lsb + 0.2]
    assert r["acc_ring"].read()[0]["accel_mps2"] == pytest.approx(expect)


def test_matrix_dependence_on_an_absent_chip_is_nan():
    # leveled, but body z is corrected with 1 % of chip x: z needs the x chip
    cal = GyroCalibration(matrix=((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.01, 0.0, 1.0)))
    dec, r = make("leveled", gyro=GyroSettings(calibration=cal))
    tick(dec, 0, 0, gx=0x3FFF)                          # x chip repeats (ND = 0): not usable
    tick(dec, 1, 3774)
    recs = r["gyro_ring"].read()
    assert nan_pattern(recs[0]["rate_rps"]) == (True, False, True)
    assert nan_pattern(recs[1]["rate_rps"]) == (True, False, False)
    assert dec.counters["ignored"] == 0                 # the x chip is needed now


def test_calibration_validation():
    with pytest.raises(ParamError):
        GyroCalibration(axes=("x", "y", "y"))
    with pytest.raises(ParamError):
        AccCalibration(matrix=((1, 0, 0), (0, 1, 0), (0, 1, 0)))    # singular
    with pytest.raises(ParamError):
        MagCalibration(bias_ut=(0.0, math.inf, 0.0))


# ---- flags, repeats, alarms, gaps, rejections -----------------------------------------------

def test_nd_zero_is_counted_and_not_fed_twice():
    dec, r = make("full")
    tick(dec, 0, 0, 0x8001, 0x8001, 0x8001)
    tick(dec, 1, 3774, 0x8001, 0x0001, 0x8001)          # y repeated
    tick(dec, 2, 7548, 0x0001, 0x0001, 0x0001)          # all repeated: no record at all
    recs = r["gyro_ring"].read()
    assert len(recs) == 2
    assert nan_pattern(recs[1]["rate_rps"]) == (False, True, False)
    assert dec.counters["repeats"] == 4


def test_alarm_flags_and_status():
    dec, r = make("full")
    tick(dec, 0, 0, gz=0xC001)                          # EA on z
    s = dec.status()
    assert s["alarm"] and s["alarms_active"] == {"gyro_z": ["EA"]}
    tick(dec, 1, 3774, gz=0x8001, extra=(0x8000, 0x0008))   # DIAG_STAT bit 3: SPI fail
    assert dec.status()["alarms_active"] == {"gyro_x": ["SPI_FAIL"], "gyro_y": ["SPI_FAIL"],
                                             "gyro_z": ["SPI_FAIL"]}
    tick(dec, 2, 7548, extra=(0x8000, 0x0000))          # clean again
    s = dec.status()
    assert not s["alarm"] and s["alarms_active"] == {}
    recs = r["gyro_ring"].read()
    assert [bool(f & FLAG_ALARM) for f in recs["flags"]] == [True, True, False]
    assert s["alarms"] == 4
    json.dumps(s)


def test_saturation_and_overflow():
    dec, r = make("full")
    tick(dec, 0, 0, gz=adis16255.encode_gyro_out(330.0))     # beyond +-320
    tick(dec, 1, 3774, extra=(0x8000, 0x0010))               # DIAG over-range
    dec.feed(frame(0x20, 0, 0, 0x7FF8, 0, 0))                # 13-bit limit
    dec.feed(frame(0x30, 0, 0, 0xF000, 0x0514, 0x0000))      # x overflow (-4096)
    g = r["gyro_ring"].read()
    assert all(f & FLAG_SATURATED for f in g["flags"])
    assert r["acc_ring"].read()[0]["flags"] == FLAG_SATURATED
    (m,) = r["mag_ring"].read()
    assert m["flags"] == FLAG_OVERFLOW
    assert math.isnan(m["field_ut"][0])                      # never used as a value
    assert m["field_ut"][1:] == pytest.approx([100.0, 0.0])
    assert dec.counters["overflows"] == 1
    assert dec.counters["saturations"] == 1 + 3 + 1          # gyro z; 3 chips over-range; acc


def test_overflow_propagates_through_the_matrix():
    cal = MagCalibration(matrix=((1.0, 0.1, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0)))
    dec, r = make("full", mag=MagSettings(calibration=cal))
    dec.feed(frame(0x30, 0, 0, 0x0514, 0xF000, 0x0514))      # y overflow
    assert nan_pattern(r["mag_ring"].read()[0]["field_ut"]) == (True, True, False)


def test_mag_status_not_ready_is_a_repeat():
    dec, r = make("full")
    dec.feed(frame(0x30, 0, 0, 1, 2, 3, 0x0000))             # RDY = 0
    dec.feed(frame(0x30, 1, 100000, 1, 2, 3, 0x0003))
    assert len(r["mag_ring"].read()) == 1
    assert dec.counters["repeats"] == 1


def test_sequence_gap_flag():
    dec, r = make("full")
    tick(dec, 0, 0)
    tick(dec, 5, 5 * 3774)                               # 1..4 missing on each chip
    dec.feed(frame(0x20, 7, 0, 0, 0, 0))
    dec.feed(frame(0x20, 9, 3774, 0, 0, 0))
    g = r["gyro_ring"].read()
    assert [bool(f & FLAG_GAP) for f in g["flags"]] == [False, True]
    a = r["acc_ring"].read()
    assert [bool(f & FLAG_GAP) for f in a["flags"]] == [False, True]
    s = dec.status()
    assert s["gaps"] == 4 and s["missing"] == 3 * 4 + 1


def test_rejections_are_counted():
    dec, r = make("full")
    dec.feed(frame(0x42, 0, 0, 1, 2, 3))                 # unknown sensor
    dec.feed(frame(0x10, 0, 0))                          # gyro without words
    dec.feed(frame(0x11, 0, 0, 1, 2, 3, 4))              # gyro with 4 words
    dec.feed(frame(0x20, 0, 0, 1, 2))                    # acc with 2
    dec.feed(frame(0x30, 0, 0, 1, 2, 3, 4, 5))           # mag with 5
    dec.feed(frame(0x20, 3, 0, 1, 2, 3))
    dec.feed(frame(0x20, 3, 10, 1, 2, 3))                # same seq again: stale
    c = dec.counters
    assert (c["rejected_unknown_sensor"], c["rejected_bad_length"], c["rejected_stale"]) == (1, 4, 1)
    assert c["rejected"] == 6 and c["frames"] == 7
    assert c["acc_records"] == 1


# ---- encoder -> bytes -> parser -> decoder ------------------------------------------------------

CALS = dict(
    gyro=GyroSettings(calibration=GyroCalibration(
        axes=("x", "-y", "-z"), bias_dps=(0.2, -0.1, 0.05),
        matrix=((1.001, 0.002, 0.0), (0.0, 0.998, -0.003), (0.001, 0.0, 1.002)))),
    acc=AccSettings(calibration=AccCalibration(axes=("y", "x", "-z"), bias_mps2=(0.05, 0.0, -0.1))),
    mag=MagSettings(calibration=MagCalibration(bias_ut=(10.0, -5.0, 2.0))),
)

vec = st.tuples(*[st.floats(-1.0, 1.0)] * 3)


@settings(max_examples=100, deadline=None)
@given(st.sampled_from(["full", "leveled", "yaw_only"]), vec, vec, vec, st.integers(0, 2**32 - 1))
def test_encoder_parser_decoder_round_trip(setup, w, f, h, t_us):
    rate = np.array(w) * 3.0                              # rad/s, within +-320 deg/s
    acc = np.array(f) * 25.0                              # m/s^2, within +-3 g
    mag = np.array(h) * 60.0                              # uT
    enc = ImuEncoder(setup, **CALS)
    frames = enc.gyro_frames(t_us, rate) + [x for x in (enc.acc_frame(t_us, acc),) if x] \
        + [enc.mag_frame(t_us, mag)]
    parsed = BridgeParser().feed(to_bridge_bytes(frames), 123)
    assert parsed == [dataclasses.replace(fr, t_rx_ns=123) for fr in frames]   # bridge: exact
    dec, r = make(setup, **CALS)
    dec.feed_all(parsed)
    (g,) = r["gyro_ring"].read()
    acc_rec = r["acc_ring"].read()
    (m,) = r["mag_ring"].read()
    # the value is the physical one to within the quantisation (0.07326 deg/s LSB ...)
    used = ~np.isnan(g["rate_rps"])
    assert used.tolist() == list(SETUPS[setup][0])
    assert np.allclose(g["rate_rps"][used], rate[used], atol=0.07326 * DEG * 1.01)
    if setup != "yaw_only":
        used = ~np.isnan(acc_rec[0]["accel_mps2"])
        assert np.allclose(acc_rec[0]["accel_mps2"][used], acc[used], atol=0.75e-3 * G * 0.51)
    assert np.allclose(m["field_ut"], mag, atol=100 / 1300 * 0.51)
    if setup == "full":
        # decoded body values encoded again give the very same register words
        enc2 = ImuEncoder(setup, **CALS)
        again = enc2.gyro_frames(t_us, g["rate_rps"]) + [enc2.acc_frame(t_us, acc_rec[0]["accel_mps2"]),
                                                         enc2.mag_frame(t_us, m["field_ut"])]
        assert [x.words for x in again] == [x.words for x in frames]


def test_encoder_leveled_has_only_the_y_and_z_chips():
    enc = ImuEncoder("leveled")
    assert [f.sensor_id for f in enc.gyro_frames(0, (0, 0, 0))] == [0x11, 0x12]
    assert ImuEncoder("yaw_only").acc_frame(0, (0, 0, -G)) is None
    seqs = [enc.mag_frame(t, (20, 0, 40)).seq for t in range(3)]
    assert seqs == [0, 1, 2]


def test_encoder_options():
    enc = ImuEncoder("full", words_gyro=1, words_acc=3, words_mag=3)
    assert all(len(f.words) == 1 for f in enc.gyro_frames(0, (0, 0, 0)))
    assert len(enc.acc_frame(0, (0, 0, -G)).words) == 3
    assert len(enc.mag_frame(0, (0, 0, 0)).words) == 3
    enc = ImuEncoder("full")
    fr = enc.gyro_frames(0, (0, 0, 0), new_data=(True, False, True), alarm=True, diag=0x0008)
    assert [f.words[0] & 0xC000 for f in fr] == [0xC000, 0x4000, 0xC000]
    assert [f.words[2] for f in fr] == [0x0008] * 3
    assert enc.mag_frame(0, (1000.0, 0, 0), ready=False).words == (0xF000, 0, 0, 0)
    with pytest.raises(ValueError):
        ImuEncoder("full", words_gyro=4)
    with pytest.raises(ValueError):
        ImuEncoder("upside_down")
