"""core.attitude on simulated motion (virtual time, seeded), GIVEN / WHEN / THEN.

The simulator here is independent of the filter: the truth attitude of a constant-rate turn
about the vertical is closed-form ZYX Euler angles, its body rate is the analytic Euler-rate
relation, the sensors are the truth mapped with numpy (not core.rotation) plus white noise and
a random-walk gyro bias.
"""

import ast
import dataclasses
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.stats import chi2

from core.attitude import (AID_ACC, AID_GNSS_PITCH, AID_GNSS_YAW, AID_MAG, AID_MAG_YAW, AID_ZARU,
                           COUNTERS, FUSE_FUTURE, FUSE_NOT_READY, FUSE_PITCH, FUSE_REJECTED,
                           FUSE_RESET, FUSE_TOO_OLD, FUSE_YAW, AttitudeEstimator, AttitudeFilter,
                           AttitudeParams, kernels)
from core.attitude.params import (PARAM_VECTOR, PR_HUBER_K, PR_MAG_ON, PR_SETUP, PR_ZARU_MODE,
                                  SETUP_FULL, ZARU_ALWAYS, param_vector)
from core.frames import ACC_DTYPE, GYRO_DTYPE, MAG_DTYPE
from core.numba_cache import sources_digest
from core.params import ParamError
from core.rotation import quat_conj, quat_mul, rotvec_from_quat
from service.config import ConfigError, from_dict

FS = 265.0
G = 9.80665
FIELD_NED_UT = np.array([19.3, 1.2, 44.3])      # central Europe, declination 3.6 deg


def dcm_zyx(yaw, pitch, roll):
    """C_b^n for arrays of angles, written out (independent of core.rotation)."""
    cy, sy, cp, sp, cr, sr = (np.cos(yaw), np.sin(yaw), np.cos(pitch), np.sin(pitch),
                              np.cos(roll), np.sin(roll))
    C = np.empty(np.broadcast(yaw, pitch, roll).shape + (3, 3))
    C[..., 0, 0] = cp * cy
    C[..., 0, 1] = sr * sp * cy - cr * sy
    C[..., 0, 2] = cr * sp * cy + sr * sy
    C[..., 1, 0] = cp * sy
    C[..., 1, 1] = sr * sp * sy + cr * cy
    C[..., 1, 2] = cr * sp * sy - sr * cy
    C[..., 2, 0] = -sp
    C[..., 2, 1] = sr * cp
    C[..., 2, 2] = cr * cp
    return C


def quat_zyx(yaw, pitch, roll):
    cy, sy = np.cos(yaw / 2), np.sin(yaw / 2)
    cp, sp = np.cos(pitch / 2), np.sin(pitch / 2)
    cr, sr = np.cos(roll / 2), np.sin(roll / 2)
    return np.stack(np.broadcast_arrays(cy * cp * cr + sy * sp * sr, cy * cp * sr - sy * sp * cr,
                                        cy * sp * cr + sy * cp * sr, sy * cp * cr - cy * sp * sr), -1)


@dataclasses.dataclass
class Sim:
    t_ns: np.ndarray
    gyro: np.ndarray
    acc: np.ndarray
    mag: np.ndarray
    yaw: np.ndarray
    pitch: float
    roll: float
    bias: np.ndarray          # (N, 3) true gyro bias

    def quat(self, k):
        return quat_zyx(self.yaw[k], self.pitch, self.roll)


def simulate(seconds=60.0, yaw_rate=math.radians(10), pitch=math.radians(3), roll=math.radians(-2),
             yaw0=0.4, bias0=(0.003, -0.002, 0.004), seed=0, p: AttitudeParams | None = None,
             jitter=0.0):
    """Constant yaw rate about the vertical at constant pitch/roll, sensors with the noise of p."""
    p = p or AttitudeParams()
    rng = np.random.default_rng(seed)
    n = int(seconds * FS)
    dt = np.full(n, 1.0 / FS) * (1.0 + jitter * rng.uniform(-1, 1, n))
    t = np.cumsum(dt) - dt[0]
    yaw = yaw0 + yaw_rate * t
    w_body = np.array([-yaw_rate * math.sin(pitch), yaw_rate * math.sin(roll) * math.cos(pitch),
                       yaw_rate * math.cos(roll) * math.cos(pitch)])
    steps = rng.normal(0.0, p.gyro_bias_rw_rps_rts * np.sqrt(dt)[:, None], (n, 3))
    bias = np.asarray(bias0) + np.cumsum(steps, axis=0)
    gyro = w_body + bias + rng.normal(0.0, 1.0, (n, 3)) * (p.gyro_noise_rps_rthz / np.sqrt(dt))[:, None]
    C = dcm_zyx(yaw, pitch, roll)
    acc = -C[:, 2, :] * G + rng.normal(0.0, p.acc_noise_mps2, (n, 3))          # -C^T (0, 0, g)
    mag = np.einsum("nji,j->ni", C, FIELD_NED_UT) + rng.normal(0.0, p.mag_noise_ut, (n, 3))
    return Sim(np.round(t * 1e9).astype(np.int64), gyro, acc, mag, yaw, pitch, roll, bias)


# the simulation's own error model: white noise + bias random walk, no dynamics (the platform
# does not translate: its velocity prior is 1 cm/s, not a hand's 0.1 m/s), no deviation
SIM_PARAMS = dataclasses.replace(
    AttitudeParams(), gyro_rotation_noise_rad_rtrad=0.0, acc_lever_m=0.0, acc_dyn_gain=0.0,
    mag_dev_sigma_rad=1e-6, mag_dev_corr_s=0.0, robust_k=1e9, gyro_bias_rw_rps_rts=1e-4,
    acc_bias_mps2=1e-4, mag_time_sigma_s=0.0, acc_velocity_sigma_mps=0.01)
PER_SAMPLE = dataclasses.replace(SIM_PARAMS, acc_window_s=0.0)     # eq. (18) on every sample


def for_setup(sim: Sim, setup: str):
    g, a = sim.gyro.copy(), sim.acc.copy()
    if setup == "leveled":
        g[:, 0] = np.nan
        a[:, 1] = np.nan
    elif setup == "yaw_only":
        g[:, :2] = np.nan
        a[:] = np.nan
    return g, a


def nav_error(q_true, q_est):
    return rotvec_from_quat(quat_mul(q_true, quat_conj(q_est)))


def wrap(a):
    return (a + np.pi) % (2 * np.pi) - np.pi


# ---- convergence and consistency ---------------------------------------------------------------

@pytest.mark.parametrize("setup", ["full", "leveled", "yaw_only"])
def test_constant_rate_turn_converges_to_the_gyro_bias_within_3_sigma(setup):
    # GIVEN a 10 deg/s turn (roll/pitch per set-up) with a known gyro bias
    pitch = 0.0 if setup == "yaw_only" else math.radians(3)
    roll = math.radians(-2) if setup == "full" else 0.0
    p = dataclasses.replace(SIM_PARAMS, gyro_bias_rw_rps_rts=1e-5)
    sim = simulate(120.0, pitch=pitch, roll=roll, p=p, seed=11, bias0=(0.003, -0.002, 0.004))
    g, a = for_setup(sim, setup)
    f = AttitudeFilter(p, setup, mag_field_ned_ut=FIELD_NED_UT)
    # WHEN it is filtered with magnetometer aiding
    out = f.run(sim.t_ns, g, a, sim.mag)
    # THEN the bias estimate of every gyro axis the set-up has is within 3 sigma of the truth
    P = f.covariance
    first = {"full": 0, "leveled": 1, "yaw_only": 2}[setup]
    for i in range(first, 3):
        err = f.gyro_bias_rps[i] - sim.bias[-1, i]
        assert abs(err) < 3.0 * math.sqrt(P[3 + i, 3 + i]), (i, err, math.sqrt(P[3 + i, 3 + i]))
    # and the z bias is really learned (50x below its initial sigma; 2.004e-4 in the full set-up
    # since the accelerometer window no longer moves the yaw, whose column carried some of it)
    assert math.sqrt(P[5, 5]) < 2.5e-4
    last = out[-1]
    assert abs(wrap(last["yaw_rad"] - sim.yaw[-1])) < 3.0 * last["sigma_yaw_rad"]
    assert last["sigma_yaw_rad"] < math.radians(0.5)
    if setup != "yaw_only":
        assert abs(last["pitch_rad"] - pitch) < 3.0 * last["sigma_pitch_rad"]
    if setup == "full":
        assert abs(last["roll_rad"] - roll) < 3.0 * last["sigma_roll_rad"]
    # a 16 NIS gate drops ~6e-5 (1 dof) .. 1e-3 (3 dof) of consistent samples
    assert f.counters()["mag_rejected_gate"] < 10 and f.counters()["acc_rejected_gate"] < 60


def test_nees_is_consistent():
    # GIVEN 24 seeded runs whose truth follows the filter's own error model (random initial
    # bias from the initial bias sigma, bias random walk, white sensor noise)
    runs, seconds = 24, 40.0
    checkpoints = [int(s * FS) for s in (10.0, 20.0, 30.0, 39.0)]
    nees = np.zeros((runs, len(checkpoints)))
    for r in range(runs):
        rng = np.random.default_rng(100 + r)
        bias0 = rng.normal(0.0, SIM_PARAMS.gyro_bias_init_sigma_rps, 3)
        sim = simulate(seconds, yaw_rate=math.radians(rng.uniform(5, 30)), yaw0=rng.uniform(0, 6),
                       pitch=math.radians(rng.uniform(-5, 5)), roll=math.radians(rng.uniform(-5, 5)),
                       bias0=bias0, seed=200 + r, p=SIM_PARAMS)
        f = AttitudeFilter(SIM_PARAMS, "full", mag_field_ned_ut=FIELD_NED_UT)
        stop = 0
        for c, k in enumerate(checkpoints):
            f.run(sim.t_ns[stop:k + 1], sim.gyro[stop:k + 1], sim.acc[stop:k + 1], sim.mag[stop:k + 1])
            stop = k + 1
            e = np.concatenate([nav_error(sim.quat(k), f.quaternion), f.gyro_bias_rps - sim.bias[k]])
            nees[r, c] = e @ np.linalg.solve(f.covariance, e)
    # THEN the average NEES at every checkpoint lies in the two-sided 99 % band of chi2(6 runs)/runs
    lo, hi = chi2.ppf([0.005, 0.995], 6 * runs) / runs
    mean = nees.mean(axis=0)
    assert np.all((lo < mean) & (mean < hi)), (mean, lo, hi)


# ---- set-ups -----------------------------------------------------------------------------------

def test_setups_report_only_what_they_estimate():
    sim = simulate(20.0, p=SIM_PARAMS, seed=3, roll=0.0)
    for setup, has_pitch, has_roll in (("full", True, True), ("leveled", True, False),
                                       ("yaw_only", False, False)):
        g, a = for_setup(sim, setup)
        out = AttitudeFilter(SIM_PARAMS, setup, mag_field_ned_ut=FIELD_NED_UT).run(sim.t_ns, g, a, sim.mag)
        last = out[-1]
        assert np.isfinite(last["yaw_rad"]) and np.isfinite(last["sigma_yaw_rad"])
        assert np.isfinite(last["pitch_rad"]) == has_pitch and np.isfinite(last["sigma_pitch_rad"]) == has_pitch
        assert np.isfinite(last["roll_rad"]) == has_roll and np.isfinite(last["sigma_roll_rad"]) == has_roll
        assert np.isnan(last["gyro_bias_rps"][0]) == (setup != "full")
        assert np.isnan(last["gyro_bias_rps"][1]) == (setup == "yaw_only")
        aid = out["aid"]
        assert (np.count_nonzero(aid & AID_ACC) > 0) == (setup != "yaw_only")
        assert np.count_nonzero(aid & AID_MAG) > 0


def test_leveled_setup_keeps_roll_zero_and_tracks_pitch_on_a_pitched_turn():
    # GIVEN a tripod pitched 8 deg, turned about the vertical, x/z accelerometer, y/z gyro
    sim = simulate(60.0, pitch=math.radians(8), roll=0.0, p=SIM_PARAMS, seed=5, yaw_rate=math.radians(25))
    g, a = for_setup(sim, "leveled")
    f = AttitudeFilter(SIM_PARAMS, "leveled", mag_field_ned_ut=FIELD_NED_UT)
    out = f.run(sim.t_ns, g, a, sim.mag)
    # THEN roll stays exactly 0 in the quaternion, pitch and yaw follow the truth
    q = out["quat"][-1]
    roll = math.atan2(2 * (q[2] * q[3] + q[0] * q[1]), 1 - 2 * (q[1] ** 2 + q[2] ** 2))
    assert abs(roll) < 1e-12
    assert abs(out["pitch_rad"][-1] - math.radians(8)) < math.radians(0.2)
    assert np.max(np.abs(wrap(out["yaw_rad"][-2000:] - sim.yaw[-2000:]))) < math.radians(0.5)


def test_yaw_only_runs_on_a_z_gyro_only_stream_without_magnetometer():
    # GIVEN only the z gyro (the yaw-profile simulator's stream), no magnetometer
    sim = simulate(10.0, pitch=0.0, roll=0.0, p=SIM_PARAMS, seed=6, bias0=(0, 0, 0.002))
    g = sim.gyro.copy()
    g[:, :2] = np.nan
    f = AttitudeFilter(SIM_PARAMS, "yaw_only")
    out = f.run(sim.t_ns, g)
    # THEN yaw is integrated from the z gyro (yaw unaligned: sigma = pi, relative heading right)
    dyaw = wrap(out["yaw_rad"][-1] - out["yaw_rad"][0])
    assert abs(dyaw - wrap(sim.yaw[-1] - sim.yaw[0])) < math.radians(2.5)    # 2 mrad/s bias, 10 s
    assert not f.yaw_aligned and out["sigma_yaw_rad"][-1] > 3.0
    # WHEN a GNSS yaw arrives THEN yaw is reset to it
    st = f.fuse_gnss(int(sim.t_ns[-1]), 1.0, math.radians(1) ** 2)
    assert st & FUSE_RESET and f.yaw_aligned
    assert f.output()["yaw_rad"] == pytest.approx(1.0, abs=1e-9)


# ---- strapdown ---------------------------------------------------------------------------------

def test_strapdown_matches_the_closed_form_rotation_with_jittered_timestamps():
    # GIVEN a constant body rate (no aiding) sampled with 30 % timestamp jitter
    p = dataclasses.replace(SIM_PARAMS, mag_aiding="off")
    w = np.array([0.3, -0.7, 1.1])
    rng = np.random.default_rng(7)
    dt = (1.0 / FS) * (1.0 + 0.3 * rng.uniform(-1, 1, 2000))
    t = np.cumsum(dt)
    f = AttitudeFilter(p, "full")
    out = f.run(np.round(t * 1e9).astype(np.int64), np.tile(w, (len(t), 1)))
    # THEN after T the attitude is Exp(w T) (Rodrigues) of the start, to rounding
    T = (np.round(t[-1] * 1e9) - np.round(t[0] * 1e9)) * 1e-9
    a = np.linalg.norm(w) * T
    k = w / np.linalg.norm(w)
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    R = np.eye(3) + math.sin(a) * K + (1 - math.cos(a)) * K @ K
    q = out["quat"][-1]
    w0, x, y, z = q
    Cq = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w0 * z), 2 * (x * z + w0 * y)],
                   [2 * (x * y + w0 * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w0 * x)],
                   [2 * (x * z - w0 * y), 2 * (y * z + w0 * x), 1 - 2 * (x * x + y * y)]])
    np.testing.assert_allclose(Cq, R, atol=1e-9)
    assert f.counters()["gaps"] == 0


def test_gaps_bad_timestamps_and_bad_samples_are_counted_not_fatal():
    sim = simulate(10.0, p=SIM_PARAMS, seed=8)
    keep = np.ones(len(sim.t_ns), bool)
    keep[1000:1060] = False                               # 0.23 s of lost samples
    t, g, a, m = sim.t_ns[keep], sim.gyro[keep], sim.acc[keep], sim.mag[keep]
    f = AttitudeFilter(SIM_PARAMS, "full", mag_field_ned_ut=FIELD_NED_UT)
    f.run(t[:1500], g[:1500], a[:1500], m[:1500])
    assert f.counters()["gaps"] == 1
    q = f.quaternion
    # a repeated timestamp and a NaN gyro sample change nothing and are counted
    rec = f.step(int(t[1499]), g[1500], a[1500], m[1500])
    bad = g[1500].copy()
    bad[2] = np.nan
    f.step(int(t[1500]), bad, a[1500], m[1500])
    np.testing.assert_array_equal(f.quaternion, q)
    c = f.counters()
    assert c["bad_time"] == 1 and c["bad_gyro"] == 1 and c["steps"] == 1500
    # and the next good sample is processed
    rec = f.step(int(t[1500]), g[1500], a[1500], m[1500])
    assert rec["t_ns"] == t[1500] and f.counters()["steps"] == 1501
    out = f.run(t[1501:], g[1501:], a[1501:], m[1501:])
    assert abs(wrap(out["yaw_rad"][-1] - sim.yaw[keep][-1])) < math.radians(0.5)


# ---- aiding and rejection ----------------------------------------------------------------------

def test_magnetometer_update_corrects_yaw_only():
    # GIVEN an aligned filter whose tilt and yaw errors are uncorrelated
    f = AttitudeFilter(SIM_PARAMS, "full", mag_field_ned_ut=FIELD_NED_UT)
    f.set_attitude(0.5, 0.05, -0.03, yaw_sigma_rad=math.radians(5))
    t0 = 1_000_000_000
    f.step(t0, np.zeros(3))
    P0 = f.covariance.copy()
    _, pitch0, roll0 = f.output()["yaw_rad"], f.output()["pitch_rad"], f.output()["roll_rad"]
    # WHEN the field says yaw is 2 deg larger (and its vertical component is off by 0.4 uT)
    C = dcm_zyx(0.5 + math.radians(2), 0.05, -0.03)
    m = C.T @ (FIELD_NED_UT + np.array([0, 0, 0.4]))
    out = f.step(t0 + int(1e9 / FS), np.zeros(3), None, m)
    # THEN yaw moved toward +2 deg, roll and pitch did not move (eq. 22: gamma only)
    assert out["aid"] & AID_MAG
    assert 0.0 < wrap(out["yaw_rad"] - 0.5) < math.radians(2.01)
    assert out["pitch_rad"] == pytest.approx(pitch0, abs=1e-9)
    assert out["roll_rad"] == pytest.approx(roll0, abs=1e-9)
    assert f.covariance[2, 2] < P0[2, 2]


def test_acceleration_and_magnetic_disturbances_are_rejected_and_counted():
    sim = simulate(30.0, p=SIM_PARAMS, seed=9)
    acc, mag = sim.acc.copy(), sim.mag.copy()
    n = int(FS)
    # 1 s of 3 m/s^2 upward acceleration (lifted) from t = 8 s: |f| - g = 3 m/s^2
    acc[8 * n:9 * n, 2] -= 3.0
    # 1 s of 2 m/s^2 sideways push from t = 11 s: |f| changes by 0.2 m/s^2 only, the
    # direction by 12 deg -> the innovation gate
    acc[11 * n:12 * n, 1] += 2.0
    # 1 s of a 30 % stronger field (magnet) from t = 15 s
    mag[15 * n:16 * n] *= 1.3
    # 1 s of a field rotated 15 deg toward the vertical, same magnitude, from t = 20 s
    C = dcm_zyx(sim.yaw[20 * n:21 * n], sim.pitch, sim.roll)
    h = FIELD_NED_UT
    dip = math.atan2(h[2], math.hypot(h[0], h[1])) + math.radians(15)
    hd = np.linalg.norm(h) * np.array([math.cos(dip) * h[0] / math.hypot(h[0], h[1]),
                                       math.cos(dip) * h[1] / math.hypot(h[0], h[1]), math.sin(dip)])
    mag[20 * n:21 * n] = np.einsum("nji,j->ni", C, hd)
    p = dataclasses.replace(PER_SAMPLE, robust_k=1.345)
    f = AttitudeFilter(p, "full", mag_field_ned_ut=FIELD_NED_UT)
    out = f.run(sim.t_ns, sim.gyro, acc, mag)
    c = f.counters()
    assert n - 5 <= c["acc_rejected_norm"] <= n
    assert n - 5 <= c["acc_rejected_gate"] <= n + 20
    assert c["mag_rejected_norm"] >= n - 5
    assert c["mag_rejected_dip"] >= n - 5
    assert np.all(out["aid"][15 * n:16 * n] & AID_MAG == 0)
    assert np.max(np.abs(wrap(out["yaw_rad"] - sim.yaw))[5 * n:]) < math.radians(0.5)


def test_window_mode_gates_a_sustained_push_and_deweights_shaking():
    sim = simulate(30.0, p=SIM_PARAMS, seed=16)
    acc = sim.acc.copy()
    n = int(FS)
    acc[11 * n:12 * n, 1] += 2.0                      # 1 s sideways push: mean 2 m/s^2 (12 deg)
    rng = np.random.default_rng(1)
    acc[20 * n:22 * n] += rng.normal(0, 3.0, (2 * n, 3)).cumsum(0) * 0.0 + \
        3.0 * np.sin(2 * np.pi * 3.0 * np.arange(2 * n) / FS)[:, None]      # 3 Hz shaking
    f = AttitudeFilter(dataclasses.replace(SIM_PARAMS, robust_k=1.345), "full", mag_field_ned_ut=FIELD_NED_UT)
    out = f.run(sim.t_ns, sim.gyro, acc, sim.mag)
    c = f.counters()
    assert c["acc_rejected_gate"] >= 2                # the push's windows (0.5 s each)
    assert c["acc_deweighted"] >= 4                   # the shaking's windows
    pitch_err = np.abs(out["pitch_rad"] - sim.pitch)[5 * n:]
    roll_err = np.abs(out["roll_rad"] - sim.roll)[5 * n:]
    assert max(pitch_err.max(), roll_err.max()) < math.radians(0.5)


def test_gnss_outliers_rejected_then_yaw_reset_after_repeated_rejections():
    sim = simulate(20.0, p=SIM_PARAMS, seed=10, roll=0.0)
    g, a = for_setup(sim, "leveled")
    f = AttitudeFilter(SIM_PARAMS, "leveled", mag_field_ned_ut=FIELD_NED_UT)
    n = int(FS)
    f.run(sim.t_ns[:5 * n], g[:5 * n], a[:5 * n], sim.mag[:5 * n])
    k = 5 * n - 1
    ok = f.fuse_gnss(int(sim.t_ns[k]), sim.yaw[k] + math.radians(0.3), math.radians(1) ** 2,
                     sim.pitch, math.radians(3) ** 2)
    assert ok == FUSE_YAW | FUSE_PITCH
    statuses = []
    for i in range(1, 4):                       # the GNSS says +30 deg, three epochs in a row
        f.run(sim.t_ns[(4 + i) * n:(5 + i) * n], g[(4 + i) * n:(5 + i) * n], a[(4 + i) * n:(5 + i) * n],
              sim.mag[(4 + i) * n:(5 + i) * n])
        k = (5 + i) * n - 1
        statuses.append(f.fuse_gnss(int(sim.t_ns[k]), sim.yaw[k] + math.radians(30), math.radians(1) ** 2))
    assert statuses[0] & FUSE_REJECTED and statuses[1] & FUSE_REJECTED
    assert statuses[2] & FUSE_RESET
    c = f.counters()
    assert c["gnss_rejected"] == 2 and c["yaw_resets"] == 1 and c["gnss_yaw_used"] == 2
    assert abs(wrap(f.output()["yaw_rad"] - sim.yaw[k] - math.radians(30))) < 1e-9



def _levelled_static(setup):
    """Level and static for 2 s, yaw never aided (estimate 0)."""
    f = AttitudeFilter(setup=setup)
    t = 1_000_000_000
    g = np.zeros(3)
    a = np.array([0.0, 0.0, -9.80665])
    if setup == "leveled":
        g[0] = np.nan
        a[1] = np.nan
    for _ in range(530):
        t += 3_773_585
        f.step(t, g, a)
    return f, t


@pytest.mark.parametrize("setup", ["full", "leveled"])
def test_pitch_fused_with_the_first_gnss_yaw_moves_pitch_whatever_the_yaw(setup):
    """The first GNSS fusion resets the yaw and fuses a 3 deg pitch in the same call: the pitch
    row must be the Jacobian at the reset yaw, d pitch / d psi = (-sin yaw, cos yaw, 0), not at
    the stale one. So the pitch correction cannot depend on the GNSS yaw (the tilt uncertainty
    of a levelled, static filter is the same about both horizontal axes), and a pitch
    measurement must not turn into a roll correction."""
    moved = {}
    for yaw_deg in (0.0, 90.0, 200.0):
        f, t = _levelled_static(setup)
        st = f.fuse_gnss(t, math.radians(yaw_deg), math.radians(0.5) ** 2, math.radians(3.0),
                         math.radians(1.0) ** 2)
        assert st & FUSE_RESET and st & FUSE_PITCH
        o = f.output()
        assert abs(wrap(o["yaw_rad"] - math.radians(yaw_deg))) < math.radians(1e-3)
        moved[yaw_deg] = float(o["pitch_rad"])
        if setup == "full":
            assert abs(float(o["roll_rad"])) < math.radians(1e-6)
    assert moved[0.0] > math.radians(1e-3)                     # the pitch measurement did something
    assert moved[90.0] == pytest.approx(moved[0.0], rel=1e-6)
    assert moved[200.0] == pytest.approx(moved[0.0], rel=1e-6)


@pytest.mark.parametrize("setup", ["full", "leveled"])
def test_yaw_reset_keeps_the_pitch_uncertainty(setup):
    """A yaw reset turns the estimate about the vertical; the body's pitch (and roll) uncertainty
    is what it was. (Keeping the nav-frame tilt covariance instead would, in the leveled set-up
    with its tilt variance on the pitch axis Rz(yaw) e_y only, set the pitch sigma to 0 after a
    90 deg reset.)"""
    f, t = _levelled_static(setup)
    before = float(f.output()["sigma_pitch_rad"])
    assert before > math.radians(0.01)
    f.fuse_gnss(t, math.radians(90.0), math.radians(0.5) ** 2)     # yaw only: reset, no pitch update
    assert float(f.output()["sigma_pitch_rad"]) == pytest.approx(before, rel=1e-9)

# ---- delayed fusion ----------------------------------------------------------------------------

def _gnss_scenario():
    sim = simulate(12.0, p=SIM_PARAMS, seed=12, yaw_rate=math.radians(20), roll=0.0)
    g, a = for_setup(sim, "leveled")
    n = int(FS)
    # GNSS epochs at 2, 4, 6, 8 s (yaw and pitch), an external mag yaw at 5 s; results arrive
    # 80 gyro samples (0.3 s) after the epoch
    events = [(2 * n + 17, "gnss", math.radians(0.5)), (4 * n + 3, "gnss", -math.radians(0.4)),
              (5 * n + 100, "mag", math.radians(1.0)), (6 * n + 50, "gnss", math.radians(0.2)),
              (8 * n, "gnss", 0.0)]
    return sim, g, a, events


def _fuse(f, sim, k, kind, err, t_offset_ns):
    t = int(sim.t_ns[k]) + t_offset_ns
    if kind == "gnss":
        return f.fuse_gnss(t, sim.yaw[k] + err, math.radians(1) ** 2, sim.pitch + err, math.radians(2) ** 2)
    return f.fuse_mag_yaw(t, sim.yaw[k] + err, math.radians(3) ** 2)


def test_delayed_fusion_equals_fusing_at_the_measurement_time():
    sim, g, a, events = _gnss_scenario()
    half_sample = int(0.5e9 / FS)
    # GIVEN filter A that fuses each measurement right after its own sample (in time order)
    fa = AttitudeFilter(SIM_PARAMS, "leveled", mag_field_ned_ut=FIELD_NED_UT)
    at = {k: (kind, err) for k, kind, err in events}
    for k in range(len(sim.t_ns)):
        fa.step(int(sim.t_ns[k]), g[k], a[k], sim.mag[k])
        if k in at:
            _fuse(fa, sim, k, *at[k], half_sample)
    # AND filter B that gets the same measurements 80 samples (0.3 s) late
    fb = AttitudeFilter(SIM_PARAMS, "leveled", mag_field_ned_ut=FIELD_NED_UT)
    late = {k + 80: (k, kind, err) for k, kind, err in events}
    status, aid_next = [], []
    for k in range(len(sim.t_ns)):
        out = fb.step(int(sim.t_ns[k]), g[k], a[k], sim.mag[k])
        if k - 1 in late:
            aid_next.append(int(out["aid"]))
        if k in late:
            kk, kind, err = late[k]
            status.append(_fuse(fb, sim, kk, kind, err, half_sample))
    # THEN both end in exactly the same state
    assert all(s & FUSE_YAW for s in status)
    np.testing.assert_array_equal(fa.quaternion, fb.quaternion)
    np.testing.assert_array_equal(fa.covariance, fb.covariance)
    np.testing.assert_array_equal(fa.gyro_bias_rps, fb.gyro_bias_rps)
    assert fa.counters() == fb.counters()
    assert fa.counters()["gnss_yaw_used"] == 4 and fa.counters()["mag_yaw_used"] == 1
    # and each fusion shows in the aiding bits of the next step's output
    kinds = [late[k][1] for k in sorted(late)]
    for kind, aid in zip(kinds, aid_next):
        assert aid & (AID_GNSS_YAW | AID_GNSS_PITCH if kind == "gnss" else AID_MAG_YAW)


def test_late_fusion_differs_from_fusing_late_measurements_as_if_new():
    # the re-propagation matters: applying a 0.3 s old yaw at the newest sample is worse
    sim, g, a, events = _gnss_scenario()
    f1 = AttitudeFilter(SIM_PARAMS, "leveled", mag_field_ned_ut=FIELD_NED_UT)
    f2 = AttitudeFilter(SIM_PARAMS, "leveled", mag_field_ned_ut=FIELD_NED_UT)
    n = int(FS)
    stop = 2 * n + 80
    for f in (f1, f2):
        f.run(sim.t_ns[:stop], g[:stop], a[:stop], sim.mag[:stop])
    k = 2 * n
    s1 = f1.fuse_gnss(int(sim.t_ns[k]), sim.yaw[k], 1e-6)          # at its own time
    s2 = f2.fuse_gnss(int(sim.t_ns[stop - 1]), sim.yaw[k], 1e-6)   # stale value as if new
    # at its own time the measurement is consistent and pins the yaw; as if new it is 6 deg off
    # (20 deg/s * 0.3 s) and the gate refuses it
    assert s1 == FUSE_YAW and s2 == FUSE_REJECTED
    assert abs(wrap(f1.output()["yaw_rad"] - sim.yaw[stop - 1])) < math.radians(0.2)


def test_too_old_future_and_not_ready_measurements():
    f = AttitudeFilter(SIM_PARAMS, "leveled", mag_field_ned_ut=FIELD_NED_UT)
    assert f.fuse_gnss(0, 0.0, 1e-4) == FUSE_NOT_READY
    sim = simulate(3.0, p=SIM_PARAMS, seed=13, roll=0.0)
    g, a = for_setup(sim, "leveled")
    f.run(sim.t_ns, g, a, sim.mag)
    assert f.fuse_gnss(int(sim.t_ns[-1]) - int(2e9), 0.0, 1e-4) == FUSE_TOO_OLD
    assert f.fuse_gnss(int(sim.t_ns[-1]) + int(1e9), 0.0, 1e-4) == FUSE_FUTURE
    c = f.counters()
    assert c["gnss_too_old"] == 1 and c["gnss_future"] == 1 and c["gnss_yaw_used"] == 0


# ---- start-up ----------------------------------------------------------------------------------

def test_startup_zero_rate_update_learns_z_bias_until_the_first_fix():
    # GIVEN a static leveled tripod with a 0.3 deg/s z-gyro bias, no magnetometer
    p = dataclasses.replace(SIM_PARAMS, mag_aiding="off")
    sim = simulate(30.0, yaw_rate=0.0, pitch=math.radians(1), roll=0.0, bias0=(0, 0.001, 0.005), p=p, seed=14)
    g, a = for_setup(sim, "leveled")
    f = AttitudeFilter(p, "leveled")
    n = int(FS)
    out = f.run(sim.t_ns[:20 * n], g[:20 * n], a[:20 * n])
    # THEN the zero-rate update learned the z bias (to its 3 sigma), without any yaw aiding
    assert f.static and f.counters()["zaru"] > 15 * n
    assert abs(f.gyro_bias_rps[2] - sim.bias[20 * n - 1, 2]) < 3 * math.sqrt(f.covariance[5, 5])
    assert math.sqrt(f.covariance[5, 5]) < 5e-4
    assert out["aid"][-1] & AID_ZARU
    # WHEN the first GNSS yaw is fused THEN the start-up zero-rate update ends
    f.fuse_gnss(int(sim.t_ns[20 * n - 1]), 1.0, 1e-4)
    z = f.counters()["zaru"]
    f.run(sim.t_ns[20 * n:], g[20 * n:], a[20 * n:])
    assert f.counters()["zaru"] == z


# ---- parameters --------------------------------------------------------------------------------

def test_params_are_validated_and_registered_in_the_config():
    with pytest.raises(ParamError) as e:
        AttitudeParams(gyro_noise_rps_rthz=-1.0)
    assert e.value.key == "gyro_noise_rps_rthz"
    with pytest.raises(ParamError):
        AttitudeParams(zaru="sometimes")
    with pytest.raises(ValueError):
        AttitudeFilter(AttitudeParams(), "tilted")
    cfg = from_dict({"attitude": {"robust_k": 2.0, "zaru": "always"}})
    assert cfg.section("attitude").robust_k == 2.0
    with pytest.raises(ConfigError) as e:
        from_dict({"attitude": {"gyro_noise": 1.0}})
    assert "attitude.gyro_noise" in str(e.value)
    assert len(COUNTERS) == len(set(COUNTERS))



def test_every_parameter_reaches_the_kernels():
    # the kernels read a float vector; every field but the two that size the history is in it
    fields = {f.name for f in dataclasses.fields(AttitudeParams)}
    assert len(PARAM_VECTOR) == len(set(PARAM_VECTOR))
    assert set(PARAM_VECTOR) == (fields - {"history_s", "nominal_rate_hz"}) | {"setup"}
    pr = param_vector(AttitudeParams(robust_k=2.5, zaru="always", mag_aiding="off"), "full")
    assert (pr[PR_HUBER_K], pr[PR_ZARU_MODE], pr[PR_MAG_ON], pr[PR_SETUP]) == (2.5, ZARU_ALWAYS, 0.0, SETUP_FULL)

# ---- the loop's estimator ----------------------------------------------------------------------

def test_estimator_protocol_on_ring_records():
    sim = simulate(5.0, p=SIM_PARAMS, seed=15, pitch=0.0, roll=0.0)
    n = len(sim.t_ns)
    gyro = np.zeros(n, GYRO_DTYPE)
    gyro["t_ns"], gyro["rate_rps"] = sim.t_ns, sim.gyro
    gyro["rate_rps"][:, :2] = np.nan                   # the z-gyro-only stream
    acc = np.zeros(n, ACC_DTYPE)
    acc["t_ns"], acc["accel_mps2"] = sim.t_ns - 1000, np.nan
    mag = np.zeros(n, MAG_DTYPE)
    mag["t_ns"], mag["field_ut"] = sim.t_ns - 1000, sim.mag
    est = AttitudeEstimator(SIM_PARAMS, "yaw_only", initial_yaw_rad=math.radians(30))
    assert est.output() is None
    for k in range(n):
        est.on_accel(acc[k])
        if k % 26 == 0:
            est.on_mag(mag[k])
        est.on_gyro(gyro[k])
    out = est.output()
    # no reference field: the gyro alone, from the configured initial heading
    assert out.source == "inertial_gyro" and math.isnan(out.pitch_rad) and math.isnan(out.roll_rad)
    assert math.isnan(out.yaw_rate_rps) and out.gps_minus_mono_ns is None
    turned = math.degrees(sim.yaw[-1] - sim.yaw[0])
    assert abs((math.degrees(out.yaw_rad) - 30.0 - turned + 180) % 360 - 180) < 1.5    # 4 mrad/s bias, 5 s
    assert est.status()["mag_no_reference"] > 0
    # with a reference field the magnetometer aids and the source says so
    est.filter.set_mag_reference(FIELD_NED_UT)
    for k in range(n):
        if k % 26 == 0:
            est.on_mag(mag[k])
        est.on_gyro(np.array([(sim.t_ns[k] + sim.t_ns[-1] + 10**7, 0, gyro[k]["rate_rps"], (0, 0, 0), 0)],
                             GYRO_DTYPE)[0])
    assert est.output().source == "inertial_mag"


def test_the_compiled_loop_does_not_allocate():
    # numba's allocation statistics (only available when enabled at import: a subprocess):
    # a batch of 100 samples and one of 5000 cost the same allocations (those of passing the
    # arrays in), so the per-sample step allocates nothing
    code = """
import numpy as np
from numba.core.runtime import rtsys
from core.attitude import AttitudeFilter
from tests.test_attitude import simulate, SIM_PARAMS, FIELD_NED_UT
s = simulate(25.0, p=SIM_PARAMS, seed=1)
f = AttitudeFilter(SIM_PARAMS, "full", mag_field_ned_ut=FIELD_NED_UT)
f.run(s.t_ns[:100], s.gyro[:100], s.acc[:100], s.mag[:100])
counts = []
for a, b in ((100, 200), (200, 5200)):
    before = rtsys.get_allocation_stats().alloc
    f.run(s.t_ns[a:b], s.gyro[a:b], s.acc[a:b], s.mag[a:b])
    counts.append(rtsys.get_allocation_stats().alloc - before)
print(counts[0], counts[1])
"""
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    env = dict(os.environ, NUMBA_NRT_STATS="1", PYTHONPATH=root)
    out = subprocess.run([sys.executable, "-c", code], cwd=root, env=env, capture_output=True,
                         text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    small, large = map(int, out.stdout.split())
    assert small == large


# ---- numba's cache of the kernels ------------------------------------------------------------

def _core_imports(module):
    """The core modules a module imports (``from core.x import y``: core.x.y if that is a module)."""
    out = set()
    for node in ast.walk(ast.parse(Path(module.__file__).read_text())):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.split(".")[0] == "core":
            for alias in node.names:
                sub = f"{node.module}.{alias.name}"
                out.add(sub if sub in sys.modules else node.module)
        elif isinstance(node, ast.Import):
            out |= {a.name for a in node.names if a.name.split(".")[0] == "core"}
    return out


def test_the_cache_key_covers_every_module_the_kernels_are_built_from():
    # numba keys a cached kernel on its own file only; the entry points of core.attitude.kernels
    # (the only cached ones) carry a digest of KERNEL_MODULES in their closure instead (the
    # premise and the scan of every cached kernel: tests/test_numba_cache.py)
    built_from = {m.__name__ for m in kernels.KERNEL_MODULES}
    not_kernels = {"core.params", "core.numba_cache"}  # AttitudeParams.__post_init__; the digest
    for module in kernels.KERNEL_MODULES + (kernels,):
        missing = _core_imports(module) - built_from - not_kernels - {"core.attitude"}
        assert not missing, f"{module.__name__} imports {missing}, not in KERNEL_MODULES"
    package = Path(kernels.__file__).parent
    cached = [f.name for f in package.glob("*.py") if "cache=True" in f.read_text()]
    assert cached == ["kernels.py"]
    entry_points = (kernels.step_kernel, kernels.run_kernel, kernels.fuse_kernel,
                    kernels.output_kernel, kernels.init_cov_kernel)
    for d in entry_points:
        assert [c.cell_contents for c in d.py_func.__closure__] == [kernels.SOURCES_DIGEST]
    assert kernels.SOURCES_DIGEST == sources_digest(kernels.KERNEL_MODULES)
