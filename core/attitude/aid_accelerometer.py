"""Accelerometer aiding of roll and pitch, paper eqs. (16)-(18).

Default: the specific force rotated to NED and averaged over ``acc_window_s`` (0.25 s); the mean
of a hand-moved sensor's linear acceleration is dv/T and shrinks as 1/T, so a window is a far
better tilt reference than a sample; dv is estimated from the acceleration spread within the
window (de-weighting under dynamics), the gyro-bias drift inside the window enters the
measurement row. ``acc_window_s = 0``: eq. (18) on every sample, rows of the available axes,
skipped when ``| |f| - g |`` exceeds ``acc_reject_mps2`` and de-weighted below it (lever-arm and
magnitude terms). Both counted. The first sample levels the filter (roll and pitch from the
specific force). No accelerometer aiding in ``yaw_only``.
"""

from __future__ import annotations

import math

from numba import njit

from core.attitude.layout import (CNT_ACC_DEWEIGHTED, CNT_ACC_RECOVERIES, CNT_ACC_REJECTED_GATE,
                                  CNT_ACC_REJECTED_NORM, CNT_ACC_USED, FLAG_TILT, FLAGS, MAT_C,
                                  MAT_H, MAT_P, MAT_PHI_AB, QUAT, RATE_ABS, RATE_DYN,
                                  T_ACC_REJECT_RUN_NS, T_ACC_SAMPLE_NS, T_WINDOW_START_NS,
                                  VEC_TMP, WIN_ANGLE, WIN_BIAS_SENS, WIN_F_SQ, WIN_F_SUM, WIN_N,
                                  WIN_T)
from core.attitude.params import (PR_ACC_BIAS, PR_ACC_DYN_CORR, PR_ACC_DYN_GAIN, PR_ACC_GATE,
                                  PR_ACC_LEVER, PR_ACC_NOISE, PR_ACC_REJECT, PR_ACC_WINDOW,
                                  PR_ACC_WINDOW_TAU, PR_GRAVITY, PR_GYRO_NOISE, PR_ROTATION_NOISE,
                                  PR_SETUP, PR_TILT_SIGMA0, SETUP_FULL, SETUP_YAW_ONLY)
from core.attitude.record import AID_ACC, AID_ACC_DEWEIGHTED, AID_ACC_REJECTED
from core.attitude.update import (correlated_var, gated_rows, inflate_tilt, init_cov,
                                  rejected_too_long, sample_interval)
from core.rotation import euler_to_quat, quat_to_euler


@njit
def _align_tilt(st, mx, xi, pr, f):
    """Roll and pitch from one accelerometer sample (yaw kept)."""
    setup = int(pr[PR_SETUP])
    q = st[QUAT:QUAT + 4]
    yaw, _, _ = quat_to_euler(q)
    if setup == SETUP_FULL:
        roll = math.atan2(-f[1], -f[2])
        pitch = math.atan2(f[0], math.sqrt(f[1] * f[1] + f[2] * f[2]))
    else:
        roll = 0.0
        pitch = math.atan2(f[0], -f[2])
    euler_to_quat(yaw, pitch, roll, q)
    P = mx[MAT_P]
    init_cov(st, mx, pr, yaw, pr[PR_TILT_SIGMA0] ** 2, P[2, 2])
    xi[FLAGS] |= FLAG_TILT


@njit
def _acc_window_update(st, mx, xi, pr, f, t) -> int:
    """Eq. (16)-(18) with the specific force averaged in NED over a window of T seconds:
    mean(C_hat f) + g^n = (g beta, -g alpha, 0) + dv / T. A hand-moved sensor's linear
    acceleration is the derivative of a bounded velocity, so its window mean is dv / T and
    shrinks as 1/T, much faster than a per-sample white-noise model allows. |dv| is taken as
    acc_window_tau_s times the acceleration spread seen within the window (still: ~0, the
    accelerometer bias is the floor). The attitude error is taken as constant over the window
    (gyro drift over T is small against the tilt sigma)."""
    setup = int(pr[PR_SETUP])
    C = mx[MAT_C]
    fy = f[1] if setup == SETUP_FULL else 0.0          # leveled: no y axis, roll held at 0
    fn_ = C[0, 0] * f[0] + C[0, 1] * fy + C[0, 2] * f[2]
    fe_ = C[1, 0] * f[0] + C[1, 1] * fy + C[1, 2] * f[2]
    st[WIN_F_SUM] += fn_
    st[WIN_F_SUM + 1] += fe_
    st[WIN_F_SUM + 2] += C[2, 0] * f[0] + C[2, 1] * fy + C[2, 2] * f[2]
    st[WIN_F_SQ] += fn_ * fn_ + fe_ * fe_
    st[WIN_N] += 1.0
    if xi[T_WINDOW_START_NS] <= 0:
        xi[T_WINDOW_START_NS] = t
    T = (t - xi[T_WINDOW_START_NS]) * 1e-9
    st[WIN_ANGLE] += st[RATE_ABS] * (T - st[WIN_T])
    st[WIN_T] = T
    Fab = mx[MAT_PHI_AB]                                   # d psi / d db over this gyro step
    for i in range(3):
        for j in range(3):
            st[WIN_BIAS_SENS + 3 * i + j] += T * Fab[i, j]
    if T < pr[PR_ACC_WINDOW]:
        return 0
    n = st[WIN_N]
    g = pr[PR_GRAVITY]
    nus = st[VEC_TMP:VEC_TMP + 3]
    nus[0] = st[WIN_F_SUM] / n                             # north residual: g * psi_e + dv_n / T
    nus[1] = st[WIN_F_SUM + 1] / n                         # east residual: -g * psi_n + dv_e / T
    # the motion's own acceleration (per axis) from the spread within the window, less noise
    var_h = 0.5 * (st[WIN_F_SQ] / n - nus[0] * nus[0] - nus[1] * nus[1]) - pr[PR_ACC_NOISE] * pr[PR_ACC_NOISE]
    sig_dyn = math.sqrt(var_h) if var_h > 0.0 else 0.0
    for i in range(3):
        st[WIN_F_SUM + i] = 0.0
    st[WIN_N] = 0.0
    st[WIN_F_SQ] = 0.0
    xi[T_WINDOW_START_NS] = t
    hs = mx[MAT_H]
    for r in range(2):
        for k in range(6):
            hs[r, k] = 0.0
    hs[0, 1] = g
    hs[1, 0] = -g
    # the window mean is the error psi_bar = psi_end - M db, M = (1/T) sum (t - t0) Phi_ab
    for j in range(3):
        hs[0, 3 + j] = -g * st[WIN_BIAS_SENS + 3 + j] / T
        hs[1, 3 + j] = g * st[WIN_BIAS_SENS + j] / T
    for k in range(9):
        st[WIN_BIAS_SENS + k] = 0.0
    dv = pr[PR_ACC_WINDOW_TAU] * sig_dyn / T                     # |dv| / T ~ tau sigma_a / T
    dynamic = sig_dyn > 3.0 * pr[PR_ACC_NOISE]
    # the attitude's own random walk inside the window: psi_bar - psi_end has variance
    # (rate noise T + rotation noise * angle) / 3 per axis
    walk = (pr[PR_GYRO_NOISE] * pr[PR_GYRO_NOISE] * T
            + pr[PR_ROTATION_NOISE] * pr[PR_ROTATION_NOISE] * st[WIN_ANGLE]) / 3.0
    st[WIN_ANGLE] = 0.0
    st[WIN_T] = 0.0
    r = pr[PR_ACC_NOISE] * pr[PR_ACC_NOISE] / n + pr[PR_ACC_BIAS] * pr[PR_ACC_BIAS] + dv * dv + g * g * walk
    if gated_rows(st, mx, pr, 2, nus, hs, r, r, pr[PR_ACC_GATE]) >= 0.0:
        if not rejected_too_long(xi, T_ACC_REJECT_RUN_NS, t, pr):
            xi[CNT_ACC_REJECTED_GATE] += 1
            return AID_ACC_REJECTED
        inflate_tilt(st, mx, pr, (nus[0] * nus[0] + nus[1] * nus[1]) / (g * g))
        gated_rows(st, mx, pr, 2, nus, hs, r, r, 1e300)
        xi[CNT_ACC_RECOVERIES] += 1
    xi[T_ACC_REJECT_RUN_NS] = 0
    xi[CNT_ACC_USED] += 1
    if dynamic:
        xi[CNT_ACC_DEWEIGHTED] += 1
        return AID_ACC | AID_ACC_DEWEIGHTED
    return AID_ACC


@njit
def acc_update(st, mx, xi, pr, f, t) -> int:
    """Eq. (18): f + C_hat^T g^n = -C_hat^T [[0,-g],[g,0],[0,0]] (alpha, beta) + n_a.

    n_a = white noise + dynamic accelerations (the paper: "also influences of the unmodeled
    trajectory dynamics"), sigma_dyn = lever (|w|^2 + |dw/dt|) + gain * excess of | |f| - g |,
    correlated over acc_dyn_corr_s. Skipped beyond acc_reject_mps2; NIS-gated on the
    single-sample variance."""
    setup = int(pr[PR_SETUP])
    if setup == SETUP_YAW_ONLY:
        return 0
    used_y = setup == SETUP_FULL
    if not (math.isfinite(f[0]) and math.isfinite(f[2]) and (math.isfinite(f[1]) or not used_y)):
        return 0
    dt = sample_interval(xi, T_ACC_SAMPLE_NS, t)
    if not (xi[FLAGS] & FLAG_TILT):
        _align_tilt(st, mx, xi, pr, f)
        return AID_ACC
    if pr[PR_ACC_WINDOW] > 0.0:
        return _acc_window_update(st, mx, xi, pr, f, t)
    g = pr[PR_GRAVITY]
    fn2 = f[0] * f[0] + f[2] * f[2] + (f[1] * f[1] if used_y else 0.0)
    dev = abs(math.sqrt(fn2) - g)
    if dev > pr[PR_ACC_REJECT]:
        xi[CNT_ACC_REJECTED_NORM] += 1
        return AID_ACC_REJECTED
    excess = dev - 3.0 * pr[PR_ACC_NOISE]               # deviation beyond the sensor noise
    if excess < 0.0:
        excess = 0.0
    sig_dyn = pr[PR_ACC_LEVER] * st[RATE_DYN] + pr[PR_ACC_DYN_GAIN] * excess
    r_noise = pr[PR_ACC_NOISE] * pr[PR_ACC_NOISE]
    r_gate = r_noise + sig_dyn * sig_dyn
    r_upd = r_noise + correlated_var(sig_dyn, pr[PR_ACC_DYN_CORR], dt)
    C = mx[MAT_C]
    hs = mx[MAT_H]        # measurement rows
    nus = st[VEC_TMP:VEC_TMP + 3]
    n = 0
    for i in range(3):
        if i == 1 and not used_y:
            continue
        nus[n] = f[i] + g * C[2, i]              # residual f - f_hat, f_hat = -C^T (0, 0, g)
        for k in range(6):
            hs[n, k] = 0.0
        hs[n, 0] = -g * C[1, i]
        hs[n, 1] = g * C[0, i]
        n += 1
    if gated_rows(st, mx, pr, n, nus, hs, r_gate, r_upd, pr[PR_ACC_GATE]) >= 0.0:
        if not rejected_too_long(xi, T_ACC_REJECT_RUN_NS, t, pr):
            xi[CNT_ACC_REJECTED_GATE] += 1
            return AID_ACC_REJECTED
        # recovery: the tilt has drifted away (or the gate locked out); open its variance by
        # the residual tilt angle and accept this sample
        tilt2 = (nus[0] * nus[0] + nus[1] * nus[1] + (nus[2] * nus[2] if n == 3 else 0.0)) / (g * g)
        inflate_tilt(st, mx, pr, tilt2)
        gated_rows(st, mx, pr, n, nus, hs, r_gate, r_upd, 1e300)
        xi[CNT_ACC_RECOVERIES] += 1
    xi[T_ACC_REJECT_RUN_NS] = 0
    xi[CNT_ACC_USED] += 1
    if sig_dyn > pr[PR_ACC_NOISE]:
        xi[CNT_ACC_DEWEIGHTED] += 1
        return AID_ACC | AID_ACC_DEWEIGHTED
    return AID_ACC
