"""Bad input to the ambiguity search: a clear AmbiguityInputError, never a hang or a crash."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from core.gnss.ambiguity import (AmbiguityInputError, SearchStatus, constrained_search, ils_search,
                            lambda_search, ratio_test)

Q3 = np.array([[6.290, 5.978, 0.544], [5.978, 6.292, 2.340], [0.544, 2.340, 6.288]])
A3 = np.array([5.45, 3.10, 2.97])
G4 = np.array([[2.1, -3.0, 1.2], [-4.0, 0.5, 0.8], [0.7, 4.2, 1.9], [3.3, 2.2, -0.4]])
PHI4 = np.array([3.1, -2.2, 7.4, 1.3])
Q4 = 0.02 * np.eye(4) + 0.01


@pytest.mark.parametrize("a, Q, what", [
    (np.zeros(0), np.zeros((0, 0)), "non-empty"),
    (A3, Q3[:2, :2], "shape"),
    (A3.reshape(3, 1), Q3, "non-empty vector"),
    (A3, Q3 + np.triu(np.full((3, 3), 0.1), 1), "symmetric"),
    (A3, np.diag([1.0, -1.0, 1.0]), "positive definite"),
    (A3, np.ones((3, 3)), "positive definite"),                      # rank 1
    (A3, np.zeros((3, 3)), "positive definite"),
    (np.array([np.nan, 1.0, 2.0]), Q3, "finite"),
    (A3, np.where(np.eye(3) > 0, np.inf, Q3), "finite"),
    (A3, np.where(np.eye(3) > 0, Q3, np.nan), "finite"),
    (np.array([1e300, 0.0, 0.0]), Q3, "finite"),
])
def test_lambda_rejects(a, Q, what):
    with pytest.raises(AmbiguityInputError, match=what):
        lambda_search(a, Q)


def test_lambda_rejects_bad_m_and_budget():
    for m in (0, -1, 2.5, 10_000):
        with pytest.raises(AmbiguityInputError, match="m must"):
            lambda_search(A3, Q3, m=m)
    with pytest.raises(AmbiguityInputError, match="max_nodes"):
        lambda_search(A3, Q3, max_nodes=0)


def test_nearly_singular_covariance_is_rejected_not_searched():
    u = np.array([1.0, 2.0, -1.0, 0.5])
    Q = np.outer(u, u) + 1e-16 * np.eye(4)
    with pytest.raises(AmbiguityInputError):
        lambda_search(np.zeros(4), Q)


def test_hard_problem_reports_the_budget():
    """A huge, badly conditioned problem cannot run away: the node bound stops it."""
    rng = np.random.default_rng(0)
    A = rng.normal(size=(20, 20))
    Q = 1e4 * (A @ A.T + 1e-3 * np.eye(20))
    r = ils_search(rng.normal(0, 100, 20), Q, m=50, max_nodes=2000)
    assert r.exhausted and r.nodes == 2000


@settings(max_examples=200, deadline=None)
@given(Q=hnp.arrays(np.float64, st.tuples(st.integers(1, 6), st.integers(1, 6)),
                    elements=st.floats(allow_nan=True, allow_infinity=True, width=64)),
       a=hnp.arrays(np.float64, st.integers(0, 6), elements=st.floats(-1e6, 1e6)))
def test_fuzz_lambda_never_crashes(Q, a):
    try:
        F, s = lambda_search(a, Q, max_nodes=20_000)
    except AmbiguityInputError:
        return
    except Exception as e:                           # budget is a legitimate outcome too
        assert type(e).__name__ == "SearchBudgetExhausted"
        return
    assert F.shape == (2, a.shape[0]) and np.all(np.diff(s) >= 0)


@pytest.mark.parametrize("kwargs, what", [
    (dict(G_cyc_per_m=G4[:, :2]), "G must"),
    (dict(phi_dd_cyc=PHI4[:3]), "phi_dd"),
    (dict(G_cyc_per_m=np.where(G4 > 4, np.nan, G4)), "finite"),
    (dict(phi_dd_cyc=np.array([np.inf, 0, 0, 0])), "finite"),
    (dict(primary=[0, 1, 1]), "distinct"),
    (dict(primary=[0, 1, 4]), "distinct"),
    (dict(primary=[0, 1]), "distinct"),
    (dict(primary=[0.0, 1.0, 2.0]), "distinct"),
    (dict(G_cyc_per_m=np.vstack([G4[:2], G4[0] + G4[1], G4[3]])), "linearly dependent"),
    (dict(length_m=0.2), "together"),
    (dict(length_m=-0.2, dlength_m=0.05), "length_m must be > 0"),
    (dict(length_m=0.2, dlength_m=0.0), "dlength_m"),
    (dict(pitch_rad=0.0, dpitch_rad=-0.1), "dpitch_rad"),
    (dict(pitch_rad=math.nan, dpitch_rad=0.1), "finite"),
    (dict(yaw_rad=0.0, dyaw_rad=4.0), "dyaw_rad"),
    (dict(pitch_rad=3.0, dpitch_rad=0.5), "outside"),
    (dict(dd_phase_cov_cyc2=-np.eye(4)), "positive definite"),
    (dict(dd_phase_cov_cyc2=np.eye(3)), "dd_phase_cov"),
])
def test_constrained_rejects(kwargs, what):
    args = dict(a_hat=PHI4 - 0.1, Q=Q4, G_cyc_per_m=G4, phi_dd_cyc=PHI4, primary=[0, 1, 2],
                length_m=0.2, dlength_m=0.05)
    if "length_m" in kwargs and "dlength_m" not in kwargs:
        del args["dlength_m"]
    args.update(kwargs)
    with pytest.raises(AmbiguityInputError, match=what):
        constrained_search(args.pop("a_hat"), args.pop("Q"), args.pop("G_cyc_per_m"),
                           args.pop("phi_dd_cyc"), args.pop("primary"), **args)


def test_constrained_rejects_small_n_and_bad_q():
    with pytest.raises(AmbiguityInputError, match="n >= 3"):
        constrained_search(A3[:2], Q3[:2, :2], G4[:2], PHI4[:2], [0, 1, 0], length_m=0.2, dlength_m=0.05)
    with pytest.raises(AmbiguityInputError, match="positive definite"):
        constrained_search(PHI4, -Q4, G4, PHI4, [0, 1, 2], length_m=0.2, dlength_m=0.05)


@settings(max_examples=100, deadline=None)
@given(seed=st.integers(0, 2 ** 32 - 1), scale=st.floats(1e-3, 1e3))
def test_fuzz_constrained_terminates(seed, scale):
    """Random (even absurd) geometry and windows: a result or a clear error, within budget."""
    rng = np.random.default_rng(seed)
    n = int(rng.integers(3, 8))
    G = rng.normal(0, scale, (n, 3))
    A = rng.normal(size=(n, n))
    Q = A @ A.T * rng.uniform(1e-3, 1e3) + 1e-3 * np.eye(n)
    phi = rng.normal(0, 100, n)
    kw = {}
    if rng.uniform() < 0.7:
        kw.update(length_m=rng.uniform(0.01, 5.0), dlength_m=rng.uniform(1e-4, 1.0))
    if rng.uniform() < 0.5:
        kw.update(pitch_rad=rng.uniform(-1.5, 1.5), dpitch_rad=rng.uniform(0.01, 1.0))
    if rng.uniform() < 0.5:
        kw.update(yaw_rad=rng.uniform(-7, 7), dyaw_rad=rng.uniform(0.01, 3.1))
    try:
        res = constrained_search(phi + rng.normal(0, 1, n), Q, G, phi, [0, 1, 2], m=2,
                                 max_nodes=50_000, **kw)
    except AmbiguityInputError:
        return
    assert res.nodes <= 50_000
    assert res.status in (SearchStatus.OK, SearchStatus.NONE, SearchStatus.BUDGET)
    assert len(res.candidates) <= 2 and np.all(np.diff(res.sqnorm) >= 0)


def test_ratio_test_rejects_garbage():
    for s in ([], [np.nan, 1.0], [-1.0, 2.0], [[1.0, 2.0]]):
        with pytest.raises(AmbiguityInputError):
            ratio_test(s)
    with pytest.raises(AmbiguityInputError):
        ratio_test([1.0, 2.0], threshold=0.5)
