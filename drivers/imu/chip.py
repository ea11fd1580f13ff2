"""What an IMU chip module (a row of ``drivers.imu.CHIPS``) provides, and the reading it returns.

A chip plays one role for the attitude filter (``gyro``, ``acc`` or ``mag``; the row says
which). Its module provides:

* ``SENSOR_IDS``: bridge sensor id -> the sensor axes (0, 1, 2) its frames carry, e.g. one
  axis per single-axis gyroscope chip, all three for a three-axis chip;
* ``WORDS``: (min, max) register words per frame (``drivers.imu.bridge``);
* ``CAN_FIELDS``: per word, the significant bits a CAN bridge sends (``drivers.imu.can_bridge``);
* ``Options``: frozen dataclass of the chip's own keys in ``[imu.<role>]`` (range, gain ...),
  shared by the daemon's configuration and the simulator's scenario; ``options.full_scale``
  is the magnitude its reading saturates at, in the role's unit (deg/s, m/s^2, microtesla;
  ``inf`` when it reads an overflow code instead), and a magnetometer's ``options.rate_hz``
  its output data rate (the simulator uses both);
* ``Reader(options)``: ``read(words) -> Reading``, the decoder of one frame's words;
* ``encode(values, options, n_words, *, temp_c, new_data, alarm, diag, saturated)``: the
  simulated chip, the register words of physical sensor-axis values in the role's SI unit
  (rad/s, m/s^2, microtesla), one per axis of the frame; the keywords a chip has no register
  for are ignored.

``drivers.imu.decoder`` does the rest (grouping a tick's frames, calibration, set-ups, rings,
counters), the same for every chip of a role.
"""

from __future__ import annotations

from typing import NamedTuple


class Reading(NamedTuple):
    """One frame's words, decoded (``Reader.read``)."""

    values: tuple[float, ...]       # per axis of the frame, the role's SI unit; NaN where not a value
    new_data: bool                  # False: the chip repeated its last reading (not used again)
    saturated: bool                 # a value is at or beyond the chip's range
    overflow: bool                  # a value is an overflow code (NaN in ``values``)
    temp_c: float | None            # the chip's temperature, None when the frame has none
    alarms: tuple[str, ...]         # the chip's fault names (empty: no alarm)
