"""Where everything lives in the filter's arrays: the state layout the kernels index.

The compiled kernels keep the whole filter in a few preallocated arrays (numba passes arrays,
not objects, and the loop must not allocate):

* ``st`` float state. The first :data:`N_FLOAT_SNAP` entries are the filter's state and go into
  the history with every step; the rest is scratch that no step reads before writing.
* ``mx`` N_ERR x N_ERR matrices, the covariance first. The 3x3 ones use the top-left block; all
  are pre-shaped because a numba reshape costs more than the maths.
* ``xi`` integer state: times, flags, run lengths, then the counters (:data:`COUNTERS`). The
  first :data:`N_INT_SNAP` entries go into the history with every step.
* ``hf`` / ``hi`` history rows (core.attitude.history): float row = float state snapshot | P |
  that step's gyro, accelerometer, magnetometer inputs | the measurements fused at that step;
  int row = integer state snapshot | number of those measurements.

Every name below is a module-level int, so numba compiles it as a constant. Blocks are laid
out one after the other by :class:`_Blocks` (no hand-numbered offsets); the error state
``x = (alpha, beta, gamma, db_x, db_y, db_z, dv_n, dv_e)`` indexes P and DX directly: eq. (14)'s
attitude error 0..2 in NED and gyro-bias error 3..5, then the error of the horizontal NED
velocity 6..7 that the accelerometer window aiding carries from window to window
(core.attitude.aid_accelerometer).
"""

from __future__ import annotations


class _Blocks:
    """Consecutive blocks of an array: ``block(n)`` returns the first index of the next n."""

    def __init__(self):
        self.size = 0

    def block(self, n: int = 1) -> int:
        first = self.size
        self.size += n
        return first


# ---- error state x (indexes P, DX) ------------------------------------------------------------
ERR_ATT = 0             # alpha, beta, gamma: attitude error, NED, rad
ERR_BIAS = 3            # db_x, db_y, db_z: gyro-bias error, rad/s
ERR_VEL = 6             # dv_n, dv_e: horizontal velocity error, NED, m/s
N_ERR = 8

# ---- float state st -------------------------------------------------------------------------
_st = _Blocks()
QUAT = _st.block(4)             # nominal attitude q_nb [w, x, y, z]
BIAS = _st.block(3)             # gyro bias estimate b_hat, rad/s
STILL_RATE = _st.block(3)       # averaged (rate - bias), rad/s: static test
STILL_ACC = _st.block()         # averaged | |f| - g |, m/s^2: static test
MAG_REF = _st.block(3)          # reference field h^n, NED, uT
MAG_REF_F = _st.block()         # its total intensity, uT (0: no reference)
MAG_REF_DIP = _st.block()       # its inclination, rad
MAG_REF_H = _st.block()         # its horizontal intensity, uT
RATE_SMOOTHED = _st.block(3)    # bias-corrected rate smoothed over RATE_SMOOTH_S (for dw/dt)
RATE_DYN = _st.block()          # |w|^2 + |dw/dt| of this step (lever-arm accelerations), 1/s^2
WIN_F_SUM = _st.block(3)        # specific force summed in NED over the accelerometer window
WIN_N = _st.block()             # samples in that sum
WIN_F_SQ = _st.block()          # sum of the squared horizontal components
WIN_BIAS_SENS = _st.block(9)    # sum of (t - t_window_start) Phi_ab: bias -> window-mean error
WIN_T = _st.block()             # seconds since the window started
WIN_ANGLE = _st.block()         # angle turned since the window started, rad
RATE_ABS = _st.block()          # |w| of this step, rad/s
VEL = _st.block(2)              # horizontal NED velocity at the end of the last window, m/s
VEL_POWER = _st.block()         # smoothed velocity power (innovation power less HPH^T), m^2/s^2
VEL_NU_PREV = _st.block(2)      # the previous window's velocity innovation, m/s
VEL_LAG_POWER = _st.block()     # smoothed product of consecutive innovations, m^2/s^2
N_FLOAT_SNAP = _st.size         # st[:N_FLOAT_SNAP] is saved with every step
DX = _st.block(N_ERR)           # error-state estimate (zero between updates)
DX_TRIAL = _st.block(N_ERR)     # error-state estimate of a trial (gated) update
PH = _st.block(N_ERR)           # P h of a scalar update
QUAT_TMP = _st.block(4)         # quaternion scratch
QUAT_TMP2 = _st.block(4)
VEC_TMP = _st.block(3)          # 3-vector scratch (rate increments, innovations)
N_FLOAT = _st.size

# ---- matrices mx[k] (N_ERR x N_ERR) ---------------------------------------------------------
_mx = _Blocks()
MAT_P = _mx.block()             # error covariance, in the order of the error state (ERR_*)
MAT_P_TRIAL = _mx.block()       # covariance of a trial (gated) update
MAT_C = _mx.block()             # C_b^n of the nominal attitude (3x3)
MAT_PHI_AA = _mx.block()        # transition attitude <- attitude (3x3)
MAT_PHI_AB = _mx.block()        # transition attitude <- bias (3x3)
MAT_T1 = _mx.block()            # products during propagation and reset (3x3)
MAT_T2 = _mx.block()
MAT_T3 = _mx.block()
MAT_Q_AA = _mx.block()          # process noise of the attitude block (3x3)
MAT_H = _mx.block()             # measurement rows of an update (rows of N_ERR)
N_MAT = _mx.size

# ---- integer state xi -----------------------------------------------------------------------
_xi = _Blocks()
T_GYRO_NS = _xi.block()             # time of the last accepted gyro sample
N_ACCEPTED = _xi.block()            # accepted gyro samples (the history index)
FLAGS = _xi.block()                 # FLAG_* bits
T_STILL_NS = _xi.block()            # time the platform became still (-1: moving)
T_GNSS_NS = _xi.block()             # last fused GNSS yaw (-1: never)
T_MAG_NS = _xi.block()              # last fused magnetometer yaw (-1: never)
AID_BITS = _xi.block()              # AID_* bits of the last step
GNSS_REJECT_RUN = _xi.block()       # consecutive GNSS yaw rejections
T_ACC_SAMPLE_NS = _xi.block()       # last accelerometer sample (0: none yet)
T_MAG_SAMPLE_NS = _xi.block()       # last magnetometer sample (0: none yet)
T_ACC_REJECT_RUN_NS = _xi.block()   # start of the current run of accelerometer gate rejections (0: none)
T_MAG_REJECT_RUN_NS = _xi.block()   # same for the magnetometer
T_WINDOW_START_NS = _xi.block()     # start of the current accelerometer window (0: none)

COUNTERS = ("steps", "gaps", "bad_time", "bad_gyro", "acc_used", "acc_rejected_norm",
            "acc_rejected_gate", "acc_deweighted", "acc_recoveries", "mag_used",
            "mag_rejected_norm", "mag_rejected_dip", "mag_rejected_gate", "mag_recoveries",
            "mag_no_reference", "zaru", "zaru_rejected",
            "gnss_yaw_used", "gnss_pitch_used", "gnss_rejected", "yaw_resets", "mag_yaw_used",
            "mag_yaw_rejected",
            # not part of the state history (events about the history itself):
            "gnss_too_old", "gnss_future", "history_event_overflow")
COUNTER0 = _xi.block(len(COUNTERS))     # xi[COUNTER0 + k] counts COUNTERS[k]


def _counter(name: str) -> int:
    return COUNTER0 + COUNTERS.index(name)


CNT_STEPS = _counter("steps")
CNT_GAPS = _counter("gaps")
CNT_BAD_TIME = _counter("bad_time")
CNT_BAD_GYRO = _counter("bad_gyro")
CNT_ACC_USED = _counter("acc_used")
CNT_ACC_REJECTED_NORM = _counter("acc_rejected_norm")
CNT_ACC_REJECTED_GATE = _counter("acc_rejected_gate")
CNT_ACC_DEWEIGHTED = _counter("acc_deweighted")
CNT_ACC_RECOVERIES = _counter("acc_recoveries")
CNT_MAG_USED = _counter("mag_used")
CNT_MAG_REJECTED_NORM = _counter("mag_rejected_norm")
CNT_MAG_REJECTED_DIP = _counter("mag_rejected_dip")
CNT_MAG_REJECTED_GATE = _counter("mag_rejected_gate")
CNT_MAG_RECOVERIES = _counter("mag_recoveries")
CNT_MAG_NO_REFERENCE = _counter("mag_no_reference")
CNT_ZARU = _counter("zaru")
CNT_ZARU_REJECTED = _counter("zaru_rejected")
CNT_GNSS_YAW_USED = _counter("gnss_yaw_used")
CNT_GNSS_PITCH_USED = _counter("gnss_pitch_used")
CNT_GNSS_REJECTED = _counter("gnss_rejected")
CNT_YAW_RESETS = _counter("yaw_resets")
CNT_MAG_YAW_USED = _counter("mag_yaw_used")
CNT_MAG_YAW_REJECTED = _counter("mag_yaw_rejected")
CNT_GNSS_TOO_OLD = _counter("gnss_too_old")
CNT_GNSS_FUTURE = _counter("gnss_future")
CNT_HISTORY_EVENT_OVERFLOW = _counter("history_event_overflow")
N_INT_SNAP = CNT_GNSS_TOO_OLD       # xi[:N_INT_SNAP] is saved with every step
PENDING_AID = _xi.block()           # AID_* bits of measurements fused since the last step
N_INT = _xi.size

# FLAGS bits
FLAG_TIME = 1       # xi[T_GYRO_NS] valid
FLAG_TILT = 2       # roll/pitch aligned from the accelerometer
FLAG_YAW = 4        # yaw aligned (magnetometer or GNSS)
FLAG_GNSS = 8       # a GNSS yaw has been fused (ends the start-up ZARU)
FLAG_STATIC = 16

# ---- history rows -----------------------------------------------------------------------------
EVENTS_PER_STEP = 4     # measurements that can be replayed at one step
EVENT_WIDTH = 6         # kind, t_ns (as float, unused), yaw, var_yaw, pitch, var_pitch
# event kinds: a GNSS yaw/pitch, an external magnetometer yaw, a yaw reset to a validated GNSS or
# magnetometer yaw (core.aiding_switch), and added attitude variance (yaw, tilt: gyro over-range)
EVENT_GNSS, EVENT_MAG_YAW, EVENT_RESET_GNSS, EVENT_RESET_MAG, EVENT_INFLATE = 0, 1, 2, 3, 4
_hf = _Blocks()
_hf.block(N_FLOAT_SNAP)                 # the float state snapshot
HIST_P = _hf.block(N_ERR * N_ERR)       # P, row-major
HIST_INPUTS = _hf.block(9)              # gyro, accelerometer, magnetometer sample of the step
HIST_EVENTS = _hf.block(EVENTS_PER_STEP * EVENT_WIDTH)
HIST_FLOAT_WIDTH = _hf.size
_hi = _Blocks()
_hi.block(N_INT_SNAP)                   # the integer state snapshot
HIST_N_EVENTS = _hi.block()             # measurements stored at this step
HIST_INT_WIDTH = _hi.size
