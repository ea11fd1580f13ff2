"""One gyro sample through the filter: propagation, then each aiding source in a fixed order.

The order is part of the filter's definition (a change changes every output): propagate to the
sample's time, rate dynamics (for the accelerometer's lever-arm term), accelerometer,
magnetometer, static test and zero-rate update; C_b^n is recomputed after every update that may
have moved the attitude. GNSS and external magnetometer yaws are not fused here but at their own
time by core.attitude.history.
"""

from __future__ import annotations

import math

from numba import njit

from core.attitude.aid_accelerometer import acc_update
from core.attitude.aid_magnetometer import mag_update
from core.attitude.aid_zero_rate import static_test, zaru_update
from core.attitude.layout import (CNT_BAD_GYRO, CNT_BAD_TIME, CNT_GAPS, CNT_STEPS, FLAG_GNSS,
                                  FLAG_TILT, FLAG_TIME, FLAG_YAW, FLAGS, MAT_C, QUAT, T_GYRO_NS)
from core.attitude.params import (FIRST_GYRO_AXIS, PR_GAP_RATE_SIGMA, PR_MAX_DT, PR_SETUP,
                                  PR_ZARU_MODE, ZARU_ALWAYS, ZARU_STARTUP)
from core.attitude.propagation import propagate, rate_dynamics
from core.attitude.record import AID_GAP, AID_STATIC, AID_TILT_ALIGNED, AID_YAW_ALIGNED
from core.rotation import quat_to_dcm


@njit
def step_core(st, mx, xi, pr, g, f, m, t) -> int:
    """One gyro sample at time t (ns) with the accelerometer / magnetometer samples that came
    with it (NaN = none). Returns the AID_* bits, or -1 if the sample was refused."""
    setup = int(pr[PR_SETUP])
    first = FIRST_GYRO_AXIS[setup]
    for i in range(first, 3):
        if not math.isfinite(g[i]):
            xi[CNT_BAD_GYRO] += 1
            return -1
    aid = 0
    if xi[FLAGS] & FLAG_TIME:
        if t <= xi[T_GYRO_NS]:
            xi[CNT_BAD_TIME] += 1
            return -1
        dt = (t - xi[T_GYRO_NS]) * 1e-9
        gap_var = 0.0
        if dt > pr[PR_MAX_DT]:
            xi[CNT_GAPS] += 1
            aid |= AID_GAP
            gap_var = (pr[PR_GAP_RATE_SIGMA] * dt) ** 2
        propagate(st, mx, pr, g, dt, gap_var)
    else:
        dt = 1.0 / 265.0
        xi[FLAGS] |= FLAG_TIME
        quat_to_dcm(st[QUAT:QUAT + 4], mx[MAT_C])
    xi[T_GYRO_NS] = t
    xi[CNT_STEPS] += 1
    rate_dynamics(st, mx, pr, g, dt)
    aid |= acc_update(st, mx, xi, pr, f, t)
    quat_to_dcm(st[QUAT:QUAT + 4], mx[MAT_C])
    aid |= mag_update(st, mx, xi, pr, m, t)
    quat_to_dcm(st[QUAT:QUAT + 4], mx[MAT_C])
    if static_test(st, mx, xi, pr, g, f, dt, t):
        aid |= AID_STATIC
        mode = int(pr[PR_ZARU_MODE])
        if mode == ZARU_ALWAYS or (mode == ZARU_STARTUP and not (xi[FLAGS] & FLAG_GNSS)):
            aid |= zaru_update(st, mx, xi, pr, g, dt)
            quat_to_dcm(st[QUAT:QUAT + 4], mx[MAT_C])
    if xi[FLAGS] & FLAG_TILT:
        aid |= AID_TILT_ALIGNED
    if xi[FLAGS] & FLAG_YAW:
        aid |= AID_YAW_ALIGNED
    return aid
