"""LAMBDA (core.gnss.ambiguity.lambda_search) against published vectors and independent code.

References:
* RTKLIB 2.4.x test/utest/t_lambda.c (github.com/tomojitakasu/RTKLIB): utest1 (n = 6) and
  utest2 (n = 10) inputs with RTKLIB's expected fixed vectors and squared norms.
* TU Delft LAMBDA toolbox example data: the 3-D example of de Jonge & Tiberius (1996),
  sections 3.8 / 4.12 (``small.mat``; true integers [5, 3, 4] as in the toolbox's demo), and
  ``sixdim.mat`` / ``large.mat`` as shipped with LAMBDA 3.0 (values as reproduced in the
  toolbox's Python demo and cssrlib's mlambda.py).
* cssrlib 1.2 ``mlambda`` (pure Python, independent implementation, test-only dependency).
* Brute-force enumeration of a box.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from analysis.ambiguity_problems import baseline_enu, random_sky, single_epoch_problem
from core.gnss.ambiguity import SearchBudgetExhausted, ils_search, lambda_search, ratio_test

# ---- RTKLIB test/utest/t_lambda.c ---------------------------------------------------------
A1 = np.array([1585184.171, -6716599.430, 3915742.905, 7627233.455, 9565990.879, 989457273.200])
Q1 = np.array([
    [0.227134, 0.112202, 0.112202, 0.112202, 0.112202, 0.103473],
    [0.112202, 0.227134, 0.112202, 0.112202, 0.112202, 0.103473],
    [0.112202, 0.112202, 0.227134, 0.112202, 0.112202, 0.103473],
    [0.112202, 0.112202, 0.112202, 0.227134, 0.112202, 0.103473],
    [0.112202, 0.112202, 0.112202, 0.112202, 0.227134, 0.103473],
    [0.103473, 0.103473, 0.103473, 0.103473, 0.103473, 0.434339]])
F1 = np.array([[1585184, 1585184], [-6716599, -6716600], [3915743, 3915743],
               [7627234, 7627233], [9565991, 9565991], [989457273, 989457273]]).T
S1 = np.array([3.507984, 3.708456])

A2 = np.array([-13324172.755747, -10668894.713608, -7157225.010770, -6149367.974367,
               -7454133.571066, -5969200.494550, 8336734.058423, 6186974.084502,
               -17549093.883655, -13970158.922370])
_q2a, _q2b, _q2c, _q2d, _q2e, _q2f = 0.446320, 0.223160, 0.572775, 0.286388, 0.735063, 0.367531
Q2 = np.block([
    [np.full((5, 5), _q2b) + np.eye(5) * (_q2a - _q2b), np.full((5, 5), _q2d) + np.eye(5) * (_q2c - _q2d)],
    [np.full((5, 5), _q2d) + np.eye(5) * (_q2c - _q2d), np.full((5, 5), _q2f) + np.eye(5) * (_q2e - _q2f)]])
F2 = np.array([[-13324188, -13324188], [-10668901, -10668908], [-7157236, -7157236],
               [-6149379, -6149379], [-7454143, -7454143], [-5969220, -5969220],
               [8336726, 8336717], [6186960, 6186960], [-17549108, -17549108],
               [-13970171, -13970171]]).T
S2 = np.array([1506.435789, 1612.811795])

# ---- TU Delft LAMBDA toolbox examples -----------------------------------------------------
SMALL_Q = np.array([[6.290, 5.978, 0.544], [5.978, 6.292, 2.340], [0.544, 2.340, 6.288]])
SMALL_A = np.array([5.45, 3.10, 2.97])
SMALL_TRUTH = np.array([5, 3, 4])

LARGE_Q = np.array([
    [19068.8559508787, -15783.9722820370, -17334.2005875975, 14411.9239749603, 10055.7170089359, -14259.2952903872, 14858.8484050976, -12299.1993741839, -13507.1694819930, 11230.0704356810, 7835.62344938376, -11111.1393808147],
    [-15783.9722820370, 59027.7038409815, 38142.6927531102, 562.717388024645, -13830.0855960676, 27373.4263013019, -12299.1993747356, 45995.6129934030, 29721.5785731468, 438.480887460148, -10776.6902686912, 21329.9423774758],
    [-17334.2005875975, 38142.6927531102, 28177.5653893528, -7000.50220497045, -11695.8674059306, 21886.1680630532, -13507.1694826246, 29721.5785738846, 21956.5440705992, -5454.93697674992, -9113.66310734779, 17054.1567378091],
    [14411.9239749603, 562.717388024645, -7000.50220497045, 15605.5082283690, 5039.70281815470, -9648.96530646004, 11230.0704356773, 438.480887731461, -5454.93697653627, 12160.1358938811, 3927.04096307733, -7518.67445855756],
    [10055.7170089359, -13830.0855960676, -11695.8674059306, 5039.70281815470, 6820.77250679480, -6880.24051213224, 7835.62344947055, -10776.6902682086, -9113.66310687634, 3927.04096320258, 5314.88728015545, -5361.22656658847],
    [-14259.2952903872, 27373.4263013019, 21886.1680630532, -9648.96530646004, -6880.24051213224, 23246.5489626945, -11111.1393809211, 21329.9423779274, 17054.1567375591, -7518.67445829957, -5361.22656681708, 18114.1936088811],
    [14858.8484050976, -12299.1993747356, -13507.1694826246, 11230.0704356773, 7835.62344947055, -11111.1393809211, 11578.3237340013, -9583.79156943782, -10525.0669778554, 8750.70438611838, 6105.68076067050, -8658.03053539344],
    [-12299.1993741839, 45995.6129934030, 29721.5785738846, 438.480887731461, -10776.6902682086, 21329.9423779274, -9583.79156943782, 35840.7376978353, 23159.6717654859, 341.673569568934, -8397.42083743563, 16620.7344703582],
    [-13507.1694819930, 29721.5785731468, 21956.5440705992, -5454.93697653627, -9113.66310687634, 17054.1567375591, -10525.0669778554, 23159.6717654859, 17108.9956804894, -4250.60009053988, -7101.55551676305, 13288.9534523001],
    [11230.0704356810, 438.480887460148, -5454.93697674992, 12160.1358938811, 3927.04096320258, -7518.67445829957, 8750.70438611838, 341.673569568934, -4250.60009053988, 9475.43086798586, 3060.03207008500, -5858.70721928591],
    [7835.62344938376, -10776.6902686912, -9113.66310734779, 3927.04096307733, 5314.88728015545, -5361.22656681708, 6105.68076067050, -8397.42083743563, -7101.55551676305, 3060.03207008500, 4141.47090961885, -4177.57899193454],
    [-11111.1393808147, 21329.9423774758, 17054.1567378091, -7518.67445855756, -5361.22656658847, 18114.1936088811, -8658.03053539344, 16620.7344703582, 13288.9534523001, -5858.70721928591, -4177.57899193454, 14114.9563601479]])
LARGE_A = np.array([-28490.8566886116, 65752.6299198198, 38830.3666554972, 5003.70833517778,
                    -29196.0699104593, -297.658932458787, -22201.0284440701, 51235.8374755528,
                    30257.7809603224, 3899.40332138829, -22749.1853575113, -159.278779870217])
SIXDIM_Q = LARGE_Q[:6, :6]      # sixdim.mat is the leading 6 x 6 block of large.mat
SIXDIM_A = LARGE_A[:6]


def sqnorm(a, Q, z):
    e = a - z
    return float(e @ np.linalg.solve(Q, e))


def assert_same_as_cssrlib(a, Q, m=2):
    """Only the tests that compare with cssrlib need it (a test dependency, pyproject.toml)."""
    mlambda = pytest.importorskip("cssrlib.mlambda").mlambda
    F, s = lambda_search(a, Q, m=m)
    Fc, sc, _, _ = mlambda(a, Q, ncands=m)
    np.testing.assert_array_equal(F, np.rint(Fc.T).astype(np.int64))
    np.testing.assert_allclose(s, sc, rtol=1e-9, atol=1e-9)


def test_rtklib_utest1():
    F, s = lambda_search(A1, Q1, m=2)
    assert F.dtype == np.int64 and F.shape == (2, 6)
    np.testing.assert_array_equal(F, F1)
    np.testing.assert_allclose(s, S1, atol=1e-4)


def test_rtklib_utest2():
    F, s = lambda_search(A2, Q2, m=2)
    np.testing.assert_array_equal(F, F2)
    np.testing.assert_allclose(s, S2, atol=1e-4)


def test_tudelft_small_example_truth_and_brute_force():
    F, s = lambda_search(SMALL_A, SMALL_Q, m=2)
    np.testing.assert_array_equal(F[0], SMALL_TRUTH)
    # independent: every integer vector within +-6 of a_hat
    best = sorted((sqnorm(SMALL_A, SMALL_Q, np.array(z)), z) for z in itertools.product(
        *(range(int(x) - 6, int(x) + 7) for x in SMALL_A)))
    np.testing.assert_array_equal(F[1], best[1][1])
    np.testing.assert_allclose(s, [best[0][0], best[1][0]], rtol=1e-10)
    assert_same_as_cssrlib(SMALL_A, SMALL_Q)


@pytest.mark.parametrize("a, Q", [(SIXDIM_A, SIXDIM_Q), (LARGE_A, LARGE_Q)], ids=["sixdim", "large"])
def test_tudelft_toolbox_examples_match_cssrlib(a, Q):
    assert_same_as_cssrlib(a, Q, m=2)
    assert_same_as_cssrlib(a, Q, m=3)


@pytest.mark.parametrize("seed", range(40))
def test_random_covariances_match_cssrlib(seed):
    rng = np.random.default_rng(seed)
    n = 2 + seed % 19                                   # 2..20
    A = rng.normal(size=(n, n))
    Q = A @ A.T + rng.uniform(0.01, 1.0) * np.eye(n)
    assert_same_as_cssrlib(rng.normal(0, 50, n), Q, m=1 + seed % 3)


@pytest.mark.parametrize("k", [3, 5, 7, 11, 16, 21])
def test_gnss_shaped_covariances_match_cssrlib(k):
    rng = np.random.default_rng(k)
    for _ in range(3):
        los, el = random_sky(k, rng)
        pr = single_epoch_problem(los, el, baseline_enu(0.2, rng.uniform(0, 6.28), 0.0), rng,
                                  sigma_code_m=0.3, elevation_weighting=True)
        assert_same_as_cssrlib(pr.a_hat, pr.Q, m=2)


@pytest.mark.parametrize("seed", range(6))
def test_brute_force_box(seed):
    rng = np.random.default_rng(100 + seed)
    n = 2 + seed % 3
    A = rng.normal(size=(n, n))
    Q = 0.3 * (A @ A.T + 0.2 * np.eye(n))
    a = rng.normal(0, 3, n)
    F, s = lambda_search(a, Q, m=3)
    # the ellipsoid of the 3rd squared norm lies within |a_i - z_i| <= sqrt(s3 Q_ii)
    half = np.ceil(np.sqrt(s[2] * np.diag(Q))).astype(int) + 1
    box = itertools.product(*(range(int(np.floor(x)) - h, int(np.floor(x)) + h + 2)
                              for x, h in zip(a, half)))
    best = sorted((sqnorm(a, Q, np.array(z)), z) for z in box)[:3]
    np.testing.assert_allclose(s, [b[0] for b in best], rtol=1e-9)
    np.testing.assert_array_equal(F, np.array([b[1] for b in best]))


def test_ils_search_reports_nodes_and_budget():
    r = ils_search(A2, Q2, m=2)
    assert not r.exhausted and r.nodes >= 10
    rb = ils_search(A2, Q2, m=2, max_nodes=3)
    assert rb.exhausted and rb.nodes == 3
    with pytest.raises(SearchBudgetExhausted) as e:
        lambda_search(A2, Q2, m=2, max_nodes=3)
    assert e.value.nodes == 3


def test_ratio_test():
    assert ratio_test([1.0, 3.5]) == (3.5, True)
    assert ratio_test([2.0, 3.0], threshold=2.0) == (1.5, False)
    assert ratio_test([0.0, 1.0])[0] == float("inf")
    _, s = lambda_search(A1, Q1)
    ratio, ok = ratio_test(s, threshold=3.0)
    assert ratio == pytest.approx(S1[1] / S1[0], rel=1e-5) and not ok
