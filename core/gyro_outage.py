"""The heading survives the IMU: what the fusion does while the gyro falls silent, and after.

DESIGN.md: "when the gyro falls silent the daemon still publishes the GNSS heading at the GNSS
rate and says so". Without gyro samples the inertial filter cannot propagate, so neither its
yaw nor its covariance means anything; and its gap handling (one propagation step over the
whole gap, the rate of the first sample after it held for the gap and an unknown-rate term
added, ``core.attitude.step``) gave a 229 deg sigma and a yaw 7-8 deg off after a 20 s outage.
:class:`GyroOutage` keeps the gyro sample times for :class:`core.fusion.Fusion` and decides,
from the samples' own times only (no clock: replay gives what the live run gave):

* **outage** -- a GNSS epoch measured more than ``outage_s`` after the last gyro sample, with no
  sample since (:meth:`silent_at`): the epoch's search gets no inertial window (the inertial
  estimate is stale) and its fixed, integrity-clean heading is published as a sample of its own
  (:func:`gnss_only_sample`: source ``gnss_fixed``, the GNSS sigma with its floor, the GNSS
  pitch, no roll, no rate, no inertial propagation), at the GNSS rate;
* **re-initialisation** -- a gyro sample after a gap longer than ``reinit_s`` (:meth:`on_gyro`
  returns True): the fusion starts a new inertial filter (the gyro bias and magnetometer
  reference kept, levelled again from the accelerometer) and publishes no inertial sample until
  a fixed GNSS heading measured after the return has set its yaw (:attr:`awaiting_since`); the
  epochs meanwhile still give GNSS-only samples. After a gap of ``outage_s`` .. ``reinit_s`` the
  filter carries on (its gap term covers a fraction of a second).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from core.attitude import AttitudeSample
from core.gnss.fix_records import FixEvent
from core.params import check

__all__ = ["GyroOutageParams", "GyroOutage", "gnss_only_sample"]


@dataclass(frozen=True)
class GyroOutageParams:
    outage_s: float = 0.1        # an epoch this long after the last gyro sample: GNSS-only sample
    reinit_s: float = 0.5        # a gyro gap this long: new inertial filter, yaw from the GNSS

    def __post_init__(self):
        check(0.01 <= self.outage_s <= 10.0, "outage_s", "0.01..10 s")
        check(self.outage_s <= self.reinit_s <= 60.0, "reinit_s", "outage_s..60 s")


class GyroOutage:
    """Gyro gaps as seen in the sample times (module docstring)."""

    def __init__(self, params: GyroOutageParams | None = None):
        self.p = params or GyroOutageParams()
        self._outage_ns = round(self.p.outage_s * 1e9)
        self._reinit_ns = round(self.p.reinit_s * 1e9)
        self.t_gyro_ns: int | None = None          # the newest gyro sample
        self.awaiting_since: int | None = None     # return time of a re-initialised filter
        self.counters = {"gyro_outages": 0, "reinits": 0, "reinits_done": 0, "gnss_only_samples": 0}

    def silent_at(self, t_ns: int) -> bool:
        """No gyro sample within ``outage_s`` before ``t_ns`` (and so none after it yet)."""
        return self.t_gyro_ns is None or t_ns - self.t_gyro_ns > self._outage_ns

    def on_gyro(self, t_ns: int) -> bool:
        """A gyro sample; True when it ends a gap after which the filter must start again."""
        prev, self.t_gyro_ns = self.t_gyro_ns, t_ns
        if prev is None or t_ns - prev <= self._outage_ns:
            return False
        self.counters["gyro_outages"] += 1
        if t_ns - prev <= self._reinit_ns:
            return False
        self.counters["reinits"] += 1
        self.awaiting_since = t_ns
        return True

    def gnss_only(self, ev: FixEvent) -> bool:
        """Whether this epoch's heading is published on its own (outage, or waiting for it)."""
        return self.awaiting_since is not None or self.silent_at(ev.t_ns)

    def reinitialised(self, ev: FixEvent) -> bool:
        """Call when the GNSS yaw of ``ev`` was fused: True if that ended the wait."""
        if self.awaiting_since is None or ev.t_ns < self.awaiting_since:
            return False
        self.awaiting_since = None
        self.counters["reinits_done"] += 1
        return True


def gnss_only_sample(ev: FixEvent, sigma_yaw_floor_rad: float, sigma_pitch_floor_rad: float,
                     with_pitch: bool, gps_minus_mono_ns: int | None) -> AttitudeSample | None:
    """The heading of one fixed, integrity-clean epoch as an attitude sample at its measurement
    time; None for any other epoch (nothing to publish: ``gnss_float`` is never a heading)."""
    if not (ev.fixed and not ev.integrity and ev.t_ns >= 0 and math.isfinite(ev.yaw_rad)
            and math.isfinite(ev.sigma_yaw_rad)):
        return None
    pitch = sig_p = math.nan
    if with_pitch and math.isfinite(ev.pitch_rad):
        pitch, sig_p = ev.pitch_rad, max(ev.sigma_pitch_rad, sigma_pitch_floor_rad)
    return AttitudeSample(ev.t_ns, ev.yaw_rad, max(ev.sigma_yaw_rad, sigma_yaw_floor_rad), pitch, sig_p,
                          math.nan, math.nan, "gnss_fixed", gps_minus_mono_ns=gps_minus_mono_ns)
