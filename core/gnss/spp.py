"""Single point positioning from L1-band pseudoranges of GPS, Galileo, BeiDou and QZSS
(iterated weighted least squares), one receiver-clock term per system.

:func:`spp(epoch, store, params=SppParams(), x0_ecef_m=None, systems=None) -> SppSolution`
estimates the receiver position (ECEF, m) and clock biases (m) of one
:class:`core.frames.GnssEpoch`. Model of a pseudorange of system S:
``P = rho_sagnac + c dt_r,S - c dt_sv + I + T + e`` with the satellite state at the signal
transmit time (:func:`core.gnss.orbit.sat_state_at_transmit`), the broadcast Klobuchar
ionosphere when ``store.iono`` is set (:func:`klobuchar_delay_m`, scaled by (f_L1 / f)^2 for
B1I), the Saastamoinen troposphere with a standard atmosphere (:func:`saastamoinen_delay_m`),
elevation weighting ``sigma = sigma_code_m / sin(el)`` and an elevation/C/N0 mask. The clock of
each system absorbs its time-scale offset to GPS time (GGTO, BDT's broadcast offset) and the
receiver's inter-system hardware bias, so no such offset is modelled. After convergence the
satellite with the largest normalised residual is excluded while it exceeds ``outlier_sigma``
and enough remain. ``systems`` (RINEX letters) restricts the satellites used; None: every
system with ephemerides (GLONASS never: no GLONASS orbits here).

:func:`receiver_clock(epoch, store, pos_ecef_m, params, system="G") -> (clock_bias_m, n_used)` is
the clock-only solution of one system at a known position (used for the slave receiver, whose
position differs by the baseline only).

The solution also carries, per satellite with an ephemeris (key ``sv``, "E11"), its
:class:`core.gnss.orbit.SatState`, azimuth, elevation and the unit line of sight, so the
double-difference builder reuses them. ``clock_bias_m`` is the clock of ``clock_system``: GPS
when GPS is used, else the first used of Galileo, BeiDou, QZSS; ``clocks_m`` has every one.
"""

from __future__ import annotations

from dataclasses import dataclass, field
import math

import numpy as np

from core.constants import C_MPS, F_L1_HZ, PI_GPS
from core.frames import GnssEpoch, KlobucharIono
from core.geodesy import ecef_to_geodetic, enu_rotation
from core.gnss.orbit import EphemerisStore, SatState, range_sagnac, sat_state_at_transmit
from core.gnss.signals import FIXABLE_SYSTEMS, carrier_hz
from core.params import check

__all__ = ["SppParams", "SppSolution", "spp", "receiver_clock", "klobuchar_delay_m",
           "saastamoinen_delay_m"]


@dataclass(frozen=True)
class SppParams:
    elevation_mask_deg: float = 10.0
    cn0_mask_dbhz: float = 0.0
    sigma_code_m: float = 3.0          # zenith pseudorange sigma (noise + multipath + models)
    max_iterations: int = 12
    convergence_m: float = 1e-4
    outlier_sigma: float = 5.0         # normalised-residual exclusion threshold
    use_ionosphere: bool = True        # broadcast Klobuchar, when the store has coefficients
    use_troposphere: bool = True

    def __post_init__(self):
        check(-5.0 <= self.elevation_mask_deg < 60.0, "elevation_mask_deg", "-5..60 deg")
        check(0.0 <= self.cn0_mask_dbhz < 60.0, "cn0_mask_dbhz", "0..60 dB-Hz")
        check(0.01 <= self.sigma_code_m <= 100.0, "sigma_code_m", "0.01..100 m")
        check(2 <= self.max_iterations <= 100, "max_iterations", "2..100")
        check(0.0 < self.convergence_m <= 1.0, "convergence_m", "0..1 m")
        check(self.outlier_sigma >= 2.0, "outlier_sigma", ">= 2")


@dataclass(frozen=True)
class SppSolution:
    ok: bool
    reason: str                        # "" when ok, else why there is no solution
    week: int
    tow_s: float                       # receiver time tag of the epoch
    pos_ecef_m: np.ndarray             # (3,)
    lat_rad: float
    lon_rad: float
    h_m: float
    clock_bias_m: float                # c * dt_r of clock_system
    svs: tuple[str, ...] = ()          # satellites used
    residuals_m: np.ndarray = field(default_factory=lambda: np.zeros(0))
    excluded: tuple[str, ...] = ()     # excluded as outliers
    cov_m2: np.ndarray = field(default_factory=lambda: np.full((4, 4), np.nan))  # x y z, c*dt per system
    sats: dict = field(default_factory=dict)      # sv -> SatState (transmit time)
    az_rad: dict = field(default_factory=dict)     # sv -> azimuth (all with ephemeris, not only used)
    el_rad: dict = field(default_factory=dict)
    los_ecef: dict = field(default_factory=dict)   # sv -> unit vector receiver -> satellite
    iterations: int = 0
    clock_system: str = "G"            # the system of clock_bias_m
    clocks_m: dict = field(default_factory=dict)   # system letter -> c * dt_r,S

    @property
    def clock_bias_s(self) -> float:
        return self.clock_bias_m / C_MPS

    @property
    def sigma_pos_m(self) -> float:
        """3-D position standard deviation, sqrt(trace of the weighted position covariance), m."""
        return float(math.sqrt(np.trace(self.cov_m2[:3, :3]))) if self.ok else math.nan


def klobuchar_delay_m(iono: KlobucharIono, lat_rad: float, lon_rad: float, az_rad: float,
                      el_rad: float, tow_s: float) -> float:
    """L1 ionospheric group delay (m), IS-GPS-200 20.3.3.5.2.5 (angles in semicircles inside)."""
    phi_u, lam_u = lat_rad / PI_GPS, lon_rad / PI_GPS
    el_sc = el_rad / PI_GPS
    psi = 0.0137 / (el_sc + 0.11) - 0.022                   # Earth-centred angle
    phi_i = min(max(phi_u + psi * math.cos(az_rad), -0.416), 0.416)
    lam_i = lam_u + psi * math.sin(az_rad) / math.cos(phi_i * PI_GPS)
    phi_m = phi_i + 0.064 * math.cos((lam_i - 1.617) * PI_GPS)   # geomagnetic latitude
    t = math.fmod(4.32e4 * lam_i + tow_s, 86400.0)
    if t < 0.0:
        t += 86400.0
    amp = sum(a * phi_m ** k for k, a in enumerate(iono.alpha))
    per = sum(b * phi_m ** k for k, b in enumerate(iono.beta))
    amp = max(amp, 0.0)
    per = max(per, 72000.0)
    x = 2.0 * math.pi * (t - 50400.0) / per
    f = 1.0 + 16.0 * (0.53 - el_sc) ** 3                    # obliquity factor
    if abs(x) < 1.57:
        delay_s = f * (5e-9 + amp * (1.0 - x * x / 2.0 + x ** 4 / 24.0))
    else:
        delay_s = f * 5e-9
    return C_MPS * delay_s


def saastamoinen_delay_m(lat_rad: float, h_m: float, el_rad: float, humidity: float = 0.7) -> float:
    """Slant tropospheric delay (m): Saastamoinen with a standard atmosphere at height h."""
    if el_rad <= 0.0:
        return 0.0
    hgt = min(max(h_m, 0.0), 10000.0)
    pres_hpa = 1013.25 * (1.0 - 2.2557e-5 * hgt) ** 5.2568
    temp_k = 15.0 - 6.5e-3 * hgt + 273.16
    e_hpa = 6.108 * humidity * math.exp((17.15 * temp_k - 4684.0) / (temp_k - 38.45))
    z = math.pi / 2.0 - el_rad
    dry = 0.0022768 * pres_hpa / (1.0 - 0.00266 * math.cos(2.0 * lat_rad) - 0.00028 * hgt / 1e3) / math.cos(z)
    wet = 0.002277 * (1255.0 / temp_k + 0.05) * e_hpa / math.cos(z)
    return dry + wet


def _iono_scale(sv: str, signal: str) -> float:
    """(f_L1 / f)^2: the Klobuchar L1 delay on another carrier (1.0 exactly on 1575.42 MHz)."""
    f = carrier_hz(sv[0], signal)
    return 1.0 if f == F_L1_HZ else (F_L1_HZ / f) ** 2


def _candidates(epoch: GnssEpoch, store: EphemerisStore, params: SppParams, systems):
    """Usable (sv, pseudorange, SatState, iono scale) of an epoch: a system in ``systems``, valid
    code, ephemeris, C/N0 mask."""
    out = []
    for s in epoch.sats:
        if s.system not in systems:
            continue
        if not s.pr_valid or not (1e7 < s.pseudorange_m < 5e7):
            continue
        if params.cn0_mask_dbhz > 0.0 and not (s.cn0_dbhz >= params.cn0_mask_dbhz):
            continue
        sv = s.sv
        eph = store.select(sv, epoch.gps_week, epoch.tow_s)
        if eph is None:
            continue
        out.append((sv, s.pseudorange_m, sat_state_at_transmit(eph, epoch.gps_week, epoch.tow_s,
                                                                  s.pseudorange_m), _iono_scale(sv, s.signal)))
    return out


def _corrections(st: SatState, x: np.ndarray, geo, params: SppParams, store: EphemerisStore,
                 tow_s: float, iono_scale: float = 1.0):
    """Range, line of sight, az, el and modelled delays for satellite state st at position x."""
    rho, los = range_sagnac(st.pos_m, x)
    lat, lon, h = geo
    enu = enu_rotation(lat, lon) @ los
    el = math.asin(max(-1.0, min(1.0, enu[2])))
    az = math.atan2(enu[0], enu[1]) % (2.0 * math.pi)
    delay = 0.0
    if params.use_troposphere:
        delay += saastamoinen_delay_m(lat, h, el)
    if params.use_ionosphere and store.iono is not None:
        delay += iono_scale * klobuchar_delay_m(store.iono, lat, lon, az, el, tow_s)
    return rho, los, az, el, delay


def spp(epoch: GnssEpoch, store: EphemerisStore, params: SppParams = SppParams(),
        x0_ecef_m=None, systems=None) -> SppSolution:
    """Position and clocks of the receiver of ``epoch``; ``ok=False`` with a reason if impossible."""
    systems = FIXABLE_SYSTEMS if systems is None else tuple(systems)
    cands = _candidates(epoch, store, params, systems)
    present = [q for q in FIXABLE_SYSTEMS if any(c[0][0] == q for c in cands)]
    col = {q: 3 + k for k, q in enumerate(present)}          # one clock column per system
    n_par = 3 + len(present)
    x = np.zeros(n_par)
    if x0_ecef_m is not None:
        x[:3] = np.asarray(x0_ecef_m, dtype=float)
    mask = math.radians(params.elevation_mask_deg)
    excluded: list[str] = []
    clock_sys = present[0] if present else "G"

    def fail(reason, it=0):
        lat = lon = h = math.nan
        return SppSolution(False, reason, epoch.gps_week, epoch.tow_s, x[:3].copy(), lat, lon, h,
                           float(x[col[clock_sys]]) if present else 0.0, excluded=tuple(excluded),
                           iterations=it, clock_system=clock_sys)

    if len(cands) < 3 + max(len(present), 1):
        return fail(f"{len(cands)} satellites with code and ephemeris (need {3 + max(len(present), 1)})")
    it = 0
    while True:
        for it in range(1, params.max_iterations + 1):
            near_surface = np.linalg.norm(x[:3]) > 6.0e6
            geo = ecef_to_geodetic(x[:3]) if near_surface else (0.0, 0.0, 0.0)
            rows, res, w, used = [], [], [], []
            info = {}
            for sv, pr, st, iono_k in cands:
                if sv in excluded:
                    continue
                rho, los, az, el, delay = _corrections(st, x[:3], geo, params, store, epoch.tow_s, iono_k)
                info[sv] = (az, el, los)
                if near_surface:
                    if el < mask:
                        continue
                else:
                    delay, el = 0.0, math.pi / 2     # far from the solution: no models, no mask
                row = np.zeros(n_par)
                row[:3] = -los
                row[col[sv[0]]] = 1.0
                rows.append(row)
                res.append(pr - (rho + x[col[sv[0]]] - C_MPS * st.clock_s + delay))
                w.append((math.sin(max(el, 0.05)) / params.sigma_code_m) ** 2)
                used.append(sv)
            in_use = {q[0] for q in used}
            if len(used) < 3 + len(in_use) or len(in_use) < len(present):
                if len(in_use) < len(present) and len(used) >= 4:
                    # a system lost all its satellites to the mask: drop its clock and go on
                    present = [q for q in present if q in in_use]
                    keep = [0, 1, 2] + [col[q] for q in present]
                    x = x[keep]
                    col = {q: 3 + k for k, q in enumerate(present)}
                    n_par = 3 + len(present)
                    clock_sys = present[0]
                    continue
                return fail(f"{len(used)} satellites above the mask (need {3 + max(len(in_use), 1)})", it)
            a = np.array(rows)
            wv = np.array(w)
            n_mat = a.T @ (a * wv[:, None])
            try:
                dx = np.linalg.solve(n_mat, a.T @ (wv * np.array(res)))
            except np.linalg.LinAlgError:
                return fail("singular geometry", it)
            x = x + dx
            if np.linalg.norm(dx) < params.convergence_m and near_surface:
                break
        else:
            return fail("no convergence", it)
        # residuals at the converged point
        r = np.array(res) - a @ dx
        norm_res = np.abs(r) * np.sqrt(wv)
        worst = int(np.argmax(norm_res))
        if norm_res[worst] > params.outlier_sigma and len(used) > n_par + 1:
            excluded.append(used[worst])
            continue
        break
    lat, lon, h = ecef_to_geodetic(x[:3])
    cov = np.linalg.inv(n_mat)
    sats = {sv: st for sv, _, st, _ in cands}
    clocks = {q: float(x[col[q]]) for q in present}
    return SppSolution(
        True, "", epoch.gps_week, epoch.tow_s, x[:3].copy(), lat, lon, h, clocks[clock_sys],
        svs=tuple(used), residuals_m=r, excluded=tuple(excluded), cov_m2=cov, sats=sats,
        az_rad={p: v[0] for p, v in info.items()}, el_rad={p: v[1] for p, v in info.items()},
        los_ecef={p: v[2] for p, v in info.items()}, iterations=it, clock_system=clock_sys,
        clocks_m=clocks)


def receiver_clock(epoch: GnssEpoch, store: EphemerisStore, pos_ecef_m,
                   params: SppParams = SppParams(), system: str = "G") -> tuple[float, int]:
    """Weighted clock-only solution of ``system`` (c * dt_r in m, satellites used) at a known
    position.

    Returns (nan, n) if fewer than one satellite is usable. Median-based outlier rejection.
    """
    pos = np.asarray(pos_ecef_m, dtype=float)
    geo = ecef_to_geodetic(pos)
    mask = math.radians(params.elevation_mask_deg)
    res, w = [], []
    for sv, pr, st, iono_k in _candidates(epoch, store, params, (system,)):
        rho, _, _, el, delay = _corrections(st, pos, geo, params, store, epoch.tow_s, iono_k)
        if el < mask:
            continue
        res.append(pr - (rho - C_MPS * st.clock_s + delay))
        w.append((math.sin(el) / params.sigma_code_m) ** 2)
    if not res:
        return math.nan, 0
    res_a, w_a = np.array(res), np.array(w)
    med = float(np.median(res_a))
    keep = np.abs(res_a - med) * np.sqrt(w_a) < params.outlier_sigma
    if not np.any(keep):
        return med, len(res)
    return float(np.sum(res_a[keep] * w_a[keep]) / np.sum(w_a[keep])), int(np.sum(keep))
