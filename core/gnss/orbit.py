"""GPS satellite orbits and clocks from LNAV broadcast ephemerides (IS-GPS-200 user algorithm).

Times are GPS system time given as ``(week, tow_s)`` (full week number, seconds of week); the
difference to the ephemeris reference time is taken over full weeks, so week crossovers are
exact and no +-302400 s wrap is needed.

Main entry points

* :func:`sat_state(eph, week, tow_s) -> SatState` -- ECEF position/velocity (in the ECEF frame
  *at* that instant) and the L1 C/A clock offset (af0..af2 polynomial + relativistic term - TGD)
  of one satellite at GPS time t.
* :func:`sat_state_at_transmit(eph, week, tow_rx_s, pseudorange_m) -> SatState` -- the same at the
  signal transmit time t_tx = t_rx - P/c - dt_sv (the usual receiver-side usage).
* :func:`range_sagnac(sat_pos_m, rx_pos_m) -> (range_m, los_unit)` -- geometric range from the
  receiver to a satellite position given in the ECEF frame of transmit time, with the Earth
  rotation during the signal flight (Sagnac) applied; ``los_unit`` points receiver -> satellite.
* :class:`EphemerisStore` -- keeps ephemerides per PRN, rejects unhealthy/implausible ones
  (counted), and :meth:`EphemerisStore.select` picks the one valid at a given time.
"""

from __future__ import annotations

from dataclasses import dataclass
import math

import numpy as np

from core.constants import (C_MPS, F_REL_S_PER_SQRT_M, GM_WGS84_M3PS2, OMEGA_E_RPS,
                            SECONDS_PER_WEEK)
from core.frames import KeplerEphemeris

__all__ = [
    "SatState",
    "sat_state",
    "sat_state_at_transmit",
    "sagnac_rotate",
    "range_sagnac",
    "EphemerisStore",
]


@dataclass(frozen=True, slots=True)
class SatState:
    """Satellite state at one GPS instant (ECEF of that instant, SI units)."""

    prn: int
    week: int
    tow_s: float                 # the GPS time the state refers to
    pos_m: np.ndarray            # (3,) ECEF position
    vel_mps: np.ndarray          # (3,) ECEF velocity (Earth rotation removed: d/dt in ECEF)
    clock_s: float               # satellite clock offset for L1 C/A users (incl. relativity, -TGD)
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


def sat_state(eph: KeplerEphemeris, week: int, tow_s: float) -> SatState:
    """Position, velocity and clock of ``eph``'s satellite at GPS time (week, tow_s).

    IS-GPS-200 Table 20-IV (orbit) and 20.3.3.3.3 (clock, relativity, TGD).
    """
    a_m = eph.sqrt_a_sqrtm ** 2
    tk = (week - eph.week) * SECONDS_PER_WEEK + (tow_s - eph.toe_s)
    n0 = math.sqrt(GM_WGS84_M3PS2 / (a_m ** 3))
    n = n0 + eph.delta_n_rps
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
    rk = a_m * one_m_ecos + drk
    ik = eph.i0_rad + dik + eph.idot_rps * tk
    xp, yp = rk * math.cos(uk), rk * math.sin(uk)          # position in the orbital plane
    om_dot = eph.omega_dot_rps - OMEGA_E_RPS
    omk = eph.omega0_rad + om_dot * tk - OMEGA_E_RPS * eph.toe_s
    so, co = math.sin(omk), math.cos(omk)
    si, ci = math.sin(ik), math.cos(ik)
    pos = np.array([xp * co - yp * ci * so, xp * so + yp * ci * co, yp * si])

    # Velocity: time derivatives of the same equations (IS-GPS-200 Table 20-IV, rev. L+).
    ek_dot = n / one_m_ecos
    vk_dot = ek_dot * sq1me2 / one_m_ecos
    ik_dot = eph.idot_rps + 2.0 * vk_dot * (eph.cis_rad * c2p - eph.cic_rad * s2p)
    uk_dot = vk_dot + 2.0 * vk_dot * (eph.cus_rad * c2p - eph.cuc_rad * s2p)
    rk_dot = e * a_m * ek_dot * sek + 2.0 * vk_dot * (eph.crs_m * c2p - eph.crc_m * s2p)
    xp_dot = rk_dot * math.cos(uk) - yp * uk_dot
    yp_dot = rk_dot * math.sin(uk) + xp * uk_dot
    vel = np.array([
        -xp * om_dot * so + xp_dot * co - yp_dot * so * ci - yp * (om_dot * co * ci - ik_dot * so * si),
        xp * om_dot * co + xp_dot * so + yp_dot * co * ci - yp * (om_dot * so * ci + ik_dot * co * si),
        yp_dot * si + yp * ik_dot * ci,
    ])

    # Clock (20.3.3.3.3.1): polynomial about toc, relativistic term, L1 C/A group delay.
    dtc = (week - eph.week) * SECONDS_PER_WEEK + (tow_s - eph.toc_s)
    rel = F_REL_S_PER_SQRT_M * e * eph.sqrt_a_sqrtm * sek
    rel_dot = F_REL_S_PER_SQRT_M * e * eph.sqrt_a_sqrtm * cek * ek_dot
    clk = eph.af0_s + eph.af1_sps * dtc + eph.af2_sps2 * dtc * dtc + rel - eph.tgd_s
    clk_dot = eph.af1_sps + 2.0 * eph.af2_sps2 * dtc + rel_dot
    return SatState(eph.prn, week, tow_s, pos, vel, clk, clk_dot, rel, eph.iode)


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

# GPS orbits: semi-major axis ~26 560 km (sqrt(A) ~5153.7), e < 0.03 in practice.
_SQRT_A_RANGE = (4800.0, 5500.0)
_E_MAX = 0.1


def fit_half_window_s(eph: KeplerEphemeris) -> float:
    """Half of the curve-fit interval: 2 h for fit flag 0 (4 h fit), else 3 h (>= 6 h fit)."""
    return 7200.0 if eph.fit_interval_flag == 0 else 10800.0


class EphemerisStore:
    """Broadcast ephemerides per PRN, and the choice of the one to use at a given time.

    :meth:`add` accepts an ephemeris unless it is unhealthy, implausible or a duplicate; each
    refusal is counted in :attr:`rejected` by reason. :meth:`select` returns, among the stored
    ephemerides of the PRN whose fit interval covers t (toe +- :func:`fit_half_window_s`), the one
    with toe closest to t (ties: the most recently added, i.e. a new upload wins). Returns None if
    none is valid, so a satellite without a valid ephemeris is simply not used.
    ``keep_per_prn`` bounds memory in a long-running daemon.
    """

    def __init__(self, keep_per_prn: int = 8):
        self.keep_per_prn = keep_per_prn
        self._by_prn: dict[int, list[KeplerEphemeris]] = {}
        self.rejected: dict[str, int] = {"unhealthy": 0, "implausible": 0, "duplicate": 0}
        self.iono = None                     # core.frames.KlobucharIono, set by the feeder

    def add(self, eph: KeplerEphemeris) -> bool:
        """Store ``eph``; returns False (and counts why) if it is not stored."""
        if eph.health != 0:
            self.rejected["unhealthy"] += 1
            return False
        if not (_SQRT_A_RANGE[0] < eph.sqrt_a_sqrtm < _SQRT_A_RANGE[1] and 0.0 <= eph.e < _E_MAX
                and 1 <= eph.prn <= 32 and math.isfinite(eph.toe_s) and 0.0 <= eph.toe_s < SECONDS_PER_WEEK):
            self.rejected["implausible"] += 1
            return False
        lst = self._by_prn.setdefault(eph.prn, [])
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

    def prns(self) -> list[int]:
        return sorted(self._by_prn)

    def all(self, prn: int) -> list[KeplerEphemeris]:
        return list(self._by_prn.get(prn, ()))

    def select(self, prn: int, week: int, tow_s: float) -> KeplerEphemeris | None:
        best, best_dt = None, math.inf
        for eph in self._by_prn.get(prn, ()):
            dt = abs((week - eph.week) * SECONDS_PER_WEEK + (tow_s - eph.toe_s))
            if dt <= fit_half_window_s(eph) and dt <= best_dt:
                best, best_dt = eph, dt
        return best

    def __len__(self) -> int:
        return sum(len(v) for v in self._by_prn.values())
