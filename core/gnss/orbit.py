"""Satellite orbits and clocks from broadcast Keplerian ephemerides: GPS and QZSS LNAV
(IS-GPS-200 Table 20-IV, IS-QZSS-PNT 5.5), Galileo I/NAV (OS SIS ICD 5.1.1) and BeiDou D1/D2
(BDS-SIS-ICD-B1I-3.0 5.2.4.12), each with its own GM, Earth rotation rate and relativistic
constant (core.constants), the BeiDou GEO rotation for PRN 1-5 and 59-63, and the CNAV-type
rates (``a_dot_mps``, ``delta_n_dot_rps2``) when an ephemeris has them.

Times are GPS system time given as ``(week, tow_s)`` (full week number, seconds of week), the
ephemerides' too (converted at the driver); the difference to the ephemeris reference time is
taken over full weeks, so week crossovers are exact and no +-302400 s wrap is needed. Only the
longitude of the ascending node needs toe in the system's own time scale (Omega_0 refers to the
start of the system's week): BeiDou's is toe - 14 s (core.gnss.timescales).

Main entry points

* :func:`sat_state(eph, week, tow_s) -> SatState` -- ECEF position/velocity (in the ECEF frame
  *at* that instant) and the L1-band clock offset (af0..af2 polynomial + relativistic term - the
  ephemeris's ``tgd_s``) of one satellite at GPS time t.
* :func:`sat_state_at_transmit(eph, week, tow_rx_s, pseudorange_m) -> SatState` -- the same at the
  signal transmit time t_tx = t_rx - P/c - dt_sv (the usual receiver-side usage).
* :func:`range_sagnac(sat_pos_m, rx_pos_m) -> (range_m, los_unit)` -- geometric range from the
  receiver to a satellite position given in the ECEF frame of transmit time, with the Earth
  rotation during the signal flight (Sagnac) applied; ``los_unit`` points receiver -> satellite.
* :class:`EphemerisStore` -- keeps ephemerides per satellite (``sv``, "E11"), rejects unhealthy
  and implausible ones (counted), and :meth:`EphemerisStore.select` picks the one valid at a
  given time.
"""

from __future__ import annotations

from dataclasses import dataclass
import math

import numpy as np

from core.constants import (C_MPS, F_REL_BDS_S_PER_SQRT_M, F_REL_GAL_S_PER_SQRT_M, F_REL_S_PER_SQRT_M,
                            GM_BDS_M3PS2, GM_GAL_M3PS2, GM_WGS84_M3PS2, OMEGA_E_BDS_RPS, OMEGA_E_GAL_RPS,
                            OMEGA_E_RPS, SECONDS_PER_WEEK)
from core.frames import KeplerEphemeris
from core.gnss.signals import is_beidou_geo
from core.gnss.timescales import BDT_TO_GPST_S

__all__ = [
    "SatState",
    "sat_state",
    "sat_state_at_transmit",
    "sagnac_rotate",
    "range_sagnac",
    "EphemerisStore",
    "ORBIT_CONSTANTS",
    "usable_health",
    "fit_half_window_s",
]

# system -> (GM m^3/s^2, Earth rotation rate rad/s, relativistic F s/sqrt(m))
ORBIT_CONSTANTS = {
    "G": (GM_WGS84_M3PS2, OMEGA_E_RPS, F_REL_S_PER_SQRT_M),
    "J": (GM_WGS84_M3PS2, OMEGA_E_RPS, F_REL_S_PER_SQRT_M),
    "E": (GM_GAL_M3PS2, OMEGA_E_GAL_RPS, F_REL_GAL_S_PER_SQRT_M),
    "C": (GM_BDS_M3PS2, OMEGA_E_BDS_RPS, F_REL_BDS_S_PER_SQRT_M),
}
# BeiDou GEO: the orbit is computed in a frame inclined by -5 deg about x (ICD 5.2.4.12)
_COS_5, _SIN_5 = math.cos(math.radians(-5.0)), math.sin(math.radians(-5.0))


@dataclass(frozen=True, slots=True)
class SatState:
    """Satellite state at one GPS instant (ECEF of that instant, SI units)."""

    sv: str                      # "G05", "E11"
    week: int
    tow_s: float                 # the GPS time the state refers to
    pos_m: np.ndarray            # (3,) ECEF position
    vel_mps: np.ndarray          # (3,) ECEF velocity (Earth rotation removed: d/dt in ECEF)
    clock_s: float               # satellite clock offset for L1-band users (incl. relativity, -tgd_s)
    clock_rate_sps: float        # its time derivative
    rel_s: float                 # relativistic part of clock_s (F e sqrt(A) sin E)
    iode: int


def _kepler(m_rad: float, e: float) -> float:
    """Eccentric anomaly E from M = E - e sin E by Newton iteration (|dE| < 1e-15)."""
    ek = m_rad if e < 0.8 else math.pi
    for _ in range(30):
        d = (ek - e * math.sin(ek) - m_rad) / (1.0 - e * math.cos(ek))
        ek -= d
        if abs(d) < 1e-15:
            break
    return ek


def _toe_system_s(eph: KeplerEphemeris) -> float:
    """toe in seconds of the system's own week (the epoch of Omega_0): BDT = GPST - 14 s."""
    if eph.system != "C":
        return eph.toe_s
    return (eph.toe_s - BDT_TO_GPST_S) % SECONDS_PER_WEEK


def sat_state(eph: KeplerEphemeris, week: int, tow_s: float) -> SatState:
    """Position, velocity and clock of ``eph``'s satellite at GPS time (week, tow_s).

    IS-GPS-200 Table 20-IV (orbit) and 20.3.3.3.3 (clock, relativity, TGD); the same algorithm
    with the system's constants for Galileo and BeiDou MEO/IGSO, and the GEO variant for BeiDou
    PRN 1-5, 59-63 (module docstring).
    """
    gm, omega_e, f_rel = ORBIT_CONSTANTS[eph.system]
    a_m = eph.sqrt_a_sqrtm ** 2
    tk = (week - eph.week) * SECONDS_PER_WEEK + (tow_s - eph.toe_s)
    n0 = math.sqrt(gm / (a_m ** 3))
    n = n0 + eph.delta_n_rps
    m_dot = n                                             # dM/dt
    if eph.delta_n_dot_rps2 != 0.0:                       # CNAV-type: n_A = n0 + dn + dn_dot tk / 2
        n += 0.5 * eph.delta_n_dot_rps2 * tk
        m_dot = n + 0.5 * eph.delta_n_dot_rps2 * tk
    ak_m = a_m + eph.a_dot_mps * tk if eph.a_dot_mps != 0.0 else a_m   # CNAV-type: A_k = A0 + A_dot tk
    mk = eph.m0_rad + n * tk
    e = eph.e
    ek = _kepler(mk, e)
    sek, cek = math.sin(ek), math.cos(ek)
    one_m_ecos = 1.0 - e * cek
    sq1me2 = math.sqrt(1.0 - e * e)
    vk = math.atan2(sq1me2 * sek, cek - e)                 # true anomaly
    phik = vk + eph.omega_rad                             # argument of latitude
    s2p, c2p = math.sin(2.0 * phik), math.cos(2.0 * phik)
    duk = eph.cus_rad * s2p + eph.cuc_rad * c2p             # second harmonic corrections
    drk = eph.crs_m * s2p + eph.crc_m * c2p
    dik = eph.cis_rad * s2p + eph.cic_rad * c2p
    uk = phik + duk
    rk = ak_m * one_m_ecos + drk
    ik = eph.i0_rad + dik + eph.idot_rps * tk
    xp, yp = rk * math.cos(uk), rk * math.sin(uk)          # position in the orbital plane
    geo = is_beidou_geo(eph.system, eph.prn)
    # Longitude of the node: in ECEF (Omega_dot - Omega_e), or for a BeiDou GEO in the inertial
    # frame of toe (Omega_dot alone; the Earth rotation over tk is applied below).
    om_dot = eph.omega_dot_rps if geo else eph.omega_dot_rps - omega_e
    omk = eph.omega0_rad + om_dot * tk - omega_e * _toe_system_s(eph)
    so, co = math.sin(omk), math.cos(omk)
    si, ci = math.sin(ik), math.cos(ik)
    pos = np.array([xp * co - yp * ci * so, xp * so + yp * ci * co, yp * si])

    # Velocity: time derivatives of the same equations (IS-GPS-200 Table 20-IV, rev. L+).
    ek_dot = m_dot / one_m_ecos
    vk_dot = ek_dot * sq1me2 / one_m_ecos
    ik_dot = eph.idot_rps + 2.0 * vk_dot * (eph.cis_rad * c2p - eph.cic_rad * s2p)
    uk_dot = vk_dot + 2.0 * vk_dot * (eph.cus_rad * c2p - eph.cuc_rad * s2p)
    rk_dot = e * ak_m * ek_dot * sek + 2.0 * vk_dot * (eph.crs_m * c2p - eph.crc_m * s2p)
    if eph.a_dot_mps != 0.0:
        rk_dot += eph.a_dot_mps * one_m_ecos
    xp_dot = rk_dot * math.cos(uk) - yp * uk_dot
    yp_dot = rk_dot * math.sin(uk) + xp * uk_dot
    vel = np.array([
        -xp * om_dot * so + xp_dot * co - yp_dot * so * ci - yp * (om_dot * co * ci - ik_dot * so * si),
        xp * om_dot * co + xp_dot * so + yp_dot * co * ci - yp * (om_dot * so * ci + ik_dot * co * si),
        yp_dot * si + yp * ik_dot * ci,
    ])
    if geo:
        pos, vel = _beidou_geo_to_ecef(pos, vel, omega_e * tk, omega_e)

    # Clock (20.3.3.3.3.1): polynomial about toc, relativistic term, L1-band group delay.
    dtc = (week - eph.week) * SECONDS_PER_WEEK + (tow_s - eph.toc_s)
    rel = f_rel * e * eph.sqrt_a_sqrtm * sek
    rel_dot = f_rel * e * eph.sqrt_a_sqrtm * cek * ek_dot
    clk = eph.af0_s + eph.af1_sps * dtc + eph.af2_sps2 * dtc * dtc + rel - eph.tgd_s
    clk_dot = eph.af1_sps + 2.0 * eph.af2_sps2 * dtc + rel_dot
    return SatState(eph.sv, week, tow_s, pos, vel, clk, clk_dot, rel, eph.iode)


def _beidou_geo_to_ecef(pos_g: np.ndarray, vel_g: np.ndarray, angle_rad: float,
                        omega_e: float) -> tuple[np.ndarray, np.ndarray]:
    """BeiDou GEO: ECEF = R_Z(Omega_e tk) R_X(-5 deg) [X_G, Y_G, Z_G] (BDS-SIS-ICD-B1I-3.0
    5.2.4.12, R_X(p) = [[1,0,0],[0,cos p,sin p],[0,-sin p,cos p]], R_Z(p) = [[cos p,sin p,0],
    [-sin p,cos p,0],[0,0,1]]); the velocity is the time derivative of the same product."""
    xg, yg, zg = pos_g
    vxg, vyg, vzg = vel_g
    # R_X(-5 deg)
    y5, z5 = _COS_5 * yg + _SIN_5 * zg, -_SIN_5 * yg + _COS_5 * zg
    vy5, vz5 = _COS_5 * vyg + _SIN_5 * vzg, -_SIN_5 * vyg + _COS_5 * vzg
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    pos = np.array([c * xg + s * y5, -s * xg + c * y5, z5])
    # d/dt R_Z(w t) q = w [[-s, c, 0], [-c, -s, 0], [0, 0, 0]] q + R_Z q_dot
    vel = np.array([c * vxg + s * vy5 + omega_e * (-s * xg + c * y5),
                    -s * vxg + c * vy5 + omega_e * (-c * xg - s * y5),
                    vz5])
    return pos, vel


def _norm_time(week: int, tow_s: float) -> tuple[int, float]:
    """Bring tow into [0, 604800) by moving whole weeks."""
    shift = math.floor(tow_s / SECONDS_PER_WEEK)
    return week + int(shift), tow_s - shift * SECONDS_PER_WEEK


def sat_state_at_transmit(eph: KeplerEphemeris, week: int, tow_rx_s: float,
                          pseudorange_m: float) -> SatState:
    """Satellite state at the transmit time of a signal received at receiver time tow_rx_s.

    t_tx = t_rx - P/c - dt_sv(t_tx) (IS-GPS-200 20.3.3.3.3.1; the receiver clock error is
    contained in P, so t_tx is the true GPS transmit time to the accuracy of the satellite
    clock model). The returned position is in the ECEF frame of t_tx; use
    :func:`range_sagnac` to compare it with a receiver position at t_rx.
    """
    t_sv = tow_rx_s - pseudorange_m / C_MPS
    dt_sv = 0.0
    for _ in range(2):                                     # dt_sv varies by < 1e-11 s over 1 ms
        st = sat_state(eph, week, t_sv - dt_sv)
        dt_sv = st.clock_s
    w, t = _norm_time(week, t_sv - dt_sv)
    return sat_state(eph, w, t)


def sagnac_rotate(pos_m: np.ndarray, tau_s: float) -> np.ndarray:
    """Express an ECEF position of time t - tau in the ECEF frame of time t (Earth rotation)."""
    th = OMEGA_E_RPS * tau_s
    c, s = math.cos(th), math.sin(th)
    x, y, z = pos_m
    return np.array([c * x + s * y, -s * x + c * y, z])


def range_sagnac(sat_pos_m: np.ndarray, rx_pos_m: np.ndarray) -> tuple[float, np.ndarray]:
    """Geometric range (m) and unit line of sight (receiver -> satellite, ECEF of receive time).

    ``sat_pos_m`` is the satellite position at transmit time in the ECEF frame of transmit time;
    the signal flight time is solved iteratively and the satellite rotated into the ECEF frame
    of receive time (the Sagnac correction, ~ +-30 m at most).
    """
    rx = np.asarray(rx_pos_m, dtype=float)
    sat = np.asarray(sat_pos_m, dtype=float)
    rho = float(np.linalg.norm(sat - rx))
    for _ in range(3):
        d = sagnac_rotate(sat, rho / C_MPS) - rx
        rho_new = float(math.sqrt(d @ d))
        if abs(rho_new - rho) < 1e-6:
            rho = rho_new
            break
        rho = rho_new
    return rho, d / rho


# ---- ephemeris bookkeeping ---------------------------------------------------------------

# Plausible orbits per system: (sqrt(A) range in sqrt(m), PRN range). GPS ~26 560 km (sqrt(A)
# ~5153.7), Galileo ~29 600 km (~5440.6), BeiDou MEO ~27 900 km (~5282.6) and IGSO/GEO ~42 164 km
# (~6493), QZSS IGSO/GEO ~42 164 km. e < 0.1 for all (QZSS IGSO ~0.075).
_PLAUSIBLE = {
    "G": ((4800.0, 5500.0), (1, 32)),
    "E": ((5300.0, 5600.0), (1, 36)),
    "C": ((5100.0, 6600.0), (1, 63)),
    "J": ((6300.0, 6700.0), (1, 10)),
}
_E_MAX = 0.1


def usable_health(eph: KeplerEphemeris) -> bool:
    """Whether the broadcast health lets an L1-band user take the satellite: GPS all six bits
    zero; QZSS bit 0 ignored (every operational QZS broadcasts 1 there, RTKLIB masks it too);
    Galileo only the E1-B flags (DVS, HS: bits 0-2 of the RINEX packing) -- E5 flags concern
    other signals; BeiDou SatH1 zero."""
    if eph.system == "J":
        return eph.health & ~1 == 0
    if eph.system == "E":
        return eph.health & 0b111 == 0
    return eph.health == 0


def fit_half_window_s(eph: KeplerEphemeris) -> float:
    """How far from toe an ephemeris is used, s. GPS: half the curve fit, 2 h for fit flag 0
    (4 h fit), else 3 h (>= 6 h fit). QZSS: 1 h for flag 0 (2 h fit), else 2 h. Galileo 4 h and
    BeiDou 2 h (the limits of cssrlib and RTKLIB; neither message has a fit flag; Galileo
    uploads every ~3 h with 10-min batches, BeiDou hourly)."""
    if eph.system == "G":
        return 7200.0 if eph.fit_interval_flag == 0 else 10800.0
    if eph.system == "J":
        return 3600.0 if eph.fit_interval_flag == 0 else 7200.0
    return 14400.0 if eph.system == "E" else 7200.0


class EphemerisStore:
    """Broadcast ephemerides per satellite (``sv``), and the choice of the one to use at a time.

    :meth:`add` accepts an ephemeris unless it is unhealthy (:func:`usable_health`), implausible
    or a duplicate; each refusal is counted in :attr:`rejected` by reason. :meth:`select`
    returns, among the stored ephemerides of the satellite valid at t (toe +-
    :func:`fit_half_window_s`), the one with toe closest to t (ties: the most recently added,
    i.e. a new upload wins). Returns None if none is valid, so a satellite without a valid
    ephemeris is simply not used. ``keep_per_prn`` (per satellite) bounds memory in a
    long-running daemon.
    """

    def __init__(self, keep_per_prn: int = 8):
        self.keep_per_prn = keep_per_prn
        self._by_sv: dict[str, list[KeplerEphemeris]] = {}
        self.rejected: dict[str, int] = {"unhealthy": 0, "implausible": 0, "duplicate": 0}
        self.iono = None                     # core.frames.KlobucharIono, set by the feeder

    def add(self, eph: KeplerEphemeris) -> bool:
        """Store ``eph``; returns False (and counts why) if it is not stored."""
        limits = _PLAUSIBLE.get(eph.system)
        if limits is not None and not usable_health(eph):
            self.rejected["unhealthy"] += 1
            return False
        if limits is None or not (limits[0][0] < eph.sqrt_a_sqrtm < limits[0][1] and 0.0 <= eph.e < _E_MAX
                                  and limits[1][0] <= eph.prn <= limits[1][1] and math.isfinite(eph.toe_s)
                                  and 0.0 <= eph.toe_s < SECONDS_PER_WEEK):
            self.rejected["implausible"] += 1
            return False
        lst = self._by_sv.setdefault(eph.sv, [])
        for i, old in enumerate(lst):
            if old.week == eph.week and old.toe_s == eph.toe_s:
                if old.iode == eph.iode and old.iodc == eph.iodc:
                    self.rejected["duplicate"] += 1
                    return False
                del lst[i]                   # same toe, new issue of data: replace
                break
        lst.append(eph)
        if len(lst) > self.keep_per_prn:
            lst.sort(key=lambda x: (x.week, x.toe_s))
            del lst[0]
        return True

    def svs(self) -> list[str]:
        """The satellites with an ephemeris, sorted ("C06", "E11", "G05", ...)."""
        return sorted(self._by_sv)

    def all(self, sv: str) -> list[KeplerEphemeris]:
        return list(self._by_sv.get(sv, ()))

    def select(self, sv: str, week: int, tow_s: float) -> KeplerEphemeris | None:
        best, best_dt = None, math.inf
        for eph in self._by_sv.get(sv, ()):
            dt = abs((week - eph.week) * SECONDS_PER_WEEK + (tow_s - eph.toe_s))
            if dt <= fit_half_window_s(eph) and dt <= best_dt:
                best, best_dt = eph, dt
        return best

    def count_by_system(self) -> dict[str, int]:
        """Satellites with at least one ephemeris, per system letter."""
        out: dict[str, int] = {}
        for sv in self._by_sv:
            out[sv[0]] = out.get(sv[0], 0) + 1
        return out

    def __len__(self) -> int:
        return sum(len(v) for v in self._by_sv.values())
