"""Inertial attitude filter: strapdown quaternion + error-state Kalman filter (paper eqs. 14-22).

The paper's section "Inertial Attitude Filtering": yaw, pitch and roll are propagated by a
strapdown algorithm from the gyro samples (265 Hz); an error-state Kalman filter (ESKF) with
attitude errors and gyro-bias errors, eq. (14), corrects them with accelerometer aiding of roll
and pitch, eqs. (16)-(18), magnetometer aiding of yaw only, eqs. (19)-(22), and -- "Model
Refinements" -- the GNSS yaw (and pitch) whenever available. Three sensor set-ups (Table 1:
``full``, ``leveled``, ``yaw_only``) share one code path.

The package, in the manner of PX4 EKF2's ``aid_sources/``:

* ``params``: :class:`AttitudeParams`, the set-ups, the kernels' parameter vector;
  :class:`GyroYawParams` (the initial heading).
* ``layout``: where every state quantity lives in the kernels' arrays, the counters, the
  history row layout.
* ``propagation``: strapdown attitude and covariance between gyro samples, eqs. (14), (15).
* ``update``: the gated, robust scalar update, error injection and reset that every source uses.
* one module per aiding source: ``aid_accelerometer`` (eqs. 16-18), ``aid_magnetometer``
  (eqs. 19-22), ``aid_zero_rate`` (static test and zero-rate update of the gyro bias),
  ``aid_gnss`` (GNSS yaw/pitch and an external magnetometer yaw).
* ``step``: one gyro sample through propagation and the aiding sources, in order.
* ``history``: the delayed-state history; late measurements are fused at their own time by
  re-running the later steps.
* ``record``: the output record :data:`ATTITUDE_DTYPE`, the ``AID_*`` and ``FUSE_*`` bits.
* ``kernels``: the compiled entry points (and why they are the only ones numba caches).
* ``filter``: :class:`AttitudeFilter`, one object per IMU.
* ``sample``: :class:`AttitudeSample`, what an estimator hands the service per step.
* ``estimator``: :class:`AttitudeEstimator`, the attitude loop's estimator without GNSS.

Units: radians, rad/s, m/s^2, microtesla, ns on the host monotonic clock (the samples' own
timestamps; no wall clock is read here). The per-sample step is one numba function with no
allocation.
"""

from core.attitude.estimator import AttitudeEstimator
from core.attitude.filter import AttitudeFilter
from core.attitude.layout import COUNTERS
from core.attitude.params import SETUPS, AttitudeParams, GyroYawParams
from core.attitude.record import (AID_ACC, AID_ACC_DEWEIGHTED, AID_ACC_REJECTED, AID_GAP,
                                  AID_GNSS_PITCH, AID_GNSS_YAW, AID_MAG, AID_MAG_REJECTED,
                                  AID_MAG_YAW, AID_STATIC, AID_TILT_ALIGNED, AID_YAW_ALIGNED,
                                  AID_ZARU, ATTITUDE_DTYPE, FUSE_FUTURE, FUSE_NOT_READY,
                                  FUSE_NOT_USED, FUSE_PITCH, FUSE_REJECTED, FUSE_RESET,
                                  FUSE_TOO_OLD, FUSE_YAW)
from core.attitude.sample import AttitudeSample, sample_from_output

__all__ = [
    "AttitudeEstimator", "AttitudeFilter", "AttitudeParams", "GyroYawParams", "SETUPS", "COUNTERS",
    "ATTITUDE_DTYPE", "AttitudeSample", "sample_from_output",
    "AID_ACC", "AID_MAG", "AID_GNSS_YAW", "AID_GNSS_PITCH", "AID_MAG_YAW", "AID_ZARU",
    "AID_ACC_REJECTED", "AID_MAG_REJECTED", "AID_ACC_DEWEIGHTED", "AID_STATIC", "AID_GAP",
    "AID_TILT_ALIGNED", "AID_YAW_ALIGNED",
    "FUSE_YAW", "FUSE_PITCH", "FUSE_REJECTED", "FUSE_RESET", "FUSE_TOO_OLD", "FUSE_FUTURE",
    "FUSE_NOT_READY", "FUSE_NOT_USED",
]
