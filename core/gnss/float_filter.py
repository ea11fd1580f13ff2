"""Float Kalman filter for the baseline and the DD ambiguities (the paper's eqs. (23) and (24)).

State ``x = (r_e, r_n, r_u, N_1M, ..., N_nM)``: the baseline from antenna a to b in ENU metres
and the float DD ambiguities in cycles (of each row's wavelength), one per non-reference
satellite of the current :class:`core.gnss.dd.DdEpoch`, in the order of ``dd.svs``; each is
relative to its group's reference (one group per system, ``dd.row_ref``).

* System model, eq. (23): identity; random-walk noise on r only, with per-axis sigma
  ``min(motion_lengths_per_s * dt, 2) * baseline_length_m`` (a rotation moves r by at most 2 l).
* Measurement model, eq. (24) plus code: ``phi_dd = H_r r / 1 + N`` (H_r = (e_i - e_M)^T / lambda_i)
  and ``code_dd = lambda_i H_r r``; covariance from the DD builder (correlated through the
  reference satellite of each group). Joseph-form update; the normalised innovation squared (NIS) and its
  degrees of freedom are kept per update (:attr:`nis`, :attr:`dof`).
* Satellites rising: a new ambiguity starts at ``phi - H_r r_hat`` with a diffuse sigma
  (``sigma_ambiguity_init_cyc``). Setting satellites and slips (``dd.slip``): the state is removed
  (and restarted). Reference change M -> K within a group: ``N_iK = N_iM - N_KM`` and
  ``N_MK = -N_KM`` for the group's states, applied to state and covariance as one linear map T
  (``x' = T x``, ``P' = T P T^T``); if K had no state, the group's ambiguities restart. Other
  groups are untouched.

Interface for the ambiguity search (core.gnss.ambiguity): after :meth:`update`, :attr:`svs`,
:attr:`ambiguities_cyc` (a_hat), :attr:`cov_aa` (Q_aa), :attr:`cov_ra` (Q_ra, 3 x n),
:attr:`baseline_enu_m`, :attr:`cov_rr`; :meth:`conditional_baseline(n_int)` gives the baseline
conditioned on integer ambiguities; :meth:`hold(n_int)` constrains the ambiguities to accepted
integers (fix-and-hold); :meth:`reset_ambiguities` / :meth:`reset` drop states.
"""

from __future__ import annotations

from dataclasses import dataclass
import math

import numpy as np

from core.params import check

__all__ = ["FloatFilterParams", "FloatFilter"]


@dataclass(frozen=True)
class FloatFilterParams:
    baseline_length_m: float = 0.2          # the known antenna separation l
    motion_lengths_per_s: float = 2.0       # random-walk sigma of r per second, in units of l
    sigma_ambiguity_init_cyc: float = 1e3   # diffuse prior of a new ambiguity (>> 2 l / lambda)
    sigma_ambiguity_rw_cyc: float = 0.0     # ambiguity random walk per sqrt(s) (0: constant)
    use_code: bool = True                   # code DDs in the update (phase only if False)
    code_correlation_s: float = 100.0       # code error correlation time tau (0: white); from the
    #                                         second update on the code covariance is inflated by
    #                                         (1+rho)/(1-rho), rho = exp(-dt/tau), the
    #                                         effective-sample-size factor of an AR(1) mean
    phase_correlation_s: float = 100.0      # the same for the phase errors (multipath): the
    #                                         change of geometry over minutes determines the
    #                                         ambiguities only as well as the phase errors decorrelate
    max_dt_s: float = 30.0                  # a longer pause restarts the filter

    def __post_init__(self):
        check(0.01 <= self.baseline_length_m <= 100.0, "baseline_length_m", "0.01..100 m")
        check(0.0 <= self.motion_lengths_per_s <= 100.0, "motion_lengths_per_s", "0..100 (l per s)")
        check(1.0 <= self.sigma_ambiguity_init_cyc <= 1e5, "sigma_ambiguity_init_cyc", "1..1e5 cycles")
        check(0.0 <= self.sigma_ambiguity_rw_cyc <= 10.0, "sigma_ambiguity_rw_cyc", "0..10 cycles")
        check(0.0 < self.max_dt_s <= 3600.0, "max_dt_s", "0..3600 s")
        check(0.0 <= self.code_correlation_s <= 600.0, "code_correlation_s", "0..600 s")
        check(0.0 <= self.phase_correlation_s <= 600.0, "phase_correlation_s", "0..600 s")


def _inflation(tau_s: float, dt_s: float, first: bool) -> float:
    """Factor on a measurement covariance for errors correlated over ``tau_s`` (0: white): 1 at
    the first update, then ``(1 + rho) / (1 - rho)``, ``rho = exp(-dt / tau)``."""
    if tau_s <= 0.0 or first:
        return 1.0
    rho = math.exp(-dt_s / tau_s)
    return (1.0 + rho) / (1.0 - rho)


class FloatFilter:
    """Baseline + float DD ambiguity Kalman filter. Deterministic; no clock of its own."""

    def __init__(self, params: FloatFilterParams = FloatFilterParams()):
        self.params = params
        self.reset()

    # ---- state access ---------------------------------------------------------------------
    @property
    def svs(self) -> tuple[str, ...]:
        return tuple(self._svs)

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
        self._svs: list[str] = []
        self._row_ref: list[str] = []        # the reference each ambiguity is relative to
        self.refs: dict[str, str] = {}       # group -> reference sv
        self.t_s: float | None = None
        self.nis = math.nan
        self.dof = 0
        self.innovation = np.zeros(0)
        self.updates = 0
        self.events: dict[str, int] = {}

    def reset_ambiguities(self, svs=None) -> None:
        """Drop the float ambiguities of ``svs`` (all if None); r and its covariance are kept."""
        drop = set(self._svs) if svs is None else set(svs)
        keep = [i for i, q in enumerate(self._svs) if q not in drop]
        idx = [0, 1, 2] + [3 + i for i in keep]
        self.x = self.x[idx]
        self.P = self.P[np.ix_(idx, idx)]
        self._svs = [self._svs[i] for i in keep]
        self._row_ref = [self._row_ref[i] for i in keep]

    # ---- the filter -----------------------------------------------------------------------
    def _count(self, what: str) -> None:
        self.events[what] = self.events.get(what, 0) + 1

    def _change_reference(self, old_ref: str, new_ref: str) -> None:
        """Re-reference the ambiguities relative to ``old_ref`` (M) to ``new_ref`` (K): x' = T x."""
        members = [q for q, m in zip(self._svs, self._row_ref) if m == old_ref]
        if new_ref not in members:
            self._count("ref_change_restart")
            self.reset_ambiguities(members)
            return
        k = self._svs.index(new_ref)
        n = len(self._svs)
        new_svs = [q for q in self._svs if q != new_ref] + [old_ref]
        new_row_ref = [(new_ref if m == old_ref else m) for q, m in zip(self._svs, self._row_ref)
                       if q != new_ref] + [new_ref]
        t = np.zeros((3 + n, 3 + n))
        t[:3, :3] = np.eye(3)
        row = 3
        for i, (q, m) in enumerate(zip(self._svs, self._row_ref)):
            if q == new_ref:
                continue
            t[row, 3 + i] = 1.0          # N_iK = N_iM - N_KM (other groups: unchanged)
            if m == old_ref:
                t[row, 3 + k] = -1.0
            row += 1
        t[row, 3 + k] = -1.0             # N_MK = -N_KM
        self.x = t @ self.x
        self.P = t @ self.P @ t.T
        self._svs = new_svs
        self._row_ref = new_row_ref
        self._count("ref_change")

    def _predict(self, dt: float) -> None:
        p = self.params
        step = min(p.motion_lengths_per_s * dt, 2.0) * p.baseline_length_m   # eq. (23) noise w_k
        self.P[:3, :3] += np.eye(3) * step * step
        if p.sigma_ambiguity_rw_cyc > 0.0 and len(self._svs):
            self.P[3:, 3:] += np.eye(len(self._svs)) * p.sigma_ambiguity_rw_cyc ** 2 * dt

    def update(self, dd) -> float:
        """Process one :class:`core.gnss.dd.DdEpoch`; returns the NIS of this update."""
        p = self.params
        t = dd.week * 604800.0 + dd.t_gps_s
        if self.t_s is not None and (t - self.t_s > p.max_dt_s or t <= self.t_s):
            self._count("restart")
            self.reset()
        for g, ref in dd.refs.items():
            old = self.refs.get(g)
            if old is not None and ref != old:
                self._change_reference(old, ref)
            elif g in dd.ref_slips:
                self.reset_ambiguities([q for q, m in zip(self._svs, self._row_ref) if m == ref])
                self._count("ref_slip")
        self.refs = dict(dd.refs)
        wanted = dict(zip(dd.svs, dd.row_ref))
        slipped = {q for q, s in zip(dd.svs, dd.slip) if s}
        gone = [q for q, m in zip(self._svs, self._row_ref) if wanted.get(q) != m or q in slipped]
        if gone:
            self._count("removed")
            self.reset_ambiguities(gone)
        first = self.updates == 0 or self.t_s is None     # nothing to be correlated with yet
        dt = p.max_dt_s if self.t_s is None else t - self.t_s
        if self.t_s is not None:
            self._predict(dt)
        self.t_s = t

        # new ambiguity states (rising satellites, restarted after a slip)
        h_r = dd.h_cyc_per_m
        new = [q for q in dd.svs if q not in self._svs]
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
            self._svs += new
            self._count("added")
        # order the ambiguity states like dd.svs
        if self._svs != list(dd.svs):
            idx = [0, 1, 2] + [3 + self._svs.index(q) for q in dd.svs]
            self.x = self.x[idx]
            self.P = self.P[np.ix_(idx, idx)]
            self._svs = list(dd.svs)
        self._row_ref = list(dd.row_ref)

        # measurement update, eq. (24) (+ code DDs)
        n = dd.n
        h_phase = np.hstack([h_r, np.eye(n)])
        if p.use_code:
            h = np.vstack([h_phase, np.hstack([dd.wavelength_m[:, None] * h_r, np.zeros((n, n))])])
            z = np.concatenate([dd.phase_cyc, dd.code_m])
            r_cov = np.zeros((2 * n, 2 * n))
            r_cov[:n, :n] = dd.cov_phase_cyc2 * _inflation(p.phase_correlation_s, dt, first)
            r_cov[n:, n:] = dd.cov_code_m2 * _inflation(p.code_correlation_s, dt, first)
        else:
            h, z, r_cov = h_phase, dd.phase_cyc, dd.cov_phase_cyc2 * _inflation(p.phase_correlation_s, dt, first)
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
        """Baseline and covariance given integer ambiguities (same order as :attr:`svs`):
        ``r|N = r - Q_ra Q_aa^-1 (a_hat - N)``, ``P_r|N = Q_rr - Q_ra Q_aa^-1 Q_ar``."""
        n_int = np.asarray(n_int, dtype=float)
        q_aa, q_ra = self.P[3:, 3:], self.P[:3, 3:]
        g = np.linalg.solve(q_aa, q_ra.T).T
        return self.x[:3] - g @ (self.x[3:] - n_int), self.P[:3, :3] - g @ q_ra.T

    def hold(self, n_int, sigma_cyc: float = 1e-3) -> None:
        """Fix-and-hold: a pseudo-measurement N = n_int (sigma_cyc) on every ambiguity."""
        n_int = np.asarray(n_int, dtype=float)
        n = len(self._svs)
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
