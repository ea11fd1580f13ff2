"""What an attitude-loop estimator hands to the service per published step: :class:`AttitudeSample`,
in SI units and radians (the service turns it into the ``compass/<id>/attitude`` payload:
degrees, rounding, wrapping, docs/protocol.md)."""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["AttitudeSample", "sample_from_output"]

_NAN3 = (math.nan, math.nan, math.nan)
MAX_RATE_PITCH_RAD = math.radians(85.0)     # no yaw rate nearer the vertical (1 / cos(pitch))


@dataclass(frozen=True, slots=True)
class AttitudeSample:
    """One attitude estimate. NaN: not estimated in this set-up (pitch in yaw_only, roll unless
    full) or not available (yaw rate without a z gyro, near the vertical, or from an estimator
    that does not give one)."""

    t_ns: int                                # host monotonic time of the estimate's gyro sample
    yaw_rad: float                           # clockwise from true north (any real value)
    sigma_yaw_rad: float                     # the published 1 sigma (core.aiding_switch when fused)
    pitch_rad: float
    sigma_pitch_rad: float
    roll_rad: float
    sigma_roll_rad: float
    source: str                              # gnss_fixed | gnss_float | inertial_mag | inertial_gyro
    yaw_rate_rps: float = math.nan
    gyro_bias_rps: tuple = _NAN3             # body x, y, z
    gps_minus_mono_ns: int | None = None     # GPS time - host monotonic time; None: not mapped yet


def sample_from_output(o, source: str, sigma_yaw_rad: float, rate_body_rps=None,
                       gps_minus_mono_ns: int | None = None) -> AttitudeSample:
    """The sample of a filter output record ``o`` (``core.attitude.ATTITUDE_DTYPE``).

    ``rate_body_rps``: the bias-corrected body rate of the step, for the yaw rate by the Euler
    kinematics ``psi_dot = (q sin(roll) + r cos(roll)) / cos(pitch)`` (no x gyro needed; an absent
    y gyro, the yaw_only set-up with roll = pitch = 0, contributes nothing); None: no yaw rate.
    """
    # one .item() instead of a numpy field access per value (this runs for every loop step)
    t_ns, yaw, pitch, roll, _, sigma_pitch, sigma_roll, bias = o.item()[:8]
    yaw_rate = math.nan
    if rate_body_rps is not None and math.isfinite(rate_body_rps[2]):
        q, r = (0.0 if not math.isfinite(v) else float(v) for v in rate_body_rps[1:3])
        phi = roll if math.isfinite(roll) else 0.0
        theta = pitch if math.isfinite(pitch) else 0.0
        if abs(theta) < MAX_RATE_PITCH_RAD:
            yaw_rate = (q * math.sin(phi) + r * math.cos(phi)) / math.cos(theta)
    b = bias.tolist()
    return AttitudeSample(t_ns, yaw, float(sigma_yaw_rad), pitch, sigma_pitch, roll, sigma_roll, source,
                          yaw_rate, (b[0], b[1], b[2]), gps_minus_mono_ns)
