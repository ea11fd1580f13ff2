"""The measurement update every aiding source goes through, and the error reset after it.

One scalar sequential-update routine in the symmetric form ``P -= (P h)(P h)^T / s``; a vector
measurement is its rows one after the other. After each update the error state is injected into
the nominal state and reset to zero (:func:`inject`). Every aiding is gated by its normalised
innovation squared (NIS) on the single-sample variance, weighted by Huber's rule above
``robust_k`` (one large residual moves the state by a bounded step), and "recovers" (opens the
covariance) once the gate has refused it for ``recovery_s`` (:func:`gated_rows`,
:func:`rejected_too_long`). Also here: the covariance resets (initial, tilt alignment, yaw reset)
and the measurement-timing helpers the sources share.
"""

from __future__ import annotations

import math

from numba import njit

from core.attitude.layout import (BIAS, DX, DX_TRIAL, ERR_VEL, MAT_P, MAT_P_TRIAL, MAT_T1, MAT_T2,
                                  N_ERR, PH, QUAT, QUAT_TMP, QUAT_TMP2, VEC_TMP, VEL,
                                  WIN_BIAS_SENS, WIN_F_SUM, WIN_N, WIN_T)
from core.attitude.params import (PR_ACC_VEL_SIGMA, PR_HUBER_K, PR_RECOVERY, PR_SETUP, SETUP_FULL,
                                  SETUP_LEVELED, SETUP_YAW_ONLY)
from core.rotation import euler_to_quat, quat_from_rotvec, quat_mul, quat_normalize, quat_to_euler


# ---- covariance resets --------------------------------------------------------------------------

@njit
def reset_velocity(st, mx, pr):
    """Velocity estimate restarted at zero (the platform's velocity prior), uncorrelated with
    the rest of the state; zero variance where there is no accelerometer aiding (yaw_only)."""
    P = mx[MAT_P]
    var = pr[PR_ACC_VEL_SIGMA] * pr[PR_ACC_VEL_SIGMA]
    if int(pr[PR_SETUP]) == SETUP_YAW_ONLY:
        var = 0.0
    for r in range(ERR_VEL, N_ERR):
        for k in range(N_ERR):
            P[r, k] = 0.0
            P[k, r] = 0.0
        P[r, r] = var
    st[VEL] = 0.0
    st[VEL + 1] = 0.0


@njit
def init_cov(st, mx, pr, yaw, tilt_var, yaw_var):
    """Attitude block for the set-up (tilt and yaw uncorrelated), bias block on present axes,
    velocity restarted."""
    P = mx[MAT_P]
    setup = int(pr[PR_SETUP])
    for i in range(3):
        for j in range(3):
            P[i, j] = 0.0
            P[i, 3 + j] = 0.0
            P[3 + i, j] = 0.0
    reset_velocity(st, mx, pr)
    if setup == SETUP_FULL:
        P[0, 0] = tilt_var
        P[1, 1] = tilt_var
    elif setup == SETUP_LEVELED:
        ax, ay = -math.sin(yaw), math.cos(yaw)          # pitch axis Rz(yaw) e_y
        P[0, 0] = tilt_var * ax * ax
        P[0, 1] = tilt_var * ax * ay
        P[1, 0] = tilt_var * ax * ay
        P[1, 1] = tilt_var * ay * ay
    P[2, 2] = yaw_var


@njit
def reset_yaw_cov(st, mx, yaw_var):
    """Yaw error replaced by an independent one (yaw reset or first alignment)."""
    P = mx[MAT_P]
    for k in range(N_ERR):
        P[2, k] = 0.0
        P[k, 2] = 0.0
    P[2, 2] = yaw_var


@njit
def inflate_tilt(st, mx, pr, var):
    """Add var to the tilt variance (both tilt axes; the pitch axis in leveled)."""
    P = mx[MAT_P]
    if int(pr[PR_SETUP]) == SETUP_FULL:
        P[0, 0] += var
        P[1, 1] += var
    else:
        yaw, _, _ = quat_to_euler(st[QUAT:QUAT + 4])
        ax, ay = -math.sin(yaw), math.cos(yaw)
        P[0, 0] += var * ax * ax
        P[0, 1] += var * ax * ay
        P[1, 0] += var * ax * ay
        P[1, 1] += var * ay * ay


# ---- update, injection, gating ------------------------------------------------------------------

@njit
def scalar_update(P, dx, h, nu0, r, ph, consider) -> float:
    """Sequential scalar update of (P, dx) with row h; nu0 is the innovation at the
    linearisation point. Returns this row's NIS term.

    ``consider``: bit mask of error states that the measurement depends on but must not move
    (Schmidt's consider states): their gain is zero, their own covariance block is kept, their
    correlation with the updated states is updated (P_xc -= K_x (h P)_c)."""
    s = r
    for i in range(N_ERR):
        acc = 0.0
        for j in range(N_ERR):
            acc += P[i, j] * h[j]
        ph[i] = acc
        s += h[i] * acc
    nu = nu0
    for i in range(N_ERR):
        nu -= h[i] * dx[i]
    if consider == 0:
        for i in range(N_ERR):
            dx[i] += ph[i] * nu / s                # K = P h / s
        for i in range(N_ERR):
            for j in range(N_ERR):
                P[i, j] -= ph[i] * ph[j] / s       # P -= K s K^T (symmetric by construction)
        return nu * nu / s
    for i in range(N_ERR):
        if not (consider >> i) & 1:
            dx[i] += ph[i] * nu / s
    for i in range(N_ERR):
        ci = (consider >> i) & 1
        for j in range(N_ERR):
            if not (ci and (consider >> j) & 1):
                P[i, j] -= ph[i] * ph[j] / s
    return nu * nu / s


@njit
def begin_gated(st, mx):
    """Copy P into the scratch and zero the scratch error state."""
    P = mx[MAT_P]
    Ps = mx[MAT_P_TRIAL]
    for i in range(N_ERR):
        for j in range(N_ERR):
            Ps[i, j] = P[i, j]
    for k in range(N_ERR):
        st[DX_TRIAL + k] = 0.0


@njit
def commit_gated(st, mx, pr):
    """The trial update becomes the update: P and dx from the scratch, then injected."""
    P = mx[MAT_P]
    Ps = mx[MAT_P_TRIAL]
    for i in range(N_ERR):
        for j in range(N_ERR):
            P[i, j] = Ps[i, j]
    for k in range(N_ERR):
        st[DX + k] = st[DX_TRIAL + k]
    inject(st, mx, pr)


@njit
def inject(st, mx, pr):
    """Error injection and reset: q <- Exp(psi) q (the error of eq. 17), b <- b - db,
    v <- v + dv, dx <- 0 (set-up constraints re-imposed exactly); full set-up: P transformed by
    the reset Jacobian I + [psi/2 x]."""
    q = st[QUAT:QUAT + 4]
    dq = st[QUAT_TMP:QUAT_TMP + 4]
    tmp = st[QUAT_TMP2:QUAT_TMP2 + 4]
    psi = st[DX:DX + 3]
    quat_from_rotvec(psi, dq)
    quat_mul(dq, q, tmp)
    quat_normalize(tmp, q)
    if st[WIN_N] > 0.0:
        # the accelerometer window so far, as if rotated to NED with the corrected attitude and
        # propagated with the corrected bias from its start: s <- s + (psi - W db / T) x s
        # (W db / T: the mean attitude change the bias correction would have made)
        ax, ay, az = psi[0], psi[1], psi[2]
        if st[WIN_T] > 0.0:
            for i in range(3):
                v = 0.0
                for j in range(3):
                    v += st[WIN_BIAS_SENS + 3 * i + j] * st[DX + 3 + j]
                if i == 0:
                    ax -= v / st[WIN_T]
                elif i == 1:
                    ay -= v / st[WIN_T]
                else:
                    az -= v / st[WIN_T]
        sn, se, sd = st[WIN_F_SUM], st[WIN_F_SUM + 1], st[WIN_F_SUM + 2]
        st[WIN_F_SUM] = sn + ay * sd - az * se
        st[WIN_F_SUM + 1] = se + az * sn - ax * sd
        st[WIN_F_SUM + 2] = sd + ax * se - ay * sn
    setup = int(pr[PR_SETUP])
    if setup != SETUP_FULL:
        yaw, pitch, roll = quat_to_euler(q)
        euler_to_quat(yaw, pitch if setup == SETUP_LEVELED else 0.0, 0.0, q)
    for i in range(3):
        st[BIAS + i] -= st[DX + 3 + i]
    st[VEL] += st[DX + ERR_VEL]
    st[VEL + 1] += st[DX + ERR_VEL + 1]
    if setup == SETUP_FULL:
        P = mx[MAT_P]
        G = mx[MAT_T1]
        T = mx[MAT_T2]
        hx, hy, hz = 0.5 * psi[0], 0.5 * psi[1], 0.5 * psi[2]
        G[0, 0], G[0, 1], G[0, 2] = 1.0, -hz, hy
        G[1, 0], G[1, 1], G[1, 2] = hz, 1.0, -hx
        G[2, 0], G[2, 1], G[2, 2] = -hy, hx, 1.0
        for i in range(3):                        # T = G P_aa
            for j in range(3):
                a = 0.0
                for k in range(3):
                    a += G[i, k] * P[k, j]
                T[i, j] = a
        for i in range(3):                        # P_aa = T G^T
            for j in range(3):
                a = 0.0
                for k in range(3):
                    a += T[i, k] * G[j, k]
                P[i, j] = a
        for j in range(3, N_ERR):                 # P_ab = G P_ab, P_av = G P_av
            c0, c1, c2 = P[0, j], P[1, j], P[2, j]
            for i in range(3):
                P[i, j] = G[i, 0] * c0 + G[i, 1] * c1 + G[i, 2] * c2
                P[j, i] = P[i, j]
    for k in range(N_ERR):
        st[DX + k] = 0.0


@njit
def gated_rows(st, mx, pr, n_rows, nus, hs, r_gate, r_upd, gate, consider) -> float:
    """Robust update of the rows: their joint NIS with the single-sample variance r_gate is
    tested against the gate (returns it, nothing applied, if beyond); below the gate the
    sequential update with r_upd is committed, with Huber weighting (r_upd scaled by
    sqrt(nis / n) / k once the normalised innovation exceeds k) so that one large residual
    moves the state by a bounded step. Returns the NIS; negative if applied. ``consider``: see
    :func:`scalar_update`."""
    Ps = mx[MAT_P_TRIAL]
    dxs = st[DX_TRIAL:DX_TRIAL + N_ERR]
    ph = st[PH:PH + N_ERR]
    begin_gated(st, mx)
    nis = 0.0
    for i in range(n_rows):
        nis += scalar_update(Ps, dxs, hs[i], nus[i], r_gate, ph, consider)
    if nis > gate:
        return nis
    k = pr[PR_HUBER_K]
    norm = math.sqrt(nis / n_rows)
    r = r_upd * (norm / k if norm > k else 1.0)
    if r != r_gate:
        begin_gated(st, mx)
        for i in range(n_rows):
            scalar_update(Ps, dxs, hs[i], nus[i], r, ph, consider)
    commit_gated(st, mx, pr)
    return -1.0 - nis


@njit
def rejected_too_long(xi, slot, t, pr) -> bool:
    """Track a run of gate rejections; True once it lasted recovery_s (then restart the run)."""
    if xi[slot] <= 0:
        xi[slot] = t
        return False
    if (t - xi[slot]) * 1e-9 >= pr[PR_RECOVERY]:
        xi[slot] = 0
        return True
    return False


@njit
def yaw_rotate(st, mx, dyaw):
    """q <- qz(dyaw) q: changes the Euler yaw by dyaw, keeps pitch and roll. The tilt errors
    (north, east) turn with the attitude, so that the body's pitch/roll uncertainty is kept
    (leveled: the tilt variance stays on the pitch axis Rz(yaw) e_y); so does the velocity,
    which was integrated in the heading now corrected."""
    P = mx[MAT_P]
    c, s = math.cos(dyaw), math.sin(dyaw)
    for a in (0, ERR_VEL):                    # the horizontal pairs (tilt; velocity)
        for j in range(N_ERR):                # rows: P <- R P
            a0, a1 = P[a, j], P[a + 1, j]
            P[a, j] = c * a0 - s * a1
            P[a + 1, j] = s * a0 + c * a1
        for i in range(N_ERR):                # columns: P <- P R^T
            a0, a1 = P[i, a], P[i, a + 1]
            P[i, a] = c * a0 - s * a1
            P[i, a + 1] = s * a0 + c * a1
    vn, ve = st[VEL], st[VEL + 1]
    st[VEL] = c * vn - s * ve
    st[VEL + 1] = s * vn + c * ve
    q = st[QUAT:QUAT + 4]
    v = st[VEC_TMP:VEC_TMP + 3]
    dq = st[QUAT_TMP:QUAT_TMP + 4]
    tmp = st[QUAT_TMP2:QUAT_TMP2 + 4]
    v[0] = 0.0
    v[1] = 0.0
    v[2] = dyaw
    quat_from_rotvec(v, dq)
    quat_mul(dq, q, tmp)
    quat_normalize(tmp, q)


# ---- measurement timing -------------------------------------------------------------------------

@njit
def sample_interval(xi, slot, t) -> float:
    """Seconds since the previous sample of this sensor (the nominal gyro interval for the
    first one); records t."""
    last = xi[slot]
    xi[slot] = t
    if last <= 0 or t <= last:
        return 1.0 / 265.0
    return (t - last) * 1e-9


@njit
def correlated_var(sigma, corr_s, dt):
    """Per-sample variance that gives a first-order Gauss-Markov error of the given sigma and
    correlation time the same low-frequency power when treated as white: sigma^2 * 2 tau / dt."""
    k = 2.0 * corr_s / dt
    return sigma * sigma * (k if k > 1.0 else 1.0)
