"""The GNSS compass fixer: one float filter and its integers, per double-difference epoch (paper
Figure 1, "As long as the integer ambiguities are not fixed the LAMBDA method is invoked").

* **searching**: the float filter (eqs. 23, 24 + code) is updated; with at least ``min_dd``
  double differences the Extended LAMBDA (``core.gnss.ambiguity.constrained_search``) collects
  every primary triple in the length shell of ``core.gnss.search_windows`` and the best
  completions of each; ``core.gnss.fail_prob`` chooses the vector of largest posterior weight
  with the length and the inertial pitch/yaw as Gaussian priors and states its failure
  probability ``p_fail``. The acceptance rule (``core.integrity.accept_fix``: ``p_fail`` at
  most ``max_fail_prob``, the float consistent with its covariance, the phases fitted) decides;
  a chosen vector further from an attitude prior than a correct one would be is a conflict and
  not accepted. A run of searches with nothing acceptable widens the priors and then drops
  them (length only), so a wrong inertial angle cannot hold the search. An accepted fix is
  checked at once (length) and, if it passes, the float ambiguities are removed from the filter;
* **fixed**: the integers are carried across reference changes within each system's group
  (``N_iK = N_iM - N_KM``; a group whose new reference has no integer, or whose reference
  slipped, loses its integers and is fixed again from the baseline), dropped for slipped or
  lost satellites, and the baseline comes from carrier-phase pseudoranges of the
  fixed DDs (eqs. 25, 26, ``core.gnss.fixed_baseline.solve_fixed``). Integrity every epoch: the
  residual chi-square (one satellite with the largest standardised residual may be dropped as a
  slip), the baseline length, and ``core.gnss.fix_monitor`` (residuals over a sliding window,
  yaw increments against the gyro, the attitude gate against an inertial estimate that is not
  GNSS-aided); a failure drops the fix and the search restarts in the same epoch from a new
  float filter, while a held fix that only disagrees with the gyro stays and says so
  (``FixEvent.inertial_fault``: the attitude side resets its yaw). Satellites without an
  integer (risen, slipped) are fixed again **from the known baseline, the fixed ambiguities
  held**: ``a_hat_m = phi_m - H_m r_fixed`` with its exact covariance, LAMBDA on those alone,
  the same acceptance rule; the new integers are tested with the held ones in the same epoch.

Every double-difference row takes part whatever system it belongs to (its wavelength is in
``h_cyc_per_m``): the float filter, the primary triple (eq. 2), the search and the fixed
baseline see one set of rows.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from core.constants import SECONDS_PER_WEEK
from core.gnss.ambiguity import (AmbiguityInputError, SearchBudgetExhausted, SearchStatus,
                                 constrained_search, lambda_search)
from core.gnss.dd import DdEpoch
from core.gnss.fail_prob import (bootstrap_success, decorrelated_variances, normal_quantile,
                                 posterior_candidates, posterior_triples)
from core.gnss.fix_monitor import FixMonitor
from core.gnss.fix_records import AttitudeHint, FixEvent
from core.gnss.fixed_baseline import FixedBaseline, baseline_angles, select_primary, solve_fixed
from core.gnss.float_filter import FloatFilter, FloatFilterParams
from core.gnss.fusion_params import CONSTRAINT_SETS, FusionParams
from core.gnss.search_windows import search_windows
from core.integrity import accept_fix, check_attitude, check_length, check_residuals

__all__ = ["GnssFixer"]

DEG = math.pi / 180.0


def _subset(dd: DdEpoch, idx) -> DdEpoch:
    """The DdEpoch restricted to rows ``idx`` (for the fixed solution of part of the DDs)."""
    idx = list(idx)
    return dataclasses.replace(
        dd, svs=tuple(dd.svs[i] for i in idx), row_ref=tuple(dd.row_ref[i] for i in idx),
        wavelength_m=dd.wavelength_m[idx], phase_cyc=dd.phase_cyc[idx], code_m=dd.code_m[idx],
        h_cyc_per_m=dd.h_cyc_per_m[idx], cov_phase_cyc2=dd.cov_phase_cyc2[np.ix_(idx, idx)],
        cov_code_m2=dd.cov_code_m2[np.ix_(idx, idx)], slip=dd.slip[idx], el_rad=dd.el_rad[idx],
        az_rad=dd.az_rad[idx], los_enu=dd.los_enu[idx])


DIFFUSE_PRIOR_LENGTHS = 100.0


def _float_params(fp: FloatFilterParams, length_m: float, constraints: str) -> FloatFilterParams:
    """The float filter of a constraint set. Its baseline prior ``0 +- l`` per axis is itself
    knowledge of the length, so without constraints (the paper's original LAMBDA) the prior is
    diffuse (``DIFFUSE_PRIOR_LENGTHS`` l per axis) while the motion noise stays ``2 l`` per
    second (eq. 23: the platform only rotates)."""
    if constraints != "none":
        return dataclasses.replace(fp, baseline_length_m=length_m)
    k = min(DIFFUSE_PRIOR_LENGTHS, 100.0 / length_m)          # FloatFilterParams allows l <= 100 m
    return dataclasses.replace(fp, baseline_length_m=k * length_m, motion_lengths_per_s=fp.motion_lengths_per_s / k)


class GnssFixer:
    """Float filter + Extended LAMBDA + fixed-ambiguity tracking with integrity (module docstring).

    ``update(dd, hint) -> FixEvent`` once per DD epoch, in time order. ``constraints`` overrides
    ``params.constraints`` (``compass ttff`` runs one fixer per set)."""

    def __init__(self, params: FusionParams = FusionParams(),
                 float_params: FloatFilterParams = FloatFilterParams(), constraints: str | None = None):
        self.p = params
        self.constraints = constraints or params.constraints
        if self.constraints not in CONSTRAINT_SETS:
            raise ValueError(f"constraints: expected one of {', '.join(CONSTRAINT_SETS)}, got {constraints!r}")
        self.ff = FloatFilter(_float_params(float_params, params.baseline_length_m, self.constraints))
        self.monitor = FixMonitor(params, float_params.phase_correlation_s)
        self.ints: dict[str, int] = {}          # sv -> N (cycles) relative to its group's reference
        self.groups: dict[str, str] = {}        # sv -> its group (a system, or "GEJ")
        self.refs: dict[str, str] = {}          # group -> the reference of the integers
        self.is_fixed = False
        self.t_search0: float | None = None     # GPS seconds (week * 604800 + t_gps)
        self.t_fixed0: float | None = None
        self.fail_run = 0                       # searches in a row with nothing acceptable
        self.counts: dict[str, int] = {}

    def _count(self, key: str) -> None:
        self.counts[key] = self.counts.get(key, 0) + 1

    # -- per epoch
    def update(self, dd: DdEpoch, hint: AttitudeHint | None = None) -> FixEvent:
        t = dd.week * SECONDS_PER_WEEK + dd.t_gps_s
        ev = FixEvent(hint.t_ns if hint is not None else -1, dd.week, dd.t_gps_s,
                      n_sats=dd.n + len(dd.refs), refs=dict(dd.refs), svs=dd.svs,
                      satellites_by_system=dd.satellites_by_system(), tracked_by_system=dict(dd.tracked))
        if self.is_fixed:
            if self._track(dd, hint, t, ev):
                return ev
            self._lose(t)
        return self._search(dd, hint, t, ev)

    def _lose(self, t: float) -> None:
        self.is_fixed = False
        self.ints = {}
        self.groups = {}
        self.refs = {}
        self.ff.reset()
        self.t_search0 = t
        self.t_fixed0 = None
        self._count("fix_lost")

    def _float_solution(self, ev: FixEvent) -> None:
        r, c = self.ff.baseline_enu_m, self.ff.cov_rr
        if np.linalg.norm(r) > 0.0:
            ev.baseline_enu_m = tuple(float(x) for x in r)
            ev.length_m, ev.sigma_length_m, ev.yaw_rad, ev.sigma_yaw_rad, ev.pitch_rad, ev.sigma_pitch_rad = \
                baseline_angles(r, c)

    def _fixed_solution(self, ev: FixEvent, fx: FixedBaseline, n_fixed: int, t: float) -> None:
        ev.state = "fixed"
        ev.baseline_enu_m = tuple(float(x) for x in fx.r_enu_m)
        ev.length_m, ev.sigma_length_m = fx.length_m, fx.sigma_length_m
        ev.yaw_rad, ev.sigma_yaw_rad = fx.yaw_rad, fx.sigma_yaw_rad
        ev.pitch_rad, ev.sigma_pitch_rad = fx.pitch_rad, fx.sigma_pitch_rad
        ev.chi2, ev.n_fixed = fx.chi2, n_fixed
        ev.fixed_s = t - self.t_fixed0
        ev.search_s = self.t_fixed0 - self.t_search0

    def _checks(self, fx: FixedBaseline) -> list[tuple[str, str]]:
        """Length integrity of a fixed solution (paper: "Integrity Monitoring": 10 %)."""
        why = check_length(fx.length_m, self.p.baseline_length_m, self.p.length_tol)
        return [("length", why)] if why else []

    def _attitude_priors(self) -> tuple[float, bool]:
        """(sigma multiplier, use the attitude priors) after the current run of epochs whose
        search found nothing acceptable: doubled every ``widen_after_epochs``, dropped after
        ``drop_after_epochs`` (length only), so that a wrong inertial angle cannot hold the
        search."""
        p = self.p
        return 2.0 ** (self.fail_run // p.widen_after_epochs), self.fail_run < p.drop_after_epochs

    def _search(self, dd: DdEpoch, hint: AttitudeHint | None, t: float, ev: FixEvent) -> FixEvent:
        p = self.p
        if self.t_search0 is None:
            self.t_search0 = t
        ev.search_s = t - self.t_search0
        try:
            self.ff.update(dd)                                                        # eqs. (23), (24)
        except np.linalg.LinAlgError:
            self.ff.reset()
            self._count("float_filter_reset")
            ev.reason = "float filter reset (numerical)"
            return ev
        ev.state = "float"
        self._float_solution(ev)
        if dd.n < p.min_dd:
            ev.reason = f"{dd.n + len(dd.refs)} satellites (need {p.min_dd + len(dd.refs)})"
            return ev
        a_hat, q_aa = self.ff.ambiguities_cyc, self.ff.cov_aa
        try:
            sel = select_primary(dd.h_cyc_per_m, dd.cov_phase_cyc2)                  # eq. (2)
            idx = list(sel.indices)
            cov_rp = sel.h_p_inv @ dd.cov_phase_cyc2[np.ix_(idx, idx)] @ sel.h_p_inv.T
            widen, use_att = self._attitude_priors()
            win = search_windows(p, self.constraints, hint, cov_rp, widen, use_att)
            ev.constraints = win.label
            ev.windows = {**win.kwargs, **{k: v for k, v in dataclasses.asdict(win.prior).items()
                                           if k != "length_m" and math.isfinite(v)}}
            res = constrained_search(a_hat, q_aa, dd.h_cyc_per_m, dd.phase_cyc, np.array(idx), m=2,
                                     max_nodes=p.max_nodes, dd_phase_cov_cyc2=dd.cov_phase_cyc2, **win.kwargs)
            d_float = decorrelated_variances(q_aa)
        except (AmbiguityInputError, ValueError, np.linalg.LinAlgError) as e:
            self._count("search_error")
            ev.search_status, ev.reason = "error", f"search: {e}"
            return ev
        ev.nodes = res.nodes
        ev.search_status = {SearchStatus.OK: "ok", SearchStatus.BUDGET: "budget",
                            SearchStatus.NONE: "none"}[res.status]
        s = res.sqnorm
        ev.sqnorm = float(s[0]) if len(s) else math.nan
        ev.ratio = float(s[1] / s[0]) if len(s) > 1 and s[0] > 0.0 else math.inf if len(s) else math.nan
        ev.p_ils = 1.0 - bootstrap_success(d_float)
        ev.p_window = win.p_window
        found = len(s) > 0
        cand, fx, s_cand = None, None, math.nan
        if found:
            post = posterior_triples(res.triples, win.prior) if res.triples is not None else None
            if post is not None and post.index >= 0:
                cand, s_cand = res.triples.candidates[post.index], float(res.triples.sqnorm[post.index])
                p_search = post.p_search
            else:                          # plain LAMBDA: the posterior over the whole lattice
                post = posterior_candidates(s, d_float)
                cand, s_cand = res.candidates[0], float(s[0])
                p_search = post.p_search
            ev.p_fail = min(1.0, win.p_window + p_search)
            fx = solve_fixed(dd, cand)                                                 # eqs. (25), (26)
            ev.prior_conflict = self._prior_conflict(fx, win)
        acc = accept_fix(found, res.status != SearchStatus.BUDGET, ev.p_fail, p.max_fail_prob,
                         fx.chi2 if fx else math.nan, dd.n - 3, p.alpha_fix, s_cand, dd.n)
        ev.chi2 = acc.chi2
        if found and acc.reason.startswith("float solution inconsistent"):
            self.ff.reset()                 # its accumulated covariance is not to be trusted
            self._count("float_inconsistent")
        if acc.accepted and ev.prior_conflict:
            acc = dataclasses.replace(acc, accepted=False, reason=f"attitude prior conflict: {ev.prior_conflict}")
        if not acc.accepted:
            ev.reason = acc.reason
            self._count("conflict" if ev.prior_conflict else "refused")
            # a prior the phases contradict widens at once; any refusal lengthens the run
            self.fail_run = max(self.fail_run + 1, p.widen_after_epochs if ev.prior_conflict else 0)
            return ev
        ev.accepted = True
        ev.candidate = tuple(int(x) for x in cand)
        ev.runner_up = next((tuple(int(x) for x in c) for c in res.candidates
                             if tuple(int(x) for x in c) != ev.candidate), ())
        self._count("accepted")
        bad = self._checks(fx)
        if bad:
            ev.integrity.extend(bad)
            ev.reason = "fix rejected: " + "; ".join(r for _, r in bad)
            for k, _ in bad:
                self._count(f"rejected_{k}")
            self.fail_run += 1
            # the fix is refused; keep the baseline it would have given for inspection
            ev.baseline_enu_m = tuple(float(x) for x in fx.r_enu_m)
            ev.length_m, ev.yaw_rad, ev.pitch_rad = fx.length_m, fx.yaw_rad, fx.pitch_rad
            return ev
        self.fail_run = 0
        self.monitor.start(t, fx, hint, independent=not ("pitch" in win.label or "yaw" in win.label))
        self.is_fixed = True
        self.ints = {q: int(n) for q, n in zip(dd.svs, cand)}
        self.groups = {q: dd.group_of_row(i) for i, q in enumerate(dd.svs)}
        self.refs = dict(dd.refs)
        self.ff.reset_ambiguities()           # "the vector of floating ambiguities is eliminated"
        self.t_fixed0 = t
        self._fixed_solution(ev, fx, dd.n, t)
        return ev

    def _prior_conflict(self, fx: FixedBaseline, win) -> str:
        """"" or why the chosen vector's baseline contradicts an attitude prior: further from the
        prior than a correct vector would be but with probability max_fail_prob (the phases
        outvoted the inertial angle: either it is wrong, or the data are)."""
        z = normal_quantile(self.p.max_fail_prob)
        pr = win.prior
        for name, x, sx in (("yaw", fx.yaw_rad, fx.sigma_yaw_rad), ("pitch", fx.pitch_rad, fx.sigma_pitch_rad)):
            c, sc = getattr(pr, f"{name}_rad"), getattr(pr, f"sigma_{name}_rad")
            if math.isfinite(c):
                why = check_attitude(name, x, sx, c, sc, 0.0, z)
                if why:
                    return why
        return ""

    def _carry(self, dd: DdEpoch, ev: FixEvent) -> str:
        """Bring the integers to this epoch's references and satellites; a reason if the fix
        cannot go on. Per group: a new reference K with an integer re-references the group's
        integers; one without, or a slipped reference, drops the group's integers (fixed again
        from the baseline while enough others remain, else the fix is lost)."""
        lost = ""
        for g, ref in dd.refs.items():
            old = self.refs.get(g)
            members = [q for q, gq in self.groups.items() if gq == g]
            if old is not None and ref != old:
                if self.groups.get(ref) != g:
                    lost = lost or f"new reference satellite {ref} has no fixed ambiguity"
                    self._drop(members)
                    continue
                n_km = self.ints.pop(ref)
                del self.groups[ref]
                for q in members:
                    if q != ref:
                        self.ints[q] -= n_km                                       # N_iK = N_iM - N_KM
                self.ints[old], self.groups[old] = -n_km, g
            elif g in dd.ref_slips:
                lost = lost or f"reference satellite {ref} slipped"
                self._drop(members)
        self._drop([q for q, gq in self.groups.items() if gq not in dd.refs])   # a group without DDs
        self.refs = dict(dd.refs)
        if lost and len(self.ints) < self.p.min_dd:
            return lost
        present = set(dd.svs)
        slipped = {q for q, s in zip(dd.svs, dd.slip) if s}
        gone = [q for q in self.ints if q not in present or q in slipped]
        self._drop(gone)
        for _ in gone:
            self._count("slip_or_lost")
        ev.dropped = tuple(sorted(q for q in gone if q in slipped))
        return ""

    def _drop(self, svs) -> None:
        for q in list(svs):
            del self.ints[q]
            del self.groups[q]

    def _solve(self, dd: DdEpoch):
        idx = [i for i, q in enumerate(dd.svs) if q in self.ints]
        sub = _subset(dd, idx)
        return idx, sub, solve_fixed(sub, np.array([self.ints[q] for q in sub.svs], dtype=float))

    def _track(self, dd: DdEpoch, hint: AttitudeHint | None, t: float, ev: FixEvent) -> bool:
        """One epoch with fixed integers; False (reasons in ev) when the fix is lost."""
        p = self.p
        why = self._carry(dd, ev)
        if not why and len(self.ints) < p.min_dd:
            why = f"only {len(self.ints)} fixed ambiguities left (need {p.min_dd})"
        if why:
            ev.integrity.append(("continuity", why))
            return False
        idx, sub, fx = self._solve(dd)
        ok, worst = check_residuals(fx.residuals_cyc, sub.cov_phase_cyc2, sub.h_cyc_per_m, fx.chi2, fx.dof,
                                    p.alpha_residual)
        if not ok:                                  # one suspect: treat as a slip, test again
            q = sub.svs[worst]
            self._drop([q])
            ev.dropped = tuple(sorted(set(ev.dropped) | {q}))
            self._count("residual_drop")
            if len(self.ints) >= p.min_dd:
                idx, sub, fx = self._solve(dd)
                ok, _ = check_residuals(fx.residuals_cyc, sub.cov_phase_cyc2, sub.h_cyc_per_m, fx.chi2,
                                        fx.dof, p.alpha_residual)
            if not ok:
                ev.integrity.append(("residuals", f"carrier-phase residuals inconsistent (chi2 {fx.chi2:.1f}, "
                                                  f"{fx.dof} dof): slip or wrong fix"))
                self._count("rejected_residuals")
                return False
        bad = self._checks(fx)
        if bad:
            ev.integrity.extend(bad)
            for k, _ in bad:
                self._count(f"rejected_{k}")
            return False
        missing = [i for i, q in enumerate(dd.svs) if q not in self.ints]
        got = self._refix(dd, idx, missing) if missing else []
        if got:
            # the integers just fixed are tested in this epoch with the held ones (residuals,
            # length); refused, they are dropped again and the held solution stands
            idx2, sub2, fx2 = self._solve(dd)
            ok2, _ = check_residuals(fx2.residuals_cyc, sub2.cov_phase_cyc2, sub2.h_cyc_per_m, fx2.chi2,
                                     fx2.dof, p.alpha_residual)
            if ok2 and not self._checks(fx2):
                ev.refixed = tuple(sorted(got))
                idx, sub, fx = idx2, sub2, fx2
            else:
                self._drop(got)
                self._count("refix_rejected")
                got = []
        verdict = self.monitor.epoch(t, fx, hint, changed=bool(got))
        if verdict.failures:
            ev.integrity.extend(verdict.failures)
            for k, _ in verdict.failures:
                self._count(f"rejected_{k}")
            return False
        if verdict.inertial_fault:
            ev.inertial_fault = verdict.inertial_fault
            self._count("inertial_fault")
        ev.candidate = tuple(self.ints.get(q, 0) for q in dd.svs)
        self._fixed_solution(ev, fx, len(idx), t)
        return True

    def _refix(self, dd: DdEpoch, known: list[int], missing: list[int]) -> list[int]:
        """Integers of ``missing`` DDs from the baseline of the ``known`` (held) ones; the satellites
        fixed. The same acceptance rule: the posterior failure probability of the plain search
        of those ambiguities (their exact covariance given the held baseline) and the absolute
        test of their own float vector (as many degrees of freedom as ambiguities)."""
        h, c = dd.h_cyc_per_m, dd.cov_phase_cyc2
        ck, hk = c[np.ix_(known, known)], h[known]
        w = np.linalg.solve(ck, hk)                                # C_k^-1 H_k
        k_mat = np.linalg.solve(hk.T @ w, w.T)                     # r = K (phi_k - N_k), eq. (26)
        n_k = np.array([self.ints[dd.svs[i]] for i in known], dtype=float)
        r = k_mat @ (dd.phase_cyc[known] - n_k)
        a_hat = dd.phase_cyc[missing] - h[missing] @ r             # eq. (25) solved for N_m
        a_mat = np.zeros((len(missing), dd.n))
        a_mat[:, missing] = np.eye(len(missing))
        a_mat[:, known] = -h[missing] @ k_mat
        q = a_mat @ c @ a_mat.T
        q = 0.5 * (q + q.T)
        try:
            cands, s = lambda_search(a_hat, q, m=2, max_nodes=self.p.max_nodes)
            d = decorrelated_variances(q)
        except (AmbiguityInputError, SearchBudgetExhausted, ValueError):
            self._count("refix_error")
            return []
        p_fail = min(posterior_candidates(s, d).p_search, 1.0 - bootstrap_success(d))
        acc = accept_fix(True, True, p_fail, self.p.max_fail_prob, float(s[0]), len(missing), self.p.alpha_fix)
        if not acc.accepted:
            self._count("refix_refused")
            return []
        got = []
        for i, n in zip(missing, cands[0]):
            self.ints[dd.svs[i]] = int(n)
            self.groups[dd.svs[i]] = dd.group_of_row(i)
            got.append(dd.svs[i])
        self._count("refixed")
        return got
