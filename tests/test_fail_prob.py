"""core.gnss.fail_prob: the failure probability of a fix, against independent references.

* the bootstrapped success rate (Teunissen 1998's product formula) against a Monte Carlo of
  integer bootstrapping written here with numpy's Cholesky factor, and the decorrelated
  variances against the invariance of their product (det Q, Z unimodular);
* the lattice-point count bound and the tail bound against brute-force enumeration of every
  integer vector of small problems;
* the posterior failure probability against the exact posterior of a brute-force enumeration
  (scalar problems in closed form; length-constrained problems with attitude priors over every
  integer vector in a box), and its calibration: over problems drawn from the model itself,
  the wrong fixes among those accepted at a threshold are no more than the sum of their p_fail.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from scipy import stats

from analysis.ambiguity_problems import baseline_enu, random_sky, single_epoch_problem
from core.gnss.ambiguity import constrained_search, lambda_search
from core.gnss.fail_prob import (AttitudePrior, bootstrap_success, decorrelated_variances,
                                 lattice_tail, normal_quantile, normal_tail, posterior_candidates,
                                 posterior_triples, prior_terms)


DEG = math.pi / 180.0


def _random_q(rng, n, scale):
    a = rng.normal(size=(n, n))
    return scale ** 2 * (a @ a.T / n + 0.2 * np.eye(n))


def test_normal_tail_and_quantile_match_scipy():
    for z in (0.5, 2.0, 3.89, 6.0):
        assert normal_tail(z) == pytest.approx(2 * stats.norm.sf(z), rel=1e-12)
    for p in (0.3, 1e-4, 1e-9):
        assert normal_quantile(p) == pytest.approx(stats.norm.isf(p / 2), rel=1e-9)


def test_bootstrapped_success_rate_matches_monte_carlo():
    """The product formula equals bootstrapping's success rate in the parameterisation whose
    conditional variances it is given (here numpy's, sequential rounding from the last
    ambiguity, as the formula's conditioning order)."""
    rng = np.random.default_rng(4)
    for n, scale in ((3, 0.25), (4, 0.2), (5, 0.15)):
        q = _random_q(rng, n, scale)
        # Q = L D L^T with L unit lower, conditioning from the last element (reverse order)
        rev = q[::-1, ::-1]
        c = np.linalg.cholesky(rev)
        d = (np.diag(c) ** 2)[::-1]              # conditional variance of element i given i+1..n-1
        predicted = bootstrap_success(d)
        e = rng.multivariate_normal(np.zeros(n), q, size=40_000)
        ok = 0
        for x in e:                              # bootstrap: round the last, condition, round the next
            z = np.zeros(n)
            for i in range(n - 1, -1, -1):
                cond = x[i]
                if i < n - 1:
                    j = slice(i + 1, n)
                    cond = x[i] - q[i, j] @ np.linalg.solve(q[j, j], x[j] - z[j])
                z[i] = np.round(cond)
            ok += not np.any(z)
        assert ok / len(e) == pytest.approx(predicted, abs=4 * math.sqrt(predicted * (1 - predicted) / len(e)) + 1e-3)


def test_decorrelated_variances_keep_the_determinant_and_help_bootstrapping():
    rng = np.random.default_rng(5)
    for n in (2, 4, 7):
        a = rng.normal(size=(n, n))
        q = a @ a.T + 0.01 * np.eye(n)                    # strongly correlated
        d = decorrelated_variances(q)
        assert np.prod(d) == pytest.approx(np.linalg.det(q), rel=1e-9)
        rev = np.linalg.cholesky(q[::-1, ::-1])
        d_plain = (np.diag(rev) ** 2)[::-1]
        assert bootstrap_success(d) >= bootstrap_success(d_plain) - 1e-12
    with pytest.raises(ValueError):
        decorrelated_variances(-np.eye(2))


def _all_sqnorms(a_hat, q, half):
    qi = np.linalg.inv(q)
    base = np.floor(a_hat)
    out = []
    for z in itertools.product(*(range(int(b) - half, int(b) + half + 2) for b in base)):
        e = a_hat - np.array(z, dtype=float)
        out.append(float(e @ qi @ e))
    return np.sort(np.array(out))


def test_lattice_count_and_tail_bound_brute_force():
    rng = np.random.default_rng(6)
    for n, scale in ((2, 0.6), (3, 0.5), (4, 0.35)):
        for _ in range(5):
            q = _random_q(rng, n, scale)
            a_hat = rng.normal(0, 3, n)
            d = decorrelated_variances(q)
            s = _all_sqnorms(a_hat, q, 6)
            for x in (1.0, 4.0, 16.0, 40.0):
                count = int(np.sum(s <= x))
                bound = np.prod(np.floor(2 * np.sqrt(x * d)) + 1)
                assert count <= bound
            # the tail beyond the m listed best: every vector in the box, exactly summed
            m = 2
            exact = float(np.sum(np.exp(-(s[m:] - s[0]) / 2.0)))
            tail = lattice_tail(d, s[m - 1], s[0], m)
            assert tail >= exact - 1e-12
            assert lattice_tail(d, math.inf, 0.0, m) == 0.0


def test_posterior_of_a_scalar_is_the_closed_form():
    """One ambiguity: P(wrong | a_hat) = 1 - w(z1) / sum_k w(k), w(k) = exp(-(a_hat - k)^2 / 2 s^2)."""
    for sigma, a_hat in ((0.1, 0.3), (0.2, 0.45), (0.05, 0.1), (0.3, 0.0)):
        ks = np.arange(-40, 41)
        w = np.exp(-(a_hat - ks) ** 2 / (2 * sigma ** 2))
        exact = 1.0 - w.max() / w.sum()
        cands, s = lambda_search(np.array([a_hat]), np.array([[sigma ** 2]]), m=2)
        post = posterior_candidates(s, decorrelated_variances(np.array([[sigma ** 2]])))
        assert post.index == 0 and cands[0, 0] == round(a_hat)
        assert exact - 1e-12 <= post.p_search <= exact + 0.5 * exact + 1e-12


def _prior_terms_here(r, cov, pr):
    """The prior terms of fail_prob written again from their definition (module docstring)."""
    e, n, u = r
    h = math.hypot(e, n)
    length = math.sqrt(h * h + u * u)
    out = 0.0
    for dev, s, g in (
            (length - pr.length_m, pr.sigma_length_m, r / length),
            ((math.atan2(e, n) - pr.yaw_rad + math.pi) % (2 * math.pi) - math.pi, pr.sigma_yaw_rad,
             np.array([n, -e, 0.0]) / h ** 2),
            (math.asin(u / length) - pr.pitch_rad, pr.sigma_pitch_rad,
             np.array([-e * u / (length ** 2 * h), -n * u / (length ** 2 * h), h / length ** 2]))):
        v = s * s + g @ cov @ g
        out += dev * dev / v + math.log(v)
    return out


@pytest.mark.parametrize("seed", range(8))
def test_posterior_of_a_constrained_search_matches_brute_force(seed):
    """One epoch at 0.2 m with 5-6 satellites (DD phase and code with their exact covariance),
    the length shell and length/yaw/pitch priors: the MAP vector and the posterior failure
    probability against every feasible integer vector (every primary triple of a box of +-12
    cycles about the float inside the shell, each with every completion within +-15 cycles)."""
    rng = np.random.default_rng(100 + seed)
    los, el = random_sky(5 + seed % 2, rng)
    yaw, pitch = rng.uniform(0, 2 * math.pi), rng.uniform(-0.05, 0.05)
    r = baseline_enu(0.2, yaw, pitch)
    pr_ = single_epoch_problem(los, el, r, rng, sigma_phase_m=0.006, sigma_code_m=0.3)
    a, Q, G, phi, W, p = pr_.a_hat, pr_.Q, pr_.G, pr_.phi, pr_.phase_cov, [int(i) for i in pr_.primary]
    res = constrained_search(a, Q, G, phi, p, m=2, length_m=0.2, dlength_m=0.06, dd_phase_cov_cyc2=W)
    prior = AttitudePrior(0.2, 0.005, yaw + rng.uniform(-10, 10) * DEG, 15 * DEG, pitch + 2 * DEG, 5 * DEG)
    post = posterior_triples(res.triples, prior)
    n = len(a)
    rest = [i for i in range(n) if i not in p]
    Qi, B, Wi = np.linalg.inv(Q), np.linalg.inv(G[p]), np.linalg.inv(W)
    cov = np.linalg.inv(G.T @ Wi @ G)
    qs, zs = [], []
    for zp in itertools.product(*(range(int(np.floor(a[i])) - 12, int(np.floor(a[i])) + 13) for i in p)):
        if not 0.14 <= np.linalg.norm(B @ (phi[p] - np.array(zp, dtype=float))) <= 0.26:
            continue
        for zr in itertools.product(*(range(int(np.floor(a[i])) - 15, int(np.floor(a[i])) + 16) for i in rest)):
            z = np.zeros(n)
            z[p], z[rest] = zp, zr
            e = a - z
            qs.append(float(e @ Qi @ e) + _prior_terms_here(cov @ G.T @ Wi @ (phi - z), cov, prior))
            zs.append(z)
    qs = np.array(qs)
    exact = 1.0 - 1.0 / np.sum(np.exp(-(qs - qs.min()) / 2.0))
    assert tuple(res.triples.candidates[post.index]) == tuple(zs[int(np.argmin(qs))].astype(int))
    # an upper bound; loose only by the completions it does not list (count bound, least prior
    # term), and by less than the acceptance threshold
    assert exact - 1e-9 <= post.p_search <= 1.1 * exact + 1e-4
    # the prior terms of the module are the ones written here
    t = res.triples
    ok = np.isfinite(t.sqnorm)
    mine = [_prior_terms_here(x, t.cov_lsq_m2, prior) for x in t.baseline_lsq_m[ok]]
    assert np.allclose(prior_terms(t.baseline_lsq_m[ok], t.cov_lsq_m2, prior), mine)


def test_posterior_is_calibrated_on_problems_drawn_from_the_model():
    """Plain ILS on floats drawn from N(a, Q): among the vectors accepted at each threshold the
    wrong ones are at most the sum of their p_fail (plus a Poisson 99.9 % allowance)."""
    rng = np.random.default_rng(7)
    rows = []
    for k in range(3000):
        n = int(rng.integers(2, 6))
        q = _random_q(rng, n, rng.uniform(0.12, 0.35))
        a_true = rng.integers(-20, 20, n).astype(float)
        a_hat = a_true + rng.multivariate_normal(np.zeros(n), q)
        cands, s = lambda_search(a_hat, q, m=2)
        post = posterior_candidates(s, decorrelated_variances(q))
        rows.append((post.p_search, bool(np.any(cands[0] != a_true))))
    p = np.array([r[0] for r in rows])
    wrong = np.array([r[1] for r in rows])
    for thr in (0.3, 0.1, 0.01):
        acc = p <= thr
        expected = float(np.sum(p[acc]))
        assert acc.sum() > 200
        assert wrong[acc].sum() <= stats.poisson.ppf(0.999, max(expected, 1e-9))
    # and not vacuous: the accepted ones at 0.3 do include wrong fixes, as predicted
    assert wrong[p <= 0.3].sum() >= 0.15 * float(np.sum(p[p <= 0.3]))


def _lattice_tail_numpy(d, x_from, x_ref, listed, span=200.0, tie=1e-9):
    """The lattice tail in numpy, written from its definition (fail_prob's docstring): the
    count bound's steps cut [x_from, x_from + span], N constant on each piece."""
    d = np.asarray(d, dtype=float)
    if not math.isfinite(x_from) or d.size == 0:
        return 0.0
    x_end = x_from + span
    cuts = [np.array([x_from, x_end])]
    for di in d:
        k0 = math.floor(2.0 * math.sqrt(max(x_from, 0.0) * di) * (1.0 + tie)) + 1
        k1 = math.floor(2.0 * math.sqrt(x_end * di))
        if k1 >= k0:
            cuts.append(np.arange(k0, k1 + 1, dtype=float) ** 2 / (4.0 * di))
    x = np.unique(np.concatenate(cuts))
    x = x[(x >= x_from) & (x <= x_end)]
    a, b = x[:-1], x[1:]
    k = 2.0 * np.sqrt(np.maximum(a, 0.0)[:, None] * d[None, :]) * (1.0 + tie)
    n = np.prod(np.floor(k) + 1.0, axis=1) - listed
    keep = n > 0.0
    return float(np.sum(n[keep] * (np.exp(-(a[keep] - x_ref) / 2.0) - np.exp(-(b[keep] - x_ref) / 2.0))))


def test_lattice_tail_kernel_is_the_numpy_definition():
    """The numba tail (core.gnss.lattice_tail_kernels) against the numpy form above on random
    variances, limits and listed counts, including the edge cases (no variance, infinite limit,
    a limit below zero)."""
    rng = np.random.default_rng(11)
    for _ in range(300):
        k = int(rng.integers(0, 12))
        d = np.exp(rng.uniform(np.log(1e-3), np.log(2.0), k))
        x_from = float(rng.choice([rng.uniform(-5, 80), math.inf, 0.0]))
        x_ref = x_from - rng.uniform(0, 60) if math.isfinite(x_from) else 0.0
        listed = int(rng.integers(0, 5))
        want = _lattice_tail_numpy(d, x_from, x_ref, listed)
        got = lattice_tail(d, x_from, x_ref, listed)
        # a count exp(log N) within ulps of an integer `listed` adds ~1e-16 N of a weight
        scale = 0.0
        if math.isfinite(x_from) and k:
            n_end = np.prod(np.floor(2.0 * np.sqrt((x_from + 200.0) * d)) + 1.0)
            scale = n_end * math.exp(-(x_from - x_ref) / 2.0)
        assert got == pytest.approx(want, rel=1e-12, abs=1e-12 * scale + 1e-300)


def _posterior_triples_reference(triples, prior):
    """posterior_triples as a per-triple loop over the numpy tail (the form the kernel replaced)."""
    s1 = np.asarray(triples.sqnorm, dtype=float)
    ok = np.isfinite(s1)
    q1 = s1[ok] + prior_terms(triples.baseline_lsq_m[ok], triples.cov_lsq_m2, prior)
    ref = q1.min()
    s2 = np.asarray(triples.sqnorm_second, dtype=float)[ok]
    q2 = np.full(len(s2), np.inf)
    f2 = np.isfinite(s2)
    q2[f2] = s2[f2] + prior_terms(triples.baseline_lsq_second_m[ok][f2], triples.cov_lsq_m2, prior)
    mass = float(np.sum(np.exp(-(q1 - ref) / 2.0)) + np.sum(np.exp(-(q2 - ref) / 2.0)))
    least = sum(math.log(s * s) for v, s in ((prior.length_m, prior.sigma_length_m),
                                             (prior.yaw_rad, prior.sigma_yaw_rad),
                                             (prior.pitch_rad, prior.sigma_pitch_rad))
                if math.isfinite(v) and s > 0.0)
    for s2_t in s2:
        mass += _lattice_tail_numpy(triples.inner_variances, s2_t, ref - least, 2)
    return 1.0 - 1.0 / mass


@pytest.mark.parametrize("seed", range(6))
def test_posterior_of_many_triples_matches_the_per_triple_reference(seed):
    """Length-constrained searches at 0.2-1 m with 5-8 satellites (hundreds of feasible triples at
    1 m): the posterior through the summed numba tail equals the per-triple numpy loop."""
    rng = np.random.default_rng(300 + seed)
    los, el = random_sky(5 + seed % 4, rng)
    length = (0.2, 0.5, 1.0)[seed % 3]
    yaw, pitch = rng.uniform(0, 2 * math.pi), rng.uniform(-0.05, 0.05)
    r = baseline_enu(length, yaw, pitch)
    pr_ = single_epoch_problem(los, el, r, rng, sigma_phase_m=0.006, sigma_code_m=0.3)
    res = constrained_search(pr_.a_hat, pr_.Q, pr_.G, pr_.phi, [int(i) for i in pr_.primary], m=2,
                             length_m=length, dlength_m=0.06, dd_phase_cov_cyc2=pr_.phase_cov)
    assert res.triples is not None and len(res.triples.sqnorm) >= 1
    for prior in (AttitudePrior(length, 0.005), AttitudePrior(length, 0.005, yaw, 10 * DEG, pitch, DEG)):
        post = posterior_triples(res.triples, prior)
        want = _posterior_triples_reference(res.triples, prior)
        assert post.p_search == pytest.approx(max(want, 0.0), rel=1e-9, abs=1e-15)
