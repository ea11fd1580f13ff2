"""core.magcal: tilt compensation, deviation table variants, ellipse fit, no over-weighting.

Each numerical part is checked against an independent construction: the field seen by a
rotated sensor is built from explicit rotation matrices here, deviation curves and iron
distortions are synthesised from known coefficients, and the "unprotected" fit in the
over-weighting test is a plain least squares over all samples.
"""

from __future__ import annotations

import json
import math
from dataclasses import replace

import numpy as np
import pytest

from core.mag_iron import fit_ellipse
from core.magcal import MagCalibration, MagCalParams, field_dip, level_field, mag_yaw
from core.params import ParamError
from core.rotation import wrap_pi

D_RAD = math.radians(3.7)          # declination, Karlsruhe (WMM2025, peers.md section 5)
H_UT, Z_UT = 20.7, 44.3            # horizontal and down components there


def rot_x(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def rot_y(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def rot_z(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def field_ned():
    return np.array([H_UT * math.cos(D_RAD), H_UT * math.sin(D_RAD), Z_UT])


def body_field(yaw, pitch=0.0, roll=0.0):
    c_bn = rot_z(yaw) @ rot_y(pitch) @ rot_x(roll)      # ZYX Euler, body -> NED
    return c_bn.T @ field_ned()                          # eq. (20) without noise


class Sensor2D:
    """Level platform; horizontal field through misalignment, soft iron S and hard iron b."""

    def __init__(self, misalign_deg=20.0, soft=((1.0, 0.0), (0.0, 1.0)), hard=(0.0, 0.0),
                 noise_ut=0.0, seed=0):
        self.r = rot_z(math.radians(misalign_deg))[:2, :2].T
        self.s = np.array(soft, dtype=float)
        self.b = np.array(hard, dtype=float)
        self.noise = noise_ut
        self.rng = np.random.default_rng(seed)

    def level(self, yaw):
        hb = body_field(yaw)
        xy = self.s @ (self.r @ hb[:2]) + self.b + self.rng.normal(0.0, self.noise, 2) * (self.noise > 0)
        return np.array([xy[0], xy[1], hb[2]])

    def raw_yaw(self, yaw):
        hl = self.level(yaw)
        return mag_yaw(hl, D_RAD), hl


def rotate_and_learn(cal, sensor, seconds=120.0, rate_dps=30.0, dt=0.02, ref_noise_deg=0.0, seed=1):
    rng = np.random.default_rng(seed)
    n = int(seconds / dt)
    for i in range(n):
        t = i * dt
        yaw = math.radians(rate_dps * t) % (2 * math.pi)
        raw, hl = sensor.raw_yaw(yaw)
        ref = yaw + math.radians(ref_noise_deg) * rng.standard_normal()
        cal.learn(t, raw, ref, hl)


def errors_deg(cal, sensor, n=720):
    out = []
    for yaw in np.linspace(0.0, 2 * math.pi, n, endpoint=False):
        raw, hl = sensor.raw_yaw(yaw)
        y, s = cal.correct(raw, hl)
        out.append((math.degrees(wrap_pi(y - yaw)), math.degrees(s)))
    return np.array(out)


# ---- tilt compensation ---------------------------------------------------------------------

def test_tilt_compensated_yaw_recovers_truth_for_random_attitudes():
    rng = np.random.default_rng(7)
    for _ in range(500):
        yaw = rng.uniform(0, 2 * math.pi)
        pitch = rng.uniform(-1.2, 1.2)
        roll = rng.uniform(-math.pi, math.pi)
        hb = body_field(yaw, pitch, roll)
        hl = level_field(hb, roll, pitch)
        np.testing.assert_allclose(hl, rot_z(yaw).T @ field_ned(), atol=1e-9)
        assert abs(wrap_pi(mag_yaw(hl, D_RAD) - yaw)) < 1e-9
        assert field_dip(hl) == pytest.approx(math.atan2(Z_UT, H_UT), abs=1e-9)


def test_tilt_compensation_matches_classic_closed_form():
    # Xh = bx cos(p) + by sin(p) sin(r) + bz sin(p) cos(r), Yh = by cos(r) - bz sin(r)
    rng = np.random.default_rng(8)
    for _ in range(100):
        b = rng.normal(0, 30, 3)
        r, p = rng.uniform(-0.5, 0.5, 2)
        xh = b[0] * math.cos(p) + b[1] * math.sin(p) * math.sin(r) + b[2] * math.sin(p) * math.cos(r)
        yh = b[1] * math.cos(r) - b[2] * math.sin(r)
        hl = level_field(b, r, p)
        assert hl[0] == pytest.approx(xh, abs=1e-9) and hl[1] == pytest.approx(yh, abs=1e-9)


# ---- variants against known distortions ----------------------------------------------------

def test_five_coefficient_curve_recovered_exactly():
    coef_deg = np.array([20.0, 6.0, -4.0, 2.5, -1.5])     # A, B, C, D, E
    cal = MagCalibration(MagCalParams(mode="fourier"))
    rng = np.random.default_rng(3)
    for i, h in enumerate(rng.uniform(0, 2 * math.pi, 400)):
        dev = math.radians(coef_deg @ [1, math.sin(h), math.cos(h), math.sin(2 * h), math.cos(2 * h)])
        cal.learn(10.0 * i, h, h + dev)
    coef, cov, var = cal.raw.coefficients()
    np.testing.assert_allclose(np.degrees(coef), coef_deg, atol=1e-9)


def test_five_coefficient_curve_with_noise_within_its_covariance():
    coef_deg = np.array([-12.0, 3.0, 8.0, -2.0, 1.0])
    cal = MagCalibration(MagCalParams(mode="fourier", section_cap=10_000))
    rng = np.random.default_rng(4)
    for i, h in enumerate(rng.uniform(0, 2 * math.pi, 3000)):
        dev = math.radians(coef_deg @ [1, math.sin(h), math.cos(h), math.sin(2 * h), math.cos(2 * h)])
        cal.learn(10.0 * i, h, h + dev + math.radians(1.0) * rng.standard_normal())
    coef, cov, var = cal.raw.coefficients()
    z = (coef - np.radians(coef_deg)) / np.sqrt(np.diag(cov))
    assert np.all(np.abs(z) < 4.0)
    assert math.degrees(math.sqrt(var)) == pytest.approx(1.0, rel=0.1)


def test_fourier_uses_fewer_terms_until_coverage_allows():
    cal = MagCalibration(MagCalParams(mode="fourier"))
    for i, h in enumerate(np.linspace(0.1, 0.6, 30)):          # one section only
        cal.learn(10.0 * i, h, h + 0.3)
    assert cal.raw.n_terms() == 1
    y, _ = cal.correct(math.pi)                                  # constant A applies everywhere
    assert y == pytest.approx(math.pi + 0.3, abs=1e-9)


def test_ellipse_fit_recovers_known_hard_and_soft_iron():
    s = np.array([[1.15, 0.1], [0.1, 0.85]])
    b = np.array([7.0, -3.5])
    scatter = np.zeros((6, 6))
    for a in np.linspace(0, 2 * math.pi, 100, endpoint=False):
        x, y = s @ (H_UT * np.array([math.cos(a), math.sin(a)])) + b
        psi = np.array([x * x, x * y, y * y, x, y, 1.0])
        scatter += np.outer(psi, psi)
    model, why = fit_ellipse(scatter)
    assert why == ""
    np.testing.assert_allclose(model.centre_ut, b, atol=1e-9)
    # independent: the ellipse matrix of s * circle(H) + b is (s s^T)^-1 / H^2
    w = np.array(model.w)
    np.testing.assert_allclose(w @ w, np.linalg.inv(s @ s.T) / H_UT ** 2, rtol=1e-9)
    assert model.radius_ut == pytest.approx(H_UT * math.sqrt(abs(np.linalg.det(s))), rel=1e-9)
    semi = np.linalg.svd(s, compute_uv=False) * H_UT
    assert model.axis_ratio == pytest.approx(semi[0] / semi[1], rel=1e-9)


def test_iron_variant_removes_hard_soft_iron_and_misalignment():
    sensor = Sensor2D(misalign_deg=20.0, soft=((1.1, 0.08), (0.08, 0.92)), hard=(6.0, -4.0), noise_ut=0.05)
    cal = MagCalibration(MagCalParams(mode="interp", iron=True))
    rotate_and_learn(cal, sensor, seconds=60.0)
    assert cal.iron is not None and cal.iron_status == "ok"
    np.testing.assert_allclose(cal.iron.centre_ut, (6.0, -4.0), atol=0.1)
    err = errors_deg(cal, sensor)
    assert np.abs(err[:, 0]).max() < 1.0


def test_iron_quality_gate_refuses_partial_rotation():
    sensor = Sensor2D(hard=(6.0, -4.0), noise_ut=0.05)
    cal = MagCalibration(MagCalParams(iron=True))
    rotate_and_learn(cal, sensor, seconds=5.0, rate_dps=30.0)   # a 150 deg arc
    assert cal.iron is None and "coverage" in cal.iron_status
    # with the coverage gate opened, the condition number gate still refuses a 105 deg arc
    cal = MagCalibration(MagCalParams(iron=True, iron_min_sections=3, min_section_samples=1))
    rotate_and_learn(cal, sensor, seconds=3.5, rate_dps=30.0)
    assert cal.iron is None and "condition number" in cal.iron_status


def test_step_table_is_the_papers_unvisited_section_uncorrected():
    cal = MagCalibration(MagCalParams(mode="step"))
    for i, h in enumerate(np.linspace(0.05, 0.7, 20)):
        cal.learn(10.0 * i, h, h + math.radians(20.0))
    y, s = cal.correct(0.4)
    assert math.degrees(y - 0.4) == pytest.approx(20.0, abs=1e-9)
    y, s = cal.correct(3.0)                                     # another section: raw, uncalibrated sigma
    assert y == pytest.approx(3.0) and math.degrees(s) == pytest.approx(30.0)


@pytest.mark.parametrize("mode", ["step", "interp", "fourier"])
def test_variants_against_a_distorted_sensor(mode):
    # misalignment 20 deg + moderate hard/soft iron: the smooth variants beat the step table
    sensor = Sensor2D(misalign_deg=20.0, soft=((1.05, 0.03), (0.03, 0.95)), hard=(2.5, -1.5), noise_ut=0.05)
    cal = MagCalibration(MagCalParams(mode=mode, iron=False))
    rotate_and_learn(cal, sensor, seconds=60.0, ref_noise_deg=0.5)
    err = errors_deg(cal, sensor)
    rms = math.sqrt(np.mean(err[:, 0] ** 2))
    limit = {"step": 3.0, "interp": 1.0, "fourier": 0.6}[mode]
    assert rms < limit
    # honest sigma: normalised error RMS near 1 (not hiding errors, not hugely pessimistic)
    nrm = math.sqrt(np.mean((err[:, 0] / err[:, 1]) ** 2))
    assert 0.2 < nrm < 1.5


# ---- continuity, coverage ------------------------------------------------------------------

@pytest.mark.parametrize("mode", ["interp", "fourier"])
def test_correction_continuous_across_north(mode):
    cal = MagCalibration(MagCalParams(mode=mode))
    rng = np.random.default_rng(5)
    for i, h in enumerate(rng.uniform(0, 2 * math.pi, 500)):
        cal.learn(10.0 * i, h, h + math.radians(10.0 + 8.0 * math.sin(h) + 5.0 * math.cos(3 * h)))
    eps = 1e-6
    y_lo, s_lo = cal.correct(2 * math.pi - eps)
    y_hi, s_hi = cal.correct(eps)
    assert abs(wrap_pi(y_hi - y_lo)) < 1e-4
    assert s_hi == pytest.approx(s_lo, rel=1e-3)
    # and continuous everywhere: no jump between 0.05 deg neighbours
    hs = np.radians(np.arange(0.0, 360.0, 0.05))
    d = np.array([wrap_pi(cal.correct(h)[0] - h) for h in hs])
    assert np.max(np.abs(np.diff(np.append(d, d[0])))) < math.radians(0.05)


def test_interp_bridges_unvisited_sections_with_growing_sigma():
    cal = MagCalibration(MagCalParams(mode="interp"))
    for i, h in enumerate(np.radians(np.linspace(10, 80, 30))):   # sections 0 and 1 only
        cal.learn(10.0 * i, h, h + math.radians(15.0))
    y, s_near = cal.correct(math.radians(50))
    assert math.degrees(wrap_pi(y - math.radians(50))) == pytest.approx(15.0, abs=1e-6)
    _, s_far = cal.correct(math.radians(225))
    assert s_far > 5 * s_near
    assert cal.coverage() == pytest.approx(2 / 8)


@pytest.mark.parametrize("mode", ["interp", "fourier"])
def test_unvisited_sigma_scales_with_the_deviation_seen(mode):
    def learn(curve):
        cal = MagCalibration(MagCalParams(mode=mode, iron=False))
        for i, h in enumerate(np.radians(np.arange(0.0, 225.0, 1.0))):   # sections 0..4 only
            cal.learn(10.0 * i, h, h + curve(h))
        return cal

    flat = learn(lambda h: math.radians(3.0))                       # e.g. after the iron correction
    wavy = learn(lambda h: math.radians(3.0 + 12.0 * math.sin(h)))  # raw hard-iron deviation
    h_gap = math.radians(290.0)                                       # one section width from data
    _, s_flat = flat.correct(h_gap)
    _, s_wavy = wavy.correct(h_gap)
    assert math.degrees(s_flat) < 3.0 < 15.0 < math.degrees(s_wavy) <= 30.5
    y, _ = flat.correct(h_gap)
    assert math.degrees(wrap_pi(y - h_gap)) == pytest.approx(3.0, abs=0.2)


# ---- no over-weighting ---------------------------------------------------------------------

def test_static_dwell_is_decimated_and_capped():
    p = MagCalParams()
    cal = MagCalibration(p)
    n_in = 0
    for i in range(50 * 3600):                                   # one hour at 50 Hz, not moving
        n_in += cal.learn(i / 50.0, 1.0, 1.2)
    assert n_in == pytest.approx(3600 / p.static_interval_s, abs=1)
    assert cal.section_weights().max() == pytest.approx(p.section_cap)


def test_long_dwell_neither_leaks_nor_sticks():
    # GIVEN an interpolated table from two full turns of a known deviation curve
    curve = lambda h: math.radians(5.0 + 4.0 * math.sin(h) - 3.0 * math.cos(h) + math.sin(2 * h))
    cal = MagCalibration(MagCalParams(mode="interp"))
    t = 0.0
    h0 = math.radians(100.0)
    k0 = cal.raw.section(h0)
    offered = []                            # every deviation offered in the dwell section

    def turn(n_turns):
        nonlocal t
        for h in np.radians(np.arange(0.0, 360.0 * n_turns, 2.0)):
            t += 0.1
            cal.learn(t, h, h + curve(h))
            if cal.raw.section(h) == k0:
                offered.append(curve(h))

    turn(2)
    grid = np.radians(np.arange(0.0, 360.0, 1.0))
    before = np.array([cal.correct(g)[0] for g in grid])
    # WHEN the platform stands for 4 h at 100 deg with a 6 deg reference error (multipath)
    for _ in range(4 * 3600 * 10):
        t += 0.1
        cal.learn(t, h0, h0 + curve(h0) + math.radians(6.0))
        offered.append(curve(h0) + math.radians(6.0))
    # THEN only the dwell section moved (nodes elsewhere unchanged), its weight is capped ...
    after = np.array([cal.correct(g)[0] for g in grid])
    far = np.array([cal.raw.section(g) not in (k0 - 1, k0, k0 + 1) for g in grid])
    np.testing.assert_allclose(after[far], before[far], atol=1e-12)
    assert cal.section_weights()[k0] == pytest.approx(cal.p.section_cap)
    # ... and once rotation resumes with a good reference, the section recovers within two turns,
    turn(2)
    err = math.degrees(wrap_pi(cal.correct(h0)[0] - h0 - curve(h0)))
    assert abs(err) < 1.0
    # where the paper's plain section average of every sample offered would still be off by ~6 deg
    mean_true = float(np.mean([curve(h) for h in np.radians(np.arange(90.0, 135.0, 2.0))]))
    assert math.degrees(float(np.mean(offered)) - mean_true) > 5.0


# ---- robustness ----------------------------------------------------------------------------

def test_outlier_rejected_then_section_relearned_after_persistent_change():
    p = MagCalParams(mode="step", relearn_after=5)
    cal = MagCalibration(p)
    t = 0.0
    for h in np.radians(np.linspace(5, 40, 20)):
        t += 10.0
        cal.learn(t, h, h + 0.1)
    t += 10.0
    assert not cal.learn(t, 0.4, 0.4 + 0.1 + math.radians(30.0))   # one wild sample: rejected
    assert cal.raw.rejected == 1
    assert cal.correct(0.4)[0] == pytest.approx(0.5, abs=1e-9)
    for _ in range(p.relearn_after):                              # the mounting really changed
        t += 10.0
        cal.learn(t, 0.4, 0.4 + 0.1 + math.radians(30.0))
    assert cal.raw.restarted == 1
    assert math.degrees(cal.correct(0.4)[0] - 0.4) == pytest.approx(math.degrees(0.1) + 30.0, abs=1e-6)


def test_non_finite_input_counted_not_learned():
    cal = MagCalibration()
    assert not cal.learn(0.0, math.nan, 1.0)
    assert not cal.learn(1.0, 1.0, math.inf)
    assert not cal.learn(2.0, 1.0, 1.0, np.array([math.nan, 1.0, 1.0]))
    assert cal.invalid == 3 and cal.accepted == 0
    assert cal.correct(1.0) == (1.0, pytest.approx(math.radians(30.0)))


def test_deviation_across_plus_minus_180_is_averaged_correctly():
    cal = MagCalibration(MagCalParams(mode="step"))
    rng = np.random.default_rng(6)
    for i in range(50):                                           # deviation ~ 179.5 deg, wrapping
        cal.learn(10.0 * i, 0.2, 0.2 + math.pi - 0.01 + 0.01 * rng.standard_normal())
    y, s = cal.correct(0.2)
    assert abs(wrap_pi(y - (0.2 + math.pi - 0.01))) < 0.005
    assert s < math.radians(3.0)


def test_to_dict_round_trip_through_json():
    sensor = Sensor2D(misalign_deg=20.0, hard=(4.0, 2.0), noise_ut=0.05)
    p = MagCalParams(mode="interp", iron=True)
    cal = MagCalibration(p)
    rotate_and_learn(cal, sensor, seconds=40.0)
    back = MagCalibration.from_dict(json.loads(json.dumps(cal.to_dict())), p)
    for yaw in np.linspace(0, 6, 13):
        raw, hl = sensor.raw_yaw(yaw)
        assert back.correct(raw, hl) == pytest.approx(cal.correct(raw, hl), abs=1e-12)
    assert back.expected_field(1.0) == pytest.approx(cal.expected_field(1.0))
    # another mode reads the same data
    other = MagCalibration.from_dict(cal.to_dict(), replace(p, mode="fourier"))
    assert abs(wrap_pi(other.correct(*sensor.raw_yaw(1.0))[0] - 1.0)) < math.radians(1.0)


@pytest.mark.parametrize("mutate, words", [
    (lambda d: d.update(schema_version=99), "schema_version"),
    (lambda d: d.update(n_sections=12), "n_sections"),
    (lambda d: d["raw"].update(moments=[[0.0]]), "moments"),
    (lambda d: d.pop("iron_scatter"), "malformed"),
    (lambda d: d["raw"].update(moments=[[[math.nan] * 6] * 6] * 8), "moments"),
])
def test_from_dict_rejects_with_reason(mutate, words):
    cal = MagCalibration()
    cal.learn(0.0, 1.0, 1.1)
    d = json.loads(json.dumps(cal.to_dict()))
    mutate(d)
    with pytest.raises(ValueError, match=words):
        MagCalibration.from_dict(d)


def test_params_validated():
    with pytest.raises(ParamError, match="n_sections"):
        MagCalParams(n_sections=1)
    with pytest.raises(ParamError, match="mode"):
        MagCalParams(mode="spline")
