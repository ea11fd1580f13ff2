"""Error models of the inertial and magnetic sensors: ADIS16255 gyroscopes, SCA3000-D01
accelerometer, HMC5843 magnetometer, and the clock of the bridge microcontroller.

Every model turns the true physical quantity along the body axes into what the chip would
put into its output registers (in physical units, before the register encoding, which the
device drivers' encoders do: that is where quantisation and the 14/13/12-bit limits act):

    y = M (x_true) + b0 + b_gm(t) + lowpass(white) ,   M = I + diag(scale) + misalignment

* ``b0`` turn-on bias (drawn per axis from the seed with ``bias_sd`` unless given),
* ``b_gm`` bias instability as a first-order Gauss-Markov process (correlation time ``tau``);
  its standard deviation is set so the peak of its Allan deviation equals the datasheet-style
  "in-run bias stability" figure: the Allan deviation of a GM process peaks at
  tau_avg = 1.89 tau with the value 0.6183 sigma (IEEE Std 952-1997 Annex C, exponentially
  correlated noise),
* white noise of density ``noise_density`` (units/sqrt(Hz), so that the Allan deviation at
  averaging time T is ``noise_density / sqrt(T)``), passed through the sensor's own one-pole
  low-pass (``bandwidth_hz``; 0 = none) ``y = a y + (1 - a) w`` with a = exp(-2 pi bw / rate),
  which keeps the long-term Allan slope and reduces the per-sample standard deviation to
  ``noise_density sqrt(rate) sqrt((1 - a) / (1 + a))`` (0.71 deg/s for the defaults at 265 Hz),
* scale factor and misalignment (small-angle cross-axis terms),
* range saturation at the device's measurement range (the sample is flagged).

Which chip each sensor is, and the chip's own settings (range, gain, data rate), are the same
``chip`` key and chip keys as in the daemon's ``[imu.gyro|acc|mag]`` (``drivers.imu.CHIPS``):
the chip's ``Options``, whose ``full_scale`` is the range the model saturates at and, for the
magnetometer, ``rate_hz`` its output rate.

Gyroscopes also sense the Earth's rotation (``earth_rate``). The accelerometer senses the
specific force ``f = -C_n^b g^n`` (paper eq. (16)) plus the lever-arm terms of the rotation
``w' x r + w x (w x r)`` if it sits ``r`` away from the rotation centre. The magnetometer
measures ``S C_n^b h^n + b_hard`` (soft iron ``S``, hard iron ``b_hard``, paper eq. (20) before
the distortions), with ``h^n`` from the World Magnetic Model plus scripted local disturbances.

The bridge microcontroller samples on its own crystal: tick k is taken at MCU time
``k / rate`` and stamped with it in integer microseconds (u32, wraps), while the true time runs
slower or faster by ``clock_ppm``. The host reads each tick's frames after a transport latency
with jitter.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numba
import numpy as np

from core.constants import OMEGA_E_RPS
from core.params import check, fill_options, options_field
from drivers.imu import chip_variant

DEG = math.pi / 180.0
GM_ADEV_PEAK = 0.6183          # max of the Allan deviation of a unit-variance GM process
GM_ADEV_PEAK_AT = 1.89         # ... reached at averaging time 1.89 tau


def _vec3(v) -> bool:
    return len(v) == 3 and all(math.isfinite(x) for x in v)


@dataclass(frozen=True)
class SensorErrors:
    """The part every sensor model shares. Units are those of the sensor (see subclasses)."""

    bias: tuple[float, float, float] | None = None   # fixed turn-on bias; absent: drawn with bias_sd
    bias_sd: float = 0.0
    bias_instability: float = 0.0                    # Allan-deviation peak of the GM bias
    bias_instability_tau_s: float = 100.0
    noise_density: float = 0.0                       # units / sqrt(Hz)
    bandwidth_hz: float = 0.0                        # one-pole low-pass of the noise; 0 = none
    scale: tuple[float, float, float] | None = None  # scale-factor errors (fractions); absent: drawn
    scale_sd: float = 0.0
    misalignment_sd_rad: float = 0.0                 # per off-diagonal element

    def __post_init__(self):
        check(self.bias is None or _vec3(self.bias), "bias", "three finite numbers")
        check(self.scale is None or _vec3(self.scale), "scale", "three finite numbers")
        for name in ("bias_sd", "bias_instability", "noise_density", "bandwidth_hz", "scale_sd",
                     "misalignment_sd_rad"):
            check(getattr(self, name) >= 0.0, name, "a number >= 0")
        check(self.bias_instability_tau_s > 0.0, "bias_instability_tau_s", "a number > 0")


# Defaults and their sources are listed in docs/simulator.md ("Default error parameters").

@dataclass(frozen=True)
class GyroParams(SensorErrors):
    """ADIS16255, units deg/s. Defaults: datasheet figures (bias stability 0.016 deg/s,
    angle random walk 3.6 deg/sqrt(h) = 0.06 deg/s/sqrt(Hz), 50 Hz bandwidth)."""

    bias_sd: float = 0.3
    bias_instability: float = 0.016
    bias_instability_tau_s: float = 100.0
    noise_density: float = 0.06
    bandwidth_hz: float = 50.0
    scale_sd: float = 0.005
    misalignment_sd_rad: float = 0.002
    earth_rate: bool = True
    temperature_c: float = 25.0                      # TEMP_OUT (constant)
    internal_rate_hz: float = 0.0                    # chip's own sample rate; 0 = every bridge tick is new
    chip: str = "adis16255"                          # drivers.imu.CHIPS; its keys (range_dps ...) in options
    options: Any = options_field(chip_variant("gyro"))

    def __post_init__(self):
        super().__post_init__()
        fill_options(self)
        check(self.internal_rate_hz >= 0.0, "internal_rate_hz", "a rate >= 0 Hz")


@dataclass(frozen=True)
class AccelParams(SensorErrors):
    """SCA3000-D01, units m/s^2 (+-3 g range of 13 bits at 0.75 mg)."""

    bias_sd: float = 0.03                            # ~3 mg
    bias_instability: float = 0.002
    bias_instability_tau_s: float = 300.0
    noise_density: float = 0.003                     # ~0.3 mg/sqrt(Hz)
    bandwidth_hz: float = 45.0                       # normal measurement mode -3 dB
    scale_sd: float = 0.01
    misalignment_sd_rad: float = 0.003
    lever_arm_m: tuple[float, float, float] = (0.0, 0.0, 0.0)   # from the rotation centre, body axes
    chip: str = "sca3000"                            # drivers.imu.CHIPS; its keys in options
    options: Any = options_field(chip_variant("acc"))

    def __post_init__(self):
        super().__post_init__()
        fill_options(self)
        check(_vec3(self.lever_arm_m), "lever_arm_m", "three finite numbers")


@dataclass(frozen=True)
class MagDisturbance:
    """A local field added in the NED frame during [t_start_s, t_end_s], ramped over ramp_s."""

    t_start_s: float
    t_end_s: float
    field_ned_ut: tuple[float, float, float]
    ramp_s: float = 1.0

    def __post_init__(self):
        check(self.t_end_s > self.t_start_s, "t_end_s", "a time after t_start_s")
        check(_vec3(self.field_ned_ut), "field_ned_ut", "three finite numbers")
        check(self.ramp_s >= 0.0, "ramp_s", "a number >= 0")


@dataclass(frozen=True)
class MagParams(SensorErrors):
    """HMC5843, units microtesla. Hard/soft iron give an uncalibrated heading error of
    about 15-20 deg at mid latitudes, the size the paper shows (Figures 6 and 7)."""

    noise_density: float = 0.0
    white_sd: float = 0.35                           # per-sample noise (half the 7 mGa resolution)
    hard_iron_ut: tuple[float, float, float] = (3.0, -7.5, 4.0)
    soft_iron: tuple[tuple[float, float, float], tuple[float, float, float],
                     tuple[float, float, float]] = ((1.04, 0.02, 0.0), (0.02, 0.97, 0.0),
                                                    (0.0, 0.0, 1.0))
    disturbances: tuple[MagDisturbance, ...] = ()
    field_ned_ut: tuple[float, float, float] | None = None   # override of the WMM field
    chip: str = "hmc5843"                            # drivers.imu.CHIPS; its keys (rate_hz, gain) in options
    options: Any = options_field(chip_variant("mag"))

    def __post_init__(self):
        super().__post_init__()
        fill_options(self)
        check(self.white_sd >= 0.0, "white_sd", "a number >= 0")
        check(_vec3(self.hard_iron_ut), "hard_iron_ut", "three finite numbers")
        check(all(_vec3(r) for r in self.soft_iron) and len(self.soft_iron) == 3, "soft_iron",
              "a 3x3 matrix (three rows of three numbers)")
        check(self.field_ned_ut is None or _vec3(self.field_ned_ut), "field_ned_ut",
              "three finite numbers")


@dataclass(frozen=True)
class BridgeClockParams:
    """The IMU bridge microcontroller and its serial link to the host."""

    rate_hz: float = 265.0                           # sample tick (the paper's 265 Hz)
    clock_ppm: float | None = None                   # MCU crystal error; absent: drawn, sd 20 ppm
    t_us0: int | None = None                         # MCU timestamp of tick 0; absent: drawn
    latency_us: float = 400.0                        # transport latency to the host read
    jitter_us: float = 1000.0                        # + uniform [0, jitter] (USB frame timing)

    def __post_init__(self):
        check(10.0 <= self.rate_hz <= 2000.0, "rate_hz", "a rate in 10..2000 Hz")
        check(self.clock_ppm is None or abs(self.clock_ppm) < 1000.0, "clock_ppm", "|ppm| < 1000")
        check(self.t_us0 is None or 0 <= self.t_us0 < 2 ** 32, "t_us0", "0 <= t_us0 < 2^32")
        check(self.latency_us >= 0.0 and self.jitter_us >= 0.0, "latency_us",
              "latency and jitter >= 0")


# ---- random processes ----------------------------------------------------------------------

@numba.njit(cache=True)
def _ar1(x, phi, y0):
    """y[k] = phi y[k-1] + x[k] along axis 0, y[-1] = y0 (per column)."""
    y = np.empty_like(x)
    prev = y0.copy()
    for k in range(x.shape[0]):
        for j in range(x.shape[1]):
            prev[j] = phi * prev[j] + x[k, j]
            y[k, j] = prev[j]
    return y


def warm_up() -> None:
    """Load (or compile) the numba kernel of the noise processes now, drawing no random number:
    its first call takes a second or more, which a live run must not spend after its start."""
    _ar1(np.zeros((1, 1)), 0.5, np.zeros(1))


def _ar1_step(rng: np.random.Generator, n: int, m: int, phi: float, drive_sd: float,
              state: np.ndarray, gain: float = 1.0) -> np.ndarray:
    """n steps of y[k] = phi y[k-1] + gain * drive_sd * N(0,1), continuing from ``state``
    (updated in place to the last output)."""
    y = _ar1(rng.standard_normal((n, m)) * (gain * drive_sd), phi, state)
    state[:] = y[-1]
    return y


class GaussMarkov:
    """Stationary first-order Gauss-Markov process, ``m`` channels, std ``sigma``, correlation
    time ``tau_s`` (autocorrelation exp(-|lag|/tau)), started in its stationary distribution and
    continued across calls."""

    def __init__(self, rng: np.random.Generator, m: int, dt_s: float, sigma: float, tau_s: float):
        self.rng, self.m, self.sigma = rng, m, sigma
        self.phi = math.exp(-dt_s / tau_s)
        self.state = rng.standard_normal(m) * sigma

    def next(self, n: int) -> np.ndarray:
        if self.sigma == 0.0 or n == 0:
            return np.zeros((n, self.m))
        return _ar1_step(self.rng, n, self.m, self.phi, self.sigma * math.sqrt(1.0 - self.phi ** 2), self.state)


class LowpassWhite:
    """White noise of density ``density`` per sqrt(Hz) sampled at ``rate_hz`` (std
    density*sqrt(rate)), through a unit-DC-gain one-pole low-pass at ``bandwidth_hz`` (0 or at
    least Nyquist: no filter); stationary start, continued across calls."""

    def __init__(self, rng: np.random.Generator, m: int, rate_hz: float, density: float, bandwidth_hz: float):
        self.rng, self.m = rng, m
        self.sd = density * math.sqrt(rate_hz)
        self.a = 0.0 if bandwidth_hz <= 0.0 or bandwidth_hz >= rate_hz / 2.0 else \
            math.exp(-2.0 * math.pi * bandwidth_hz / rate_hz)
        self.state = rng.standard_normal(m) * self.sd * math.sqrt((1.0 - self.a) / (1.0 + self.a))

    def next(self, n: int) -> np.ndarray:
        if self.sd == 0.0 or n == 0:
            return np.zeros((n, self.m))
        if self.a == 0.0:
            return self.rng.standard_normal((n, self.m)) * self.sd
        return _ar1_step(self.rng, n, self.m, self.a, self.sd, self.state, gain=1.0 - self.a)


def allan_deviation(x: np.ndarray, rate_hz: float, m_list) -> tuple[np.ndarray, np.ndarray]:
    """Overlapping Allan deviation of a rate series ``x`` (1-D) at cluster sizes ``m_list``.

    Returns (tau_s, adev). Written from the definition (IEEE Std 952 Annex C): with the
    integrated series theta, AVAR(tau) = < (theta[k+2m] - 2 theta[k+m] + theta[k])^2 > / (2 tau^2).
    """
    dt = 1.0 / rate_hz
    theta = np.concatenate(([0.0], np.cumsum(x) * dt))
    taus, adev = [], []
    for m in m_list:
        m = int(m)
        if 2 * m >= theta.size:
            break
        d = theta[2 * m:] - 2.0 * theta[m:-m] + theta[:-2 * m]
        tau = m * dt
        taus.append(tau)
        adev.append(math.sqrt(np.mean(d * d) / (2.0 * tau * tau)))
    return np.array(taus), np.array(adev)


def gm_allan_deviation(tau_avg_s, sigma: float, tau_s: float):
    """Allan deviation of a GM process (IEEE Std 952 Annex C, exponentially correlated)."""
    x = np.asarray(tau_avg_s, dtype=float) / tau_s
    return sigma * np.sqrt((2.0 * x - 3.0 + 4.0 * np.exp(-x) - np.exp(-2.0 * x)) / (x * x))


# ---- the models ----------------------------------------------------------------------------

@dataclass
class SensorOutput:
    value: np.ndarray                    # (n, 3) physical units of the sensor, before encoding
    saturated: np.ndarray                # (n, 3) bool
    bias: np.ndarray                     # (n, 3) true total bias (b0 + GM), for the truth file
    matrix: np.ndarray                   # (3, 3) scale and misalignment matrix M


class ErrorChain:
    """The shared error chain of one three-axis sensor, sampled at ``rate_hz``, stateful so a
    long run can be generated block by block with the same result as in one piece: each random
    process draws from its own generator (``rngs``: constant errors, bias drift, filtered noise,
    extra white noise), so splitting a run into blocks never reorders the draws."""

    def __init__(self, p: SensorErrors, rngs: tuple[np.random.Generator, ...], rate_hz: float,
                 limit: float, white_sd: float = 0.0):
        rng, rng_gm, rng_noise, self.rng = rngs
        self.limit, self.white_sd = limit, white_sd
        self.b0 = np.asarray(p.bias, float) if p.bias is not None else rng.standard_normal(3) * p.bias_sd
        sf = np.asarray(p.scale, float) if p.scale is not None else rng.standard_normal(3) * p.scale_sd
        mis = rng.standard_normal((3, 3)) * p.misalignment_sd_rad
        np.fill_diagonal(mis, 0.0)
        self.matrix = np.eye(3) + np.diag(sf) + mis
        self.gm = GaussMarkov(rng_gm, 3, 1.0 / rate_hz, p.bias_instability / GM_ADEV_PEAK,
                              p.bias_instability_tau_s)
        self.white = LowpassWhite(rng_noise, 3, rate_hz, p.noise_density, p.bandwidth_hz)

    def sample(self, truth: np.ndarray) -> SensorOutput:
        n = truth.shape[0]
        bias = self.b0 + self.gm.next(n)
        noise = self.white.next(n)
        if self.white_sd > 0.0:
            noise = noise + self.rng.standard_normal((n, 3)) * self.white_sd
        y = truth @ self.matrix.T + bias + noise
        sat = np.abs(y) >= self.limit
        return SensorOutput(np.clip(y, -self.limit, self.limit), sat, bias, self.matrix)


def earth_rate_body(c_nb: np.ndarray, lat_rad: float) -> np.ndarray:
    """Earth rotation in body axes, (n, 3) rad/s; NED omega_ie = Omega (cos lat, 0, -sin lat)."""
    w_n = OMEGA_E_RPS * np.array([math.cos(lat_rad), 0.0, -math.sin(lat_rad)])
    return np.einsum("nji,j->ni", c_nb, w_n)       # C_n^b w = (C_b^n)^T w


def gyro_truth_rps(c_bn: np.ndarray, omega_nb_b: np.ndarray, lat_rad: float, earth: bool) -> np.ndarray:
    """True inertial body rate omega_ib^b = omega_nb^b + C_n^b omega_ie^n, rad/s."""
    return omega_nb_b + (earth_rate_body(c_bn, lat_rad) if earth else 0.0)


def normal_gravity_mps2(lat_rad: float, h_m: float) -> float:
    """WGS 84 normal gravity (Somigliana formula with the free-air term, NIMA TR8350.2 4-1)."""
    s2 = math.sin(lat_rad) ** 2
    g0 = 9.7803253359 * (1.0 + 0.00193185265241 * s2) / math.sqrt(1.0 - 0.00669437999013 * s2)
    return g0 - 3.086e-6 * h_m


def accel_truth_mps2(c_bn: np.ndarray, omega_b: np.ndarray, omega_dot_b: np.ndarray,
                     g_mps2: float, lever_arm_m) -> np.ndarray:
    """Specific force in body axes: -C_n^b (0, 0, g) (eq. (16)) + lever-arm terms."""
    f = -g_mps2 * c_bn[:, 2, :]                    # row 2 of C_b^n = C_n^b (0,0,1) as a column
    r = np.asarray(lever_arm_m, dtype=float)
    if np.any(r != 0.0):
        f = f + np.cross(omega_dot_b, r) + np.cross(omega_b, np.cross(omega_b, r))
    return f


def disturbance_ned_ut(disturbances, t_s: np.ndarray) -> np.ndarray:
    """Sum of the scripted local fields (NED, microtesla) at times t_s, (n, 3)."""
    out = np.zeros((t_s.size, 3))
    for d in disturbances:
        r = max(d.ramp_s, 1e-9)
        w = np.clip(np.minimum(t_s - d.t_start_s, d.t_end_s - t_s) / r, 0.0, 1.0)
        out += w[:, None] * np.asarray(d.field_ned_ut)[None, :]
    return out


def mag_truth_ut(c_bn: np.ndarray, field_ned_ut: np.ndarray) -> np.ndarray:
    """Field in body axes, C_n^b h^n (eq. (20)); ``field_ned_ut`` is (3,) or (n, 3)."""
    h = np.broadcast_to(field_ned_ut, (c_bn.shape[0], 3))
    return np.einsum("nji,nj->ni", c_bn, h)


def mag_distort(p: MagParams, h_body_ut: np.ndarray) -> np.ndarray:
    """Soft iron, then hard iron: S h + b_hard (before the shared error chain)."""
    return h_body_ut @ np.asarray(p.soft_iron).T + np.asarray(p.hard_iron_ut)


def tick_times(k: np.ndarray, rate_hz: float, clock_ppm: float, t_us0: int):
    """True times (s) and u32 MCU stamps of bridge ticks ``k``: tick k is taken at MCU time
    k / rate, and the MCU clock runs ``clock_ppm`` fast, so its true time is shorter by that."""
    return mcu_times(k / rate_hz, clock_ppm, t_us0)


def mcu_times(mcu_s: np.ndarray, clock_ppm: float, t_us0: int):
    """True times (s) and u32 MCU stamps of samples taken at MCU times ``mcu_s``."""
    t_true = mcu_s / (1.0 + clock_ppm * 1e-6)
    t_us = (t_us0 + np.round(mcu_s * 1e6).astype(np.int64)) % (2 ** 32)
    return t_true, t_us


class BridgeTicks:
    """The bridge's sample ticks, block by block: tick k at MCU time k / ``rate_hz`` (a truth
    row on every ``truth_every``-th), except inside the true-time intervals of ``changes``
    [(t_start_s, t_end_s, rate_hz)], where it samples at that other rate from the interval's
    start (a truth row on every ``round(rate / truth_rate_hz)``-th of those ticks)."""

    def __init__(self, rate_hz: float, clock_ppm: float, t_us0: int, truth_every: int,
                 changes=(), truth_rate_hz: float = 10.0):
        self.rate, self.clock_ppm, self.t_us0 = rate_hz, clock_ppm, t_us0
        self.scale = 1.0 + clock_ppm * 1e-6
        self.truth_every = truth_every
        self.changes = tuple(changes)
        self.truth_every_changed = [max(1, int(round(r / truth_rate_hz))) for _, _, r in self.changes]
        self.k_next = 0
        self.j_next = [0] * len(self.changes)

    def block(self, t1_s: float, last: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The ticks before ``t1_s`` (up to and including it when ``last``) not given yet:
        true times, MCU stamps, and whether each carries a truth row."""
        k_end = int(math.floor(t1_s * self.rate * self.scale))
        if not last and k_end / self.rate / self.scale >= t1_s:
            k_end -= 1
        k = np.arange(self.k_next, k_end + 1)
        self.k_next = k_end + 1
        t, t_us = tick_times(k, self.rate, self.clock_ppm, self.t_us0)
        truth = k % self.truth_every == 0
        if not self.changes:
            return t, t_us, truth
        keep = np.ones(k.size, bool)
        parts = []
        for n, (ts, te, rate) in enumerate(self.changes):
            keep &= ~((t >= ts) & (t < te))
            # ticks j at MCU time ts_mcu + j / rate with true time in [ts, min(te, t1)) (t1 included when last)
            stop = min(te, t1_s)
            j_end = math.ceil((stop - ts) * rate * self.scale) - 1
            if last and stop == t1_s and t1_s < te and (j_end + 1) / rate / self.scale + ts <= t1_s:
                j_end += 1
            j = np.arange(self.j_next[n], j_end + 1)
            if j.size:
                self.j_next[n] = j_end + 1
                tj, tj_us = mcu_times(ts * self.scale + j / rate, self.clock_ppm, self.t_us0)
                parts.append((tj, tj_us, j % self.truth_every_changed[n] == 0))
        if not parts:
            return t[keep], t_us[keep], truth[keep]
        t = np.concatenate([t[keep]] + [p[0] for p in parts])
        t_us = np.concatenate([t_us[keep]] + [p[1] for p in parts])
        truth = np.concatenate([truth[keep]] + [p[2] for p in parts])
        order = np.argsort(t, kind="stable")
        return t[order], t_us[order], truth[order]
