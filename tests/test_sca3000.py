"""SCA3000-D01 register words: hand-computed examples, saturation, temperature, round trips."""

import pytest
from hypothesis import given, strategies as st

from drivers.imu import sca3000 as s

G = 9.80665
LSB = 0.75e-3 * G          # 0.00735498750 m/s^2 per LSB


@pytest.mark.parametrize("word, counts, saturated", [
    (0x0008, 1, False),        # 0x0008 >> 3 = 1
    (0xFFF8, -1, False),       # int16 0xFFF8 = -8, >> 3 = -1
    (0x29A8, 1333, False),     # 0x29A8 = 10664 = 1333 << 3: about 1 g
    (0x7FF8, 4095, True),      # largest 13-bit value: 4095 * 0.75 mg = 3.07125 g
    (0x8000, -4096, True),     # smallest
    (0x0007, 0, False),        # the 3 low bits carry no data
    (0xD658, -1333, False),    # 0xD658 = 54872 - 65536 = -10664 -> -1333
])
def test_accel_examples(word, counts, saturated):
    assert s.accel_counts(word) == counts
    v, sat = s.decode_accel(word)
    assert v == pytest.approx(counts * LSB, abs=1e-12)
    assert sat == saturated


def test_one_g_and_scale_parameter():
    # 1 g = 9.80665 / 0.0073549875 = 1333.33 LSB -> 1333 -> word 1333 << 3 = 0x29A8
    assert s.encode_accel(G) == 0x29A8
    assert s.decode_accel(0x29A8)[0] == pytest.approx(1333 * 0.75e-3 * G)   # 0.99975 g
    # another sensitivity (configurable): 1 mg/LSB -> 1000 LSB per g
    assert s.accel_counts(s.encode_accel(G, 1.0)) == 1000
    assert s.encode_accel(100.0) == 0x7FF8 and s.encode_accel(-100.0) == 0x8000


@given(st.integers(0, 0xFFFF))
def test_accel_round_trip(word):
    v, _ = s.decode_accel(word)
    assert s.encode_accel(v) == word & 0xFFF8


@pytest.mark.parametrize("word, temp_c", [
    (215 << 5, (215 - 214.6) * 0.555556),      # 0.2222 degC
    (260 << 5, (260 - 214.6) * 0.555556),      # 25.222 degC
    (0, -214.6 * 0.555556),
    ((260 << 5) | 0xC01F, (260 - 214.6) * 0.555556),   # bits outside 13..5 ignored
])
def test_temperature(word, temp_c):
    assert s.decode_temp(word) == pytest.approx(temp_c)


def test_temperature_encode():
    # 25 degC: 25 / 0.555556 + 214.6 = 259.6 -> 260
    assert s.encode_temp(25.0) == 260 << 5
    assert s.encode_temp(1e4) == 0x1FF << 5 and s.encode_temp(-1e4) == 0
