"""Propagation between gyro samples: strapdown attitude and covariance (paper eqs. 14, 15).

Error state, eq. (14): ``x = (alpha, beta, gamma, db_x, db_y, db_z)``.
``psi = (alpha, beta, gamma)`` is the attitude error in the navigation frame (NED): the true
attitude is ``C = Exp(psi) C_hat ~ (I + [psi x]) C_hat``, i.e. eq. (17) ``C^T = C_hat^T (I - Psi)``;
gamma is the yaw error. ``db = b_hat - b`` is the error of the gyro-bias estimate (gyro model
``w_meas = w + b + noise``), so that eq. (15) reads ``d psi/dt = C_hat db + C_hat n_w``.
**Earth rate and Coriolis terms are neglected, as the paper does** (eq. (15)); the static
zero-rate update therefore absorbs the Earth-rate projection into the bias estimate.

The velocity error of the accelerometer window aiding (core.attitude.aid_accelerometer) does not
move between window ends; its correlation with the attitude error is carried along:
``P_va <- P_va Phi_aa^T + P_vb Phi_ab^T``.

Not in eq. (15) but in Q: an attitude random walk driven by the angle turned (gyro scale-factor
and misalignment errors) and a gap term. The set-ups' forms of the transition (leveled: the
error in the plane of the pitch axis and the vertical) are described in core.attitude.params.
"""

from __future__ import annotations

import math

from numba import njit

from core.attitude.layout import (BIAS, ERR_VEL, MAT_C, MAT_P, MAT_PHI_AA, MAT_PHI_AB, MAT_Q_AA,
                                  MAT_T1, MAT_T2, MAT_T3, N_ERR, QUAT, QUAT_TMP, QUAT_TMP2, RATE_ABS,
                                  RATE_DYN, RATE_SMOOTHED, VEC_TMP)
from core.attitude.params import (FIRST_GYRO_AXIS, PR_BIAS_RW, PR_GYRO_NOISE, PR_ROTATION_NOISE,
                                  PR_SETUP, SETUP_FULL, SETUP_LEVELED)
from core.rotation import (euler_to_quat, quat_from_rotvec, quat_mul, quat_normalize, quat_to_dcm,
                           quat_to_euler)

RATE_SMOOTH_S = 0.05    # dw/dt ~ (w - w_smoothed) / tau: tau short against hand motion,
#                         long against the gyro's sample-to-sample noise


@njit
def propagate(st, mx, pr, g, dt, gap_var):
    """Strapdown attitude update over dt with the bias-corrected rate (constant over the
    interval), then P = Phi P Phi^T + Q with eq. (15) in the set-up's form. Besides the rate
    white noise and the bias random walk, Q holds the gap term and an attitude random walk
    driven by the angle turned (gyro scale-factor and axis-misalignment errors, which eq. (15)
    does not model): variance k^2 |w dt| per step."""
    setup = int(pr[PR_SETUP])
    turned = 0.0
    first = FIRST_GYRO_AXIS[setup]
    for i in range(first, 3):
        turned += (g[i] - st[BIAS + i]) ** 2
    gap_var += pr[PR_ROTATION_NOISE] * pr[PR_ROTATION_NOISE] * math.sqrt(turned) * dt
    q = st[QUAT:QUAT + 4]
    b = st[BIAS:BIAS + 3]
    P = mx[MAT_P]
    C = mx[MAT_C]
    Faa = mx[MAT_PHI_AA]
    Fab = mx[MAT_PHI_AB]
    qg = pr[PR_GYRO_NOISE] * pr[PR_GYRO_NOISE] * dt              # rate white noise -> angle variance
    qb = pr[PR_BIAS_RW] * pr[PR_BIAS_RW] * dt
    Qa = mx[MAT_Q_AA]
    for i in range(3):
        for j in range(3):
            Faa[i, j] = 0.0
            Fab[i, j] = 0.0
            Qa[i, j] = 0.0
    if setup == SETUP_FULL:
        w = st[VEC_TMP:VEC_TMP + 3]
        for i in range(3):
            w[i] = (g[i] - b[i]) * dt
        dq = st[QUAT_TMP:QUAT_TMP + 4]
        tmp = st[QUAT_TMP2:QUAT_TMP2 + 4]
        quat_from_rotvec(w, dq)
        quat_mul(q, dq, tmp)                      # body-frame increment on the right
        quat_normalize(tmp, q)
        quat_to_dcm(q, C)
        for i in range(3):
            Faa[i, i] = 1.0
            Qa[i, i] = qg + gap_var
            for j in range(3):
                Fab[i, j] = C[i, j] * dt          # eq. (15): d psi/dt = C_hat db
    else:
        yaw, pitch, roll = quat_to_euler(q)
        if setup == SETUP_LEVELED:
            cp = math.cos(pitch)
            wy = g[1] - b[1]
            wz = g[2] - b[2]
            yaw2 = yaw + wz * dt / cp
            pitch2 = pitch + wy * dt
            ax, ay = -math.sin(yaw), math.cos(yaw)        # pitch axis before
            bx, by = -math.sin(yaw2), math.cos(yaw2)      # and after
            k = wz * math.sin(pitch) / (cp * cp)          # d(yaw')/d(pitch)
            # Phi_aa = a' a^T + e_d e_d^T + dt k e_d a^T
            Faa[0, 0], Faa[0, 1] = bx * ax, bx * ay
            Faa[1, 0], Faa[1, 1] = by * ax, by * ay
            Faa[2, 0], Faa[2, 1], Faa[2, 2] = dt * k * ax, dt * k * ay, 1.0
            Fab[0, 1], Fab[1, 1] = bx * dt, by * dt
            Fab[2, 2] = dt / cp
            Qa[0, 0], Qa[0, 1] = (qg + gap_var) * bx * bx, (qg + gap_var) * bx * by
            Qa[1, 0], Qa[1, 1] = (qg + gap_var) * bx * by, (qg + gap_var) * by * by
            Qa[2, 2] = qg / (cp * cp) + gap_var
            euler_to_quat(yaw2, pitch2, 0.0, q)
        else:
            yaw2 = yaw + (g[2] - b[2]) * dt
            Faa[2, 2] = 1.0
            Fab[2, 2] = dt
            Qa[2, 2] = qg + gap_var
            euler_to_quat(yaw2, 0.0, 0.0, q)
        quat_to_dcm(q, C)
    # P = Phi P Phi^T + Q, block-wise: A = P_aa, B = P_ab, D = P_bb
    T1 = mx[MAT_T1]          # Faa A
    T2 = mx[MAT_T2]          # Faa B
    T3 = mx[MAT_T3]          # Fab D
    for i in range(3):
        for j in range(3):
            s1 = 0.0
            s2 = 0.0
            s3 = 0.0
            for k in range(3):
                s1 += Faa[i, k] * P[k, j]
                s2 += Faa[i, k] * P[k, 3 + j]
                s3 += Fab[i, k] * P[3 + k, 3 + j]
            T1[i, j] = s1
            T2[i, j] = s2
            T3[i, j] = s3
    for i in range(3):
        for j in range(i, 3):
            a = Qa[i, j]
            for k in range(3):
                a += (T1[i, k] * Faa[j, k] + T2[i, k] * Fab[j, k] + T2[j, k] * Fab[i, k]
                      + T3[i, k] * Fab[j, k])
            P[i, j] = a
            P[j, i] = a
    for i in range(3):
        for j in range(3):
            v = T2[i, j] + T3[i, j]
            P[i, 3 + j] = v
            P[3 + j, i] = v
    for i in range(first, 3):
        P[3 + i, 3 + i] += qb
    # velocity rows: P_va <- P_va Faa^T + P_vb Fab^T (P_vb, P_vv unchanged)
    for r in range(ERR_VEL, N_ERR):
        for i in range(3):
            a = 0.0
            for k in range(3):
                a += P[r, k] * Faa[i, k] + P[r, 3 + k] * Fab[i, k]
            T1[r - ERR_VEL, i] = a
    for r in range(ERR_VEL, N_ERR):
        for i in range(3):
            P[r, i] = T1[r - ERR_VEL, i]
            P[i, r] = T1[r - ERR_VEL, i]


@njit
def rate_dynamics(st, mx, pr, g, dt):
    """|w|^2 + |dw/dt| of the bias-corrected rate: the centripetal and tangential acceleration
    per metre of lever arm. dw/dt ~ (w - w_smoothed) / tau (first-order lag differentiator)."""
    setup = int(pr[PR_SETUP])
    first = FIRST_GYRO_AXIS[setup]
    a = dt / RATE_SMOOTH_S
    if a > 1.0:
        a = 1.0
    w2 = 0.0
    d2 = 0.0
    for i in range(first, 3):
        w = g[i] - st[BIAS + i]
        d = w - st[RATE_SMOOTHED + i]
        st[RATE_SMOOTHED + i] += a * d
        w2 += w * w
        d2 += d * d
    st[RATE_DYN] = w2 + math.sqrt(d2) / RATE_SMOOTH_S
    st[RATE_ABS] = math.sqrt(w2)
