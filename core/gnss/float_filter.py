"""Float Kalman filter for the baseline and the DD ambiguities (the paper's eqs. (23) and (24)).

State ``x = (r_e, r_n, r_u, N_1M, ..., N_nM)``: the baseline from antenna a to b in ENU metres
and the float DD ambiguities in cycles, one per non-reference satellite of the current
:class:`core.gnss.dd.DdEpoch`, in the order of ``dd.prns``.

* System model, eq. (23): identity; random-walk noise on r only, with per-axis sigma
  ``min(motion_lengths_per_s * dt, 2) * baseline_length_m`` (a rotation moves r by at most 2 l).
* Measurement model, eq. (24) plus code: ``phi_dd = H_r r / 1 + N`` (H_r = (e_i - e_M)^T / lambda)
  and ``code_dd = lambda H_r r``; covariance from the DD builder (correlated through the
  reference satellite). Joseph-form update; the normalised innovation squared (NIS) and its
  degrees of freedom are kept per update (:attr:`nis`, :attr:`dof`).
* Satellites rising: a new ambiguity starts at ``phi - H_r r_hat`` with a diffuse sigma
  (``sigma_ambiguity_init_cyc``). Setting satellites and slips (``dd.slip``): the state is removed
  (and restarted). Reference change M -> K: ``N_iK = N_iM - N_KM`` and ``N_MK = -N_KM`` applied
  to state and covariance as one linear map T (``x' = T x``, ``P' = T P T^T``); if K had no state,
  all ambiguities restart.

Interface for the ambiguity search (core.gnss.ambiguity): after :meth:`update`, :attr:`prns`,
:attr:`ambiguities_cyc` (a_hat), :attr:`cov_aa` (Q_aa), :attr:`cov_ra` (Q_ra, 3 x n),
:attr:`baseline_enu_m`, :attr:`cov_rr`; :meth:`conditional_baseline(n_int)` gives the baseline
conditioned on integer ambiguities; :meth:`hold(n_int)` constrains the ambiguities to accepted
integers (fix-and-hold); :meth:`reset_ambiguities` / :meth:`reset` drop states.
"""

from __future__ import annotations

from dataclasses import dataclass
import math

import numpy as np

from core.constants import LAMBDA_L1_M
from core.params import check

__all__ = ["FloatFilterParams", "FloatFilter"]


@dataclass(frozen=True)
class FloatFilterParams:
    baseline_length_m: float = 0.2          # the known antenna separation l
    motion_lengths_per_s: float = 2.0       # random-walk sigma of r per second, in units of l
    sigma_ambiguity_init_cyc: float = 1e3   # diffuse prior of a new ambiguity (>> 2 l / lambda)
    sigma_ambiguity_rw_cyc: float = 0.0     # ambiguity random walk per sqrt(s) (0: constant)
    use_code: bool = True                   # code DDs in the update (phase only if False)
    code_correlation_s: float = 0.0         # code error correlation time tau (0: white); the
    #                                         code covariance is inflated by (1+rho)/(1-rho),
    #                                         rho = exp(-dt/tau), the effective-sample-size factor
    max_dt_s: float = 30.0                  # a longer pause restarts the filter

    def __post_init__(self):
        check(0.01 <= self.baseline_length_m <= 100.0, "baseline_length_m", "0.01..100 m")
        check(0.0 <= self.motion_lengths_per_s <= 100.0, "motion_lengths_per_s", "0..100 (l per s)")
        check(1.0 <= self.sigma_ambiguity_init_cyc <= 1e5, "sigma_ambiguity_init_cyc", "1..1e5 cycles")
        check(0.0 <= self.sigma_ambiguity_rw_cyc <= 10.0, "sigma_ambiguity_rw_cyc", "0..10 cycles")
        check(0.0 < self.max_dt_s <= 3600.0, "max_dt_s", "0..3600 s")
        check(0.0 <= self.code_correlation_s <= 600.0, "code_correlation_s", "0..600 s")


class FloatFilter:
    """Baseline + float DD ambiguity Kalman filter. Deterministic; no clock of its own."""

    def __init__(self, params: FloatFilterParams = FloatFilterParams()):
        self.params = params
        self.reset()

    # ---- state access ---------------------------------------------------------------------
    @property
    def prns(self) -> tuple[int, ...]:
        return tuple(self._prns)

    @property
    def baseline_enu_m(self) -> np.ndarray:
        return self.x[:3].copy()

    @property
    def cov_rr(self) -> np.ndarray:
        return self.P[:3, :3].copy()

    @property
    def ambiguities_cyc(self) -> np.ndarray:
        return self.x[3:].copy()

    @property
    def cov_aa(self) -> np.ndarray:
        return self.P[3:, 3:].copy()

    @property
    def cov_ra(self) -> np.ndarray:
        return self.P[:3, 3:].copy()

    def reset(self) -> None:
        """Forget everything: r back to its prior (0, sigma = l per axis), no ambiguities."""
        l_m = self.params.baseline_length_m
        self.x = np.zeros(3)
        self.P = np.eye(3) * l_m * l_m
        self._prns: list[int] = []
        self.ref_prn: int | None = None
        self.t_s: float | None = None
        self.nis = math.nan
        self.dof = 0
        self.innovation = np.zeros(0)
        self.updates = 0
        self.events: dict[str, int] = {}

    def reset_ambiguities(self, prns=None) -> None:
        """Drop the float ambiguities of ``prns`` (all if None); r and its covariance are kept."""
        drop = set(self._prns) if prns is None else set(prns)
        keep = [i for i, q in enumerate(self._prns) if q not in drop]
        idx = [0, 1, 2] + [3 + i for i in keep]
        self.x = self.x[idx]
        self.P = self.P[np.ix_(idx, idx)]
        self._prns = [self._prns[i] for i in keep]

    # ---- the filter -----------------------------------------------------------------------
    def _count(self, what: str) -> None:
        self.events[what] = self.events.get(what, 0) + 1

    def _change_reference(self, new_ref: int) -> None:
        """Re-reference ambiguities from self.ref_prn (M) to new_ref (K): x' = T x."""
        old_ref = self.ref_prn
        if new_ref not in self._prns:
            self._count("ref_change_restart")
            self.reset_ambiguities()
            return
        k = self._prns.index(new_ref)
        n = len(self._prns)
        new_prns = [q for q in self._prns if q != new_ref] + [old_ref]
        t = np.zeros((3 + n, 3 + n))
        t[:3, :3] = np.eye(3)
        row = 3
        for i, q in enumerate(self._prns):
            if q == new_ref:
                continue
            t[row, 3 + i] = 1.0          # N_iK = N_iM - N_KM
            t[row, 3 + k] = -1.0
            row += 1
        t[row, 3 + k] = -1.0             # N_MK = -N_KM
        self.x = t @ self.x
        self.P = t @ self.P @ t.T
        self._prns = new_prns
        self._count("ref_change")

    def _predict(self, dt: float) -> None:
        p = self.params
        step = min(p.motion_lengths_per_s * dt, 2.0) * p.baseline_length_m   # eq. (23) noise w_k
        self.P[:3, :3] += np.eye(3) * step * step
        if p.sigma_ambiguity_rw_cyc > 0.0 and len(self._prns):
            self.P[3:, 3:] += np.eye(len(self._prns)) * p.sigma_ambiguity_rw_cyc ** 2 * dt

    def update(self, dd) -> float:
        """Process one :class:`core.gnss.dd.DdEpoch`; returns the NIS of this update."""
        p = self.params
        t = dd.week * 604800.0 + dd.t_gps_s
        if self.t_s is not None and (t - self.t_s > p.max_dt_s or t <= self.t_s):
            self._count("restart")
            self.reset()
        if self.ref_prn is not None and dd.ref_prn != self.ref_prn:
            self._change_reference(dd.ref_prn)
        elif dd.ref_slip:
            self.reset_ambiguities()
            self._count("ref_slip")
        self.ref_prn = dd.ref_prn
        wanted = set(dd.prns)
        slipped = {q for q, s in zip(dd.prns, dd.slip) if s}
        gone = [q for q in self._prns if q not in wanted or q in slipped]
        if gone:
            self._count("removed")
            self.reset_ambiguities(gone)
        dt = p.max_dt_s if self.t_s is None else t - self.t_s
        if self.t_s is not None:
            self._predict(dt)
        self.t_s = t

        # new ambiguity states (rising satellites, restarted after a slip)
        h_r = dd.h_cyc_per_m
        new = [q for q in dd.prns if q not in self._prns]
        if new:
            m = len(new)
            n_old = len(self.x)
            x = np.zeros(n_old + m)
            x[:n_old] = self.x
            big = np.zeros((n_old + m, n_old + m))
            big[:n_old, :n_old] = self.P
            for j, q in enumerate(new):
                i = dd.index(q)
                x[n_old + j] = dd.phase_cyc[i] - h_r[i] @ self.x[:3]
                big[n_old + j, n_old + j] = p.sigma_ambiguity_init_cyc ** 2
            self.x, self.P = x, big
            self._prns += new
            self._count("added")
        # order the ambiguity states like dd.prns
        if self._prns != list(dd.prns):
            idx = [0, 1, 2] + [3 + self._prns.index(q) for q in dd.prns]
            self.x = self.x[idx]
            self.P = self.P[np.ix_(idx, idx)]
            self._prns = list(dd.prns)

        # measurement update, eq. (24) (+ code DDs)
        n = dd.n
        h_phase = np.hstack([h_r, np.eye(n)])
        if p.use_code:
            h = np.vstack([h_phase, np.hstack([LAMBDA_L1_M * h_r, np.zeros((n, n))])])
            z = np.concatenate([dd.phase_cyc, dd.code_m])
            r_cov = np.zeros((2 * n, 2 * n))
            r_cov[:n, :n] = dd.cov_phase_cyc2
            inflate = 1.0
            if p.code_correlation_s > 0.0:
                rho = math.exp(-dt / p.code_correlation_s)
                inflate = (1.0 + rho) / (1.0 - rho)
            r_cov[n:, n:] = dd.cov_code_m2 * inflate
        else:
            h, z, r_cov = h_phase, dd.phase_cyc, dd.cov_phase_cyc2
        y = z - h @ self.x
        s = h @ self.P @ h.T + r_cov
        s_chol = np.linalg.cholesky(s)
        ph_t = self.P @ h.T
        k = np.linalg.solve(s_chol.T, np.linalg.solve(s_chol, ph_t.T)).T       # P H^T S^-1
        w = np.linalg.solve(s_chol, y)
        self.nis = float(w @ w)
        self.dof = len(z)
        self.innovation = y
        self.x = self.x + k @ y
        ikh = np.eye(len(self.x)) - k @ h
        self.P = ikh @ self.P @ ikh.T + k @ r_cov @ k.T                        # Joseph form
        self.P = 0.5 * (self.P + self.P.T)
        self.updates += 1
        return self.nis

    # ---- after the integer search ------------------------------------------------------------
    def conditional_baseline(self, n_int) -> tuple[np.ndarray, np.ndarray]:
        """Baseline and covariance given integer ambiguities (same order as :attr:`prns`):
        ``r|N = r - Q_ra Q_aa^-1 (a_hat - N)``, ``P_r|N = Q_rr - Q_ra Q_aa^-1 Q_ar``."""
        n_int = np.asarray(n_int, dtype=float)
        q_aa, q_ra = self.P[3:, 3:], self.P[:3, 3:]
        g = np.linalg.solve(q_aa, q_ra.T).T
        return self.x[:3] - g @ (self.x[3:] - n_int), self.P[:3, :3] - g @ q_ra.T

    def hold(self, n_int, sigma_cyc: float = 1e-3) -> None:
        """Fix-and-hold: a pseudo-measurement N = n_int (sigma_cyc) on every ambiguity."""
        n_int = np.asarray(n_int, dtype=float)
        n = len(self._prns)
        if n_int.shape != (n,):
            raise ValueError(f"hold: {n_int.shape} integers for {n} ambiguities")
        h = np.hstack([np.zeros((n, 3)), np.eye(n)])
        r_cov = np.eye(n) * sigma_cyc ** 2
        s = h @ self.P @ h.T + r_cov
        k = np.linalg.solve(s, h @ self.P).T
        self.x = self.x + k @ (n_int - self.x[3:])
        ikh = np.eye(len(self.x)) - k @ h
        self.P = ikh @ self.P @ ikh.T + k @ r_cov @ k.T
        self.P = 0.5 * (self.P + self.P.T)
