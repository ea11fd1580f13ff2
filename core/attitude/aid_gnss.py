"""GNSS yaw and pitch, and an external magnetometer yaw, as scalar Euler-angle measurements.

``yaw = atan2(r_e, r_n)`` and ``pitch = asin(r_u / |r|)`` of the baseline are the body-x
azimuth and elevation, i.e. the ZYX yaw and pitch; ``H`` = the row of
``core.rotation.euler_error_jacobian``. The first GNSS yaw (or one after ``gnss_reset_after``
consecutive rejections) resets the yaw, PX4-EKF2 style. An external (calibrated) magnetometer
yaw (``AttitudeFilter.fuse_mag_yaw``) uses the same path with its own gate and counters. Both
arrive late and are fused at their own time through core.attitude.history.
"""

from __future__ import annotations

import math

from numba import njit

from core.attitude.layout import (CNT_GNSS_PITCH_USED, CNT_GNSS_REJECTED, CNT_GNSS_YAW_USED,
                                  CNT_MAG_YAW_REJECTED, CNT_MAG_YAW_USED, CNT_YAW_RESETS, DX,
                                  EVENT_GNSS, EVENT_INFLATE, EVENT_RESET_GNSS, EVENT_RESET_MAG,
                                  FLAG_GNSS, FLAG_YAW, FLAGS, GNSS_REJECT_RUN, MAT_C, MAT_H, MAT_P,
                                  N_ERR, PH, QUAT, T_GNSS_NS, T_MAG_NS)
from core.attitude.params import (PR_GNSS_GATE, PR_GNSS_RESET_AFTER, PR_MAG_GATE, PR_SETUP,
                                  SETUP_YAW_ONLY)
from core.attitude.record import (FUSE_NOT_USED, FUSE_PITCH, FUSE_REJECTED, FUSE_RESET,
                                  FUSE_YAW)
from core.attitude.update import inflate_tilt, inject, reset_yaw_cov, scalar_update, yaw_rotate
from core.rotation import quat_to_dcm, quat_to_euler, wrap_pi


@njit
def reset_or_inflate(st, mx, xi, pr, kind, z, t) -> int:
    """A yaw reset to a validated yaw (``EVENT_RESET_GNSS`` / ``EVENT_RESET_MAG``: z = yaw,
    variance) or added attitude variance (``EVENT_INFLATE``: z = yaw variance, -, tilt variance):
    the aiding switch's answers to a gyro fault (core.aiding_switch)."""
    P = mx[MAT_P]
    if kind == EVENT_INFLATE:
        if z[1] > 0.0:
            P[2, 2] += z[1]
        if z[3] > 0.0:
            inflate_tilt(st, mx, pr, z[3])
        return FUSE_NOT_USED
    yaw, _, _ = quat_to_euler(st[QUAT:QUAT + 4])
    yaw_rotate(st, mx, wrap_pi(z[0] - yaw))
    reset_yaw_cov(st, mx, z[1])
    quat_to_dcm(st[QUAT:QUAT + 4], mx[MAT_C])
    xi[FLAGS] |= FLAG_YAW
    xi[CNT_YAW_RESETS] += 1
    if kind == EVENT_RESET_GNSS:
        xi[T_GNSS_NS] = t
        xi[FLAGS] |= FLAG_GNSS
        xi[GNSS_REJECT_RUN] = 0
    else:
        xi[T_MAG_NS] = t
    return FUSE_YAW | FUSE_RESET


@njit
def fuse_yaw_pitch(st, mx, xi, pr, kind, z, t) -> int:
    """GNSS yaw/pitch (kind 0) or external magnetometer yaw (kind 1) at the current state; the
    other kinds (resets, added variance) go to :func:`reset_or_inflate`."""
    if kind >= EVENT_RESET_GNSS:
        return reset_or_inflate(st, mx, xi, pr, kind, z, t)
    setup = int(pr[PR_SETUP])
    q = st[QUAT:QUAT + 4]
    P = mx[MAT_P]
    yaw, pitch, roll = quat_to_euler(q)
    status = 0
    yaw_m, var_y, pitch_m, var_p = z[0], z[1], z[2], z[3]
    dx = st[DX:DX + N_ERR]
    h = mx[MAT_H, 0]
    ph = st[PH:PH + N_ERR]
    changed = False
    if math.isfinite(yaw_m) and math.isfinite(var_y) and var_y > 0.0:
        nu = wrap_pi(yaw_m - yaw)
        if not (xi[FLAGS] & FLAG_YAW):
            yaw_rotate(st, mx, nu)
            reset_yaw_cov(st, mx, var_y)
            xi[FLAGS] |= FLAG_YAW
            xi[CNT_YAW_RESETS] += 1
            status |= FUSE_YAW | FUSE_RESET
        else:
            cy, sy, tp = math.cos(yaw), math.sin(yaw), math.tan(pitch)
            for k in range(N_ERR):
                h[k] = 0.0
            h[0], h[1], h[2] = tp * cy, tp * sy, 1.0        # d yaw / d psi
            s = var_y
            for i in range(3):
                for j in range(3):
                    s += h[i] * P[i, j] * h[j]
            gate = pr[PR_GNSS_GATE] if kind == EVENT_GNSS else pr[PR_MAG_GATE]
            if nu * nu / s > gate:
                if kind == EVENT_GNSS:
                    xi[GNSS_REJECT_RUN] += 1
                    if xi[GNSS_REJECT_RUN] >= pr[PR_GNSS_RESET_AFTER]:
                        # the GNSS keeps disagreeing: trust it (PX4-EKF2 style yaw reset)
                        yaw_rotate(st, mx, nu)
                        reset_yaw_cov(st, mx, var_y)
                        xi[CNT_YAW_RESETS] += 1
                        xi[GNSS_REJECT_RUN] = 0
                        status |= FUSE_YAW | FUSE_RESET
                    else:
                        xi[CNT_GNSS_REJECTED] += 1
                        status |= FUSE_REJECTED
                else:
                    xi[CNT_MAG_YAW_REJECTED] += 1
                    status |= FUSE_REJECTED
            else:
                scalar_update(P, dx, h, nu, var_y, ph, 0)
                changed = True
                status |= FUSE_YAW
                if kind == EVENT_GNSS:
                    xi[GNSS_REJECT_RUN] = 0
        if status & FUSE_YAW:
            if kind == EVENT_GNSS:
                xi[CNT_GNSS_YAW_USED] += 1
                xi[T_GNSS_NS] = t
                xi[FLAGS] |= FLAG_GNSS
            else:
                xi[CNT_MAG_YAW_USED] += 1
                xi[T_MAG_NS] = t
    if kind == EVENT_GNSS and math.isfinite(pitch_m) and math.isfinite(var_p) and var_p > 0.0:
        if setup == SETUP_YAW_ONLY:
            status |= FUSE_NOT_USED
        else:
            if status & FUSE_RESET:                 # the yaw was just reset: linearise there
                yaw, pitch, roll = quat_to_euler(q)
            cy, sy = math.cos(yaw), math.sin(yaw)
            for k in range(N_ERR):
                h[k] = 0.0
            h[0], h[1] = -sy, cy                    # d pitch / d psi
            s = var_p
            for i in range(2):
                for j in range(2):
                    s += h[i] * P[i, j] * h[j]
            nu = pitch_m - pitch
            if nu * nu / s > pr[PR_GNSS_GATE]:
                status |= FUSE_REJECTED
                xi[CNT_GNSS_REJECTED] += 1
            else:
                scalar_update(P, dx, h, nu, var_p, ph, 0)
                changed = True
                status |= FUSE_PITCH
                xi[CNT_GNSS_PITCH_USED] += 1
    if changed:
        inject(st, mx, pr)
        quat_to_dcm(q, mx[MAT_C])
    return status
