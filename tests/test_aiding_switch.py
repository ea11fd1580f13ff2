"""core.aiding_switch: GNSS yaw when fixed, calibrated magnetometer when lost, gyro when disturbed."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from core.aiding_switch import (GNSS_FIXED, INERTIAL_GYRO, INERTIAL_MAG, AidingParams, AidingSwitch,
                                field_disturbance)
from core.attitude import AttitudeFilter
from core.magcal import MagCalibration, MagCalParams
from core.params import ParamError
from core.rotation import euler_to_dcm, wrap_pi

DECL = math.radians(3.7)
INCL = math.atan2(44.3, 20.7)
F_UT = math.hypot(44.3, 20.7)
H_NED = np.array([20.7 * math.cos(DECL), 20.7 * math.sin(DECL), 44.3])
BIAS = math.radians(20.0)          # uncalibrated magnetometer heading bias (sensor misaligned)
WMM = SimpleNamespace(declination_rad=DECL, total_ut=F_UT, inclination_rad=INCL)


def body_field(yaw, pitch=0.02, roll=-0.01, extra_ned=(0.0, 0.0, 0.0)):
    """Field a magnetometer rotated by BIAS about body z would measure (eq. (20))."""
    c_bn = euler_to_dcm(yaw, pitch, roll)
    hb = c_bn.T @ (H_NED + np.asarray(extra_ned))
    c, s = math.cos(BIAS), math.sin(BIAS)
    return np.array([c * hb[0] + s * hb[1], -s * hb[0] + c * hb[1], hb[2]])


class Rig:
    """A switch plus a perfect filter (yaw = truth, given sigma)."""

    def __init__(self, params=None, cal_params=None):
        self.sw = AidingSwitch(MagCalibration(cal_params or MagCalParams(mode="interp")), params)
        self.t = 0.0

    def mag(self, yaw, sigma_deg=0.5, **kw):
        return self.sw.on_mag(self.t, body_field(yaw, **kw), -0.01, 0.02, WMM, yaw, math.radians(sigma_deg))

    def run(self, seconds, rate_dps=30.0, gnss=True, yaw0=0.0, dt=0.1, **kw):
        out = []
        for _ in range(int(round(seconds / dt))):
            self.t += dt
            yaw = (yaw0 + math.radians(rate_dps) * self.t) % (2 * math.pi)
            if gnss and abs(self.t - round(self.t)) < 1e-9:
                self.sw.on_gnss_yaw(self.t, yaw, math.radians(1.0), True, True)
            out.append((yaw, self.mag(yaw, **kw)))
        return out


def test_gnss_fixed_learns_and_does_not_fuse_magnetometer():
    rig = Rig()
    out = rig.run(20.0)
    assert all(d.source == GNSS_FIXED and d.yaw_rad is None for _, d in out[10:])
    assert rig.sw.counts["mag_learned"] > 100
    assert rig.sw.cal.coverage() == 1.0


def test_outage_switches_to_calibrated_magnetometer():
    rig = Rig(AidingParams(mag_update_interval_s=0.5))
    rig.run(30.0)                                 # calibrate: 2.5 turns
    out = rig.run(30.0, gnss=False)               # outage: no GNSS results at all
    sources = [d.source for _, d in out]
    k = next(i for i, s in enumerate(sources) if s != GNSS_FIXED)
    assert (k + 1) * 0.1 == pytest.approx(AidingParams().gnss_timeout_s, abs=0.15)   # after the last result
    fused = [(yaw, d) for yaw, d in out if d.yaw_rad is not None]
    assert all(d.source == INERTIAL_MAG for _, d in fused)
    err = np.degrees([wrap_pi(d.yaw_rad - yaw) for yaw, d in fused])
    assert np.abs(err).max() < 1.0                # the 20 deg bias is calibrated out
    assert all(d.sigma_floor_rad == d.sigma_rad > 0 for _, d in fused)
    # rate limit: at most one magnetometer update per mag_update_interval_s
    assert 30.0 / 0.5 - 10 <= len(fused) <= 30.0 / 0.5 + 1
    assert "outage" in rig.sw.status()["gnss_reason"]


def test_integrity_rejection_loses_gnss_immediately():
    rig = Rig()
    rig.run(30.0)
    d = rig.sw.on_gnss_yaw(rig.t, 0.0, math.radians(1.0), True, False, "baseline length 12 % off")
    assert d.source != GNSS_FIXED and "baseline length" in d.reason
    rig.t += 0.1
    assert rig.mag(1.0).source == INERTIAL_MAG
    d = rig.sw.on_gnss_yaw(rig.t, 1.0, math.radians(1.0), False, True, "too few satellites")
    assert "too few satellites" in d.reason
    assert rig.sw.on_gnss_yaw(rig.t + 1, 1.0, math.radians(1.0), True, True).source == GNSS_FIXED


def test_disturbed_magnetometer_means_gyro_only_then_recovers():
    rig = Rig()
    rig.run(30.0)
    rig.run(5.0, gnss=False)
    out = rig.run(10.0, gnss=False, extra_ned=(8.0, -6.0, 5.0))      # a steel object nearby
    assert all(d.source == INERTIAL_GYRO and d.yaw_rad is None for _, d in out)
    assert all("disturbed" in d.reason for _, d in out)
    out = rig.run(5.0, gnss=False)
    recover = AidingParams().mag_recover_s
    first = next(i for i, (_, d) in enumerate(out) if d.source == INERTIAL_MAG)
    assert first * 0.1 == pytest.approx(recover, abs=0.15)            # waits before trusting again


def test_disturbance_not_learned_while_gnss_fixed():
    rig = Rig()
    rig.run(30.0)
    before = rig.sw.cal.to_dict()
    rig.run(5.0, extra_ned=(10.0, 0.0, 0.0))
    assert rig.sw.cal.to_dict()["raw"] == before["raw"]
    assert rig.sw.counts["mag_disturbed"] > 0


def test_uncalibrated_heading_fused_only_if_the_filter_is_worse():
    rig = Rig(cal_params=MagCalParams(mode="step"))
    rig.run(6.0, rate_dps=10.0)                   # 60 deg: sections 0 and 1 learned only
    rig.t += 5.0
    d = rig.mag(math.radians(200.0), sigma_deg=2.0)
    assert d.source == INERTIAL_GYRO and "not calibrated" in d.reason
    d = rig.mag(math.radians(200.0), sigma_deg=40.0)
    assert d.source == INERTIAL_MAG and d.yaw_rad is not None


def test_cold_start_uses_uncalibrated_magnetometer_with_its_large_sigma():
    sw = AidingSwitch(MagCalibration())
    d = sw.on_mag(10.0, body_field(1.0), -0.01, 0.02, WMM, 0.0, math.inf)   # filter has no yaw yet
    assert d.source == INERTIAL_MAG and math.degrees(d.sigma_rad) == pytest.approx(30.0)
    assert abs(math.degrees(wrap_pi(d.yaw_rad - 1.0)) - 20.0) < 2.0          # the raw, biased yaw


def test_filter_rejection_means_gyro_only():
    rig = Rig()
    rig.run(30.0)
    rig.run(3.0, gnss=False)
    rig.t += 0.6
    assert rig.mag(1.0).yaw_rad is not None
    d = rig.sw.mag_rejected()
    assert d.source == INERTIAL_GYRO and "rejected" in d.reason
    assert rig.sw.counts["mag_rejected"] == 1
    rig.t += 0.1
    assert rig.mag(1.0).yaw_rad is not None       # the next sample is offered again at once


def test_published_sigma_floor():
    rig = Rig()
    rig.run(30.0)
    assert rig.sw.published_sigma(math.radians(0.2)) == pytest.approx(math.radians(1.0))   # GNSS floor
    rig.run(5.0, gnss=False)
    floor = rig.sw._floor
    assert 0 < floor < math.radians(3.0)
    assert rig.sw.published_sigma(floor / 4) == floor
    rig.run(5.0, gnss=False, extra_ned=(8.0, -6.0, 5.0))
    # coasting: the filter's sigma plus what it was missing at the hand-over (filter said 0.5 deg)
    missing = floor ** 2 - math.radians(0.5) ** 2
    assert rig.sw.published_sigma(0.01) == pytest.approx(math.sqrt(0.01 ** 2 + max(missing, 0.0)))
    rig.run(3.0)
    assert rig.sw.published_sigma(0.001) == pytest.approx(math.radians(1.0))   # GNSS back


def test_field_disturbance_against_reference():
    hl = np.array([20.7, 0.0, 44.3])
    assert field_disturbance(hl, F_UT, INCL, 0.1, math.radians(5.0)) == ""
    assert "magnitude" in field_disturbance(hl * 1.2, F_UT, INCL, 0.1, math.radians(5.0))
    tilted = np.array([20.7 * 1.3, 0.0, 44.3 * 0.9])          # same |h| within 10 %, dip off
    assert "dip" in field_disturbance(tilted, F_UT, INCL, 0.1, math.radians(5.0))
    assert "magnitude" in field_disturbance(np.array([math.nan, 0.0, 1.0]), F_UT, INCL, 0.1, 0.1)


def test_invalid_sample_counted():
    rig = Rig()
    d = rig.sw.on_mag(1.0, np.array([math.nan, 1.0, 1.0]), 0.0, 0.0, WMM, 0.0, 0.01)
    assert d.yaw_rad is None and rig.sw.counts["mag_invalid"] == 1


def test_params_validated():
    with pytest.raises(ParamError, match="magnitude_tol"):
        AidingParams(magnitude_tol=1.5)


def test_source_at_ages_with_the_timeouts():
    rig = Rig()
    rig.run(30.0)
    p = AidingParams()
    assert rig.sw.source_at(rig.t) == GNSS_FIXED
    assert rig.sw.source_at(30.0 + p.gnss_timeout_s + 0.01) == INERTIAL_GYRO   # no GNSS, no mag sample
    rig.run(5.0, gnss=False)
    assert rig.sw.source_at(rig.t) == INERTIAL_MAG
    assert rig.sw.source_at(rig.t + p.mag_timeout_s + 0.01) == INERTIAL_GYRO   # magnetometer went quiet


def test_calibrated_magnetometer_disagreeing_with_the_filter_inflates_its_yaw_sigma():
    """The magnetometer cross-check (issue 16): calibrated, undisturbed, and 40 deg away from a
    confident inertial yaw (a gyro glitch while GNSS is lost), it is refused by the filter's gate
    sample after sample; after ``mag_reset_after`` refusals in a row the filter's yaw variance
    grows by the square of the disagreement, so the published sigma covers either yaw, and the
    next samples are fused (the yaw moves toward the magnetometer's)."""
    rig = Rig(AidingParams(mag_update_interval_s=0.1))
    rig.run(30.0)                                          # calibrate: 2.5 turns with GNSS
    att = AttitudeFilter(setup="yaw_only")
    t_ns, dt_ns = 1_000_000_000, 3_773_585
    for _ in range(300):
        att.step(t_ns, (math.nan, math.nan, 0.0))
        t_ns += dt_ns
    true_yaw = 1.0
    att.reset_yaw(t_ns - dt_ns, true_yaw + math.radians(40.0), math.radians(1.0) ** 2)
    sw = rig.sw
    sw._t_gnss_ok = -1e9                                   # GNSS long lost
    sigmas = []
    for k in range(60):
        for _ in range(26):                                # 0.1 s of gyro at 265 Hz
            att.step(t_ns, (math.nan, math.nan, 0.0))
            t_ns += dt_ns
        sw.mag_to_filter(att, t_ns - dt_ns, body_field(true_yaw), WMM)
        sigmas.append(math.degrees(float(att.output()["sigma_yaw_rad"])))
    n = AidingParams().mag_reset_after
    assert sw.counts["mag_inflations"] >= 1
    assert max(sigmas[:n - 1]) < 5.0                       # refused, not yet inflated
    assert max(sigmas[n - 1:n + 1]) > 35.0                 # covers the 40 deg disagreement
    err = math.degrees(wrap_pi(float(att.output()["yaw_rad"]) - true_yaw))
    assert abs(err) < 10.0                                 # then the magnetometer was fused
