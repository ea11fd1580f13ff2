"""Analog Devices ADIS16255 gyroscope: decoding and encoding of the output register words.

Facts: ../shared/reference/device-formats.md section 3 (ADIS16250/16255 datasheet Rev. B,
Linux adis16260 driver). Every output register carries bit 15 ND (new data since the last
read), bit 14 EA (error/alarm, details in DIAG_STAT) and the value in bits 13..0.

* GYRO_OUT: 14-bit two's complement in bits 13..0. 0.07326 deg/s per LSB at the +-320 deg/s
  range setting (datasheet). The scales at +-160 and +-80 deg/s (0.03663, 0.01832) follow the
  halving per range step and are UNVERIFIED for this part: they are configuration values
  (:class:`Options`, ``[imu.gyro]``) whose defaults are :data:`GYRO_DPS_PER_LSB_DEFAULT`.
* TEMP_OUT: 12-bit two's complement in bits 11..0 (bits 13, 12 don't care), 0.1453 degC per
  LSB, 0 = +25 degC.
* DIAG_STAT (0x3C): one bit per fault, see :class:`Diag`. Bits 7 and 10..15 are not defined.

The range itself is set in SENS_AVG, whose bit layout is UNVERIFIED; the bridge does not
forward it, so the range is a configuration value and nothing here encodes SENS_AVG.

The chip in the IMU table (``drivers.imu.CHIPS``, role ``gyro``; ``drivers.imu.chip`` lists
what a chip module provides): one single-axis chip per sensor axis, bridge sensor ids
0x10, 0x11, 0x12 for axes x, y, z, words GYRO_OUT [, TEMP_OUT [, DIAG_STAT]].
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

from core.params import check
from drivers.imu.chip import Reading

ND_BIT = 0x8000
EA_BIT = 0x4000

GYRO_RANGES_DPS = (80, 160, 320)

# GYRO_OUT scale at the +-320 deg/s range setting (datasheet; Linux driver read_raw).
GYRO_DPS_PER_LSB_320 = 0.07326
# Defaults of the configurable per-range scales; only the 320 entry is verified.
GYRO_DPS_PER_LSB_DEFAULT = {80: 0.01832, 160: 0.03663, 320: GYRO_DPS_PER_LSB_320}

GYRO_COUNTS_MIN = -0x2000          # 14-bit two's complement limits
GYRO_COUNTS_MAX = 0x1FFF

TEMP_C_PER_LSB = 0.1453
TEMP_C_AT_ZERO = 25.0
TEMP_COUNTS_MIN = -0x800           # 12-bit two's complement limits
TEMP_COUNTS_MAX = 0x7FF


class Diag(enum.IntFlag):
    """DIAG_STAT bits (names as in the Linux adis16260.h)."""

    SUPPLY_LOW = 1 << 0
    SUPPLY_HIGH = 1 << 1
    FLASH_UPDATE_FAIL = 1 << 2
    SPI_FAIL = 1 << 3
    OVERRANGE = 1 << 4
    SELF_TEST_FAIL = 1 << 5
    FLASH_CHECKSUM = 1 << 6
    ALARM1 = 1 << 8
    ALARM2 = 1 << 9


DIAG_DEFINED_MASK = 0x037F         # the defined bits of DIAG_STAT


def gyro_counts(word: int) -> int:
    """The signed 14-bit value of a GYRO_OUT word (sign bit 0x2000)."""
    v = word & 0x3FFF
    if v & 0x2000:
        v -= 0x4000
    return v


def decode_gyro_out(word: int, dps_per_lsb: float = GYRO_DPS_PER_LSB_320) -> tuple[float, bool, bool]:
    """GYRO_OUT word -> (rate in deg/s, new_data, error_alarm).

    The value is 14-bit two's complement in bits 13..0: sign bit 0x2000.
    """
    return gyro_counts(word) * dps_per_lsb, bool(word & ND_BIT), bool(word & EA_BIT)


def encode_gyro_out(rate_dps: float, new_data: bool = True, error_alarm: bool = False,
                    dps_per_lsb: float = GYRO_DPS_PER_LSB_320) -> int:
    """Inverse of :func:`decode_gyro_out`: round to the nearest LSB and saturate at 14 bits."""
    v = int(round(rate_dps / dps_per_lsb))
    v = max(GYRO_COUNTS_MIN, min(GYRO_COUNTS_MAX, v))
    return (v & 0x3FFF) | (ND_BIT if new_data else 0) | (EA_BIT if error_alarm else 0)


def gyro_saturated(word: int, range_dps: float, dps_per_lsb: float) -> bool:
    """True when the reading is at the 14-bit limits or at/beyond the selected range.

    The 14-bit code spans about +-600 deg/s at the +-320 setting, beyond the specified range,
    so a reading past ``range_dps`` is out of specification even though it is representable.
    """
    v = gyro_counts(word)
    return v in (GYRO_COUNTS_MIN, GYRO_COUNTS_MAX) or abs(v * dps_per_lsb) >= range_dps


def temp_counts(word: int) -> int:
    """The signed 12-bit value of a TEMP_OUT word (sign bit 0x800; bits 13, 12 ignored)."""
    v = word & 0x0FFF
    if v & 0x0800:
        v -= 0x1000
    return v


def decode_temp_out(word: int) -> tuple[float, bool, bool]:
    """TEMP_OUT word -> (temperature in degC, new_data, error_alarm)."""
    return (TEMP_C_AT_ZERO + temp_counts(word) * TEMP_C_PER_LSB,
            bool(word & ND_BIT), bool(word & EA_BIT))


def encode_temp_out(temp_c: float, new_data: bool = True, error_alarm: bool = False) -> int:
    """Inverse of :func:`decode_temp_out`: nearest LSB, saturated at 12 bits."""
    v = int(round((temp_c - TEMP_C_AT_ZERO) / TEMP_C_PER_LSB))
    v = max(TEMP_COUNTS_MIN, min(TEMP_COUNTS_MAX, v))
    return (v & 0x0FFF) | (ND_BIT if new_data else 0) | (EA_BIT if error_alarm else 0)


def decode_diag_stat(word: int) -> Diag:
    """DIAG_STAT word -> the set fault bits (undefined bits dropped)."""
    return Diag(word & DIAG_DEFINED_MASK)


def encode_diag_stat(flags: Diag | int) -> int:
    return int(flags) & DIAG_DEFINED_MASK


_DIAG_BITS = tuple((d.value, d.name) for d in Diag)


def diag_names(flags: Diag | int) -> list[str]:
    """Names of the set DIAG_STAT bits, lowest bit first (for status and logs)."""
    f = int(flags)
    return [name for bit, name in _DIAG_BITS if f & bit]


# ---- the chip in the IMU table ---------------------------------------------------------------

SENSOR_GYRO_X, SENSOR_GYRO_Y, SENSOR_GYRO_Z = 0x10, 0x11, 0x12
SENSOR_IDS = {SENSOR_GYRO_X: (0,), SENSOR_GYRO_Y: (1,), SENSOR_GYRO_Z: (2,)}   # one chip per sensor axis
WORDS = (1, 3)                                  # GYRO_OUT [, TEMP_OUT [, DIAG_STAT]]
# CAN bridge: GYRO_OUT 15..0, TEMP_OUT 15, 14, 11..0, DIAG_STAT 9..0 (drivers.imu.can_bridge)
CAN_FIELDS = (((0, 16),), ((0, 12), (14, 2)), ((0, 10),))

_DEG = math.pi / 180.0


@dataclass(frozen=True)
class Options:
    """The ADIS16255 keys of ``[imu.gyro]``: the range (SENS_AVG, set on the chip by the
    bridge) and the GYRO_OUT scales of the two ranges whose scale is UNVERIFIED."""

    range_dps: int = 320
    dps_per_lsb_80: float = GYRO_DPS_PER_LSB_DEFAULT[80]
    dps_per_lsb_160: float = GYRO_DPS_PER_LSB_DEFAULT[160]

    def __post_init__(self):
        check(self.range_dps in GYRO_RANGES_DPS, "range_dps", "one of 80, 160 or 320")
        check(0.001 <= self.dps_per_lsb_80 <= 1.0, "dps_per_lsb_80", "0.001..1 deg/s per LSB")
        check(0.001 <= self.dps_per_lsb_160 <= 1.0, "dps_per_lsb_160", "0.001..1 deg/s per LSB")

    @property
    def dps_per_lsb(self) -> float:
        return {80: self.dps_per_lsb_80, 160: self.dps_per_lsb_160, 320: GYRO_DPS_PER_LSB_320}[self.range_dps]

    @property
    def full_scale(self) -> float:
        """The range in deg/s (a reading at or beyond it is flagged saturated)."""
        return float(self.range_dps)


class Reader:
    """The words of one ADIS16255 frame -> :class:`drivers.imu.chip.Reading` (rad/s).

    EA in GYRO_OUT or TEMP_OUT, and any DIAG_STAT fault, are alarms (named as :func:`diag_names`,
    EA as "EA"); DIAG_STAT OVERRANGE also flags saturation. ND = 0 is a repeated reading.
    """

    def __init__(self, options: Options):
        self._range_dps = options.range_dps
        self._dps_per_lsb = options.dps_per_lsb
        self._rps_per_lsb = options.dps_per_lsb * _DEG

    def read(self, words) -> Reading:
        g = words[0]
        reasons = ["EA"] if g & EA_BIT else []
        saturated = gyro_saturated(g, self._range_dps, self._dps_per_lsb)
        temp = None
        if len(words) > 1:
            temp, _, ea_t = decode_temp_out(words[1])
            if ea_t and not reasons:
                reasons.append("EA")
        if len(words) > 2:
            diag = words[2] & DIAG_DEFINED_MASK
            if diag:
                if diag & Diag.OVERRANGE:
                    saturated = True
                reasons += diag_names(diag)
        new = bool(g & ND_BIT)
        rate = gyro_counts(g) * self._rps_per_lsb if new else math.nan
        return Reading((rate,), new, saturated, False, temp, tuple(reasons))


def encode(values, options: Options, n_words: int, *, temp_c: float = 25.0, new_data: bool = True,
           alarm: bool = False, diag: Diag | int = 0, saturated: bool = False) -> tuple[int, ...]:
    """The simulated chip: GYRO_OUT [, TEMP_OUT [, DIAG_STAT]] of a rate in rad/s. Saturation
    is reported the chip's way: EA set and DIAG_STAT OVERRANGE."""
    (rate_rps,) = values
    ea = alarm or saturated
    words = [encode_gyro_out(rate_rps / _DEG, new_data, ea, options.dps_per_lsb)]
    if n_words > 1:
        words.append(encode_temp_out(temp_c, True, ea))
    if n_words > 2:
        words.append(encode_diag_stat(int(diag) | (int(Diag.OVERRANGE) if saturated else 0)))
    return tuple(words)
