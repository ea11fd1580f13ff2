"""VTI (Murata) SCA3000-D01 three-axis accelerometer: decoding and encoding of register words.

Facts: ../shared/reference/device-formats.md section 4 (Linux drivers/iio/accel/sca3000.c).

* X/Y/Z: the big-endian 16-bit word read from the MSB register (0x05/0x07/0x09) holds a
  13-bit two's complement value left-justified: ``counts = int16(word) >> 3`` (arithmetic).
  The 3 low bits carry no data and are ignored. 0.75 mg per LSB (the Linux scale
  7357 um/s^2 per LSB, about 1333 counts per g); the scale is a configuration value
  (:class:`Options`, ``[imu.acc] mg_per_lsb``). 13 bits at 0.75 mg span about +-3.07 g.
* TEMP (0x13 MSB): 9 bits unsigned in bits 13..5 of the big-endian word;
  ``T = (raw - 214.6) * 0.555556 degC`` (the Linux driver marks this "untested").
* A reading at either 13-bit limit is flagged saturated: the true value may be larger.

The chip in the IMU table (``drivers.imu.CHIPS``, role ``acc``; ``drivers.imu.chip`` lists
what a chip module provides): bridge sensor id 0x20, words X, Y, Z [, TEMP].
"""

from __future__ import annotations

from dataclasses import dataclass

from core.constants import G0_MPS2
from core.params import check
from drivers.imu.chip import Reading

MG_PER_LSB_DEFAULT = 0.75
COUNTS_MIN = -0x1000               # 13-bit two's complement limits
COUNTS_MAX = 0x0FFF

TEMP_OFFSET_COUNTS = 214.6         # Linux driver: offset -214.6, scale 0.555556 degC
TEMP_C_PER_LSB = 0.555556
TEMP_COUNTS_MAX = 0x1FF


def accel_counts(word: int) -> int:
    """The signed 13-bit value of an X/Y/Z word (bits 15..3)."""
    v = (word & 0xFFFF) >> 3
    if v & 0x1000:
        v -= 0x2000
    return v


def mps2_per_lsb(mg_per_lsb: float = MG_PER_LSB_DEFAULT) -> float:
    return mg_per_lsb * 1e-3 * G0_MPS2


def decode_accel(word: int, mg_per_lsb: float = MG_PER_LSB_DEFAULT) -> tuple[float, bool]:
    """X/Y/Z word -> (specific force along the sensor axis in m/s^2, saturated)."""
    v = accel_counts(word)
    return v * mps2_per_lsb(mg_per_lsb), v in (COUNTS_MIN, COUNTS_MAX)


def encode_accel(accel_mps2: float, mg_per_lsb: float = MG_PER_LSB_DEFAULT) -> int:
    """Inverse of :func:`decode_accel`: nearest LSB, saturated at 13 bits, low 3 bits zero."""
    v = int(round(accel_mps2 / mps2_per_lsb(mg_per_lsb)))
    v = max(COUNTS_MIN, min(COUNTS_MAX, v))
    return (v << 3) & 0xFFFF


def temp_counts(word: int) -> int:
    return (word >> 5) & TEMP_COUNTS_MAX


def decode_temp(word: int) -> float:
    """TEMP word -> degC."""
    return (temp_counts(word) - TEMP_OFFSET_COUNTS) * TEMP_C_PER_LSB


def encode_temp(temp_c: float) -> int:
    """Inverse of :func:`decode_temp`: nearest LSB, clamped to 0..511, other bits zero."""
    v = int(round(temp_c / TEMP_C_PER_LSB + TEMP_OFFSET_COUNTS))
    v = max(0, min(TEMP_COUNTS_MAX, v))
    return v << 5


# ---- the chip in the IMU table ---------------------------------------------------------------

SENSOR_ACCEL = 0x20
SENSOR_IDS = {SENSOR_ACCEL: (0, 1, 2)}
WORDS = (3, 4)                                  # X, Y, Z [, TEMP]
# CAN bridge: X, Y, Z bits 15..3, TEMP bits 13..5 (drivers.imu.can_bridge)
CAN_FIELDS = (((3, 13),),) * 3 + (((5, 9),),)
RANGE_G = 3.0                                   # SCA3000-D01: +-3 g


@dataclass(frozen=True)
class Options:
    """The SCA3000 keys of ``[imu.acc]``: the scale."""

    mg_per_lsb: float = MG_PER_LSB_DEFAULT

    def __post_init__(self):
        check(0.01 <= self.mg_per_lsb <= 100.0, "mg_per_lsb", "0.01..100 mg per LSB")

    @property
    def full_scale(self) -> float:
        """The range in m/s^2."""
        return RANGE_G * G0_MPS2


class Reader:
    """The words of one SCA3000 frame -> :class:`drivers.imu.chip.Reading` (m/s^2)."""

    def __init__(self, options: Options):
        self._mps2_per_lsb = mps2_per_lsb(options.mg_per_lsb)

    def read(self, words) -> Reading:
        k = self._mps2_per_lsb
        values = []
        saturated = False
        for i in range(3):
            v = accel_counts(words[i])
            values.append(v * k)
            if v in (COUNTS_MIN, COUNTS_MAX):
                saturated = True
        temp = decode_temp(words[3]) if len(words) > 3 else None
        return Reading(tuple(values), True, saturated, False, temp, ())


def encode(values, options: Options, n_words: int, *, temp_c: float = 25.0, new_data: bool = True,
           alarm: bool = False, diag: int = 0, saturated: bool = False) -> tuple[int, ...]:
    """The simulated chip: X, Y, Z [, TEMP] of a specific force in m/s^2 (saturating at 13 bits)."""
    words = [encode_accel(float(v), options.mg_per_lsb) for v in values]
    if n_words > 3:
        words.append(encode_temp(temp_c))
    return tuple(words)
