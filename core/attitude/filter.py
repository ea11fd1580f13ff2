"""The attitude filter: one object per IMU around the compiled kernels (core.attitude.kernels)."""

from __future__ import annotations

import math

import numpy as np

from core.attitude.kernels import fuse_kernel, init_cov_kernel, output_kernel, run_kernel, step_kernel
from core.attitude.layout import (BIAS, COUNTER0, COUNTERS, EVENT_GNSS, EVENT_INFLATE, EVENT_MAG_YAW,
                                  EVENT_RESET_GNSS, EVENT_RESET_MAG, FLAG_STATIC,
                                  FLAG_TILT, FLAG_YAW, FLAGS, HIST_FLOAT_WIDTH, HIST_INT_WIDTH,
                                  MAG_REF, MAG_REF_DIP, MAG_REF_F, MAG_REF_H, MAT_P, N_ERR, N_FLOAT,
                                  N_INT, N_MAT, QUAT, T_GNSS_NS, T_GYRO_NS, T_MAG_NS, T_STILL_NS,
                                  VEL)
from core.attitude.params import FIRST_GYRO_AXIS, SETUPS, AttitudeParams, param_vector
from core.attitude.record import ATTITUDE_DTYPE, OUT_WIDTH
from core.rotation import euler_to_quat

_NAN3 = np.full(3, np.nan)


class AttitudeFilter:
    """Per-sample attitude filter (one instance per IMU).

    ``step(t_ns, gyro_rps, acc_mps2=None, mag_ut=None)`` -- one gyro sample (body rad/s, NaN
    on absent axes) with the accelerometer (m/s^2) and magnetometer (uT) samples taken since the
    previous gyro sample, if any. Returns the output record (ATTITUDE_DTYPE, a view that the next
    step overwrites; ``.copy()`` to keep it) of the newest accepted sample: a refused sample
    (time not after the previous one, NaN on a used gyro axis) leaves it unchanged and is
    counted; ``t_ns`` is -1 before the first accepted sample.

    ``fuse_gnss(t_ns, yaw_rad, yaw_var_rad2, pitch_rad=nan, pitch_var_rad2=nan)`` -- GNSS
    attitude measured at t_ns (same clock as the samples), even if it arrives up to
    ``history_s`` late. ``fuse_mag_yaw(t_ns, yaw_rad, yaw_var_rad2)`` -- an external (calibrated)
    magnetometer yaw, through the same path. Both return FUSE_* bits.
    """

    def __init__(self, params: AttitudeParams | None = None, setup: str = "leveled",
                 mag_field_ned_ut=None, initial_yaw_rad: float = 0.0):
        if setup not in SETUPS:
            raise ValueError(f"setup: expected one of {', '.join(SETUPS)}, got {setup!r}")
        self.params = params if params is not None else AttitudeParams()
        self.setup = setup
        self._first_axis = FIRST_GYRO_AXIS[SETUPS.index(setup)]     # gyro/bias axes used: first..2
        self._pr = param_vector(self.params, setup)
        self._st = np.zeros(N_FLOAT)
        self._mx = np.zeros((N_MAT, N_ERR, N_ERR))
        self._xi = np.zeros(N_INT, dtype=np.int64)
        n_hist = max(8, int(math.ceil(self.params.history_s * self.params.nominal_rate_hz)) + 1)
        self._hf = np.zeros((n_hist, HIST_FLOAT_WIDTH))
        self._hi = np.zeros((n_hist, HIST_INT_WIDTH), dtype=np.int64)
        self._out = np.zeros(1, ATTITUDE_DTYPE)
        self._out["t_ns"] = -1                   # no accepted sample yet
        self._of = self._out.view(np.float64).reshape(1, OUT_WIDTH)
        self._oi = self._out.view(np.int64).reshape(1, OUT_WIDTH)
        self._z = np.zeros(4)
        euler_to_quat(initial_yaw_rad, 0.0, 0.0, self._st[QUAT:QUAT + 4])   # yaw until aided
        self._xi[T_STILL_NS] = -1
        self._xi[T_GNSS_NS] = -1
        self._xi[T_MAG_NS] = -1
        p = self.params
        init_cov_kernel(self._st, self._mx, self._pr, initial_yaw_rad, p.init_tilt_sigma_rad ** 2,
                        p.init_yaw_sigma_rad ** 2)
        P = self.covariance
        for i in range(self._first_axis, 3):
            P[3 + i, 3 + i] = p.gyro_bias_init_sigma_rps ** 2
        if mag_field_ned_ut is not None:
            self.set_mag_reference(mag_field_ned_ut)

    # -- inputs
    def set_mag_reference(self, field_ned_ut) -> None:
        """Reference field h^n (NED, uT) for eq. (22) and the disturbance checks; e.g.
        ``core.wmm.local_field(...).field_ned_ut``."""
        h = np.asarray(field_ned_ut, dtype=float)
        if h.shape != (3,) or not np.all(np.isfinite(h)) or math.hypot(h[0], h[1]) <= 0.0:
            raise ValueError(f"field_ned_ut: expected 3 finite NED components with a horizontal part, got {field_ned_ut!r}")
        st = self._st
        st[MAG_REF:MAG_REF + 3] = h
        st[MAG_REF_F] = float(np.linalg.norm(h))
        st[MAG_REF_H] = math.hypot(h[0], h[1])
        st[MAG_REF_DIP] = math.atan2(h[2], st[MAG_REF_H])

    def step(self, t_ns: int, gyro_rps, acc_mps2=None, mag_ut=None):
        step_kernel(self._st, self._mx, self._xi, self._pr, self._hf, self._hi, gyro_rps,
                    _NAN3 if acc_mps2 is None else acc_mps2, _NAN3 if mag_ut is None else mag_ut,
                    t_ns, self._of[0], self._oi[0])
        return self._out[0]

    def run(self, t_ns, gyro_rps, acc_mps2=None, mag_ut=None) -> np.ndarray:
        """Many samples at once (replay, analysis): arrays (N,), (N, 3) with NaN rows where a
        sensor has no sample. Returns N ATTITUDE_DTYPE records (t_ns = -1 where refused)."""
        t = np.ascontiguousarray(t_ns, dtype=np.int64)
        n = t.shape[0]
        g = np.ascontiguousarray(gyro_rps, dtype=float).reshape(n, 3)
        nan = np.full((n, 3), np.nan)
        a = nan if acc_mps2 is None else np.ascontiguousarray(acc_mps2, dtype=float).reshape(n, 3)
        m = nan if mag_ut is None else np.ascontiguousarray(mag_ut, dtype=float).reshape(n, 3)
        out = np.zeros(n, ATTITUDE_DTYPE)
        run_kernel(self._st, self._mx, self._xi, self._pr, self._hf, self._hi, t, g, a, m,
                   out.view(np.float64).reshape(n, OUT_WIDTH), out.view(np.int64).reshape(n, OUT_WIDTH))
        if n:
            self._out[0] = out[-1] if out["t_ns"][-1] >= 0 else self._out[0]
        return out

    def fuse_gnss(self, t_ns: int, yaw_rad: float, yaw_var_rad2: float,
                  pitch_rad: float = math.nan, pitch_var_rad2: float = math.nan) -> int:
        z = self._z
        z[0], z[1], z[2], z[3] = yaw_rad, yaw_var_rad2, pitch_rad, pitch_var_rad2
        return fuse_kernel(self._st, self._mx, self._xi, self._pr, self._hf, self._hi, int(t_ns), EVENT_GNSS, z)

    def reset_yaw(self, t_ns: int, yaw_rad: float, yaw_var_rad2: float, source: str = "gnss") -> int:
        """Reset the yaw at ``t_ns`` to a validated yaw of ``source`` ("gnss" or "mag") with its
        variance (the yaw error is replaced; kept through later late fusions)."""
        z = self._z
        z[0], z[1], z[2], z[3] = yaw_rad, yaw_var_rad2, math.nan, math.nan
        kind = EVENT_RESET_GNSS if source == "gnss" else EVENT_RESET_MAG
        return fuse_kernel(self._st, self._mx, self._xi, self._pr, self._hf, self._hi, int(t_ns), kind, z)

    def inflate(self, t_ns: int, yaw_var_rad2: float, tilt_var_rad2: float = 0.0) -> int:
        """Add variance to the yaw (and tilt) error at ``t_ns``, e.g. for a gyro sample beyond its
        range (kept through later late fusions)."""
        z = self._z
        z[0], z[1], z[2], z[3] = math.nan, yaw_var_rad2, math.nan, tilt_var_rad2
        return fuse_kernel(self._st, self._mx, self._xi, self._pr, self._hf, self._hi, int(t_ns), EVENT_INFLATE, z)

    def fuse_mag_yaw(self, t_ns: int, yaw_rad: float, yaw_var_rad2: float) -> int:
        z = self._z
        z[0], z[1], z[2], z[3] = yaw_rad, yaw_var_rad2, math.nan, math.nan
        return fuse_kernel(self._st, self._mx, self._xi, self._pr, self._hf, self._hi, int(t_ns), EVENT_MAG_YAW, z)

    # -- state
    def output(self):
        """The output record of the newest state (recomputed, e.g. after a late GNSS fusion)."""
        output_kernel(self._st, self._mx, self._xi, self._pr, self._of[0], self._oi[0])
        return self._out[0]

    @property
    def quaternion(self) -> np.ndarray:
        return self._st[QUAT:QUAT + 4].copy()

    @property
    def gyro_bias_rps(self) -> np.ndarray:
        return self._st[BIAS:BIAS + 3].copy()

    @property
    def covariance(self) -> np.ndarray:
        """The 6x6 attitude and gyro-bias block of the error covariance (a view; order alpha,
        beta, gamma, db_x, db_y, db_z)."""
        return self._mx[MAT_P, :6, :6]

    @property
    def velocity_mps(self) -> np.ndarray:
        """Horizontal NED velocity (m/s) the accelerometer window aiding carries."""
        return self._st[VEL:VEL + 2].copy()

    @property
    def t_ns(self) -> int:
        return int(self._xi[T_GYRO_NS])

    @property
    def tilt_aligned(self) -> bool:
        return bool(self._xi[FLAGS] & FLAG_TILT)

    @property
    def yaw_aligned(self) -> bool:
        return bool(self._xi[FLAGS] & FLAG_YAW)

    @property
    def static(self) -> bool:
        return bool(self._xi[FLAGS] & FLAG_STATIC)

    def counters(self) -> dict[str, int]:
        return {name: int(self._xi[COUNTER0 + k]) for k, name in enumerate(COUNTERS)}

    def set_attitude(self, yaw_rad: float, pitch_rad: float = 0.0, roll_rad: float = 0.0,
                     yaw_sigma_rad: float | None = None) -> None:
        """Initial attitude (e.g. from a stored state); marks tilt aligned, and yaw aligned if a
        yaw sigma is given. Roll/pitch are forced to the set-up's constraints."""
        if self.setup != "full":
            roll_rad = 0.0
        if self.setup == "yaw_only":
            pitch_rad = 0.0
        euler_to_quat(yaw_rad, pitch_rad, roll_rad, self._st[QUAT:QUAT + 4])
        yaw_var = (yaw_sigma_rad if yaw_sigma_rad is not None else self.params.init_yaw_sigma_rad) ** 2
        init_cov_kernel(self._st, self._mx, self._pr, yaw_rad, self.params.init_tilt_sigma_rad ** 2, yaw_var)
        self._xi[FLAGS] |= FLAG_TILT
        if yaw_sigma_rad is not None:
            self._xi[FLAGS] |= FLAG_YAW

    def set_gyro_bias(self, bias_rps, sigma_rps: float | None = None) -> None:
        """Start from a stored gyro bias (e.g. the persistent state of the last run)."""
        b = np.asarray(bias_rps, dtype=float)
        for i in range(self._first_axis, 3):
            self._st[BIAS + i] = b[i]
            if sigma_rps is not None:
                self.covariance[3 + i, 3 + i] = sigma_rps ** 2
