"""Late measurements: the state history and its re-propagation (save, restore, replay).

The GNSS fix arrives hundreds of ms after its epoch. Every step stores its inputs and the state
after it in a fixed ring (``history_s``; rows laid out in core.attitude.layout). A measurement
for time t is applied to the stored state of the last step at or before t; the following steps
are then re-run from their stored inputs, replaying the other measurements that had been fused
in that window. The result is identical to fusing the measurement at its own time (tested bit
for bit), costs ~100 re-run steps once per second and, unlike a PX4-EKF2 delayed horizon, needs
no output predictor: the published attitude is always the filter's own at the newest gyro
sample.
"""

from __future__ import annotations

from numba import njit

from core.attitude.aid_gnss import fuse_yaw_pitch
from core.attitude.layout import (AID_BITS, CNT_GNSS_FUTURE, CNT_GNSS_TOO_OLD,
                                  CNT_HISTORY_EVENT_OVERFLOW, EVENT_GNSS, EVENT_RESET_GNSS, EVENT_WIDTH,
                                  EVENTS_PER_STEP, HIST_EVENTS, HIST_INPUTS, HIST_N_EVENTS, HIST_P,
                                  MAT_C, MAT_P, N_ACCEPTED, N_ERR, N_FLOAT_SNAP, N_INT_SNAP, PENDING_AID,
                                  QUAT, T_GYRO_NS)
from core.attitude.params import PR_FUTURE_TOL
from core.attitude.record import (AID_GNSS_PITCH, AID_GNSS_YAW, AID_MAG_YAW, FUSE_FUTURE,
                                  FUSE_NOT_READY, FUSE_PITCH, FUSE_TOO_OLD, FUSE_YAW, OUT_T,
                                  write_output)
from core.attitude.step import step_core
from core.rotation import quat_to_dcm


@njit
def save(st, mx, xi, hf, hi, slot):
    """The state after a step into history row ``slot``."""
    for k in range(N_FLOAT_SNAP):
        hf[slot, k] = st[k]
    P = mx[MAT_P]
    for i in range(N_ERR):
        for j in range(N_ERR):
            hf[slot, HIST_P + N_ERR * i + j] = P[i, j]
    for k in range(N_INT_SNAP):
        hi[slot, k] = xi[k]


@njit
def restore(st, mx, xi, hf, hi, slot):
    """The state after the step of history row ``slot`` back into (st, mx, xi)."""
    for k in range(N_FLOAT_SNAP):
        st[k] = hf[slot, k]
    P = mx[MAT_P]
    for i in range(N_ERR):
        for j in range(N_ERR):
            P[i, j] = hf[slot, HIST_P + N_ERR * i + j]
    for k in range(N_INT_SNAP):
        xi[k] = hi[slot, k]


@njit
def step_with_history(st, mx, xi, pr, hf, hi, g, f, m, t) -> int:
    """One gyro sample (core.attitude.step), then its inputs and the state after it into the
    next history row. Returns the AID_* bits (with those of measurements fused since the last
    step), or -1 if the sample was refused."""
    aid = step_core(st, mx, xi, pr, g, f, m, t)
    if aid < 0:
        return aid
    aid |= xi[PENDING_AID]
    xi[PENDING_AID] = 0
    xi[AID_BITS] = aid
    slot = (xi[N_ACCEPTED]) % hf.shape[0]
    xi[N_ACCEPTED] += 1
    save(st, mx, xi, hf, hi, slot)
    for i in range(3):
        hf[slot, HIST_INPUTS + i] = g[i]
        hf[slot, HIST_INPUTS + 3 + i] = f[i]
        hf[slot, HIST_INPUTS + 6 + i] = m[i]
    hi[slot, HIST_N_EVENTS] = 0
    return aid


@njit
def step_sample(st, mx, xi, pr, hf, hi, g, f, m, t, of, oi) -> int:
    """One gyro sample through the filter, into the history, output into (of, oi)."""
    aid = step_with_history(st, mx, xi, pr, hf, hi, g, f, m, t)
    if aid >= 0:
        write_output(st, mx, xi, pr, of, oi)
    return aid


@njit
def run_samples(st, mx, xi, pr, hf, hi, T, G, A, M, of, oi) -> int:
    """Batch of samples (offline replay); rows of a refused sample keep t_ns = -1."""
    n = 0
    for k in range(T.shape[0]):
        aid = step_with_history(st, mx, xi, pr, hf, hi, G[k], A[k], M[k], T[k])
        if aid >= 0:
            write_output(st, mx, xi, pr, of[k], oi[k])
            n += 1
        else:
            oi[k, OUT_T] = -1
    return n


@njit
def fuse_delayed(st, mx, xi, pr, hf, hi, t_meas, kind, z) -> int:
    """Fuse a yaw(/pitch) measurement taken at t_meas: at the last stored step at or before
    t_meas, then re-run the later steps from their stored inputs and measurements."""
    n = xi[N_ACCEPTED]
    if n == 0:
        return FUSE_NOT_READY
    hn = hf.shape[0]
    newest = (n - 1) % hn
    t_new = hi[newest, T_GYRO_NS]
    if t_meas > t_new + pr[PR_FUTURE_TOL] * 1e9:
        xi[CNT_GNSS_FUTURE] += 1
        return FUSE_FUTURE
    j = n - 1
    if t_meas < t_new:
        oldest = n - hn if n > hn else 0
        j = -1
        for back in range(n - 1, oldest - 1, -1):
            if hi[back % hn, T_GYRO_NS] <= t_meas:
                j = back
                break
        if j < 0:
            xi[CNT_GNSS_TOO_OLD] += 1
            return FUSE_TOO_OLD
    slot = j % hn
    restore(st, mx, xi, hf, hi, slot)
    quat_to_dcm(st[QUAT:QUAT + 4], mx[MAT_C])
    status = fuse_yaw_pitch(st, mx, xi, pr, kind, z, hi[slot, T_GYRO_NS])
    ne = hi[slot, HIST_N_EVENTS]
    if ne < EVENTS_PER_STEP:
        base = HIST_EVENTS + ne * EVENT_WIDTH
        hf[slot, base] = kind
        for k in range(4):
            hf[slot, base + 2 + k] = z[k]
        hi[slot, HIST_N_EVENTS] = ne + 1
    else:
        xi[CNT_HISTORY_EVENT_OVERFLOW] += 1
    save(st, mx, xi, hf, hi, slot)
    if status & FUSE_YAW:
        xi[PENDING_AID] |= AID_GNSS_YAW if (kind == EVENT_GNSS or kind == EVENT_RESET_GNSS) else AID_MAG_YAW
    if status & FUSE_PITCH:
        xi[PENDING_AID] |= AID_GNSS_PITCH
    # re-propagate j+1 .. n-1 with their inputs and replay their measurements
    for k in range(j + 1, n):
        s = k % hn
        t = hi[s, T_GYRO_NS]
        nev = hi[s, HIST_N_EVENTS]
        aid = step_core(st, mx, xi, pr, hf[s, HIST_INPUTS:HIST_INPUTS + 3],
                        hf[s, HIST_INPUTS + 3:HIST_INPUTS + 6], hf[s, HIST_INPUTS + 6:HIST_INPUTS + 9], t)
        xi[AID_BITS] = aid
        xi[N_ACCEPTED] = k + 1
        for e in range(nev):
            base = HIST_EVENTS + e * EVENT_WIDTH
            fuse_yaw_pitch(st, mx, xi, pr, int(hf[s, base]), hf[s, base + 2:base + 6], t)
        save(st, mx, xi, hf, hi, s)
        hi[s, HIST_N_EVENTS] = nev
    return status
