"""The filter's output record (``ATTITUDE_DTYPE``), its status bits, and the kernel that fills it.

Every field of the record is 8 bytes, so the kernel writes floats and integers through two views
of one buffer (``of`` float64, ``oi`` int64); ``OUT_*`` are the fields' positions in those views,
taken from the dtype itself.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from core.attitude.layout import AID_BITS, BIAS, MAT_P, QUAT, T_GNSS_NS, T_GYRO_NS, T_MAG_NS
from core.attitude.params import FIRST_GYRO_AXIS, PR_SETUP, SETUP_FULL, SETUP_YAW_ONLY
from core.rotation import quat_to_euler

ATTITUDE_DTYPE = np.dtype([
    ("t_ns", np.int64),                 # time of the gyro sample this output belongs to
    ("yaw_rad", np.float64),            # [0, 2 pi), clockwise from true north
    ("pitch_rad", np.float64),          # NaN in yaw_only
    ("roll_rad", np.float64),           # NaN unless setup = full
    ("sigma_yaw_rad", np.float64),      # 1 sigma from the covariance
    ("sigma_pitch_rad", np.float64),
    ("sigma_roll_rad", np.float64),
    ("gyro_bias_rps", np.float64, 3),   # NaN on axes the set-up does not have
    ("quat", np.float64, 4),            # q_nb [w, x, y, z]
    ("aid", np.int64),                  # AID_* bits of this step
    ("t_last_gnss_ns", np.int64),       # last fused GNSS yaw (-1: never)
    ("t_last_mag_ns", np.int64),        # last fused magnetometer yaw (field or external; -1: never)
])
OUT_WIDTH = ATTITUDE_DTYPE.itemsize // 8


def _position(field: str) -> int:
    return ATTITUDE_DTYPE.fields[field][1] // 8


OUT_T = _position("t_ns")
OUT_YAW = _position("yaw_rad")
OUT_PITCH = _position("pitch_rad")
OUT_ROLL = _position("roll_rad")
OUT_SIGMA_YAW = _position("sigma_yaw_rad")
OUT_SIGMA_PITCH = _position("sigma_pitch_rad")
OUT_SIGMA_ROLL = _position("sigma_roll_rad")
OUT_BIAS = _position("gyro_bias_rps")
OUT_QUAT = _position("quat")
OUT_AID = _position("aid")
OUT_T_GNSS = _position("t_last_gnss_ns")
OUT_T_MAG = _position("t_last_mag_ns")

# aiding bits (ATTITUDE_DTYPE.aid)
AID_ACC = 1 << 0            # accelerometer update applied
AID_MAG = 1 << 1            # magnetometer yaw update applied (field sample)
AID_GNSS_YAW = 1 << 2       # GNSS yaw fused (at its own time, reported on the next step)
AID_GNSS_PITCH = 1 << 3
AID_MAG_YAW = 1 << 4        # external magnetometer yaw fused
AID_ZARU = 1 << 5           # zero-rate update
AID_ACC_REJECTED = 1 << 6
AID_MAG_REJECTED = 1 << 7   # disturbance (magnitude, dip) or gate
AID_ACC_DEWEIGHTED = 1 << 8
AID_STATIC = 1 << 9
AID_GAP = 1 << 10           # the interval before this sample was a gap
AID_TILT_ALIGNED = 1 << 11
AID_YAW_ALIGNED = 1 << 12

# fuse_gnss / fuse_mag_yaw status bits
FUSE_YAW = 1 << 0
FUSE_PITCH = 1 << 1
FUSE_REJECTED = 1 << 2
FUSE_RESET = 1 << 3         # yaw was reset to the measurement (first one, or after rejections)
FUSE_TOO_OLD = 1 << 4
FUSE_FUTURE = 1 << 5
FUSE_NOT_READY = 1 << 6     # no gyro sample yet
FUSE_NOT_USED = 1 << 7      # e.g. pitch in yaw_only


@njit
def write_output(st, mx, xi, pr, of, oi):
    setup = int(pr[PR_SETUP])
    q = st[QUAT:QUAT + 4]
    P = mx[MAT_P]
    yaw, pitch, roll = quat_to_euler(q)
    cy, sy, cp, tp = math.cos(yaw), math.sin(yaw), math.cos(pitch), math.tan(pitch)
    # Euler covariance J P_aa J^T (core.rotation.euler_error_jacobian, written out)
    j0 = (tp * cy, tp * sy, 1.0)
    j1 = (-sy, cy, 0.0)
    j2 = (cy / cp, sy / cp, 0.0)
    vy = 0.0
    vp = 0.0
    vr = 0.0
    for i in range(3):
        for j in range(3):
            vy += j0[i] * P[i, j] * j0[j]
            vp += j1[i] * P[i, j] * j1[j]
            vr += j2[i] * P[i, j] * j2[j]
    nan = math.nan
    oi[OUT_T] = xi[T_GYRO_NS]
    of[OUT_YAW] = yaw
    of[OUT_SIGMA_YAW] = math.sqrt(max(vy, 0.0))
    if setup == SETUP_YAW_ONLY:
        of[OUT_PITCH] = nan
        of[OUT_SIGMA_PITCH] = nan
    else:
        of[OUT_PITCH] = pitch
        of[OUT_SIGMA_PITCH] = math.sqrt(max(vp, 0.0))
    if setup == SETUP_FULL:
        of[OUT_ROLL] = roll
        of[OUT_SIGMA_ROLL] = math.sqrt(max(vr, 0.0))
    else:
        of[OUT_ROLL] = nan
        of[OUT_SIGMA_ROLL] = nan
    first = FIRST_GYRO_AXIS[setup]
    for i in range(3):
        of[OUT_BIAS + i] = st[BIAS + i] if i >= first else nan
    for i in range(4):
        of[OUT_QUAT + i] = q[i]
    oi[OUT_AID] = xi[AID_BITS]
    oi[OUT_T_GNSS] = xi[T_GNSS_NS]
    oi[OUT_T_MAG] = xi[T_MAG_NS]
