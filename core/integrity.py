"""Fix acceptance and integrity monitoring of the GNSS compass (paper: "Integrity Monitoring").

**Acceptance rule** (one rule for every constraint set and for the re-fix of satellites from the
known baseline), :func:`accept_fix`: the chosen integer vector of a *complete* search (a search
stopped by its node budget is never accepted) is accepted when both

1. **failure probability** -- ``p_fail <= max_fail_prob`` (``core.gnss.fail_prob``: the
   probability that the length shell keeps the truth out plus the posterior probability, given
   the float solution and the priors, that the chosen vector is wrong). This is what makes one
   or two degrees of freedom no licence: with little redundancy many vectors fit almost as well
   and the posterior failure probability stays high until more epochs or satellites come in;
2. **consistency of the float** -- the chosen vector's squared norm in the float metric,
   ``s = ||a_hat - a||^2_Q``, is at most ``chi2_{1-alpha}(n)``: under the model the true vector's
   is chi-square with n degrees of freedom and the chosen one's is smaller. A float filter that
   accumulated epochs of time-correlated errors (multipath) as if they were white has a
   covariance far too small and fails it -- measured on the real pair: plain LAMBDA accepted 33
   wrong fixes of 294 with a bootstrapped failure rate below 1e-4 and ``s`` of 35-40 for five
   ambiguities. Every ``p_fail`` is computed from that covariance, so none is trusted then; the
   fixer restarts the float filter instead;
3. **absolute test** -- the chosen vector fits the carrier phases of this epoch: the
   chi-square of the fixed solution's phase residuals (eqs. 25, 26: ``v = phi - a - H r``,
   weighted by the DD phase covariance, n - 3 degrees of freedom) is at most
   ``chi2_{1-alpha}(n - 3)``. The posterior assumes the model; this test refuses an epoch that
   does not fit it (an outlier, a slip, a prior that kept the truth out). It is a test of the
   *epoch*, not of the float filter's accumulated metric, whose covariance shrinks as if phase
   and code errors were white.

The ratio ``s_2 / s_1`` of the two best vectors is reported, not tested: a fixed critical value
carries no fixed failure rate (Teunissen & Verhagen 2009; Verhagen & Teunissen 2013), and on a
constrained search it is not even on the plain-ILS scale.

**Integrity checks after a fix** (paper: baseline length and redundant attitude, plus residual
cycle-slip detection), each a pure function returning a reason or "":

* :func:`check_length` -- fixed baseline length against the configured one (paper: 10 %);
* :func:`check_attitude` -- a GNSS angle against another estimate of it (the inertial one, or an
  attitude prior at acceptance), beyond ``max(floor, n sigma)``;
* :func:`check_residuals` -- chi-square of the fixed solution's carrier-phase residuals
  (eqs. 25, 26), and the satellite with the largest standardised residual (a slip or a wrong
  integer shows there first).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from core.rotation import wrap_pi

__all__ = ["chi2_cdf", "chi2_quantile", "Acceptance", "accept_fix", "check_length",
           "check_attitude", "check_residuals"]


# ---- chi-square distribution (regularised incomplete gamma) ---------------------------------

def _gamma_p(a: float, x: float) -> float:
    """Regularised lower incomplete gamma P(a, x) (Numerical Recipes' series / continued fraction)."""
    if x <= 0.0:
        return 0.0
    ln_pre = -x + a * math.log(x) - math.lgamma(a)
    if x < a + 1.0:                                   # series
        term = total = 1.0 / a
        ap = a
        for _ in range(1000):
            ap += 1.0
            term *= x / ap
            total += term
            if abs(term) < abs(total) * 1e-15:
                break
        return min(1.0, total * math.exp(ln_pre))
    tiny = 1e-300                                     # Lentz continued fraction for Q(a, x)
    b = x + 1.0 - a
    c = 1.0 / tiny
    d = 1.0 / b
    h = d
    for i in range(1, 1000):
        an = -i * (i - a)
        b += 2.0
        d = an * d + b
        d = tiny if abs(d) < tiny else d
        c = b + an / c
        c = tiny if abs(c) < tiny else c
        d = 1.0 / d
        delta = d * c
        h *= delta
        if abs(delta - 1.0) < 1e-15:
            break
    return max(0.0, 1.0 - math.exp(ln_pre) * h)


def chi2_cdf(x: float, dof: int) -> float:
    if dof < 1:
        raise ValueError(f"chi-square needs dof >= 1, got {dof}")
    return _gamma_p(0.5 * dof, 0.5 * x)


def chi2_quantile(p: float, dof: int) -> float:
    """x with ``chi2_cdf(x, dof) = p`` (bisection to 1e-10 relative)."""
    if not 0.0 < p < 1.0:
        raise ValueError(f"probability must be in (0, 1), got {p}")
    lo, hi = 0.0, max(10.0, 2.0 * dof)
    while chi2_cdf(hi, dof) < p:
        hi *= 2.0
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if chi2_cdf(mid, dof) < p:
            lo = mid
        else:
            hi = mid
        if hi - lo <= 1e-10 * hi:
            break
    return 0.5 * (lo + hi)


_Q_CACHE: dict[tuple[float, int], float] = {}


def _chi2_limit(alpha: float, dof: int) -> float:
    key = (alpha, dof)
    v = _Q_CACHE.get(key)
    if v is None:
        v = _Q_CACHE[key] = chi2_quantile(1.0 - alpha, dof)
    return v


# ---- acceptance ------------------------------------------------------------------------------

@dataclass(frozen=True)
class Acceptance:
    accepted: bool
    p_fail: float           # the failure probability of the chosen vector
    chi2: float             # the absolute test statistic of the chosen vector (nan: none)
    chi2_limit: float       # chi2_{1-alpha}(dof)
    reason: str             # "" when accepted, else why not


def accept_fix(found: bool, complete: bool, p_fail: float, max_fail_prob: float, chi2: float,
               dof: int, alpha: float, sqnorm: float = 0.0, n: int = 0) -> Acceptance:
    """The acceptance rule (module docstring).

    ``found`` False when no integer vector satisfies the constraints; ``complete`` False when the
    search stopped on its node budget; ``p_fail`` the chosen vector's failure probability;
    ``chi2`` its absolute test statistic with ``dof`` degrees of freedom (dof < 1: no absolute
    test); ``sqnorm`` its squared norm in the float metric, of ``n`` ambiguities (n < 1: not
    tested).
    """
    limit = _chi2_limit(alpha, dof) if dof >= 1 else math.inf
    if not complete:
        return Acceptance(False, p_fail, chi2, limit, "search budget exhausted")
    if not found:
        return Acceptance(False, math.nan, math.nan, limit, "no integer vector satisfies the constraints")
    if n >= 1 and not sqnorm <= _chi2_limit(alpha, n):
        return Acceptance(False, p_fail, chi2, limit,
                          f"float solution inconsistent with its covariance (squared norm {sqnorm:.1f} > "
                          f"{_chi2_limit(alpha, n):.1f}, {n} ambiguities)")
    if not chi2 <= limit:
        return Acceptance(False, p_fail, chi2, limit,
                          f"chosen candidate does not fit the phases (chi2 {chi2:.1f} > {limit:.1f}, {dof} dof)")
    if not p_fail <= max_fail_prob:
        return Acceptance(False, p_fail, chi2, limit, f"failure probability {p_fail:.2g} > {max_fail_prob:g}")
    return Acceptance(True, p_fail, chi2, limit, "")


# ---- integrity checks after a fix -------------------------------------------------------------

def check_length(length_m: float, configured_m: float, tol_fraction: float) -> str:
    """Reason (or "") when the fixed baseline length differs from the configured by more than
    ``tol_fraction`` of it (paper: 10 %)."""
    dev = abs(length_m - configured_m) / configured_m
    if not dev <= tol_fraction:
        return f"baseline length {length_m:.4f} m is {100 * dev:.1f} % off {configured_m:.4f} m"
    return ""


def check_attitude(name: str, gnss_rad: float, sigma_gnss_rad: float, inertial_rad: float,
                   sigma_inertial_rad: float, floor_rad: float, n_sigma: float) -> str:
    """Reason (or "") when a GNSS angle disagrees with the inertial one beyond the gate
    ``max(floor, n_sigma sqrt(sigma_gnss^2 + sigma_inertial^2))``. Not checked (returns "")
    when the inertial angle is unknown (NaN)."""
    if not (math.isfinite(inertial_rad) and math.isfinite(gnss_rad)):
        return ""
    s = math.hypot(sigma_gnss_rad, sigma_inertial_rad) if math.isfinite(sigma_inertial_rad) else math.inf
    gate = max(floor_rad, n_sigma * s) if math.isfinite(s) else floor_rad
    d = wrap_pi(gnss_rad - inertial_rad)
    if not abs(d) <= gate:
        return (f"GNSS {name} differs from the inertial {name} by {math.degrees(d):+.1f} deg "
                f"(gate {math.degrees(gate):.1f} deg)")
    return ""


def check_residuals(residuals_cyc, cov_phase_cyc2, h_cyc_per_m, chi2: float, dof: int,
                    alpha: float) -> tuple[bool, int]:
    """(passed, index of the largest standardised residual) of a fixed solution.

    ``passed`` when ``chi2 <= chi2_{1-alpha}(dof)`` (always with dof = 0). The standardised
    residual uses the residual covariance ``C - H (H^T C^-1 H)^-1 H^T`` of the weighted least
    squares (its diagonal), so the index points at the measurement that fits worst."""
    if dof < 1:
        return True, -1
    if chi2 <= _chi2_limit(alpha, dof):
        return True, -1
    c = np.asarray(cov_phase_cyc2, dtype=float)
    h = np.asarray(h_cyc_per_m, dtype=float)
    ci_h = np.linalg.solve(c, h)
    qv = c - h @ np.linalg.solve(h.T @ ci_h, h.T)
    w = np.linalg.solve(c, np.asarray(residuals_cyc, dtype=float))     # C^-1 v
    # w-test (Baarda): w_i = (C^-1 v)_i / sqrt((C^-1 Qv C^-1)_ii)
    m = np.linalg.solve(c, np.linalg.solve(c, qv).T)
    den = np.sqrt(np.maximum(np.diag(m), 1e-30))
    return False, int(np.argmax(np.abs(w) / den))
