"""The issue's scenario checks of the online magnetometer calibration (paper Figures 7 and 8).

    python -m analysis.magcal_scenarios [--plot-dir DIR] [--json]

The scenarios below drive ``core.attitude.AttitudeFilter`` directly, with the aiding decision
of ``core.aiding_switch`` in between, as ``core.fusion.Fusion`` does (so that the GNSS heading
error can be controlled and many seeds run in seconds); ``--fusion`` / :func:`run_fusion` runs
the whole system instead (simulator byte streams, pipeline, GNSS fixer, fusion):

* per GNSS heading result: ``switch.gnss_to_filter(att, t_meas_ns, yaw, sigma, fixed, ok)``,
  here the truth plus a simulated GNSS compass error (white 0.5 deg + Gauss-Markov 0.8 deg with
  30 s correlation, reported sigma 1 deg; 1 Hz, delivered 0.3 s after its epoch);
* per magnetometer sample: ``switch.mag_to_filter(att, t_ns, field_body_ut, wmm)``;
* publish ``switch.source`` and ``switch.published_sigma(att sigma)``.

The sensors are the simulator's physical models (``sim.sensors``: ADIS16255 gyro with turn-on
bias, Gauss-Markov bias instability 0.016 deg/s and 0.06 deg/s/sqrt(Hz) noise, SCA3000
accelerometer, HMC5843 magnetometer with its default hard and soft iron at 10 Hz), on the
paper's ``leveled`` set-up (y/z gyro, x/z accelerometer), turned by hand
(``sim.trajectory.hand_rotation_moves``); the magnetometer is mounted with the yaw
misalignment that makes the uncalibrated heading error at the start heading 20 deg (Figure 7).

Scenarios (``SCENARIOS``):

* ``fig7``: 60 s, GNSS fixed throughout, static for 5 s then turning: how fast the 20 deg
  initial heading bias of the magnetometer yaw disappears.
* ``fig8``: 200 s of calibration under fixed GNSS heading, then a 300 s GNSS outage while the
  tripod is still turned: the inertial yaw error, aided by the calibrated magnetometer.
* ``gyro``: turns until 120 s, then the tripod stands (80 s under fixed GNSS heading, so that
  the filter's bias estimate is not polluted by the gyro scale-factor error of the turns, which
  ``core.attitude`` does not model), then the 300 s outage with a steel object disturbing the
  magnetometer: gyro-only coasting, compared with the drift the gyro's bias instability predicts.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import tomllib
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from core.aiding_switch import AidingParams, AidingSwitch
from core.attitude import AttitudeFilter, AttitudeParams
from core.magcal import MagCalibration, MagCalParams, level_field, mag_yaw
from core.rotation import wrap_pi
from core.wmm import local_field
from service.config import from_dict
from service.pipeline import Pipeline
from service.replay import replay
from sim.scenario import load_scenario, parse_gpst
from sim.sensors import (DEG, AccelParams, ErrorChain, GaussMarkov, GyroParams, MagDisturbance,
                         MagParams, accel_truth_mps2, disturbance_ned_ut, gyro_truth_rps, mag_distort,
                         mag_truth_ut, normal_gravity_mps2)
from sim.source import TRUTH
from sim.trajectory import Trajectory, dcm_bn, hand_rotation_moves, tremor_terms
from sim.world import WorldSource, build_trajectory

LAT, LON, H_M, YEAR = math.radians(49.01), math.radians(8.41), 115.0, 2026.95
IMU_RATE_HZ = 265.0
GNSS_LATENCY_S = 0.3
# paper Table 1: (gyro axes, accelerometer axes) of each sensor set-up
TABLE1_AXES = {"full": ((0, 1, 2), (0, 1, 2)), "leveled": ((1, 2), (0, 2)), "yaw_only": ((2,), ())}


@dataclass(frozen=True)
class ScenarioSpec:
    name: str
    duration_s: float
    outage_s: tuple[float, float] | None = None        # no GNSS heading results in [t0, t1)
    disturbance: MagDisturbance | None = None
    static_s: float = 5.0                               # before the first turn
    turn_until_s: float | None = None                   # static after this (None: to the end)
    seed: int = 1
    magcal: MagCalParams = field(default_factory=MagCalParams)
    sim_file: str | None = None     # a simulator scenario (sim/scenarios/*.toml): its trajectory,
                                    # site, date, sensor models, set-up, GNSS outage and seed are used


SCENARIOS = {
    "fig7": ScenarioSpec("fig7", 60.0),
    "fig8": ScenarioSpec("fig8", 500.0, outage_s=(200.0, 500.0)),
    "gyro": ScenarioSpec("gyro", 500.0, outage_s=(200.0, 500.0), turn_until_s=120.0,
                         disturbance=MagDisturbance(199.0, 501.0, (15.0, -10.0, 8.0), ramp_s=1.0)),
    "sim-outage": ScenarioSpec("sim-outage", 0.0,
                               sim_file=str(Path(__file__).resolve().parents[1] / "sim/scenarios/outage.toml")),
}


@dataclass(frozen=True)
class World:
    """What one run simulates: motion, place and date, sensor models, GNSS outage."""

    traj: Trajectory
    lat_rad: float
    lon_rad: float
    h_m: float
    when: object                     # decimal year or datetime (core.wmm.local_field)
    gyro: GyroParams
    accel: AccelParams
    mag: MagParams
    setup: str
    duration_s: float
    outage_s: tuple[float, float] | None
    seed: int


def world(spec: ScenarioSpec) -> World:
    """The built-in scenarios (Karlsruhe, paper's sensors, 20 deg initial bias), or a simulator
    scenario file as it is (its magnetometer model gives its own uncalibrated error)."""
    if spec.sim_file is None:
        wmm = local_field(LAT, LON, H_M, YEAR)
        mp0 = MagParams(disturbances=(spec.disturbance,) if spec.disturbance else ())
        mis = _misalignment_rad(mp0, wmm)
        c, s = math.cos(mis), math.sin(mis)
        rz = np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])          # body -> sensor
        mp = replace(mp0, soft_iron=tuple(tuple(r) for r in (np.asarray(mp0.soft_iron) @ rz).tolist()))
        return World(_trajectory(spec), LAT, LON, H_M, YEAR, GyroParams(), AccelParams(), mp, "leveled",
                     spec.duration_s, spec.outage_s, spec.seed)
    data = tomllib.loads(Path(spec.sim_file).read_text())
    data.pop("source", None)
    sc = load_scenario(data, spec.sim_file)
    lat, lon, h = sc.site.llh()
    outs = [o for o in sc.gnss.outages if o.receivers == "ab"]
    return World(build_trajectory(sc), lat, lon, h, parse_gpst(sc.scenario.start_gpst), sc.imu.gyro,
                 sc.imu.accel, sc.imu.mag, sc.imu.setup, sc.scenario.duration_s,
                 (outs[0].t_start_s, outs[0].t_end_s) if outs else None, sc.scenario.seed)


@dataclass
class Run:
    spec: ScenarioSpec
    t_s: np.ndarray                # per magnetometer sample
    truth_yaw_rad: np.ndarray
    yaw_rad: np.ndarray            # filter yaw at the sample
    sigma_rad: np.ndarray          # published sigma
    source: list[str]
    reason: list[str]              # why that source (the switch's decision)
    raw_mag_rad: np.ndarray        # uncalibrated magnetometer yaw
    cal_mag_rad: np.ndarray        # calibrated magnetometer yaw (before this sample is learned)
    gnss_t_s: np.ndarray
    gnss_yaw_rad: np.ndarray
    first_turn_s: float
    outage_s: tuple[float, float] | None
    bias_sigma_rps: float          # filter's gyro-z bias sigma at the start of the outage (nan if none)
    counts: dict

    def err_deg(self) -> np.ndarray:
        return np.degrees([wrap_pi(a - b) for a, b in zip(self.yaw_rad, self.truth_yaw_rad)])

    def mag_err_deg(self, cal: bool = True) -> np.ndarray:
        y = self.cal_mag_rad if cal else self.raw_mag_rad
        return np.degrees([wrap_pi(a - b) for a, b in zip(y, self.truth_yaw_rad)])


def _misalignment_rad(mp: MagParams, field_ned) -> float:
    """Sensor yaw misalignment making the uncalibrated error at north exactly 20 deg."""
    m = mag_distort(mp, field_ned.field_ned_ut[None, :])[0]     # body = NED at yaw 0, level
    return math.radians(20.0) - wrap_pi(mag_yaw(m, field_ned.declination_rad))


def _trajectory(spec: ScenarioSpec) -> Trajectory:
    rng = np.random.default_rng(spec.seed)
    t_end = spec.duration_s if spec.turn_until_s is None else spec.turn_until_s
    moves = hand_rotation_moves(rng, spec.static_s, t_end, math.radians(10), math.radians(60),
                                math.radians(30), math.radians(400), 1.0, 8.0, False)
    return Trajectory([0.0, 0.0, 0.0], moves, tremor_terms(rng, spec.static_s, t_end, math.radians(0.5)))


def _streams(rng: np.random.Generator) -> tuple[np.random.Generator, ...]:
    """The four independent generators a ``sim.sensors.ErrorChain`` draws from."""
    return tuple(np.random.default_rng(int(x)) for x in rng.integers(1 << 62, size=4))


def run(spec: ScenarioSpec, aiding: AidingParams | None = None) -> Run:
    """Simulate one scenario through the filter and the aiding switch (deterministic)."""
    w = world(spec)
    rng = np.random.default_rng(1000 + w.seed)
    wmm = local_field(w.lat_rad, w.lon_rad, w.h_m, w.when)
    traj = w.traj
    # ---- sensors (physical units, sim.sensors models) ----
    t_imu = np.arange(1, int(w.duration_s * IMU_RATE_HZ) + 1) / IMU_RATE_HZ
    st = traj.state(t_imu)
    c_bn = dcm_bn(st.euler_rad)
    gp, ap, mp = w.gyro, w.accel, w.mag
    gyro = ErrorChain(gp, _streams(rng), IMU_RATE_HZ, gp.options.full_scale)
    acc = ErrorChain(ap, _streams(rng), IMU_RATE_HZ, 3 * 9.80665)
    g_rps = gyro.sample(gyro_truth_rps(c_bn, st.omega_nb_b_rps, w.lat_rad, gp.earth_rate) / DEG).value * DEG
    f_mps2 = acc.sample(accel_truth_mps2(c_bn, st.omega_nb_b_rps, st.omega_dot_b_rps2,
                                         normal_gravity_mps2(w.lat_rad, w.h_m), ap.lever_arm_m)).value
    gyro_axes, acc_axes = TABLE1_AXES[w.setup]          # absent axes are NaN, as the drivers send them
    for i in range(3):
        if i not in gyro_axes:
            g_rps[:, i] = np.nan
        if i not in acc_axes:
            f_mps2[:, i] = np.nan
    t_mag = np.arange(1, int(w.duration_s * mp.options.rate_hz) + 1) / mp.options.rate_hz
    h_ned = wmm.field_ned_ut[None, :] + disturbance_ned_ut(mp.disturbances, t_mag)
    magc = ErrorChain(mp, _streams(rng), mp.options.rate_hz, math.inf, white_sd=mp.white_sd)
    m_ut = magc.sample(mag_distort(mp, mag_truth_ut(dcm_bn(traj.state(t_mag).euler_rad), h_ned))).value
    # ---- GNSS compass heading: truth + white + Gauss-Markov ----
    t_gnss = np.arange(1.0, w.duration_s)
    if w.outage_s:
        t_gnss = t_gnss[(t_gnss < w.outage_s[0]) | (t_gnss >= w.outage_s[1])]
    gm = GaussMarkov(rng, 1, 1.0, math.radians(0.8), 30.0).next(t_gnss.size)[:, 0]
    gnss_yaw = (traj.euler(t_gnss)[0][:, 2] + gm + rng.standard_normal(t_gnss.size) * math.radians(0.5))
    # ---- filter + switch ----
    att = AttitudeFilter(AttitudeParams(mag_aiding="off"), setup=w.setup)
    sw = AidingSwitch(MagCalibration(spec.magcal), aiding)
    n_mag = t_mag.size
    out = {k: np.empty(n_mag) for k in ("yaw", "sig", "raw", "cal")}
    sources, reasons = [], []
    k_imu = 0
    k_gnss = 0
    bias_sigma = math.nan
    t_ns_imu = np.round(t_imu * 1e9).astype(np.int64)
    for j in range(n_mag):
        tm = t_mag[j]
        # gyro samples up to the magnetometer sample, GNSS results as they arrive (0.3 s late)
        while k_imu < t_imu.size and t_imu[k_imu] <= tm:
            k_end = np.searchsorted(t_imu, tm, side="right")
            if k_gnss < t_gnss.size:
                k_end = min(k_end, np.searchsorted(t_imu, t_gnss[k_gnss] + GNSS_LATENCY_S, side="right"))
            k_end = max(k_end, k_imu + 1)
            att.run(t_ns_imu[k_imu:k_end], g_rps[k_imu:k_end], f_mps2[k_imu:k_end])
            k_imu = k_end
            while k_gnss < t_gnss.size and t_gnss[k_gnss] + GNSS_LATENCY_S <= t_imu[k_imu - 1]:
                sw.gnss_to_filter(att, int(round(t_gnss[k_gnss] * 1e9)), float(gnss_yaw[k_gnss]),
                                  math.radians(1.0), True, True)
                k_gnss += 1
        if w.outage_s and math.isnan(bias_sigma) and tm >= w.outage_s[0]:
            bias_sigma = math.sqrt(att.covariance[5, 5])
        o = att.output()
        hl = level_field(m_ut[j], 0.0, 0.0 if math.isnan(o["pitch_rad"]) else float(o["pitch_rad"]))
        out["raw"][j] = mag_yaw(hl, wmm.declination_rad)
        out["cal"][j] = sw.cal.correct(out["raw"][j], hl)[0]
        reasons.append(sw.mag_to_filter(att, int(round(tm * 1e9)), m_ut[j], wmm).reason)
        o = att.output()
        out["yaw"][j] = o["yaw_rad"]
        out["sig"][j] = sw.published_sigma(float(o["sigma_yaw_rad"]))
        sources.append(sw.source)
    truth = np.mod(traj.euler(t_mag)[0][:, 2], 2 * math.pi)
    first_turn = min((m.t0_s for m in traj.moves), default=math.inf)
    return Run(spec, t_mag, truth, out["yaw"], out["sig"], sources, reasons, out["raw"], out["cal"], t_gnss,
               np.mod(gnss_yaw, 2 * math.pi), first_turn, w.outage_s, bias_sigma,
               {**sw.status(), **att.counters()})


# ---- the whole system: simulator byte streams -> pipeline -> fusion (GNSS fixer + switch) ------

SIM_DD = {"sigma_phase_cyc": 0.012, "sigma_code_m": 0.77}      # config/sim.toml: the simulator's model


@dataclass
class FusionRun:
    t_s: np.ndarray                # per published attitude sample, from the start
    err_deg: np.ndarray            # published yaw - truth
    sigma_deg: np.ndarray          # published sigma
    source: np.ndarray
    outage_s: tuple[float, float] | None
    pipeline: object


def run_fusion(sim_file: str, overrides: dict[str, dict] | None = None) -> FusionRun:
    """A simulator scenario through the daemon's pipeline and fusion, as ``compass replay`` runs
    a recording: real GNSS observations, the fixer (float filter, Extended LAMBDA, integrity),
    the inertial filter and the aiding switch; the error against the scenario's truth.
    ``overrides`` replaces keys of the file's tables (``{"scenario": {"seed": 4}}``)."""
    data = tomllib.loads(Path(sim_file).read_text())
    data.pop("source", None)
    for table, keys in (overrides or {}).items():
        data[table] = {**data.get(table, {}), **keys}
    sc = load_scenario(data, sim_file)
    rx = {r: {"type": getattr(sc.gnss, r).type, "port": "unused"} for r in "ab"}
    cfg = from_dict({"imu": {"port": "unused", "setup": sc.imu.setup}, "gnss_dd": SIM_DD, "gnss": rx})
    pipe = Pipeline(cfg)
    t0_ns = 1_000_000_000_000
    truth, out = [], []

    def events():
        for ev in WorldSource(sc).events(t0_ns):
            if ev.port == TRUTH:
                truth.append(json.loads(ev.data))
            else:
                yield ev

    replay(pipe, events(), out.append)
    att = [r for r in truth if r["type"] == "att"]
    tt = np.array([r["t_mono_ns"] for r in att], float)
    ty = np.unwrap(np.radians([r["yaw_deg"] for r in att]))
    t = np.array([o["t_mono_ns"] for o in out], float)
    err = (np.array([o["yaw_deg"] for o in out]) - np.degrees(np.interp(t, tt, ty)) + 180.0) % 360.0 - 180.0
    sig = np.array([np.nan if o["sigma_yaw_deg"] is None else o["sigma_yaw_deg"] for o in out])
    outs = [o for o in sc.gnss.outages if o.receivers == "ab"]
    return FusionRun((t - t0_ns) * 1e-9, err, sig, np.array([o["source"] for o in out]),
                     (outs[0].t_start_s, outs[0].t_end_s) if outs else None, pipe)


def summary_fusion(r: FusionRun) -> dict:
    """Yaw error before the outage (GNSS fixed) and during it (after the switch's timeout)."""
    t0, t1 = r.outage_s
    fixed = (r.t_s >= 20.0) & (r.t_s < t0) & (r.source == "gnss_fixed")
    m = (r.t_s >= t0 + AidingParams().gnss_timeout_s) & (r.t_s < t1)
    src, n = np.unique(r.source[m], return_counts=True)
    return {"fixed_rms_err_deg": float(np.sqrt(np.mean(r.err_deg[fixed] ** 2))),
            "fixed_max_err_deg": float(np.abs(r.err_deg[fixed]).max()),
            "outage_rms_err_deg": float(np.sqrt(np.mean(r.err_deg[m] ** 2))),
            "outage_max_err_deg": float(np.abs(r.err_deg[m]).max()),
            "outage_max_err_over_sigma": float(np.nanmax(np.abs(r.err_deg[m]) / r.sigma_deg[m])),
            "outage_sources": {str(k): int(v) for k, v in zip(src, n)}}


# ---- metrics ----------------------------------------------------------------------------------

def bias_removed_s(r: Run, window_s: float = 1.0, limit_deg: float = 2.0) -> float:
    """Seconds from the first GNSS heading until the moving mean (``window_s``) of the calibrated
    magnetometer yaw error first falls within ``limit_deg`` (the 20 deg initial bias removed)."""
    e = r.mag_err_deg()
    n = int(round(window_s / (r.t_s[1] - r.t_s[0])))
    mm = np.convolve(e, np.ones(n) / n, mode="valid")
    start = int(np.searchsorted(r.t_s, r.gnss_t_s[0]))
    ok = np.flatnonzero(np.abs(mm[start:]) < limit_deg)
    return float(r.t_s[start + ok[0] + n - 1] - r.gnss_t_s[0]) if ok.size else math.inf


def bias_removal_s(r: Run, window_s: float = 3.0, limit_deg: float = 2.0) -> float:
    """Seconds from the first turn until the moving mean (``window_s``) of the calibrated
    magnetometer yaw error stays within ``limit_deg`` to the end of the fixed-GNSS part."""
    e = r.mag_err_deg()
    rate = 1.0 / (r.t_s[1] - r.t_s[0])
    n = int(round(window_s * rate))
    end = r.t_s.size if r.outage_s is None else int(np.searchsorted(r.t_s, r.outage_s[0]))
    mm = np.convolve(e[:end], np.ones(n) / n, mode="valid")
    bad = np.flatnonzero(np.abs(mm) >= limit_deg)
    if bad.size == 0:
        return 0.0
    k = bad[-1] + n
    return float(r.t_s[k] - r.first_turn_s) if k < end else math.inf


def outage_mask(r: Run) -> np.ndarray:
    t0, t1 = r.outage_s
    return (r.t_s >= t0) & (r.t_s < t1)


def gyro_drift_sigma_deg(t_s: np.ndarray, bias_sigma0_rps: float, yaw_sigma0_deg: float) -> np.ndarray:
    """Yaw error sigma after coasting ``t_s`` on the gyro alone, predicted from the gyro's error
    model (the datasheet figures of ``sim.sensors.GyroParams``), not from the filter.

    While coasting the filter's bias estimate is frozen at its value b_hat at the start, so the
    yaw error grows by the integral of b(t) - b_hat = (b(0) - b_hat) + (x(t) - x(0)), x the
    Gauss-Markov bias instability (stationary sigma s = bias_instability / 0.6183, the Allan
    deviation peak of a GM process, IEEE Std 952 Annex C; correlation time tau). With
    I = int_0^T x dt: var(I - T x0) = var(I) - 2 T cov(I, x0) + T^2 s^2, where
    var(I) = 2 s^2 tau^2 (T/tau - 1 + e^(-T/tau)) and cov(I, x0) = s^2 tau (1 - e^(-T/tau)).
    Added: the bias estimate's error at the start (sigma b0, the filter's own figure) times T,
    angle random walk N^2 T, and the yaw error at the start.
    """
    gp = GyroParams()
    s2 = (gp.bias_instability / 0.6183) ** 2
    tau = gp.bias_instability_tau_s
    T = np.asarray(t_s, dtype=float)
    e = np.exp(-T / tau)
    var_gm = 2 * s2 * tau ** 2 * (T / tau - 1 + e) - 2 * T * s2 * tau * (1 - e) + T * T * s2
    var = var_gm + gp.noise_density ** 2 * T + (math.degrees(bias_sigma0_rps) * T) ** 2 + yaw_sigma0_deg ** 2
    return np.sqrt(var)


def summary(runs: dict[str, Run]) -> dict:
    out = {}
    if "fig7" in runs:
        r = runs["fig7"]
        out["fig7"] = {"uncalibrated_err_at_start_deg": float(r.mag_err_deg(cal=False)[0]),
                       "bias_removed_after_first_fix_s": bias_removed_s(r),
                       "settled_after_first_turn_s": bias_removal_s(r)}
    for name in ("fig8", "gyro", "sim-outage"):
        if name not in runs:
            continue
        r = runs[name]
        m = outage_mask(r)
        e = r.err_deg()[m]
        src = [s for s, k in zip(r.source, m) if k]
        out[name] = {
                     "outage_max_err_deg": float(np.abs(e).max()),
                     "outage_rms_err_deg": float(np.sqrt(np.mean(e ** 2))),
                     "outage_end_err_deg": float(e[-1]),
                     "outage_max_err_over_sigma": float(np.max(np.abs(e) / np.degrees(r.sigma_rad[m]))),
                     "outage_sources": {s: src.count(s) for s in sorted(set(src))}}
        if name == "gyro":
            t = r.t_s[m] - r.outage_s[0]
            pred = gyro_drift_sigma_deg(t, r.bias_sigma_rps, float(np.degrees(r.sigma_rad[m][0])))
            out[name]["predicted_sigma_end_deg"] = float(pred[-1])
            out[name]["published_sigma_end_deg"] = float(np.degrees(r.sigma_rad[m][-1]))
            out[name]["max_err_over_predicted_sigma"] = float(np.max(np.abs(e) / pred))
    return out


# ---- plots --------------------------------------------------------------------------------------

def _along(r: Run, t_s: np.ndarray, y_rad: np.ndarray) -> np.ndarray:
    """Angles as degrees on the unwrapped truth (so that every curve shares one branch)."""
    ref = np.interp(t_s, r.t_s, np.unwrap(r.truth_yaw_rad))
    return np.degrees(ref + np.array([wrap_pi(a - b) for a, b in zip(y_rad, ref)]))


def plot(runs: dict[str, Run], directory: str) -> list[str]:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    files = []
    if "fig7" in runs:
        r = runs["fig7"]
        fig, ax = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
        ax[0].plot(r.gnss_t_s, _along(r, r.gnss_t_s, r.gnss_yaw_rad), "k.", ms=3, label="GNSS yaw (fixed)")
        ax[0].plot(r.t_s, _along(r, r.t_s, r.raw_mag_rad), color="0.6", lw=0.8, label="magnetometer, uncalibrated")
        ax[0].plot(r.t_s, _along(r, r.t_s, r.cal_mag_rad), color="C0", lw=0.8, label="magnetometer, calibrated online")
        ax[0].set_ylabel("yaw [deg]")
        ax[0].legend(fontsize=8)
        ax[0].set_title("Online calibration of the magnetic field sensor (cf. paper Fig. 7)")
        ax[1].plot(r.t_s, r.mag_err_deg(cal=False), color="0.6", lw=0.8, label="uncalibrated")
        ax[1].plot(r.t_s, r.mag_err_deg(), color="C0", lw=0.8, label=f"calibrated ({r.spec.magcal.mode})")
        ax[1].axvline(r.first_turn_s, color="k", lw=0.5, ls="--")
        ax[1].axhspan(-2, 2, color="C2", alpha=0.15)
        ax[1].set_ylim(-40, 40)
        ax[1].set_xlabel("time [s]")
        ax[1].set_ylabel("magnetometer yaw error [deg]")
        ax[1].legend(fontsize=8)
        fig.tight_layout()
        files.append(str(d / "magcal_fig7.png"))
        fig.savefig(files[-1], dpi=110)
        plt.close(fig)
    for name, title in (("fig8", "Inertial yaw during a GNSS outage, calibrated magnetometer (cf. paper Fig. 8)"),
                        ("gyro", "Gyro-only coasting, magnetometer disturbed during the outage"),
                        ("sim-outage", "Simulator scenario outage.toml (its trajectory and sensors)")):
        if name not in runs:
            continue
        r = runs[name]
        m = outage_mask(r)
        fig, ax = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
        ax[0].plot(r.gnss_t_s, _along(r, r.gnss_t_s, r.gnss_yaw_rad), "k.", ms=2, label="GNSS yaw (fixed)")
        ax[0].plot(r.t_s, _along(r, r.t_s, r.yaw_rad), color="C0", lw=0.8, label="inertial filter yaw")
        ax[0].axvspan(*r.outage_s, color="C3", alpha=0.08, label="GNSS outage")
        ax[0].set_ylabel("yaw [deg]")
        ax[0].legend(fontsize=8)
        ax[0].set_title(title)
        e = r.err_deg()
        sig = np.degrees(r.sigma_rad)
        ax[1].plot(r.t_s, e, color="C0", lw=0.8, label="filter yaw error")
        ax[1].plot(r.t_s, 3 * sig, color="C1", lw=0.8, ls="--", label="3 x published sigma")
        ax[1].plot(r.t_s, -3 * sig, color="C1", lw=0.8, ls="--")
        if name == "gyro":
            t = r.t_s[m] - r.outage_s[0]
            pred = gyro_drift_sigma_deg(t, r.bias_sigma_rps, float(sig[m][0]))
            ax[1].plot(r.t_s[m], 3 * pred, color="C3", lw=0.8, ls=":", label="3 sigma, gyro model")
            ax[1].plot(r.t_s[m], -3 * pred, color="C3", lw=0.8, ls=":")
            ax[1].set_ylim(-25, 25)
        else:
            ax[1].axhspan(-2, 2, color="C2", alpha=0.15, label="+-2 deg")
            ax[1].set_ylim(-6, 6)
        ax[1].axvspan(*r.outage_s, color="C3", alpha=0.08)
        ax[1].set_xlabel("time [s]")
        ax[1].set_ylabel("yaw error [deg]")
        ax[1].legend(fontsize=8, loc="upper left")
        fig.tight_layout()
        files.append(str(d / f"magcal_{name}.png"))
        fig.savefig(files[-1], dpi=110)
        plt.close(fig)
    return files


def monte_carlo(seeds, magcal: MagCalParams | None = None) -> dict:
    """fig8 and gyro over several seeds: per seed the outage's max error, max |error| / sigma
    (fig8) and the end error against the predicted sigma (gyro)."""
    mc = magcal or MagCalParams()
    rows = []
    for seed in seeds:
        f = summary({"fig8": run(replace(SCENARIOS["fig8"], seed=seed, magcal=mc))})["fig8"]
        g = summary({"gyro": run(replace(SCENARIOS["gyro"], seed=seed, magcal=mc))})["gyro"]
        rows.append({"seed": seed, "fig8_max_err_deg": f["outage_max_err_deg"],
                     "fig8_rms_err_deg": f["outage_rms_err_deg"],
                     "fig8_max_err_over_sigma": f["outage_max_err_over_sigma"],
                     "gyro_end_err_deg": g["outage_end_err_deg"],
                     "gyro_predicted_sigma_end_deg": g["predicted_sigma_end_deg"],
                     "gyro_published_sigma_end_deg": g["published_sigma_end_deg"],
                     "gyro_max_err_over_predicted": g["max_err_over_predicted_sigma"]})
    mx = np.array([r["fig8_max_err_deg"] for r in rows])
    ge = np.array([r["gyro_end_err_deg"] for r in rows])
    return {"rows": rows, "fig8_within_2deg": int(np.sum(mx < 2.0)), "runs": len(rows),
            "fig8_max_err_deg_median": float(np.median(mx)), "fig8_max_err_deg_worst": float(mx.max()),
            "gyro_end_err_rms_deg": float(np.sqrt(np.mean(ge ** 2))),
            "gyro_predicted_sigma_end_deg_mean": float(np.mean([r["gyro_predicted_sigma_end_deg"] for r in rows])),
            "gyro_published_sigma_end_deg_mean": float(np.mean([r["gyro_published_sigma_end_deg"] for r in rows]))}


def plot_fusion(r: FusionRun, path: str, title: str) -> str:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(9, 3.8))
    k = slice(None, None, 10)
    ax.plot(r.t_s[k], r.err_deg[k], color="C0", lw=0.7, label="published yaw error")
    ax.plot(r.t_s[k], 3 * r.sigma_deg[k], color="C1", lw=0.8, ls="--", label="3 x published sigma")
    ax.plot(r.t_s[k], -3 * r.sigma_deg[k], color="C1", lw=0.8, ls="--")
    ax.axvspan(*r.outage_s, color="C3", alpha=0.08, label="GNSS outage (both receivers)")
    ax.axhspan(-2, 2, color="C2", alpha=0.12, label="+-2 deg")
    ax.set_ylim(-6, 6)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("yaw error [deg]")
    ax.set_title(title)
    ax.legend(fontsize=8, loc="lower left", ncol=2)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m analysis.magcal_scenarios", description=__doc__.split("\n")[0])
    ap.add_argument("--plot-dir", metavar="DIR")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--mode", choices=("step", "interp", "fourier"), default=MagCalParams().mode)
    ap.add_argument("--iron", action=argparse.BooleanOptionalAction, default=MagCalParams().iron)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--monte-carlo", type=int, metavar="N", help="fig8 and gyro over seeds 1..N instead")
    ap.add_argument("--fusion", action="store_true",
                    help="also the whole system (pipeline, GNSS fixer, fusion) on sim/scenarios/outage.toml")
    args = ap.parse_args(argv)
    mc = MagCalParams(mode=args.mode, iron=args.iron)
    if args.monte_carlo:
        res = monte_carlo(range(1, args.monte_carlo + 1), mc)
        if args.json:
            print(json.dumps(res, indent=1))
        else:
            for r in res["rows"]:
                print("  ".join(f"{k}={v:.2f}" if isinstance(v, float) else f"{k}={v}" for k, v in r.items()))
            print({k: v for k, v in res.items() if k != "rows"})
        return 0
    runs = {k: run(replace(v, magcal=mc, seed=args.seed)) for k, v in SCENARIOS.items()}
    res = summary(runs)
    print(json.dumps(res, indent=1) if args.json else "\n".join(f"{k}: {v}" for k, v in res.items()))
    if args.plot_dir:
        for f in plot(runs, args.plot_dir):
            print("wrote", f)
    if args.fusion:
        fr = run_fusion(SCENARIOS["sim-outage"].sim_file)
        res = summary_fusion(fr)
        print(json.dumps({"fusion-outage": res}, indent=1) if args.json else f"fusion-outage: {res}")
        if args.plot_dir:
            print("wrote", plot_fusion(fr, str(Path(args.plot_dir) / "magcal_fusion-outage.png"),
                                       "Whole system on sim/scenarios/outage.toml (fixer + filter + switch)"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
