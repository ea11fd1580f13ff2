"""Fixed-ambiguity baseline (the paper's eqs. (25), (26)) and the primary DD measurements (eq. (2)).

* :func:`solve_fixed(dd, n_int) -> FixedBaseline`: carrier-phase pseudoranges
  ``rho = phi_dd - N_int`` (eq. 25) and the weighted least squares ``rho = H_r r`` (eq. 26) with the
  DD phase covariance as weight; the baseline covariance ``(H^T C^-1 H)^-1``, residuals (cycles),
  their chi-square ``v^T C^-1 v`` with n - 3 degrees of freedom, and length, yaw and pitch
  (DESIGN.md: yaw = atan2(r_e, r_n) in [0, 2 pi), pitch = asin(r_u / |r|)) with sigmas
  propagated through their Jacobians.
* :func:`select_primary(h_cyc_per_m, cov=None) -> PrimarySet`: the three DD rows with the lowest
  DOP, i.e. the smallest ``trace(H_p^-1 C_p H_p^-T)`` (unit C_p when ``cov`` is None); exposes
  ``H_p`` and ``H_p^-1`` so that ``r_p = H_p^-1 (phi_p - N_p)`` (eq. 2) for the constrained search.
"""

from __future__ import annotations

from dataclasses import dataclass
from itertools import combinations
import math

import numpy as np

__all__ = ["FixedBaseline", "solve_fixed", "baseline_angles", "PrimarySet", "select_primary"]


@dataclass(frozen=True)
class FixedBaseline:
    r_enu_m: np.ndarray          # (3,)
    cov_m2: np.ndarray           # (3, 3)
    residuals_cyc: np.ndarray    # (n,) phi - N - H r, order of the DdEpoch prns
    chi2: float                  # v^T C^-1 v
    dof: int                     # n - 3
    length_m: float
    sigma_length_m: float
    yaw_rad: float               # [0, 2 pi), clockwise from north
    sigma_yaw_rad: float
    pitch_rad: float
    sigma_pitch_rad: float


def baseline_angles(r_enu_m, cov_m2) -> tuple[float, float, float, float, float, float]:
    """(length, sigma_length, yaw, sigma_yaw, pitch, sigma_pitch) of a baseline and its covariance."""
    e, n, u = (float(v) for v in r_enu_m)
    h2 = e * e + n * n
    h = math.sqrt(h2)
    l2 = h2 + u * u
    length = math.sqrt(l2)
    yaw = math.atan2(e, n) % (2.0 * math.pi)
    pitch = math.asin(max(-1.0, min(1.0, u / length)))
    g_len = np.array([e, n, u]) / length
    g_yaw = np.array([n, -e, 0.0]) / h2
    g_pitch = np.array([-e * u / (l2 * h), -n * u / (l2 * h), h / l2])
    cov = np.asarray(cov_m2)

    def sig(g):
        return float(math.sqrt(max(g @ cov @ g, 0.0)))

    return length, sig(g_len), yaw, sig(g_yaw), pitch, sig(g_pitch)


def solve_fixed(dd, n_int) -> FixedBaseline:
    """Weighted least-squares baseline from DD phases with integer ambiguities (eqs. 25, 26)."""
    n_int = np.asarray(n_int, dtype=float)
    if n_int.shape != (dd.n,):
        raise ValueError(f"solve_fixed: {n_int.shape} ambiguities for {dd.n} DDs")
    if dd.n < 3:
        raise ValueError("solve_fixed: need at least 3 double differences")
    rho = dd.phase_cyc - n_int                                     # eq. (25)
    h = dd.h_cyc_per_m                                             # eq. (26)
    c_chol = np.linalg.cholesky(dd.cov_phase_cyc2)
    hw = np.linalg.solve(c_chol, h)                                # whitened
    yw = np.linalg.solve(c_chol, rho)
    cov = np.linalg.inv(hw.T @ hw)
    r = cov @ (hw.T @ yw)
    v = rho - h @ r
    vw = np.linalg.solve(c_chol, v)
    length, s_len, yaw, s_yaw, pitch, s_pitch = baseline_angles(r, cov)
    return FixedBaseline(r, cov, v, float(vw @ vw), dd.n - 3, length, s_len, yaw, s_yaw, pitch, s_pitch)


@dataclass(frozen=True)
class PrimarySet:
    indices: tuple[int, int, int]    # rows of the DdEpoch arrays
    h_p: np.ndarray                  # (3, 3) rows (e_i - e_M)^T / lambda, cycles per m
    h_p_inv: np.ndarray              # (3, 3), r_p = h_p_inv @ (phi_p - N_p)      eq. (2)
    dop: float                       # sqrt(trace(H_p^-1 C_p H_p^-T)): m per cycle (unit C_p)


def select_primary(h_cyc_per_m, cov=None) -> PrimarySet:
    """The three rows of ``h_cyc_per_m`` (n x 3) with the lowest DOP; ``cov`` (n x n) optional."""
    h = np.asarray(h_cyc_per_m, dtype=float)
    n = h.shape[0]
    if n < 3:
        raise ValueError("select_primary: need at least 3 double differences")
    triples = np.array(list(combinations(range(n), 3)))
    hp = h[triples]                                                # (m, 3, 3)
    det = np.linalg.det(hp)
    scale = np.prod(np.linalg.norm(hp, axis=2), axis=1)
    ok = np.abs(det) > 1e-9 * np.maximum(scale, 1e-300)
    if not np.any(ok):
        raise ValueError("select_primary: no three DDs with independent geometry")
    triples, hp = triples[ok], hp[ok]
    inv = np.linalg.inv(hp)
    if cov is None:
        dop2 = np.einsum("mij,mij->m", inv, inv)                   # trace(inv inv^T)
    else:
        c = np.asarray(cov, dtype=float)
        cp = c[triples[:, :, None], triples[:, None, :]]           # (m, 3, 3)
        dop2 = np.einsum("mij,mjk,mik->m", inv, cp, inv)
    best = int(np.argmin(dop2))
    return PrimarySet(tuple(int(i) for i in triples[best]), hp[best].copy(), inv[best].copy(),
                      float(math.sqrt(dop2[best])))
