"""Sensor error models: the generated noise has the configured statistics (sample variance,
Allan deviation), the deterministic errors and limits act as configured, and the bridge
clock and the magnetometer behave as the physics says."""

from __future__ import annotations

import datetime as dt
import math

import numpy as np
import pytest

from core.constants import OMEGA_E_RPS
from core.wmm import local_field
from drivers.imu.adis16255 import ND_BIT
from drivers.imu.adis16255 import SENSOR_GYRO_Z
from drivers.imu.bridge import BridgeParser
from sim.gnss import stream
from sim.scenario import load_scenario
from sim.sensors import (GM_ADEV_PEAK, ErrorChain, GyroParams, MagParams, allan_deviation,
                         gm_allan_deviation, gyro_truth_rps, mag_distort, mag_truth_ut, tick_times)
from sim.trajectory import dcm_bn
from sim.world import _Generator


def _chain(p, rate_hz, limit=1e9, white_sd=0.0, seed=1):
    return ErrorChain(p, tuple(stream(seed, f"t.{i}") for i in range(4)), rate_hz, limit, white_sd)


QUIET = dict(bias=(0.0, 0.0, 0.0), bias_instability=0.0, scale=(0.0, 0.0, 0.0), misalignment_sd_rad=0.0)


def test_white_noise_variance_and_allan_deviation():
    rate, nd, bw = 265.0, 0.06, 50.0
    out = _chain(GyroParams(noise_density=nd, bandwidth_hz=bw, **QUIET), rate).sample(np.zeros((int(rate * 1800), 3)))
    x = out.value
    # per-sample variance of a one-pole low-pass (y = a y + (1-a) w) of white w: s_w^2 (1-a)/(1+a)
    a = math.exp(-2 * math.pi * bw / rate)
    sd_expected = nd * math.sqrt(rate) * math.sqrt((1 - a) / (1 + a))
    assert np.std(x) == pytest.approx(sd_expected, rel=0.02)
    assert sd_expected < 0.75 * nd * math.sqrt(rate)                      # the filter did act
    # Allan deviation of white rate noise: nd / sqrt(tau), the low-pass leaves it alone at tau >> 1/bw
    for tau in (1.0, 10.0):
        adev = np.mean([allan_deviation(x[:, i], rate, [int(tau * rate)])[1][0] for i in range(3)])
        assert adev == pytest.approx(nd / math.sqrt(tau), rel=0.06), tau


def test_bias_instability_allan_bump():
    # GM bias only, sampled at 10 Hz for 40 000 s: its Allan deviation follows the IEEE 952
    # formula and peaks at the configured "bias instability" near 1.89 tau
    rate, b, tau = 10.0, 0.016, 100.0
    out = _chain(GyroParams(noise_density=0.0, bias_instability=b, bias_instability_tau_s=tau,
                            **{k: v for k, v in QUIET.items() if k != "bias_instability"}), rate)
    x = out.sample(np.zeros((int(rate * 40000), 3))).value
    taus = np.array([10.0, 50.0, 189.0, 600.0])
    measured = np.mean([allan_deviation(x[:, i], rate, (taus * rate).astype(int))[1] for i in range(3)], axis=0)
    expected = gm_allan_deviation(taus, b / GM_ADEV_PEAK, tau)
    np.testing.assert_allclose(measured, expected, rtol=0.15)
    assert gm_allan_deviation(1.89 * tau, 1.0, tau) == pytest.approx(GM_ADEV_PEAK, abs=1e-3)
    assert measured[2] == pytest.approx(b, rel=0.15)


def test_scale_bias_and_saturation():
    p = GyroParams(noise_density=0.0, bias=(0.5, -0.2, 0.1), bias_instability=0.0, scale=(0.01, -0.02, 0.0),
                   misalignment_sd_rad=0.0)
    truth = np.array([[10.0, 20.0, 30.0], [400.0, -500.0, 0.0]])
    out = _chain(p, 265.0, limit=320.0).sample(truth)
    np.testing.assert_allclose(out.value[0], [10.1 + 0.5, 19.6 - 0.2, 30.1], atol=1e-12)
    np.testing.assert_allclose(out.value[1], [320.0, -320.0, 0.1], atol=1e-12)
    assert out.saturated[1].tolist() == [True, True, False] and not out.saturated[0].any()


def test_misalignment_matrix_statistics():
    ms = [_chain(GyroParams(misalignment_sd_rad=0.002, scale_sd=0.005), 100.0, seed=s).matrix for s in range(200)]
    off = np.array([m[i, j] for m in ms for i in range(3) for j in range(3) if i != j])
    diag = np.array([m[i, i] - 1.0 for m in ms for i in range(3)])
    assert np.std(off) == pytest.approx(0.002, rel=0.1) and np.std(diag) == pytest.approx(0.005, rel=0.1)


def test_earth_rate_in_the_gyro():
    lat = math.radians(49.0)
    w = gyro_truth_rps(dcm_bn(np.array([[0.0, 0.0, 0.0]])), np.zeros((1, 3)), lat, True)[0]
    np.testing.assert_allclose(w, [OMEGA_E_RPS * math.cos(lat), 0.0, -OMEGA_E_RPS * math.sin(lat)], atol=1e-18)


def test_magnetometer_heading_and_distortion():
    lat, lon, h = math.radians(49.0), math.radians(137.0), 150.0
    f = local_field(lat, lon, h, dt.datetime(2024, 6, 24))
    yaws = np.radians(np.arange(0.0, 360.0, 30.0))
    e = np.stack([np.zeros_like(yaws), np.zeros_like(yaws), yaws], axis=1)
    clean = MagParams(hard_iron_ut=(0.0, 0.0, 0.0), soft_iron=((1, 0, 0), (0, 1, 0), (0, 0, 1)))
    m = mag_distort(clean, mag_truth_ut(dcm_bn(e), f.field_ned_ut))
    heading = np.arctan2(-m[:, 1], m[:, 0]) + f.declination_rad           # level magnetic compass
    np.testing.assert_allclose(np.angle(np.exp(1j * (heading - yaws))), 0.0, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(m, axis=1), f.total_ut, rtol=1e-12)
    m = mag_distort(MagParams(), mag_truth_ut(dcm_bn(e), f.field_ned_ut))  # default hard/soft iron
    err = np.degrees(np.angle(np.exp(1j * (np.arctan2(-m[:, 1], m[:, 0]) + f.declination_rad - yaws))))
    assert 15.0 < np.max(np.abs(err)) < 25.0                             # the paper's ~16-20 deg


def test_bridge_clock_drift_and_wrap():
    k = np.arange(0, 265 * 100)
    t, t_us = tick_times(k, 265.0, 40.0, 2 ** 32 - 5_000_000)
    assert (t[-1] - t[0]) * (1 + 40e-6) == pytest.approx((k[-1] - k[0]) / 265.0, rel=1e-12)
    d = np.diff(t_us) % 2 ** 32
    assert set(np.unique(d)) <= {3773, 3774}                              # 1e6/265 us, rounded
    assert np.any(np.diff(t_us) < 0)                                      # the u32 counter wrapped


def test_chip_internal_rate_repeats_samples():
    # an ADIS16255 at its 256 SPS maximum read by a 265 Hz bridge: ~9 stale reads per second (ND = 0)
    sc = load_scenario({"scenario": {"duration_s": 10.0}, "imu": {"gyro": {"internal_rate_hz": 256.0}}})
    gen = _Generator(sc, None, 0)
    out = []
    gen.imu.block(0.0, 10.0, True, out)
    p = BridgeParser()
    words = [f.words[0] for ev in out if ev.port == "imu" for f in p.feed(ev.data) if f.sensor_id == SENSOR_GYRO_Z]
    stale = sum(1 for w in words if not w & ND_BIT)
    assert stale == pytest.approx(10 * (265 - 256), abs=3)


def test_gyro_over_range_raises_the_alarm_bits():
    # a 400 deg/s turn on a +-320 deg/s gyro: GYRO_OUT clips, EA is set, DIAG_STAT says over-range
    from drivers.imu.adis16255 import EA_BIT, Diag, decode_gyro_out
    sc = load_scenario({"scenario": {"duration_s": 3.0}, "trajectory": {"kind": "script", "moves": [
        {"t_s": 0.5, "duration_s": 1.0, "axis": "yaw", "delta_deg": 200.0}]}})
    gen = _Generator(sc, None, 0)
    out = []
    gen.imu.block(0.0, 3.0, True, out)
    p = BridgeParser()
    z = [f.words for ev in out if ev.port == "imu" for f in p.feed(ev.data) if f.sensor_id == SENSOR_GYRO_Z]
    alarmed = [w for w in z if w[0] & EA_BIT]
    assert alarmed and all(w[2] & Diag.OVERRANGE for w in alarmed)
    assert max(abs(decode_gyro_out(w[0])[0]) for w in z) == pytest.approx(320.0, abs=0.04)
    assert sum(1 for w in z if w[2]) == len(alarmed)
