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
                                  CNT_ACC_REJECTED_NORM, CNT_ACC_USED, ERR_VEL, FLAG_TILT, FLAGS,
                                  MAT_C, MAT_H, MAT_P, MAT_PHI_AB, MAT_T1, MAT_T2, N_ERR, QUAT,
                                  RATE_ABS, RATE_DYN, T_ACC_REJECT_RUN_NS, T_ACC_SAMPLE_NS,
                                  T_WINDOW_START_NS, VEC_TMP, VEL, VEL_LAG_POWER, VEL_NU_PREV,
                                  VEL_POWER, WIN_ANGLE,
                                  WIN_BIAS_SENS, WIN_F_SQ, WIN_F_SUM, WIN_N, WIN_T)
from core.attitude.params import (PR_ACC_BIAS, PR_ACC_DYN_CORR, PR_ACC_DYN_GAIN, PR_ACC_GATE,
                                  PR_ACC_LEVER, PR_ACC_NOISE, PR_ACC_REJECT, PR_ACC_VEL_CORR,
                                  PR_ACC_WINDOW_TAU,
                                  PR_ACC_VEL_SIGMA, PR_ACC_WINDOW, PR_GRAVITY, PR_GYRO_NOISE,
                                  PR_ROTATION_NOISE, PR_SETUP, PR_TILT_SIGMA0, SETUP_FULL,
                                  SETUP_YAW_ONLY)
from core.attitude.record import AID_ACC, AID_ACC_DEWEIGHTED, AID_ACC_REJECTED
from core.attitude.update import (correlated_var, gated_rows, inflate_tilt, init_cov,
                                  rejected_too_long, reset_velocity, sample_interval)
from core.rotation import euler_to_quat, quat_to_euler


CONSIDER_YAW = 0b100    # gamma: the window's velocity depends on the yaw (it turns the horizontal
#                         specific force), but the accelerometer does not move it (roll and
#                         pitch only, as in the paper; the yaw may not even be aligned yet)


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
    """Eqs. (16)-(18) over a window of T seconds, carried by a velocity.

    The specific force rotated to NED with the filter's attitude and averaged over the window is
    mean(C_hat f)_h = dv/T + H x: the true velocity change over the window plus the tilt error
    times g (eq. 18 in NED; the yaw error turns the horizontal part). A hand-moved sensor's
    velocity is bounded, so its window mean acceleration is dv/T, not white noise: consecutive
    windows share their boundary velocity (their errors are anticorrelated) and the mean over
    many windows falls as 1/T. So the velocity is integrated from window to window
    (v <- v + T mean(C_hat f)_h, its error dv <- dv - T H x) and the measurement is the
    platform's velocity prior, v = 0 with the velocity's own power as its variance, measured
    from the innovations (their power less the filter's variance, averaged over
    acc_velocity_corr_s, at least acc_velocity_sigma_mps^2). The attitude error is taken as
    constant over the window except for the gyro-bias drift, which enters H."""
    setup = int(pr[PR_SETUP])
    C = mx[MAT_C]
    fy = f[1] if setup == SETUP_FULL else 0.0          # leveled: no y axis, roll held at 0
    fn_ = C[0, 0] * f[0] + C[0, 1] * fy + C[0, 2] * f[2]
    fe_ = C[1, 0] * f[0] + C[1, 1] * fy + C[1, 2] * f[2]
    st[WIN_F_SUM] += fn_
    st[WIN_F_SUM + 1] += fe_
    st[WIN_F_SQ] += fn_ * fn_ + fe_ * fe_
    st[WIN_F_SUM + 2] += C[2, 0] * f[0] + C[2, 1] * fy + C[2, 2] * f[2]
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
    fn_ = st[WIN_F_SUM] / n                  # window mean of C_hat f: north, east, down
    fe_ = st[WIN_F_SUM + 1] / n
    fd_ = st[WIN_F_SUM + 2] / n
    # the motion's own acceleration (per axis) from the spread within the window, less noise
    var_h = 0.5 * (st[WIN_F_SQ] / n - fn_ * fn_ - fe_ * fe_) - pr[PR_ACC_NOISE] * pr[PR_ACC_NOISE]
    sig_dyn = math.sqrt(var_h) if var_h > 0.0 else 0.0
    for i in range(3):
        st[WIN_F_SUM + i] = 0.0
    st[WIN_N] = 0.0
    st[WIN_F_SQ] = 0.0
    xi[T_WINDOW_START_NS] = t
    # H: mean(C_hat f)_h = dv/T - mean(psi x C_hat f)_h, with the window-mean error
    # psi_bar = psi_end - M db, M = (1/T) sum (t - t0) Phi_ab
    hw = mx[MAT_H]
    for r in range(2):
        for k in range(N_ERR):
            hw[r, k] = 0.0
    hw[0, 1] = -fd_
    hw[0, 2] = fe_
    hw[1, 0] = fd_
    hw[1, 2] = -fn_
    for j in range(3):
        m0 = st[WIN_BIAS_SENS + j] / T
        m1 = st[WIN_BIAS_SENS + 3 + j] / T
        m2 = st[WIN_BIAS_SENS + 6 + j] / T
        hw[0, 3 + j] = fd_ * m1 - fe_ * m2
        hw[1, 3 + j] = -fd_ * m0 + fn_ * m2
    for k in range(9):
        st[WIN_BIAS_SENS + k] = 0.0
    # the attitude's own random walk inside the window: psi_bar - psi_end has variance
    # (rate noise T + rotation noise * angle) / 3 per axis
    walk = (pr[PR_GYRO_NOISE] * pr[PR_GYRO_NOISE] * T
            + pr[PR_ROTATION_NOISE] * pr[PR_ROTATION_NOISE] * st[WIN_ANGLE]) / 3.0
    st[WIN_ANGLE] = 0.0
    st[WIN_T] = 0.0
    # velocity over the window: v <- v + T mean(C_hat f)_h; dv <- dv + A x, A = -T H
    st[VEL] += T * fn_
    st[VEL + 1] += T * fe_
    q_v = (pr[PR_ACC_NOISE] * pr[PR_ACC_NOISE] / n + pr[PR_ACC_BIAS] * pr[PR_ACC_BIAS]
           + g * g * walk) * T * T
    _velocity_transition(mx, -T, q_v)
    # the measurement v = 0 (the velocity prior), one row per horizontal axis
    P = mx[MAT_P]
    nus = st[VEC_TMP:VEC_TMP + 3]
    nus[0] = -st[VEL]
    nus[1] = -st[VEL + 1]
    # r from the windows before this one: a window is judged against the motion seen so far,
    # so that a sustained push cannot raise its own variance past the gate
    floor = pr[PR_ACC_VEL_SIGMA] * pr[PR_ACC_VEL_SIGMA]
    r = st[VEL_POWER] if st[VEL_POWER] > floor else floor
    # and at least the velocity this window's own motion may carry (its acceleration spread
    # times tau): a motion starting from rest is de-weighted at once, a push (a steady
    # acceleration, no spread) is not
    dv = pr[PR_ACC_WINDOW_TAU] * sig_dyn
    if dv * dv > r:
        r = dv * dv
    # consecutive priors are independent only if the velocity decorrelates within a window
    # (hand motion: it does, its innovations are uncorrelated or alternate); a velocity that
    # persists (a push that leaves the platform moving) correlates them: inflate r by the
    # variance factor (1 + rho) / (1 - rho) of a lag-one correlation rho
    rho = st[VEL_LAG_POWER] / r
    if rho > 0.0:
        if rho > 0.95:
            rho = 0.95
        r *= (1.0 + rho) / (1.0 - rho)
    power = 0.5 * (nus[0] * nus[0] + nus[1] * nus[1]
                   - P[ERR_VEL, ERR_VEL] - P[ERR_VEL + 1, ERR_VEL + 1])
    lag = 0.5 * (nus[0] * st[VEL_NU_PREV] + nus[1] * st[VEL_NU_PREV + 1])
    for rr in range(2):
        for k in range(N_ERR):
            hw[rr, k] = 0.0
        hw[rr, ERR_VEL + rr] = 1.0
    if gated_rows(st, mx, pr, 2, nus, hw, r, r, pr[PR_ACC_GATE], CONSIDER_YAW) >= 0.0:
        if not rejected_too_long(xi, T_ACC_REJECT_RUN_NS, t, pr):
            xi[CNT_ACC_REJECTED_GATE] += 1
            reset_velocity(st, mx, pr)      # the velocity prior does not hold: start it again
            st[VEL_NU_PREV] = 0.0           # and the next innovation owes nothing to this one
            st[VEL_NU_PREV + 1] = 0.0
            return AID_ACC_REJECTED
        # recovery: the tilt has drifted away (or the gate locked out); open its variance by
        # the window's mean horizontal acceleration as a tilt and accept
        inflate_tilt(st, mx, pr, (fn_ * fn_ + fe_ * fe_) / (g * g))
        gated_rows(st, mx, pr, 2, nus, hw, r, r, 1e300, CONSIDER_YAW)
        xi[CNT_ACC_RECOVERIES] += 1
    # the velocity power, from the accepted windows only (averaged over acc_velocity_corr_s)
    a = T / pr[PR_ACC_VEL_CORR] if pr[PR_ACC_VEL_CORR] > 0.0 else 1.0
    if a > 1.0:
        a = 1.0
    st[VEL_POWER] += a * (power - st[VEL_POWER])
    st[VEL_LAG_POWER] += a * (lag - st[VEL_LAG_POWER])
    st[VEL_NU_PREV] = nus[0]
    st[VEL_NU_PREV + 1] = nus[1]
    xi[T_ACC_REJECT_RUN_NS] = 0
    xi[CNT_ACC_USED] += 1
    if r > 4.0 * floor:                 # the motion's velocity dominates the prior
        xi[CNT_ACC_DEWEIGHTED] += 1
        return AID_ACC | AID_ACC_DEWEIGHTED
    return AID_ACC


@njit
def _velocity_transition(mx, scale, q_v):
    """dv <- dv + A x with A = scale * H (rows 0, 1 of MAT_H on the attitude and bias errors):
    P_vx <- P_vx + A P_xx, P_vv <- P_vv + P_vx A^T + A P_xv + A P_xx A^T + q_v I."""
    P = mx[MAT_P]
    hw = mx[MAT_H]
    Y = mx[MAT_T1]                       # A P_xx, 2 x 6
    Z = mx[MAT_T2]                       # P_vx A^T (old P_vx), 2 x 2
    for r in range(2):
        for k in range(6):
            acc = 0.0
            for j in range(6):
                acc += scale * hw[r, j] * P[j, k]
            Y[r, k] = acc
        for c in range(2):
            acc = 0.0
            for j in range(6):
                acc += P[ERR_VEL + r, j] * scale * hw[c, j]
            Z[r, c] = acc
    for r in range(2):
        for c in range(2):
            acc = 0.0
            for j in range(6):
                acc += Y[r, j] * scale * hw[c, j]
            P[ERR_VEL + r, ERR_VEL + c] += Z[r, c] + Z[c, r] + acc
    P[ERR_VEL, ERR_VEL] += q_v
    P[ERR_VEL + 1, ERR_VEL + 1] += q_v
    for r in range(2):
        for k in range(6):
            P[ERR_VEL + r, k] += Y[r, k]
            P[k, ERR_VEL + r] = P[ERR_VEL + r, k]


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
        for k in range(N_ERR):
            hs[n, k] = 0.0
        hs[n, 0] = -g * C[1, i]
        hs[n, 1] = g * C[0, i]
        n += 1
    if gated_rows(st, mx, pr, n, nus, hs, r_gate, r_upd, pr[PR_ACC_GATE], 0) >= 0.0:
        if not rejected_too_long(xi, T_ACC_REJECT_RUN_NS, t, pr):
            xi[CNT_ACC_REJECTED_GATE] += 1
            reset_velocity(st, mx, pr)      # the velocity prior does not hold: start it again
            return AID_ACC_REJECTED
        # recovery: the tilt has drifted away (or the gate locked out); open its variance by
        # the residual tilt angle and accept this sample
        tilt2 = (nus[0] * nus[0] + nus[1] * nus[1] + (nus[2] * nus[2] if n == 3 else 0.0)) / (g * g)
        inflate_tilt(st, mx, pr, tilt2)
        gated_rows(st, mx, pr, n, nus, hs, r_gate, r_upd, 1e300, 0)
        xi[CNT_ACC_RECOVERIES] += 1
    xi[T_ACC_REJECT_RUN_NS] = 0
    xi[CNT_ACC_USED] += 1
    if sig_dyn > pr[PR_ACC_NOISE]:
        xi[CNT_ACC_DEWEIGHTED] += 1
        return AID_ACC | AID_ACC_DEWEIGHTED
    return AID_ACC
