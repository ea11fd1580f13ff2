"""Honeywell HMC5843 three-axis magnetometer: decoding and encoding of register words.

Facts: ../shared/reference/device-formats.md section 5 (Linux hmc5843 driver, datasheet p.15).

* Data X, Y, Z (registers 0x03..0x08, in that order on the 5843; the 5883 family is X, Z, Y):
  16-bit two's complement, MSB first. Valid range 0xF800..0x07FF (-2048..2047). On ADC
  over/underflow the register holds **-4096** until the next valid measurement: that value is
  never a field value; it decodes to NaN with the overflow flag. Any other code outside the
  valid range cannot come from the device and is treated the same way.
* Gain (configuration register B, bits 7..5): :data:`GAINS_COUNTS_PER_GAUSS`, default
  index 1 = 1300 counts/gauss (+-1.0 Ga). The field ranges of the other settings are
  UNVERIFIED and not used here.
* Data rate (configuration register A, bits 4..2): :data:`RATES_HZ`, default 10 Hz.
* STATUS (0x09): bit 0 RDY (new data in all six data registers), bit 1 LOCK.

The chip in the IMU table (``drivers.imu.CHIPS``, role ``mag``; ``drivers.imu.chip`` lists
what a chip module provides): bridge sensor id 0x30, words X, Y, Z [, STATUS].
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from core.params import check
from drivers.imu.chip import Reading

GAINS_COUNTS_PER_GAUSS = (1620, 1300, 970, 780, 530, 460, 390, 280)
GAIN_DEFAULT_COUNTS_PER_GAUSS = 1300
RATES_HZ = (0.5, 1.0, 2.0, 5.0, 10.0, 20.0, 50.0)
RATE_DEFAULT_HZ = 10.0

OVERFLOW_COUNTS = -4096
VALID_MIN = -2048
VALID_MAX = 2047
UT_PER_GAUSS = 100.0

STATUS_RDY = 1 << 0
STATUS_LOCK = 1 << 1

# Configuration register A measurement modes (bits 1..0).
MEAS_NORMAL, MEAS_POSITIVE_BIAS, MEAS_NEGATIVE_BIAS = 0, 1, 2


def mag_counts(word: int) -> int:
    """The signed 16-bit value of a data word (MSB first on the wire, already combined)."""
    w = word & 0xFFFF
    return w - 0x10000 if w & 0x8000 else w


def decode_field(word: int, counts_per_gauss: int = GAIN_DEFAULT_COUNTS_PER_GAUSS) -> tuple[float, bool, bool]:
    """Data word -> (field along the sensor axis in microtesla, overflow, saturated).

    Overflow (-4096, or any code outside -2048..2047) gives NaN: never a field value.
    """
    v = mag_counts(word)
    if not VALID_MIN <= v <= VALID_MAX:
        return math.nan, True, False
    return v * UT_PER_GAUSS / counts_per_gauss, False, v in (VALID_MIN, VALID_MAX)


def encode_field(field_ut: float, counts_per_gauss: int = GAIN_DEFAULT_COUNTS_PER_GAUSS) -> int:
    """Inverse of :func:`decode_field`, as the device does it: a field beyond the valid range
    (or NaN) reads as the overflow value -4096."""
    if math.isnan(field_ut):
        return OVERFLOW_COUNTS & 0xFFFF
    v = int(round(field_ut * counts_per_gauss / UT_PER_GAUSS))
    if not VALID_MIN <= v <= VALID_MAX:
        v = OVERFLOW_COUNTS
    return v & 0xFFFF


def config_register_a(rate_hz: float = RATE_DEFAULT_HZ, measurement: int = MEAS_NORMAL) -> int:
    """Configuration register A value for a data rate of :data:`RATES_HZ` (bits 4..2)."""
    if rate_hz not in RATES_HZ:
        raise ValueError(f"HMC5843 data rate {rate_hz} Hz: expected one of {RATES_HZ}")
    if measurement not in (MEAS_NORMAL, MEAS_POSITIVE_BIAS, MEAS_NEGATIVE_BIAS):
        raise ValueError(f"HMC5843 measurement mode {measurement}: expected 0, 1 or 2")
    return (RATES_HZ.index(rate_hz) << 2) | measurement


def config_register_b(counts_per_gauss: int = GAIN_DEFAULT_COUNTS_PER_GAUSS) -> int:
    """Configuration register B value for a gain of :data:`GAINS_COUNTS_PER_GAUSS` (bits 7..5)."""
    if counts_per_gauss not in GAINS_COUNTS_PER_GAUSS:
        raise ValueError(f"HMC5843 gain {counts_per_gauss} counts/gauss: expected one of "
                         f"{GAINS_COUNTS_PER_GAUSS}")
    return GAINS_COUNTS_PER_GAUSS.index(counts_per_gauss) << 5


def decode_config_a(value: int) -> tuple[float, int]:
    """Configuration register A -> (data rate Hz, measurement mode); ValueError on unused codes."""
    do = (value >> 2) & 0x7
    ms = value & 0x3
    if do >= len(RATES_HZ) or ms == 3:
        raise ValueError(f"HMC5843 CRA 0x{value:02X}: unused rate or measurement code")
    return RATES_HZ[do], ms


def decode_config_b(value: int) -> int:
    """Configuration register B -> gain in counts/gauss."""
    return GAINS_COUNTS_PER_GAUSS[(value >> 5) & 0x7]


# ---- the chip in the IMU table ---------------------------------------------------------------

SENSOR_MAG = 0x30
SENSOR_IDS = {SENSOR_MAG: (0, 1, 2)}
WORDS = (3, 4)                                  # X, Y, Z [, STATUS]
# CAN bridge: X, Y, Z as 13-bit two's complement (-4096..4095), STATUS bits 1..0
CAN_FIELDS = ("signed13",) * 3 + (((0, 2),),)


@dataclass(frozen=True)
class Options:
    """The HMC5843 keys of ``[imu.mag]``: gain and data rate (set on the chip by the bridge)."""

    gain_counts_per_gauss: int = GAIN_DEFAULT_COUNTS_PER_GAUSS
    rate_hz: float = RATE_DEFAULT_HZ

    def __post_init__(self):
        check(self.gain_counts_per_gauss in GAINS_COUNTS_PER_GAUSS, "gain_counts_per_gauss",
              "one of " + ", ".join(map(str, GAINS_COUNTS_PER_GAUSS)))
        check(self.rate_hz in RATES_HZ, "rate_hz",
              "an HMC5843 data rate: " + ", ".join(f"{r:g}" for r in RATES_HZ[:-1]) + f" or {RATES_HZ[-1]:g} Hz")

    @property
    def full_scale(self) -> float:
        """Unbounded: beyond its range the chip reads the overflow code instead (:func:`encode_field`)."""
        return math.inf


class Reader:
    """The words of one HMC5843 frame -> :class:`drivers.imu.chip.Reading` (microtesla).

    STATUS with RDY = 0 is a repeated reading; -4096 (or any code outside the valid range) is
    an overflow: NaN, never a field value; a value at the valid limits is saturated.
    """

    def __init__(self, options: Options):
        self._ut_per_count = UT_PER_GAUSS / options.gain_counts_per_gauss

    def read(self, words) -> Reading:
        if len(words) > 3 and not words[3] & STATUS_RDY:
            return Reading((math.nan,) * 3, False, False, False, None, ())
        k = self._ut_per_count
        values = [math.nan] * 3
        overflow = saturated = False
        for i in range(3):
            v = mag_counts(words[i])
            if VALID_MIN <= v <= VALID_MAX:
                values[i] = v * k
                if v in (VALID_MIN, VALID_MAX):
                    saturated = True
            else:
                overflow = True
        return Reading(tuple(values), True, saturated, overflow, None, ())


def encode(values, options: Options, n_words: int, *, temp_c: float = 25.0, new_data: bool = True,
           alarm: bool = False, diag: int = 0, saturated: bool = False) -> tuple[int, ...]:
    """The simulated chip: X, Y, Z [, STATUS] of a field in microtesla (overflow code beyond
    the range); STATUS has RDY set when ``new_data``."""
    words = [encode_field(float(v), options.gain_counts_per_gauss) for v in values]
    if n_words > 3:
        words.append(STATUS_RDY if new_data else 0)
    return tuple(words)
