"""Bad input to the ambiguity search: a clear AmbiguityInputError, never a hang or a crash.

The fuzz tests mix valid problems with the same problems given one defect (and, for LAMBDA,
arbitrary arrays): a valid problem must be solved and its answer checked (squared norms
recomputed, the m best against rounding and unit steps, the constrained candidates inside
their windows by eq. (2) solved here), a defect must get its error; each test counts how often
each path ran and requires both to have run many times.
"""

from __future__ import annotations

import math
from collections import Counter

import numpy as np
import pytest
from hypothesis import event, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from analysis.ambiguity_problems import baseline_enu, random_sky, single_epoch_problem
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


# ---- fuzz: valid problems, the same with one defect, and arbitrary arrays -------------------

def sqnorm(a, Q, z) -> float:
    e = a - z
    return float(e @ np.linalg.solve(Q, e))


@st.composite
def lambda_problems(draw):
    """(a_hat, Q, m): Q = R diag(d) R^T with a random rotation R and eigenvalues d in
    [1e-2, 1e2] cycles^2 (condition <= 1e4), a_hat anywhere within +-1e4 cycles."""
    n = draw(st.integers(1, 6))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    R, _ = np.linalg.qr(rng.normal(size=(n, n)))
    d = np.array(draw(st.lists(st.floats(1e-2, 1e2), min_size=n, max_size=n)))
    Q = (R * d) @ R.T
    Q = 0.5 * (Q + Q.T)
    a = np.array(draw(st.lists(st.floats(-1e4, 1e4), min_size=n, max_size=n)))
    return a, Q, draw(st.integers(1, 3))


def _defect(kind, a, Q, m):
    """The valid problem (a, Q, m) with one defect -> (a, Q, m, message the error must contain)."""
    n = a.shape[0]
    if kind == "empty":
        return np.zeros(0), np.zeros((0, 0)), m, "non-empty"
    if kind == "matrix a":
        return a.reshape(n, 1), Q, m, "non-empty vector"
    if kind == "shape":
        return a, Q[:, :-1], m, "shape"
    if kind == "asymmetric" and n > 1:
        Q = Q.copy()
        Q[0, -1] += 0.5 * math.sqrt(Q[0, 0] * Q[-1, -1])
        return a, Q, m, "symmetric"
    if kind in ("indefinite", "asymmetric"):          # (n = 1 cannot be asymmetric)
        w, V = np.linalg.eigh(Q)
        w[0] = -w[0]
        return a, (V * w) @ V.T, m, "positive definite"
    if kind == "nan a":
        return np.where(np.arange(n) == 0, np.nan, a), Q, m, "finite"
    if kind == "inf Q":
        return a, np.where(np.eye(n) > 0, np.inf, Q), m, "finite"
    assert kind == "bad m"
    return a, Q, m + 1000, "m must"


LAMBDA_DEFECTS = ("empty", "matrix a", "shape", "asymmetric", "indefinite", "nan a", "inf Q", "bad m")

lambda_cases = st.one_of(
    st.tuples(st.just("valid"), lambda_problems()),
    st.tuples(st.sampled_from(LAMBDA_DEFECTS), lambda_problems()),
    st.tuples(st.just("arbitrary"), st.tuples(
        hnp.arrays(np.float64, st.integers(0, 6), elements=st.floats(-1e6, 1e6)),
        hnp.arrays(np.float64, st.tuples(st.integers(1, 6), st.integers(1, 6)),
                   elements=st.floats(allow_nan=True, allow_infinity=True, width=64)),
        st.just(2))),
)


def check_lambda_case(kind, problem) -> str:
    """Run one case; the path it took ("solved", "rejected", "budget")."""
    a, Q, m = problem
    if kind in LAMBDA_DEFECTS:
        a, Q, m, what = _defect(kind, a, Q, m)
        with pytest.raises(AmbiguityInputError, match=what):
            lambda_search(a, Q, m=m, max_nodes=20_000)
        return "rejected"
    try:
        F, s = lambda_search(a, Q, m=m, max_nodes=20_000)
    except AmbiguityInputError:
        assert kind == "arbitrary"                   # a valid problem is never refused
        return "rejected"
    except SearchBudgetExhausted:
        assert kind == "arbitrary"                   # n <= 6, condition <= 1e4: far within budget
        return "budget"
    n = a.shape[0]
    assert F.shape == (m, n) and F.dtype == np.int64 and np.all(np.diff(s) >= 0)
    if kind == "valid":
        # the squared norms, recomputed; distinct candidates
        np.testing.assert_allclose(s, [sqnorm(a, Q, z) for z in F], rtol=1e-7, atol=1e-9)
        assert len({tuple(z) for z in F}) == m
        # the m best: rounding a_hat and every unit step from the best are no better than the
        # m-th candidate unless they are among the candidates
        tries = [np.rint(a)] + [F[0] + sign * np.eye(n, dtype=np.int64)[i] for i in range(n) for sign in (-1, 1)]
        found = {tuple(z) for z in F}
        s_last = sqnorm(a, Q, F[-1])                  # both sides computed here (a_hat up to 1e4)
        for z in tries:
            if tuple(z.astype(np.int64)) not in found:
                assert sqnorm(a, Q, z) >= s_last * (1 - 1e-9) - 1e-9
    return "solved"


def test_fuzz_lambda_valid_and_bad_input():
    """Valid problems are solved (the m best, squared norms recomputed), each defect gets its
    clear error, arbitrary arrays never crash; both paths run often (counted per input kind)."""
    paths: Counter = Counter()

    @settings(max_examples=300, deadline=None)
    @given(lambda_cases)
    def run(case):
        paths[case[0] if case[0] in ("valid", "arbitrary") else "defect", check_lambda_case(*case)] += 1

    run()
    print("\nlambda_search fuzz paths:", dict(paths))
    assert paths["valid", "solved"] >= 30 and paths["defect", "rejected"] >= 30, paths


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
        event("refused")
        return
    event(f"status {res.status.name}")
    assert res.nodes <= 50_000
    assert res.status in (SearchStatus.OK, SearchStatus.NONE, SearchStatus.BUDGET)
    assert len(res.candidates) <= 2 and np.all(np.diff(res.sqnorm) >= 0)


# ---- fuzz of the constrained search: valid problems and the same with one defect --------------

@st.composite
def constrained_problems(draw):
    """(keyword arguments, true integers) of a simulated single-epoch problem
    (analysis.ambiguity_problems) with random windows around the true baseline."""
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    k = draw(st.integers(5, 10))
    length = draw(st.floats(0.1, 2.0))
    yaw, pitch = draw(st.floats(-math.pi, math.pi)), draw(st.floats(-0.5, 0.5))
    while True:
        los, el = random_sky(k, rng)
        pr = single_epoch_problem(los, el, baseline_enu(length, yaw, pitch), rng,
                                  sigma_phase_m=0.002, sigma_code_m=0.3)
        if len(pr.primary) == 3:
            break
    kw = dict(a_hat=pr.a_hat, Q=pr.Q, G_cyc_per_m=pr.G, phi_dd_cyc=pr.phi, primary=list(pr.primary),
              m=draw(st.integers(1, 3)), max_nodes=200_000, dd_phase_cov_cyc2=pr.phase_cov)
    if draw(st.booleans()):
        kw.update(length_m=length, dlength_m=draw(st.floats(0.05, 0.3)))
    if draw(st.booleans()):
        kw.update(pitch_rad=pitch, dpitch_rad=draw(st.floats(0.1, 1.0)))
    if draw(st.booleans()):
        kw.update(yaw_rad=yaw + draw(st.floats(-0.2, 0.2)), dyaw_rad=draw(st.floats(0.3, 3.0)))
    return kw, pr.N.astype(np.int64)


CONSTRAINED_DEFECTS = {
    "G shape": (lambda kw: {"G_cyc_per_m": kw["G_cyc_per_m"][:, :2]}, "G must"),
    "phi shape": (lambda kw: {"phi_dd_cyc": kw["phi_dd_cyc"][:-1]}, "phi_dd"),
    "nan G": (lambda kw: {"G_cyc_per_m": np.where(np.eye(*kw["G_cyc_per_m"].shape) > 0, np.nan,
                                                  kw["G_cyc_per_m"])}, "finite"),
    "inf phi": (lambda kw: {"phi_dd_cyc": np.concatenate([[np.inf], kw["phi_dd_cyc"][1:]])}, "finite"),
    "repeated primary": (lambda kw: {"primary": kw["primary"][:2] + kw["primary"][:1]}, "distinct"),
    "primary out of range": (lambda kw: {"primary": kw["primary"][:2] + [len(kw["a_hat"])]}, "distinct"),
    "dependent primaries": (lambda kw: {"G_cyc_per_m": _dependent(kw["G_cyc_per_m"], kw["primary"])},
                            "linearly dependent"),
    "length alone": (lambda kw: {"length_m": 0.5, "dlength_m": None}, "together"),
    "negative length": (lambda kw: {"length_m": -0.5, "dlength_m": 0.1}, "length_m must be > 0"),
    "zero tolerance": (lambda kw: {"length_m": 0.5, "dlength_m": 0.0}, "dlength_m"),
    "nan pitch": (lambda kw: {"pitch_rad": math.nan, "dpitch_rad": 0.1}, "finite"),
    "pitch outside": (lambda kw: {"pitch_rad": 3.0, "dpitch_rad": 0.5}, "outside"),
    "yaw tolerance": (lambda kw: {"yaw_rad": 0.0, "dyaw_rad": 4.0}, "dyaw_rad"),
    "indefinite Q": (lambda kw: {"Q": -kw["Q"]}, "positive definite"),
    "phase cov": (lambda kw: {"dd_phase_cov_cyc2": -kw["dd_phase_cov_cyc2"]}, "positive definite"),
    "too few": (lambda kw: {k: kw[k][:2] for k in ("a_hat", "G_cyc_per_m", "phi_dd_cyc")}
                | {"Q": kw["Q"][:2, :2], "primary": [0, 1, 0], "dd_phase_cov_cyc2": None}, "n >= 3"),
}


def _dependent(G, primary):
    G = G.copy()
    G[primary[2]] = G[primary[0]] + G[primary[1]]
    return G


def _run_constrained(kw):
    kw = {k: v for k, v in kw.items() if v is not None}
    return constrained_search(kw.pop("a_hat"), kw.pop("Q"), kw.pop("G_cyc_per_m"), kw.pop("phi_dd_cyc"),
                              kw.pop("primary"), **kw)


def check_constrained_case(kind, problem) -> str:
    kw, truth = problem
    if kind != "valid":
        change, what = CONSTRAINED_DEFECTS[kind]
        with pytest.raises(AmbiguityInputError, match=what):
            _run_constrained({**kw, **change(kw)})
        return "rejected"
    res = _run_constrained(kw)
    G, phi, p = kw["G_cyc_per_m"], kw["phi_dd_cyc"], kw["primary"]

    def primary_baseline(z):                     # eq. (2), solved here
        return np.linalg.solve(G[p], phi[p] - z[p])

    def feasible(r) -> bool:
        length = np.linalg.norm(r)
        yaw_off = (math.atan2(r[0], r[1]) - kw.get("yaw_rad", 0.0) + math.pi) % (2 * math.pi) - math.pi
        return ((abs(length - kw["length_m"]) <= kw["dlength_m"] + 1e-9 if "length_m" in kw else True)
                and (abs(math.asin(r[2] / length) - kw["pitch_rad"]) <= kw["dpitch_rad"] + 1e-9
                     if "pitch_rad" in kw else True)
                and (abs(yaw_off) <= kw["dyaw_rad"] + 1e-9 if "yaw_rad" in kw else True))

    assert res.status in (SearchStatus.OK, SearchStatus.NONE) and len(res.candidates) <= kw["m"]
    np.testing.assert_allclose(res.sqnorm, [sqnorm(kw["a_hat"], kw["Q"], z) for z in res.candidates],
                               rtol=1e-7, atol=1e-9)
    assert np.all(np.diff(res.sqnorm) >= 0) and len({tuple(z) for z in res.candidates}) == len(res.candidates)
    for z, r_p in zip(res.candidates, res.baseline_primary_m):
        np.testing.assert_allclose(r_p, primary_baseline(z), atol=1e-9)
        assert feasible(r_p)
    if not feasible(primary_baseline(truth)):    # the noise put the truth outside a window
        return "solved, truth outside"
    # a feasible vector exists (the truth): the search finds one at least as good
    assert res.status == SearchStatus.OK and len(res.candidates) >= 1
    best = sqnorm(kw["a_hat"], kw["Q"], res.candidates[0])     # both computed here (a_hat ~ 1e4 cycles)
    assert best <= sqnorm(kw["a_hat"], kw["Q"], truth) * (1 + 1e-9) + 1e-9
    return "solved"


def test_fuzz_constrained_valid_and_bad_input():
    """Simulated problems with windows around the true baseline are solved (feasible
    candidates, squared norms recomputed; when the truth is feasible, a candidate at least as good
    as the truth); each defect gets its clear error; both paths run often (counted)."""
    paths: Counter = Counter()

    @settings(max_examples=150, deadline=None)
    @given(st.tuples(st.one_of(st.just("valid"), st.sampled_from(tuple(CONSTRAINED_DEFECTS))),
                     constrained_problems()))
    def run(case):
        paths[check_constrained_case(*case)] += 1

    run()
    print("\nconstrained_search fuzz paths:", dict(paths))
    assert paths["solved"] + paths["solved, truth outside"] >= 30 and paths["rejected"] >= 30, paths


def test_ratio_test_rejects_garbage():
    for s in ([], [np.nan, 1.0], [-1.0, 2.0], [[1.0, 2.0]]):
        with pytest.raises(AmbiguityInputError):
            ratio_test(s)
    with pytest.raises(AmbiguityInputError):
        ratio_test([1.0, 2.0], threshold=0.5)
