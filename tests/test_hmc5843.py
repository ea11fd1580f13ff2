"""HMC5843 register words: examples, overflow, gain and rate tables, round trips."""

import math

import pytest
from hypothesis import given, strategies as st

from drivers.imu import hmc5843 as h


@pytest.mark.parametrize("word, field_ut, overflow, saturated", [
    (0x0000, 0.0, False, False),
    (0x0514, 100.0, False, False),       # 0x0514 = 1300 counts at 1300 counts/G = 1 G = 100 uT
    (0xFAEC, -100.0, False, False),      # 0xFAEC = 64236 - 65536 = -1300
    (0x0001, 100 / 1300, False, False),  # 1 count = 0.076923 uT
    (0x07FF, 2047 * 100 / 1300, False, True),   # 157.46 uT, valid maximum
    (0xF800, -2048 * 100 / 1300, False, True),  # valid minimum
    (0xF000, math.nan, True, False),     # -4096: overflow, never a value
    (0x0800, math.nan, True, False),     # 2048: outside the valid range
    (0x8000, math.nan, True, False),
])
def test_field_examples(word, field_ut, overflow, saturated):
    v, ov, sat = h.decode_field(word)
    assert (ov, sat) == (overflow, saturated)
    if overflow:
        assert math.isnan(v)
    else:
        assert v == pytest.approx(field_ut)


def test_gain_table():
    # gain 2 = 970 counts/G: 485 counts = 0.5 G = 50 uT
    assert h.decode_field(485, 970)[0] == pytest.approx(50.0)
    assert h.GAINS_COUNTS_PER_GAUSS[1] == 1300
    assert [h.config_register_b(g) for g in (1620, 1300, 280)] == [0x00, 0x20, 0xE0]
    assert h.decode_config_b(0x40) == 970
    with pytest.raises(ValueError):
        h.config_register_b(1000)


def test_rate_table():
    # default 10 Hz = DO 4 -> CRA = 4 << 2 = 0x10; 50 Hz positive bias = 6 << 2 | 1 = 0x19
    assert h.config_register_a() == 0x10
    assert h.config_register_a(50.0, h.MEAS_POSITIVE_BIAS) == 0x19
    assert h.decode_config_a(0x19) == (50.0, 1)
    assert h.decode_config_a(0x00) == (0.5, 0)
    for bad in (0x1C, 0x03):                       # DO = 7 unused; MS = 3 unused
        with pytest.raises(ValueError):
            h.decode_config_a(bad)
    with pytest.raises(ValueError):
        h.config_register_a(15.0)


def test_encode_overflow_like_the_device():
    assert h.encode_field(100.0) == 0x0514
    assert h.encode_field(200.0) == 0xF000          # 2600 counts is beyond range: -4096
    assert h.encode_field(-158.0) == 0xF000         # -2054 counts
    assert h.encode_field(math.nan) == 0xF000


@given(st.integers(-2048, 2047), st.sampled_from(h.GAINS_COUNTS_PER_GAUSS))
def test_round_trip(counts, gain):
    word = counts & 0xFFFF
    v, ov, _ = h.decode_field(word, gain)
    assert not ov
    assert h.encode_field(v, gain) == word
