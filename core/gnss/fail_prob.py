"""The failure probability of an accepted integer vector: ``p_fail`` of ``compass/<id>/fix``.

A fix is accepted only when ``p_fail <= [fusion] max_fail_prob`` (docs/fusion.md, "Acceptance
rule"). ``p_fail = p_window + p_search``:

* ``p_window`` -- the probability that a hard search window (the length shell and the yaw/pitch
  windows on the primary baseline, paper eqs. 4-13) keeps the truth out. The windows only prune
  the search; they are sized by :func:`window_half_width` at ``z`` sigmas of the deviation of the
  true primary baseline from the window centre (the inertial sigma and the primary baseline's
  own phase noise, combined), so that this term is a small, stated share of the budget.
* ``p_search`` -- the posterior probability that the chosen vector is wrong, given the float
  solution (``a_hat``, ``Q``), the known baseline length and the inertial attitude as Gaussian
  priors, and a uniform prior over the integer vectors inside the windows. With the squared
  norms ``s(z) = ||a_hat - z||^2_Q`` of the float metric and the prior terms ``pi(z)`` of the
  baseline ``z`` implies, the posterior weight of ``z`` is ``exp(-(s(z) + pi(z)) / 2)``: these are
  the weights of Teunissen's best integer-equivariant estimator (Teunissen 2003, J Geod 77:402;
  Betti, Crespi & Sanso 1993), the posterior of the integer vector under a flat prior. The chosen
  vector is the one of largest weight (MAP), and

      p_search = 1 - w(chosen) / sum over every feasible z of w(z).

  The sum is taken over every feasible primary triple's two best completions (the length
  constraint makes the triples finite; the search returns each one's, ``TripleSet``), and the
  integer vectors not enumerated are bounded from above by a lattice-point count:
  at most ``prod_i (floor(2 sqrt(x d_i)) + 1)`` vectors have ``s <= x`` in a search whose
  decorrelated conditional variances are ``d_i``, and each unlisted one has ``s`` at least the
  largest listed. ``p_search`` is therefore an upper bound of the model's posterior failure
  probability -- exact up to that bound. Without the length constraint (the plain LAMBDA of the
  constraint set ``none``) the same bound runs over the whole lattice of the float.

* ``p_ils = 1 - P_s,IB``, the integer-bootstrapping failure rate of the Z-decorrelated float
  (Teunissen 1998, J Geod 72:606, eq. ``P_s,IB = prod_i erf(1 / sqrt(8 d_i))``), an upper bound of
  the plain ILS failure rate (Verhagen 2003, J GPS 2:117): the model-driven fixed-failure-rate
  shortcut of Verhagen & Teunissen's FF-RT (GPS Solut 17:535, 2013: accept without a ratio test
  when ``P_f,ILS <= P_f``), used for the unconstrained set; reported for every search.

Every number assumes the float covariance and the priors' sigmas are honest; ``compass ttff`` on
the simulator's harsh scenarios (sim/scenarios/harsh-*.toml, whose errors -- multipath with
minutes of memory, high code noise -- are not white) compares the predicted failures
(``mean_p_fail`` times the fixes) with the observed ones (``wrong_fixes``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from core.gnss.ambiguity import _kernels as K
from core.gnss.lattice_tail_kernels import lattice_tail_one, lattice_tail_sum

__all__ = ["AttitudePrior", "Posterior", "decorrelated_variances", "bootstrap_success",
           "lattice_tail", "posterior_triples", "posterior_candidates", "normal_tail",
           "normal_quantile", "window_half_width"]

# a yaw prior wider than this is no prior (a Gaussian on the circle would wrap)
MAX_YAW_PRIOR_SIGMA_RAD = math.radians(60.0)


# ---- the normal distribution ------------------------------------------------------------------

def normal_tail(z: float) -> float:
    """P(|x| > z) for a standard normal x."""
    return math.erfc(z / math.sqrt(2.0))


def normal_quantile(p: float) -> float:
    """z with ``normal_tail(z) = p`` (two-sided), by bisection to 1e-12."""
    if not 0.0 < p < 1.0:
        raise ValueError(f"probability must be in (0, 1), got {p}")
    lo, hi = 0.0, 40.0
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if normal_tail(mid) > p:
            lo = mid
        else:
            hi = mid
        if hi - lo < 1e-12:
            break
    return 0.5 * (lo + hi)


def window_half_width(configured_rad: float, sigma_rad: float, z: float) -> float:
    """The half-width of a hard window: the configured one, widened to ``z`` sigmas."""
    return max(configured_rad, z * sigma_rad)


# ---- decorrelation and bootstrapping ------------------------------------------------------------

def decorrelated_variances(Q) -> np.ndarray:
    """The conditional variances ``d_i`` of the Z-decorrelated ambiguities (LAMBDA's LtDL and
    reduction, ``core.gnss.ambiguity._kernels``); raises ValueError if Q is not positive definite."""
    q = np.ascontiguousarray(Q, dtype=np.float64)
    n = q.shape[0]
    if n == 0:
        return np.zeros(0)
    L, D, A = np.empty((n, n)), np.empty(n), np.empty((n, n))
    if K.ltdl(q, L, D, A) != K.ST_OK:
        raise ValueError("covariance not positive definite")
    Z, Zi = np.empty((n, n)), np.empty((n, n))
    if K.reduce_z(L, D, Z, Zi) != K.ST_OK:
        raise ValueError("covariance too ill-conditioned to decorrelate")
    return D.copy()


def bootstrap_success(d) -> float:
    """``P_s,IB = prod_i erf(1 / sqrt(8 d_i))`` (Teunissen 1998)."""
    p = 1.0
    for di in np.asarray(d, dtype=float):
        p *= math.erf(1.0 / math.sqrt(8.0 * di)) if di > 0.0 else 1.0
    return p


def lattice_tail(d, x_from: float, x_ref: float, listed: int) -> float:
    """Upper bound of ``sum exp(-(s(z) - x_ref) / 2)`` over the vectors with ``s(z) >= x_from``
    that are not among the ``listed`` ones (all vectors with s < x_from are listed):
    ``1/2 int_{x_from}^inf exp(-(x - x_ref)/2) (N(x) - listed)^+ dx`` with the count bound N(x)
    (module docstring), integrated exactly over its steps up to ``x_from + TAIL_SPAN``
    (``core.gnss.lattice_tail_kernels``)."""
    d = np.ascontiguousarray(d, dtype=np.float64).reshape(-1)
    return float(lattice_tail_one(d, float(x_from), float(x_ref), int(listed)))


# ---- the posterior -------------------------------------------------------------------------------

@dataclass(frozen=True)
class AttitudePrior:
    """Gaussian priors on the baseline a candidate implies (NaN: that prior is not used)."""

    length_m: float = math.nan
    sigma_length_m: float = math.nan
    yaw_rad: float = math.nan
    sigma_yaw_rad: float = math.nan
    pitch_rad: float = math.nan
    sigma_pitch_rad: float = math.nan


@dataclass(frozen=True)
class Posterior:
    index: int                  # the chosen (MAP) triple or candidate; -1: none
    p_search: float             # posterior failure probability of the chosen vector (a bound)
    competitors: int            # candidates with a weight above 1e-12 of the chosen one's


def prior_terms(r_m: np.ndarray, cov_m2: np.ndarray, prior: AttitudePrior) -> np.ndarray:
    """``-2 log`` of the prior densities of the hint given each baseline (rows of ``r_m``, LSQ
    covariance ``cov_m2`` shared): for each active prior, ``dev^2 / (s_prior^2 + s_baseline^2)
    + log(s_prior^2 + s_baseline^2)`` with the baseline's own sigma of that angle or length."""
    r = np.asarray(r_m, dtype=float).reshape(-1, 3)
    c = np.asarray(cov_m2, dtype=float)
    e, n, u = r[:, 0], r[:, 1], r[:, 2]
    h2 = np.maximum(e * e + n * n, 1e-30)
    h = np.sqrt(h2)
    l2 = h2 + u * u
    length = np.sqrt(l2)
    out = np.zeros(len(r))

    def var(g):
        return np.einsum("ti,ij,tj->t", g, c, g)

    def add(dev, s_prior, g):
        v = s_prior * s_prior + var(g)
        out[:] += dev * dev / v + np.log(v)

    p = prior
    if math.isfinite(p.length_m) and p.sigma_length_m > 0.0:
        add(length - p.length_m, p.sigma_length_m, r / length[:, None])
    if math.isfinite(p.yaw_rad) and 0.0 < p.sigma_yaw_rad <= MAX_YAW_PRIOR_SIGMA_RAD:
        dev = (np.arctan2(e, n) - p.yaw_rad + math.pi) % (2.0 * math.pi) - math.pi
        add(dev, p.sigma_yaw_rad, np.stack([n / h2, -e / h2, np.zeros_like(e)], axis=1))
    if math.isfinite(p.pitch_rad) and p.sigma_pitch_rad > 0.0:
        th = np.arcsin(np.clip(u / length, -1.0, 1.0))
        g = np.stack([-e * u / (l2 * h), -n * u / (l2 * h), h / l2], axis=1)
        add(th - p.pitch_rad, p.sigma_pitch_rad, g)
    return out


def _least_prior_term(prior: AttitudePrior) -> float:
    """A lower bound of :func:`prior_terms` for any baseline: each active prior's
    ``log(s_prior^2)`` (its deviation term is >= 0 and the baseline's variance adds to s^2)."""
    out = 0.0
    p = prior
    if math.isfinite(p.length_m) and p.sigma_length_m > 0.0:
        out += math.log(p.sigma_length_m ** 2)
    if math.isfinite(p.yaw_rad) and 0.0 < p.sigma_yaw_rad <= MAX_YAW_PRIOR_SIGMA_RAD:
        out += math.log(p.sigma_yaw_rad ** 2)
    if math.isfinite(p.pitch_rad) and p.sigma_pitch_rad > 0.0:
        out += math.log(p.sigma_pitch_rad ** 2)
    return out


def posterior_triples(triples, prior: AttitudePrior) -> Posterior:
    """The MAP triple and its posterior failure bound from a length-constrained search's
    ``TripleSet`` (module docstring): each triple's best and second-best completions weighted
    with the priors of their own baselines, the rest bounded by the lattice count of the
    completions (``triples.inner_variances``) with the least prior term any baseline can have."""
    s1 = np.asarray(triples.sqnorm, dtype=float)
    ok = np.isfinite(s1)
    if not np.any(ok):
        return Posterior(-1, 1.0, 0)
    q1 = np.full(len(s1), np.inf)
    q1[ok] = s1[ok] + prior_terms(triples.baseline_lsq_m[ok], triples.cov_lsq_m2, prior)
    b = int(np.argmin(q1))
    ref = q1[b]
    w1 = np.exp(-(q1[ok] - ref) / 2.0)
    s2 = np.asarray(triples.sqnorm_second, dtype=float)[ok]
    ok2 = np.isfinite(s2)
    q2 = np.full(len(s2), np.inf)
    if np.any(ok2):
        q2[ok2] = s2[ok2] + prior_terms(triples.baseline_lsq_second_m[ok][ok2], triples.cov_lsq_m2, prior)
    w2 = np.exp(-(q2 - ref) / 2.0)
    mass = float(np.sum(w1) + np.sum(w2))
    d = np.asarray(triples.inner_variances, dtype=float)
    if d.size:
        # completions beyond each triple's second best: s >= s2, at most N(s) - 2 of them
        least = _least_prior_term(prior)
        mass += lattice_tail_sum(d, np.ascontiguousarray(s2), ref - least, 2)
    p = max(0.0, 1.0 - 1.0 / mass) if mass > 0.0 else 1.0
    return Posterior(b, min(p, 1.0), int(np.sum(w1 > 1e-12) + np.sum(w2 > 1e-12)) - 1)


def posterior_candidates(sqnorm, d) -> Posterior:
    """The posterior failure bound of the best of a plain (unconstrained) ILS search: its
    ``sqnorm`` (m,) ascending, and the lattice bound over the rest (``d``: the decorrelated
    conditional variances of the float)."""
    s = np.asarray(sqnorm, dtype=float)
    s = s[np.isfinite(s)]
    if s.size == 0:
        return Posterior(-1, 1.0, 0)
    w = np.exp(-(s - s[0]) / 2.0)
    mass = float(np.sum(w)) + lattice_tail(d, float(s[-1]), float(s[0]), len(s))
    p = max(0.0, 1.0 - 1.0 / mass)
    return Posterior(0, min(p, 1.0), int(np.sum(w > 1e-12)) - 1)
