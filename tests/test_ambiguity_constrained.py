"""Extended LAMBDA (core.gnss.ambiguity.constrained_search) against brute force and the truth.

Independent references: brute-force enumeration of every integer vector in a box that
provably contains the answer, filtered by the length / pitch / yaw windows computed here with
numpy (r_p = inv(H_p) (phi_p - a_p)); numpy least squares for the returned baselines; and the
simulated truth.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from analysis.ambiguity_problems import baseline_enu, random_sky, single_epoch_problem, site_skies
from core.gnss.ambiguity import SearchStatus, constrained_search, ils_search

DEG = math.pi / 180.0


def feasible(r, length=None, pitch=None, yaw=None) -> bool:
    L = float(np.linalg.norm(r))
    if length is not None and not (length[0] - length[1] <= L <= length[0] + length[1]):
        return False
    if pitch is not None:
        if L == 0.0:
            return False
        th = math.asin(r[2] / L)
        if not (max(pitch[0] - pitch[1], -math.pi / 2) <= th <= min(pitch[0] + pitch[1], math.pi / 2)):
            return False
    if yaw is not None:
        d = (math.atan2(r[0], r[1]) - yaw[0] + math.pi) % (2 * math.pi) - math.pi
        if abs(d) > yaw[1]:
            return False
    return True


def kwargs_of(length, pitch, yaw) -> dict:
    kw = {}
    if length is not None:
        kw.update(length_m=length[0], dlength_m=length[1])
    if pitch is not None:
        kw.update(pitch_rad=pitch[0], dpitch_rad=pitch[1])
    if yaw is not None:
        kw.update(yaw_rad=yaw[0], dyaw_rad=yaw[1])
    return kw


def brute_force(a, Q, G, phi, p, m, half, **cons):
    """m best feasible vectors among all integers within a_hat +- half (per coordinate)."""
    Qi = np.linalg.inv(Q)
    B = np.linalg.inv(G[p])
    out = []
    for z in itertools.product(*(range(int(np.floor(x)) - h, int(np.floor(x)) + h + 2)
                                 for x, h in zip(a, half))):
        z = np.array(z, dtype=float)
        if feasible(B @ (phi[p] - z[p]), **cons):
            e = a - z
            out.append((float(e @ Qi @ e), tuple(int(v) for v in z)))
    out.sort()
    return out[:m]


def small_problem(rng, n, sigma_a=0.4, noise_cyc=0.02, length_m=0.2):
    """Random geometry (n DDs of a random sky), a baseline, phases and a float solution."""
    los, el = random_sky(n + 1, rng)
    ref = int(np.argmax(el))
    others = [i for i in range(n + 1) if i != ref]
    G = (los[others] - los[ref]) / 0.19029367
    r = baseline_enu(length_m, rng.uniform(0, 2 * math.pi), rng.uniform(-0.3, 0.3))
    N = rng.integers(-20, 20, n).astype(float)
    phi = G @ r + N + rng.normal(0, noise_cyc, n)
    A = rng.normal(size=(n, n))
    Q = sigma_a ** 2 * (A @ A.T / n + 0.3 * np.eye(n))
    a = N + rng.multivariate_normal(np.zeros(n), Q)
    return a, Q, G, phi, r, N


CONSTRAINT_SETS = ["L", "P", "Y", "LP", "LY", "PY", "LPY"]


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2 ** 32 - 1), n=st.integers(3, 5), which=st.sampled_from(CONSTRAINT_SETS))
def test_matches_brute_force(seed, n, which):
    rng = np.random.default_rng(seed)
    a, Q, G, phi, r, N = small_problem(rng, n)
    r_p = np.linalg.inv(G[:3]) @ (phi[:3] - N[:3])
    L = float(np.linalg.norm(r_p))
    th = math.asin(r_p[2] / L)
    psi = math.atan2(r_p[0], r_p[1])
    cons = dict(length=(0.2, 0.05) if "L" in which else None,
                pitch=(th + rng.uniform(-0.2, 0.2), 0.3) if "P" in which else None,
                yaw=(psi + rng.uniform(-0.3, 0.3), 0.5) if "Y" in which else None)
    res = constrained_search(a, Q, G, phi, [0, 1, 2], m=2, **kwargs_of(**cons))
    assert res.status in (SearchStatus.OK, SearchStatus.NONE)
    # the box contains every vector better than the worst returned (or a fixed box if none)
    chi2 = res.sqnorm[-1] if len(res.sqnorm) == 2 else 9.0
    half = np.minimum(np.ceil(np.sqrt(chi2 * np.diag(Q))).astype(int) + 1, 4)
    expected = brute_force(a, Q, G, phi, [0, 1, 2], 2, half, **cons)
    if len(res.sqnorm) == 2 and np.any(np.ceil(np.sqrt(chi2 * np.diag(Q))) + 1 > 4):
        expected = [e for e in expected if e[0] <= chi2 + 1e-9]     # box was clipped
        got = [(s, tuple(c)) for s, c in zip(res.sqnorm, res.candidates)][:len(expected)]
    else:
        got = [(s, tuple(c)) for s, c in zip(res.sqnorm, res.candidates)]
    assert [g[1] for g in got] == [e[1] for e in expected]
    np.testing.assert_allclose([g[0] for g in got], [e[0] for e in expected], rtol=1e-9)
    for c in res.candidates:
        assert feasible(np.linalg.inv(G[:3]) @ (phi[:3] - c[:3]), **cons)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2 ** 32 - 1), k=st.integers(5, 9), which=st.sampled_from(["L", "LP", "LPY", "PY"]))
def test_constraints_containing_the_truth_never_exclude_it(seed, k, which):
    rng = np.random.default_rng(seed)
    los, el = random_sky(k, rng)
    r = baseline_enu(0.2, rng.uniform(0, 2 * math.pi), rng.uniform(-0.2, 0.2))
    pr = single_epoch_problem(los, el, r, rng, sigma_code_m=0.3)
    p = pr.primary
    r_p = np.linalg.inv(pr.G[p]) @ (pr.phi[p] - pr.N[p])
    L = float(np.linalg.norm(r_p))
    cons = dict(length=(0.2, abs(L - 0.2) + 0.02) if "L" in which else None,
                pitch=(math.asin(r_p[2] / L) + rng.uniform(-0.2, 0.2), 0.26) if "P" in which else None,
                yaw=(math.atan2(r_p[0], r_p[1]) + rng.uniform(-0.4, 0.4), 0.52) if "Y" in which else None)
    assert feasible(r_p, **cons)
    res = constrained_search(pr.a_hat, pr.Q, pr.G, pr.phi, p, m=2, max_nodes=3_000_000,
                             **kwargs_of(**cons))
    if which == "PY":              # no length window: exact but may need more than the budget
        assume(res.status == SearchStatus.OK)
    assert res.status == SearchStatus.OK
    e = pr.a_hat - pr.N
    truth_norm = float(e @ np.linalg.solve(pr.Q, e))
    # the truth is feasible, so the best feasible vector is at least as good as the truth
    assert res.sqnorm[0] <= truth_norm * (1 + 1e-9)
    # and asking for more candidates up to the truth's norm lists the truth itself
    more = constrained_search(pr.a_hat, pr.Q, pr.G, pr.phi, p, m=10, max_nodes=1_000_000,
                              **kwargs_of(**cons))
    # (without the length window a search for many candidates may legitimately hit the budget)
    if more.status == SearchStatus.OK and more.sqnorm[-1] >= truth_norm * (1 + 1e-9):
        assert any(np.array_equal(c, pr.N) for c in more.candidates)


def test_yaw_convention_and_mirror_rejection():
    rng = np.random.default_rng(7)
    los, el = random_sky(9, rng)
    yaw = 70 * DEG                                     # ENE: r_e > r_n > 0
    pr = single_epoch_problem(los, el, baseline_enu(0.2, yaw, 0.0), rng, sigma_code_m=0.3)
    kw = dict(length_m=0.2, dlength_m=0.05, m=2)
    ok = constrained_search(pr.a_hat, pr.Q, pr.G, pr.phi, pr.primary, yaw_rad=yaw, dyaw_rad=30 * DEG, **kw)
    np.testing.assert_array_equal(ok.candidates[0], pr.N)
    assert math.atan2(ok.baseline_lsq_m[0, 0], ok.baseline_lsq_m[0, 1]) == pytest.approx(yaw, abs=5 * DEG)
    # the mirror direction psi0 + 180 deg and the swapped axes (atan2(n, e)) exclude the truth
    for wrong in (yaw + math.pi, math.atan2(math.cos(yaw), math.sin(yaw))):
        res = constrained_search(pr.a_hat, pr.Q, pr.G, pr.phi, pr.primary, yaw_rad=wrong,
                                 dyaw_rad=10 * DEG, **kw)
        assert not any(np.array_equal(c, pr.N) for c in res.candidates)
        for rp in res.baseline_primary_m:
            d = (math.atan2(rp[0], rp[1]) - wrong + math.pi) % (2 * math.pi) - math.pi
            assert abs(d) <= 10 * DEG


def test_pitch_window_excludes_a_wrong_pitch():
    rng = np.random.default_rng(8)
    los, el = random_sky(9, rng)
    pr = single_epoch_problem(los, el, baseline_enu(0.2, 1.0, 20 * DEG), rng, sigma_code_m=0.3)
    kw = dict(length_m=0.2, dlength_m=0.05, m=2)
    ok = constrained_search(pr.a_hat, pr.Q, pr.G, pr.phi, pr.primary, pitch_rad=20 * DEG, dpitch_rad=15 * DEG, **kw)
    np.testing.assert_array_equal(ok.candidates[0], pr.N)
    res = constrained_search(pr.a_hat, pr.Q, pr.G, pr.phi, pr.primary, pitch_rad=-20 * DEG, dpitch_rad=15 * DEG, **kw)
    assert not any(np.array_equal(c, pr.N) for c in res.candidates)
    assert all(rp[2] < 0 for rp in res.baseline_primary_m)


def test_baselines_match_numpy():
    rng = np.random.default_rng(9)
    los, el = random_sky(8, rng)
    pr = single_epoch_problem(los, el, baseline_enu(0.2, 2.0, 0.05), rng, sigma_code_m=0.3)
    p = pr.primary
    for cov in (None, pr.phase_cov):
        res = constrained_search(pr.a_hat, pr.Q, pr.G, pr.phi, p, length_m=0.2, dlength_m=0.05,
                                 m=3, dd_phase_cov_cyc2=cov)
        for c, rp, rl in zip(res.candidates, res.baseline_primary_m, res.baseline_lsq_m):
            np.testing.assert_allclose(rp, np.linalg.solve(pr.G[p], pr.phi[p] - c[p]), atol=1e-12)
            W = np.eye(len(c)) if cov is None else np.linalg.inv(cov)
            expect = np.linalg.solve(pr.G.T @ W @ pr.G, pr.G.T @ W @ (pr.phi - c))
            np.testing.assert_allclose(rl, expect, atol=1e-10)


def test_none_exists_and_budget():
    rng = np.random.default_rng(10)
    a, Q, G, phi, r, N = small_problem(rng, 3)
    # a 1 um shell around 0.2 m contains no lattice point of this geometry
    res = constrained_search(a, Q, G, phi, [0, 1, 2], length_m=0.2, dlength_m=1e-6)
    assert res.status == SearchStatus.NONE and res.candidates.shape == (0, 3)
    a, Q, G, phi, r, N = small_problem(rng, 6)
    res = constrained_search(a, Q, G, phi, [0, 1, 2], length_m=0.2, dlength_m=0.05, max_nodes=4)
    assert res.status == SearchStatus.BUDGET and res.nodes == 4


def test_no_constraint_is_plain_lambda():
    rng = np.random.default_rng(11)
    a, Q, G, phi, r, N = small_problem(rng, 6)
    res = constrained_search(a, Q, G, phi, [0, 1, 2], m=2)
    plain = ils_search(a, Q, m=2)
    np.testing.assert_array_equal(res.candidates, plain.candidates)
    np.testing.assert_allclose(res.baseline_primary_m[0], np.linalg.solve(G[:3], phi[:3] - res.candidates[0, :3]))


def test_fully_constrained_visits_fewer_nodes_than_plain_lambda():
    """Real sky at the septentrio site, 6 to 8 satellites, 20 cm, single epoch, code 1 m."""
    skies = [s for s in site_skies() if len(s[0]) >= 8]
    rng = np.random.default_rng(12)
    plain = constrained = 0
    for t in range(60):
        los, el = skies[(7 * t) % len(skies)]
        idx = rng.choice(len(los), 6 + t % 3, replace=False)
        yaw, pitch = rng.uniform(0, 2 * math.pi), rng.uniform(-5, 5) * DEG
        pr = single_epoch_problem(los[idx], el[idx], baseline_enu(0.2, yaw, pitch), rng)
        plain += ils_search(pr.a_hat, pr.Q, m=2).nodes
        constrained += constrained_search(
            pr.a_hat, pr.Q, pr.G, pr.phi, pr.primary, length_m=0.2, dlength_m=0.05,
            pitch_rad=pitch + rng.uniform(-7, 7) * DEG, dpitch_rad=15 * DEG,
            yaw_rad=yaw + rng.uniform(-15, 15) * DEG, dyaw_rad=30 * DEG).nodes
    assert constrained < plain


def test_montecarlo_script_smoke():
    from analysis.montecarlo_lambda import MODES, markdown, run, summarise

    res = run(trials=4, seed=3, sats=(6, 9))
    summary = summarise(res)
    assert set(summary) == {6, 9} and set(summary[6]) == set(MODES)
    for per in summary.values():
        for v in per.values():
            assert 0.0 <= v["correct"] <= 1.0 and v["nodes_median"] >= 1
    assert "length+pitch+yaw" in markdown(summary, 4)
