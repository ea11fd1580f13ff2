"""Parameters of the attitude filter, its sensor set-ups and their compiled form.

Sensor set-ups (the paper's Table 1), one code path, selected by ``setup``:

* ``full``: x/y/z gyro and accelerometer; outputs yaw, pitch, roll; six states.
* ``leveled``: y/z gyro, x/z accelerometer, roll held at 0 (tripod with a spirit level). The
  platform turns about the local vertical, so with roll = 0 the kinematics are
  ``pitch' = w_y``, ``yaw' = w_z / cos(pitch)``; the attitude error lives in the plane spanned by
  the pitch axis ``a = Rz(yaw) e_y`` and the vertical ``e_d`` and turns with the heading
  (``Phi_aa = a' a^T + e_d e_d^T + dt k e_d a^T``). Four effective states (pitch, yaw, b_y, b_z).
* ``yaw_only``: z gyro only, pitch = roll = 0; two effective states (gamma, db_z), as the paper
  says; no accelerometer aiding.

The 6x6 covariance is kept in every set-up; states a set-up does not have carry zero variance and
no process noise, so they never move. Outputs a set-up cannot observe are NaN.

The kernels read the parameters from a float vector ``pr`` (:func:`param_vector`): entry k is the
:class:`AttitudeParams` field ``PARAM_VECTOR[k]``, the set-up and the two choices coded as numbers.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

from core.params import check

SETUPS = ("full", "leveled", "yaw_only")
SETUP_FULL, SETUP_LEVELED, SETUP_YAW_ONLY = 0, 1, 2     # pr[PR_SETUP]: index into SETUPS
FIRST_GYRO_AXIS = (0, 1, 2)     # by set-up: gyro (and bias) axes first..2 are used (x,y,z / y,z / z)
ZARU_MODES = ("off", "startup", "always")
ZARU_OFF, ZARU_STARTUP, ZARU_ALWAYS = 0, 1, 2           # pr[PR_ZARU_MODE]: index into ZARU_MODES


@dataclass(frozen=True)
class AttitudeParams:
    """Tunables of the attitude filter (TOML section ``[attitude]``).

    Defaults are for the paper's sensors: ADIS16255 gyros (angle random walk ~3.6 deg/sqrt(h),
    in-run bias stability ~0.016 deg/s), SCA3000-D01 accelerometers, HMC5843 magnetometer
    (resolution 0.7 uT). ``analysis/broad_compare.py`` derives its own values for the BROAD IMU
    from that data set's static segments.
    """

    gyro_noise_rps_rthz: float = 1.05e-3        # white rate noise density (ARW)
    gyro_bias_rw_rps_rts: float = 3e-5          # bias random walk
    gyro_bias_init_sigma_rps: float = 0.01      # initial bias uncertainty (1 sigma)
    gyro_rotation_noise_rad_rtrad: float = 0.003  # scale-factor/misalignment errors: attitude
    #                                              random walk per sqrt(radian) turned
    acc_noise_mps2: float = 0.05                # per-sample white noise + vibration (1 sigma)
    acc_lever_m: float = 0.1                    # accelerometer distance from the rotation axes:
    #                                             dynamic sigma += lever * (|w|^2 + |dw/dt|)
    acc_dyn_gain: float = 3.0                   # dynamic sigma += gain * (| |f| - g | - 3 noise)
    acc_dyn_corr_s: float = 0.025               # correlation time of the dynamic accelerations
    acc_window_s: float = 0.25                  # > 0: aid with the specific force integrated in NED
    #                                             over this window into a velocity; 0: every
    #                                             sample (eq. 18 as is)
    acc_velocity_sigma_mps: float = 0.1         # window mode: the platform's horizontal velocity
    #                                             (1 sigma) when it is not measured to be larger
    acc_velocity_corr_s: float = 2.0            # window mode: averaging time of its measured power
    acc_window_tau_s: float = 0.1               # window mode: velocity a window's motion may carry
    #                                             ~ tau * the acceleration spread within it
    acc_bias_mps2: float = 0.03                 # residual accelerometer bias
    acc_reject_mps2: float = 1.0                # skip the update beyond this | |f| - g |
    acc_gate_nis: float = 16.0                  # NIS gate, all axes jointly (also the ZARU gate)
    gravity_mps2: float = 9.80665
    mag_aiding: Literal["field", "off"] = "field"   # eq. (22) from field samples, or off
    mag_noise_ut: float = 0.7                   # per-axis white noise (1 sigma)
    mag_dev_sigma_rad: float = 0.035            # heading deviation (calibration residual, 2 deg)
    mag_dev_corr_s: float = 2.0                 # its correlation time
    mag_time_sigma_s: float = 0.002             # magnetometer sample-time uncertainty vs the gyro
    mag_norm_tol: float = 0.1                   # |  |m| - F_ref | / F_ref above which: disturbed
    mag_dip_tol_rad: float = 0.09               # | dip - dip_ref | above which: disturbed (5 deg)
    mag_gate_nis: float = 16.0
    gnss_gate_nis: float = 25.0
    robust_k: float = 1.345                     # Huber constant on the normalised innovation
    recovery_s: float = 5.0                     # gate rejections this long -> covariance opened
    gnss_reset_after: int = 3                   # consecutive GNSS yaw rejections -> yaw reset
    init_tilt_sigma_rad: float = 0.035          # after levelling from the accelerometer (2 deg)
    init_yaw_sigma_rad: float = math.pi         # before any yaw aiding
    static_rate_rps: float = 0.02               # |mean rate - bias| below which: still
    static_acc_mps2: float = 0.3                # mean | |f| - g | below which: still
    static_window_s: float = 0.5                # averaging time constant of both tests
    static_min_s: float = 1.0                   # still this long -> static
    zaru: Literal["startup", "always", "off"] = "startup"   # startup: until the first GNSS yaw
    zaru_noise_rps: float = 0.002               # residual motion allowed while static
    max_dt_s: float = 0.05                      # a longer sample interval counts as a gap
    gap_rate_sigma_rps: float = 0.2             # unknown rate change across a gap (1 sigma)
    history_s: float = 1.5                      # how late a GNSS/mag yaw may arrive
    nominal_rate_hz: float = 265.0              # sizes the history ring
    future_tol_s: float = 0.1                   # a measurement this far ahead of the newest sample is refused

    def __post_init__(self):
        for name in ("gyro_noise_rps_rthz", "gyro_bias_rw_rps_rts", "gyro_bias_init_sigma_rps",
                     "acc_noise_mps2", "mag_noise_ut", "mag_dev_sigma_rad", "init_tilt_sigma_rad",
                     "init_yaw_sigma_rad", "static_window_s", "max_dt_s", "history_s", "robust_k", "recovery_s",
                     "nominal_rate_hz", "acc_reject_mps2", "static_rate_rps", "static_acc_mps2",
                     "acc_velocity_sigma_mps", "acc_velocity_corr_s"):
            v = getattr(self, name)
            check(isinstance(v, (int, float)) and math.isfinite(v) and v > 0, name, "a positive number")
        for name in ("acc_dyn_gain", "zaru_noise_rps", "gap_rate_sigma_rps", "static_min_s",
                     "future_tol_s", "gyro_rotation_noise_rad_rtrad", "acc_lever_m",
                     "acc_dyn_corr_s", "mag_dev_corr_s", "mag_time_sigma_s", "acc_window_s",
                     "acc_window_tau_s", "acc_bias_mps2"):
            v = getattr(self, name)
            check(isinstance(v, (int, float)) and math.isfinite(v) and v >= 0, name, "a number >= 0")
        for name in ("acc_gate_nis", "mag_gate_nis", "gnss_gate_nis"):
            v = getattr(self, name)
            check(isinstance(v, (int, float)) and v >= 1.0, name, "a NIS gate >= 1")
        check(9.7 <= self.gravity_mps2 <= 9.9, "gravity_mps2", "9.7 .. 9.9 m/s^2")
        check(0.0 < self.mag_norm_tol < 1.0, "mag_norm_tol", "a fraction in (0, 1)")
        check(0.0 < self.mag_dip_tol_rad < math.pi / 2, "mag_dip_tol_rad", "0 .. pi/2 rad")
        check(self.init_yaw_sigma_rad <= math.pi, "init_yaw_sigma_rad", "at most pi")
        check(self.mag_aiding in ("field", "off"), "mag_aiding", "\"field\" or \"off\"")
        check(self.zaru in ("startup", "always", "off"), "zaru", "\"startup\", \"always\" or \"off\"")
        check(isinstance(self.gnss_reset_after, int) and self.gnss_reset_after >= 1,
              "gnss_reset_after", "an integer >= 1")
        check(self.history_s * self.nominal_rate_hz <= 100_000, "history_s",
              "at most 100000 samples of history")


@dataclass(frozen=True)
class GyroYawParams:
    """``[gyro_yaw]`` in the configuration: the heading the attitude filter starts from until an
    aiding (magnetometer, GNSS) sets the yaw (``initial_yaw_rad`` of the filter and estimator)."""

    initial_yaw_deg: float = 0.0

    def __post_init__(self):
        check(0.0 <= self.initial_yaw_deg < 360.0, "initial_yaw_deg", "a heading in [0, 360) deg")


# ---- the parameter vector pr ------------------------------------------------------------------
# entry k holds the AttitudeParams field PARAM_VECTOR[k] ("setup": the set-up's index in SETUPS;
# "mag_aiding": 1 for "field", 0 for "off"; "zaru": its index in ZARU_MODES). history_s and
# nominal_rate_hz size the history ring and are not in it.
PARAM_VECTOR = (
    "setup", "gyro_noise_rps_rthz", "gyro_bias_rw_rps_rts", "gyro_bias_init_sigma_rps",
    "acc_noise_mps2", "acc_dyn_gain", "acc_reject_mps2", "acc_gate_nis", "gravity_mps2",
    "mag_aiding", "mag_noise_ut", "mag_dev_sigma_rad", "mag_norm_tol", "mag_dip_tol_rad",
    "mag_gate_nis", "gnss_gate_nis", "gnss_reset_after", "init_tilt_sigma_rad",
    "init_yaw_sigma_rad", "static_rate_rps", "static_acc_mps2", "static_window_s", "static_min_s",
    "zaru", "zaru_noise_rps", "max_dt_s", "gap_rate_sigma_rps", "future_tol_s",
    "gyro_rotation_noise_rad_rtrad", "acc_lever_m", "acc_dyn_corr_s", "mag_dev_corr_s", "robust_k",
    "recovery_s", "mag_time_sigma_s", "acc_window_s", "acc_velocity_sigma_mps",
    "acc_velocity_corr_s", "acc_window_tau_s", "acc_bias_mps2")
N_PARAMS = len(PARAM_VECTOR)


def _param(name: str) -> int:
    return PARAM_VECTOR.index(name)


PR_SETUP = _param("setup")
PR_GYRO_NOISE = _param("gyro_noise_rps_rthz")
PR_BIAS_RW = _param("gyro_bias_rw_rps_rts")
PR_BIAS_SIGMA0 = _param("gyro_bias_init_sigma_rps")
PR_ACC_NOISE = _param("acc_noise_mps2")
PR_ACC_DYN_GAIN = _param("acc_dyn_gain")
PR_ACC_REJECT = _param("acc_reject_mps2")
PR_ACC_GATE = _param("acc_gate_nis")
PR_GRAVITY = _param("gravity_mps2")
PR_MAG_ON = _param("mag_aiding")
PR_MAG_NOISE = _param("mag_noise_ut")
PR_MAG_DEV_SIGMA = _param("mag_dev_sigma_rad")
PR_MAG_NORM_TOL = _param("mag_norm_tol")
PR_MAG_DIP_TOL = _param("mag_dip_tol_rad")
PR_MAG_GATE = _param("mag_gate_nis")
PR_GNSS_GATE = _param("gnss_gate_nis")
PR_GNSS_RESET_AFTER = _param("gnss_reset_after")
PR_TILT_SIGMA0 = _param("init_tilt_sigma_rad")
PR_YAW_SIGMA0 = _param("init_yaw_sigma_rad")
PR_STATIC_RATE = _param("static_rate_rps")
PR_STATIC_ACC = _param("static_acc_mps2")
PR_STATIC_WINDOW = _param("static_window_s")
PR_STATIC_MIN = _param("static_min_s")
PR_ZARU_MODE = _param("zaru")
PR_ZARU_NOISE = _param("zaru_noise_rps")
PR_MAX_DT = _param("max_dt_s")
PR_GAP_RATE_SIGMA = _param("gap_rate_sigma_rps")
PR_FUTURE_TOL = _param("future_tol_s")
PR_ROTATION_NOISE = _param("gyro_rotation_noise_rad_rtrad")
PR_ACC_LEVER = _param("acc_lever_m")
PR_ACC_DYN_CORR = _param("acc_dyn_corr_s")
PR_MAG_DEV_CORR = _param("mag_dev_corr_s")
PR_HUBER_K = _param("robust_k")
PR_RECOVERY = _param("recovery_s")
PR_MAG_TIME_SIGMA = _param("mag_time_sigma_s")
PR_ACC_WINDOW = _param("acc_window_s")
PR_ACC_VEL_SIGMA = _param("acc_velocity_sigma_mps")
PR_ACC_VEL_CORR = _param("acc_velocity_corr_s")
PR_ACC_WINDOW_TAU = _param("acc_window_tau_s")
PR_ACC_BIAS = _param("acc_bias_mps2")


def param_vector(p: AttitudeParams, setup: str) -> np.ndarray:
    """The kernels' parameter vector of ``p`` in the given set-up."""
    coded = {"setup": SETUPS.index(setup), "mag_aiding": 1.0 if p.mag_aiding == "field" else 0.0,
             "zaru": ZARU_MODES.index(p.zaru)}
    pr = np.zeros(N_PARAMS)
    for k, name in enumerate(PARAM_VECTOR):
        pr[k] = coded[name] if name in coded else getattr(p, name)
    return pr
