"""Magnetometer aiding of the yaw, paper eqs. (19)-(22).

With an isotropic R the rank-one model of eq. (22), ``C_hat^T (h_e, -h_n, 0)^T gamma``, is
equivalent to a scalar measurement of gamma whose residual is the angle, in the horizontal
plane, from the measured field (rotated to NED with the filter's roll/pitch) to the reference
field h^n of eq. (19). We evaluate that angle with atan2 so the update is right for large errors
too, and use it only for gamma (yaw only, as the paper does). Its error: white noise / H plus a
correlated heading deviation (calibration residual; sample-time uncertainty times the rate).
Rejected when the field magnitude or dip differs from the reference (magnetic disturbance),
counted. The first accepted sample sets the yaw. An external (calibrated) magnetometer yaw is a
different source: core.attitude.aid_gnss.
"""

from __future__ import annotations

import math

from numba import njit

from core.attitude.layout import (CNT_MAG_NO_REFERENCE, CNT_MAG_RECOVERIES, CNT_MAG_REJECTED_DIP,
                                  CNT_MAG_REJECTED_GATE, CNT_MAG_REJECTED_NORM, CNT_MAG_USED, N_ERR,
                                  FLAG_TILT, FLAG_YAW, FLAGS, MAG_REF, MAG_REF_DIP, MAG_REF_F,
                                  MAG_REF_H, MAT_C, MAT_H, MAT_P, RATE_DYN, T_MAG_NS,
                                  T_MAG_REJECT_RUN_NS, T_MAG_SAMPLE_NS, VEC_TMP)
from core.attitude.params import (PR_MAG_DEV_CORR, PR_MAG_DEV_SIGMA, PR_MAG_DIP_TOL, PR_MAG_GATE,
                                  PR_MAG_NOISE, PR_MAG_NORM_TOL, PR_MAG_ON, PR_MAG_TIME_SIGMA,
                                  PR_SETUP, SETUP_YAW_ONLY)
from core.attitude.record import AID_MAG, AID_MAG_REJECTED
from core.attitude.update import (correlated_var, gated_rows, rejected_too_long, reset_yaw_cov,
                                  sample_interval, yaw_rotate)


CONSIDER_TILT = 0b11    # alpha, beta: the heading measured depends on the tilt, but the
#                         magnetometer does not move it (yaw only, as in the paper)


@njit
def mag_update(st, mx, xi, pr, m, t) -> int:
    """Eq. (22), yaw only, with magnitude and dip disturbance checks."""
    if pr[PR_MAG_ON] == 0.0:
        return 0
    if not (math.isfinite(m[0]) and math.isfinite(m[1]) and math.isfinite(m[2])):
        return 0
    setup = int(pr[PR_SETUP])
    dt = sample_interval(xi, T_MAG_SAMPLE_NS, t)
    if setup != SETUP_YAW_ONLY and not (xi[FLAGS] & FLAG_TILT):
        return 0                                   # tilt compensation needs roll/pitch first
    if st[MAG_REF_F] <= 0.0:
        xi[CNT_MAG_NO_REFERENCE] += 1
        return 0
    C = mx[MAT_C]
    mn = C[0, 0] * m[0] + C[0, 1] * m[1] + C[0, 2] * m[2]     # measured field in NED
    me = C[1, 0] * m[0] + C[1, 1] * m[1] + C[1, 2] * m[2]
    md = C[2, 0] * m[0] + C[2, 1] * m[1] + C[2, 2] * m[2]
    fm = math.sqrt(mn * mn + me * me + md * md)
    if abs(fm - st[MAG_REF_F]) > pr[PR_MAG_NORM_TOL] * st[MAG_REF_F]:
        xi[CNT_MAG_REJECTED_NORM] += 1
        return AID_MAG_REJECTED
    if setup != SETUP_YAW_ONLY:
        dip = math.atan2(md, math.sqrt(mn * mn + me * me))
        if abs(dip - st[MAG_REF_DIP]) > pr[PR_MAG_DIP_TOL]:
            xi[CNT_MAG_REJECTED_DIP] += 1
            return AID_MAG_REJECTED
    hn, he = st[MAG_REF], st[MAG_REF + 1]
    nu = math.atan2(he * mn - hn * me, hn * mn + he * me)    # = gamma (eq. 22 as an angle)
    sig_w = pr[PR_MAG_NOISE] / st[MAG_REF_H]
    # deviation: calibration residual plus the heading change within the magnetometer's
    # sample-time uncertainty relative to the gyro (|w| * dt_m)
    sig_t = pr[PR_MAG_TIME_SIGMA] * math.sqrt(st[RATE_DYN])                 # ~ |w| dt_m (|dw/dt| small here)
    sig_dev2 = pr[PR_MAG_DEV_SIGMA] * pr[PR_MAG_DEV_SIGMA] + sig_t * sig_t
    r_gate = sig_w * sig_w + sig_dev2                           # one sample: noise + deviation
    if not (xi[FLAGS] & FLAG_YAW):
        yaw_rotate(st, mx, nu)
        reset_yaw_cov(st, mx, r_gate)
        xi[FLAGS] |= FLAG_YAW
        xi[T_MAG_NS] = t
        xi[CNT_MAG_USED] += 1
        return AID_MAG
    r_upd = sig_w * sig_w + correlated_var(math.sqrt(sig_dev2), pr[PR_MAG_DEV_CORR], dt)
    hs = mx[MAT_H]
    for k in range(N_ERR):
        hs[0, k] = 0.0
    hs[0, 2] = 1.0
    hd2 = st[MAG_REF + 2] / (st[MAG_REF_H] * st[MAG_REF_H])
    hs[0, 0] = -hd2 * hn
    hs[0, 1] = -hd2 * he
    nus = st[VEC_TMP:VEC_TMP + 1]
    nus[0] = nu
    if gated_rows(st, mx, pr, 1, nus, hs, r_gate, r_upd, pr[PR_MAG_GATE], CONSIDER_TILT) >= 0.0:
        if not rejected_too_long(xi, T_MAG_REJECT_RUN_NS, t, pr):
            xi[CNT_MAG_REJECTED_GATE] += 1
            return AID_MAG_REJECTED
        # recovery: a field that passes the magnitude and dip checks has disagreed with the
        # yaw for recovery_s -- the yaw drifted; open its variance and accept
        P = mx[MAT_P]
        P[2, 2] += nu * nu
        gated_rows(st, mx, pr, 1, nus, hs, r_gate, r_upd, 1e300, CONSIDER_TILT)
        xi[CNT_MAG_RECOVERIES] += 1
    xi[T_MAG_REJECT_RUN_NS] = 0
    xi[T_MAG_NS] = t
    xi[CNT_MAG_USED] += 1
    return AID_MAG
