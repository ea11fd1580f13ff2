"""Single-epoch GPS L1 double-difference float solutions for the ambiguity experiments.

Used by analysis/montecarlo_lambda.py, analysis/bench_lambda.py and the ambiguity tests.

* :func:`site_skies` -- satellite line-of-sight vectors (ENU) at the real site of
  shared/data/real/septentrio_2rx_1m_static_matrtklib from its broadcast ephemerides
  (core.gnss.orbit, core.geodesy, drivers.gnss.rinex), one sky every ``step_s`` over the fit window.
* :func:`random_sky` -- satellites at random azimuth / elevation (for n > 11, where one GPS
  sky has too few satellites).
* :func:`single_epoch_problem` -- simulate two receivers on a short baseline for one epoch
  (undifferenced phase and code noise, optional elevation weighting), form double differences
  against the highest satellite and solve the float least squares for (r, N): returns the
  float ambiguities, their covariance, the DD geometry, phases and the truth.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from analysis.shared_data import real_data
from core.constants import LAMBDA_L1_M
from core.geodesy import ecef_to_enu, geodetic_to_ecef
from core.gnss.fixed_baseline import select_primary
from core.gnss.orbit import EphemerisStore, sat_state
from drivers.gnss.rinex import read_nav

SITE_DIR = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "real" / \
    "septentrio_2rx_1m_static_matrtklib"
SHARED_SITE_DIR = real_data('septentrio_2rx_1m_static_matrtklib')


def _site_dir() -> Path:
    for d in (SITE_DIR.resolve(), SHARED_SITE_DIR):
        if (d / "base.nav").exists():
            return d
    raise FileNotFoundError("septentrio_2rx_1m_static_matrtklib/base.nav not found beside the repo")


def site_skies(step_s: float = 300.0, mask_deg: float = 10.0, systems: str = "G") -> list[tuple[np.ndarray, np.ndarray]]:
    """[(los_enu (k, 3), elevation_rad (k,)), ...] at the real site, every ``step_s``; satellites of
    ``systems`` (RINEX letters, default GPS)."""
    d = _site_dir()
    lat, lon, h = (float(v) for v in (d / "base_position.txt").read_text().split()[:3])
    rx = geodetic_to_ecef(math.radians(lat), math.radians(lon), h)
    store = EphemerisStore()
    for eph in read_nav(d / "base.nav").ephemerides:
        if eph.system in systems:
            store.add(eph)
    weeks = {e.week for p in store.svs() for e in store.all(p)}
    week = min(weeks)
    toes = [e.toe_s for p in store.svs() for e in store.all(p) if e.week == week]
    t0, t1 = min(toes) - 7200.0, max(toes) + 7200.0     # select() keeps only valid ephemerides
    skies = []
    for tow in np.arange(t0, t1 + 1.0, step_s):
        los, el = [], []
        for sv in store.svs():
            eph = store.select(sv, week, float(tow))
            if eph is None:
                continue
            enu = ecef_to_enu(sat_state(eph, week, float(tow)).pos_m, rx)
            u = enu / np.linalg.norm(enu)
            e = math.asin(u[2])
            if e >= math.radians(mask_deg):
                los.append(u)
                el.append(e)
        if len(los) >= 4:
            skies.append((np.array(los), np.array(el)))
    return skies


def random_sky(k: int, rng: np.random.Generator, mask_deg: float = 10.0):
    """k satellites, azimuth uniform, elevation uniform in [mask, 90 deg)."""
    az = rng.uniform(0.0, 2 * math.pi, k)
    el = rng.uniform(math.radians(mask_deg), math.radians(89.0), k)
    los = np.column_stack([np.cos(el) * np.sin(az), np.cos(el) * np.cos(az), np.sin(el)])
    return los, el


@dataclass(frozen=True)
class Problem:
    a_hat: np.ndarray          # (n,) float DD ambiguities, cycles
    Q: np.ndarray              # (n, n) their covariance, cycles^2
    G: np.ndarray              # (n, 3) DD geometry (e_i - e_M)^T / lambda, cycles/m, ENU
    phi: np.ndarray            # (n,) DD phases, cycles
    phase_cov: np.ndarray      # (n, n) DD phase covariance, cycles^2
    N: np.ndarray              # (n,) true integers
    r: np.ndarray              # (3,) true ENU baseline, m
    primary: np.ndarray        # (3,) indices of the lowest-DOP triple (empty if there is none)


def baseline_enu(length_m: float, yaw_rad: float, pitch_rad: float) -> np.ndarray:
    """ENU baseline with yaw = atan2(r_e, r_n), pitch = asin(r_u / |r|) (DESIGN.md)."""
    c = math.cos(pitch_rad)
    return length_m * np.array([c * math.sin(yaw_rad), c * math.cos(yaw_rad), math.sin(pitch_rad)])


def lowest_dop_triple(G: np.ndarray) -> np.ndarray:
    """The three rows of G with the lowest DOP (paper: the primary measurements H_p), as
    chosen by :func:`core.gnss.fixed_baseline.select_primary`; empty if there is no non-singular
    triple (or fewer than three rows)."""
    try:
        return np.array(select_primary(G).indices, dtype=np.int64)
    except ValueError:
        return np.zeros(0, dtype=np.int64)


def single_epoch_problem(los: np.ndarray, el: np.ndarray, r: np.ndarray, rng: np.random.Generator,
                         sigma_phase_m: float = 0.003, sigma_code_m: float = 1.0,
                         elevation_weighting: bool = False) -> Problem:
    """One epoch of two receivers at 0 and r (ENU), GPS L1, DD against the highest satellite.

    Undifferenced noise: phase sigma_phase_m, code sigma_code_m (divided by sin(el) when
    ``elevation_weighting``). The float solution is the weighted least squares of the DD phases
    and codes (with their exact DD covariance) for (r, N).
    """
    k = los.shape[0]
    ref = int(np.argmax(el))
    others = [i for i in range(k) if i != ref]
    n = k - 1
    D = np.zeros((n, k))                       # DD operator on single differences
    D[np.arange(n), others] = 1.0
    D[:, ref] = -1.0
    w = 1.0 / np.sin(el) if elevation_weighting else np.ones(k)
    sp = sigma_phase_m / LAMBDA_L1_M * w       # undifferenced sigmas, cycles
    sc = sigma_code_m / LAMBDA_L1_M * w
    G = (los[others] - los[ref]) / LAMBDA_L1_M                 # eq. (24)
    N = rng.integers(-50_000, 50_000, n).astype(np.float64)
    # single differences (rx 2 - rx 1) of undifferenced noises; DD = D @ SD
    sd_phase_noise = rng.normal(0.0, sp) - rng.normal(0.0, sp)
    sd_code_noise = rng.normal(0.0, sc) - rng.normal(0.0, sc)
    phi = G @ r + N + D @ sd_phase_noise
    code = G @ r + D @ sd_code_noise
    Cp = D @ np.diag(2.0 * sp ** 2) @ D.T
    Cc = D @ np.diag(2.0 * sc ** 2) @ D.T
    A = np.block([[G, np.eye(n)], [G, np.zeros((n, n))]])
    Wi = np.block([[np.linalg.inv(Cp), np.zeros((n, n))], [np.zeros((n, n)), np.linalg.inv(Cc)]])
    y = np.concatenate([phi, code])
    Nm = A.T @ Wi @ A
    P = np.linalg.inv(Nm)
    x = P @ (A.T @ Wi @ y)
    Q = P[3:, 3:]
    Q = 0.5 * (Q + Q.T)
    return Problem(x[3:], Q, G, phi, Cp, N, r, lowest_dop_triple(G))
