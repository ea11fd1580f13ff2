"""ADIS16255 register words: hand-computed datasheet examples, round trips, bit fields."""

import math

import pytest
from hypothesis import given, strategies as st

from drivers.imu import adis16255 as a


# ---- GYRO_OUT -----------------------------------------------------------------------------

@pytest.mark.parametrize("word, rate_dps, nd, ea", [
    # 0x8000 | 0x0400: ND set, value 0x0400 = 1024 -> 1024 * 0.07326 = 75.01824 deg/s
    (0x8400, 75.01824, True, False),
    # 0x3FFF: ND 0, EA 0, bits 13..0 = 0x3FFF, sign bit 0x2000 set -> 0x3FFF - 0x4000 = -1
    (0x3FFF, -0.07326, False, False),
    # 0xDFFF: ND 1, EA 1, value 0x1FFF = 8191 (largest) -> 8191 * 0.07326 = 600.07266
    (0xDFFF, 600.07266, True, True),
    # 0x6000: EA 1, value 0x2000 -> -8192 (smallest) -> -8192 * 0.07326 = -600.14592
    (0x6000, -600.14592, False, True),
    # 0x8000: ND, zero rate
    (0x8000, 0.0, True, False),
])
def test_gyro_out_datasheet_examples(word, rate_dps, nd, ea):
    r, n, e = a.decode_gyro_out(word)
    assert r == pytest.approx(rate_dps, abs=1e-9)
    assert (n, e) == (nd, ea)


def test_gyro_scale_per_range_is_a_parameter():
    # +-80 deg/s default scale 0.01832 (UNVERIFIED, configurable): 1000 LSB -> 18.32 deg/s
    r, _, _ = a.decode_gyro_out(0x8000 | 1000, a.GYRO_DPS_PER_LSB_DEFAULT[80])
    assert r == pytest.approx(18.32)
    # +-160: 1000 LSB * 0.03663 = 36.63 deg/s
    assert a.decode_gyro_out(1000, a.GYRO_DPS_PER_LSB_DEFAULT[160])[0] == pytest.approx(36.63)
    assert a.GYRO_DPS_PER_LSB_DEFAULT[320] == a.GYRO_DPS_PER_LSB_320 == 0.07326


def test_gyro_encode_examples_and_saturation():
    # 10 deg/s / 0.07326 = 136.50... -> 137 LSB = 0x0089, with ND -> 0x8089
    assert a.encode_gyro_out(10.0) == 0x8089
    # -10 deg/s -> -137 -> 14-bit two's complement 0x4000 - 137 = 0x3F77
    assert a.encode_gyro_out(-10.0, new_data=False) == 0x3F77
    assert a.encode_gyro_out(1e6) == 0x8000 | 0x1FFF
    assert a.encode_gyro_out(-1e6, error_alarm=True) == 0x8000 | 0x4000 | 0x2000


@given(st.integers(0, 0xFFFF))
def test_gyro_word_round_trip(word):
    r, nd, ea = a.decode_gyro_out(word)
    assert a.encode_gyro_out(r, nd, ea) == word
    assert -600.15 < r < 600.08


def test_gyro_saturated():
    s320 = a.GYRO_DPS_PER_LSB_320
    assert not a.gyro_saturated(a.encode_gyro_out(319.0), 320, s320)
    assert a.gyro_saturated(a.encode_gyro_out(321.0), 320, s320)      # beyond the range
    assert a.gyro_saturated(0x1FFF, 320, s320)                         # 14-bit limits
    assert a.gyro_saturated(0x2000, 320, s320)
    # at +-80 (0.01832 deg/s/LSB) 5000 LSB = 91.6 deg/s is out of range
    assert a.gyro_saturated(5000, 80, 0.01832)
    assert not a.gyro_saturated(4000, 80, 0.01832)                    # 73.28 deg/s


# ---- TEMP_OUT -----------------------------------------------------------------------------

@pytest.mark.parametrize("word, temp_c", [
    (0x8000, 25.0),                    # 0 LSB = +25 degC
    (0x8064, 39.53),                   # 100 LSB: 25 + 100 * 0.1453 = 39.53
    (0x0FFF, 24.8547),                 # 0xFFF = -1 (12-bit): 25 - 0.1453
    (0x0F9C, 25 - 100 * 0.1453),       # 0xF9C = 3996 - 4096 = -100 -> 10.47
    (0x3064, 39.53),                   # bits 13, 12 are don't care
    (0x07FF, 25 + 2047 * 0.1453),      # largest: 322.4291
    (0x0800, 25 - 2048 * 0.1453),      # smallest: -272.5744
])
def test_temp_out_examples(word, temp_c):
    t, nd, ea = a.decode_temp_out(word)
    assert t == pytest.approx(temp_c, abs=1e-9)
    assert nd == bool(word & 0x8000) and ea == bool(word & 0x4000)


@given(st.integers(0, 0xFFFF))
def test_temp_round_trip_drops_only_dont_care_bits(word):
    t, nd, ea = a.decode_temp_out(word)
    assert a.encode_temp_out(t, nd, ea) == word & 0xCFFF


# ---- DIAG_STAT ----------------------------------------------------------------------------

def test_diag_stat_bits():
    # 0x0018 = bit 3 (SPI fail) + bit 4 (over-range)
    d = a.decode_diag_stat(0x0018)
    assert d == a.Diag.SPI_FAIL | a.Diag.OVERRANGE
    assert a.diag_names(d) == ["SPI_FAIL", "OVERRANGE"]
    # 0x0301 = alarm 1, alarm 2, supply low; bits 7 and 10..15 undefined and dropped
    assert a.diag_names(0xFC81 | 0x0301) == ["SUPPLY_LOW", "ALARM1", "ALARM2"]
    assert a.decode_diag_stat(0) == a.Diag(0) and not a.diag_names(0)
    assert a.encode_diag_stat(a.Diag.FLASH_CHECKSUM | a.Diag.SELF_TEST_FAIL) == 0x0060
    assert [d.value for d in a.Diag] == [1, 2, 4, 8, 16, 32, 64, 256, 512]


@given(st.integers(0, 0xFFFF))
def test_diag_round_trip(word):
    assert a.encode_diag_stat(a.decode_diag_stat(word)) == word & a.DIAG_DEFINED_MASK


def test_nan_rate_cannot_be_encoded():
    with pytest.raises(ValueError):
        a.encode_gyro_out(math.nan)
