"""Zero-rate update (ZARU) of the gyro bias while the platform is static, and the static test.

Static: the averaged bias-corrected rate and the averaged ``| |f| - g |`` stay below
``static_rate_rps`` / ``static_acc_mps2`` for ``static_min_s``. While static the bias is updated
with a zero-rate measurement, NIS-gated, by default (``zaru = "startup"``) only until the first
GNSS yaw (core.attitude.step decides when).
"""

from __future__ import annotations

import math

from numba import njit

from core.attitude.layout import (BIAS, CNT_ZARU, CNT_ZARU_REJECTED, FLAG_STATIC, FLAGS, MAT_H,
                                  N_ERR, STILL_ACC, STILL_RATE, T_STILL_NS, VEC_TMP)
from core.attitude.params import (FIRST_GYRO_AXIS, PR_ACC_GATE, PR_GRAVITY, PR_GYRO_NOISE,
                                  PR_SETUP, PR_STATIC_ACC, PR_STATIC_MIN, PR_STATIC_RATE,
                                  PR_STATIC_WINDOW, PR_ZARU_NOISE, SETUP_FULL, SETUP_YAW_ONLY)
from core.attitude.record import AID_ZARU
from core.attitude.update import gated_rows


@njit
def static_test(st, mx, xi, pr, g, f, dt, t) -> bool:
    """Update the averaged rate and | |f| - g |; True once both stayed below their thresholds
    for static_min_s (sets FLAG_STATIC)."""
    setup = int(pr[PR_SETUP])
    first = FIRST_GYRO_AXIS[setup]
    a = dt / pr[PR_STATIC_WINDOW]
    if a > 1.0:
        a = 1.0
    wn2 = 0.0
    for i in range(3):
        if i >= first:
            st[STILL_RATE + i] += a * ((g[i] - st[BIAS + i]) - st[STILL_RATE + i])
            wn2 += st[STILL_RATE + i] * st[STILL_RATE + i]
    still = math.sqrt(wn2) < pr[PR_STATIC_RATE]
    if setup != SETUP_YAW_ONLY:
        if math.isfinite(f[0]) and math.isfinite(f[2]):
            fy2 = f[1] * f[1] if (setup == SETUP_FULL and math.isfinite(f[1])) else 0.0
            dev = abs(math.sqrt(f[0] * f[0] + fy2 + f[2] * f[2]) - pr[PR_GRAVITY])
            st[STILL_ACC] += a * (dev - st[STILL_ACC])
        still = still and st[STILL_ACC] < pr[PR_STATIC_ACC]
    if not still:
        xi[T_STILL_NS] = -1
        xi[FLAGS] &= ~FLAG_STATIC
        return False
    if xi[T_STILL_NS] < 0:
        xi[T_STILL_NS] = t
    if (t - xi[T_STILL_NS]) * 1e-9 >= pr[PR_STATIC_MIN]:
        xi[FLAGS] |= FLAG_STATIC
        return True
    return False


@njit
def zaru_update(st, mx, xi, pr, g, dt) -> int:
    """Zero-rate update while static: w_meas - b_hat = -db + n (H = -e_bias), all present axes
    jointly NIS-gated so that the first samples of a slow start of motion (still inside the
    static detector's averaging window) do not leak into the bias."""
    setup = int(pr[PR_SETUP])
    first = FIRST_GYRO_AXIS[setup]
    r = pr[PR_GYRO_NOISE] * pr[PR_GYRO_NOISE] / dt + pr[PR_ZARU_NOISE] * pr[PR_ZARU_NOISE]
    hs = mx[MAT_H]
    nus = st[VEC_TMP:VEC_TMP + 3]
    n = 0
    for i in range(first, 3):
        for k in range(N_ERR):
            hs[n, k] = 0.0
        hs[n, 3 + i] = -1.0
        nus[n] = g[i] - st[BIAS + i]
        n += 1
    if gated_rows(st, mx, pr, n, nus, hs, r, r, pr[PR_ACC_GATE], 0) >= 0.0:
        xi[CNT_ZARU_REJECTED] += 1
        return 0
    xi[CNT_ZARU] += 1
    return AID_ZARU
