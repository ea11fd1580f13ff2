"""core.integrity: chi-square quantiles against scipy, the acceptance rule case by case and its
false-alarm rate by Monte Carlo, the length / attitude / residual checks."""

import dataclasses
import math

import numpy as np
import pytest
from scipy import stats

from core.gnss.fixed_baseline import solve_fixed
from core.integrity import accept_fix, check_attitude, check_length, check_residuals, chi2_cdf, chi2_quantile
from gnss_synth import make_dd, true_dd_amb


@pytest.mark.parametrize("dof", [1, 2, 3, 4, 5, 8, 12, 20, 40])
@pytest.mark.parametrize("p", [0.5, 0.9, 0.99, 0.999, 1 - 1e-6])
def test_chi2_quantile_matches_scipy(p, dof):
    assert chi2_quantile(p, dof) == pytest.approx(stats.chi2.ppf(p, dof), rel=1e-8)
    x = stats.chi2.ppf(p, dof)
    assert chi2_cdf(x, dof) == pytest.approx(p, abs=1e-10)


def test_chi2_published_values():
    # textbook table values
    assert chi2_quantile(0.95, 1) == pytest.approx(3.841, abs=1e-3)
    assert chi2_quantile(0.999, 8) == pytest.approx(26.124, abs=1e-3)
    with pytest.raises(ValueError):
        chi2_quantile(1.0, 3)
    with pytest.raises(ValueError):
        chi2_cdf(1.0, 0)


def test_accept_fix_cases():
    lim = stats.chi2.ppf(1 - 1e-3, 4)
    # accept_fix(found, complete, p_fail, max_fail_prob, chi2, dof, alpha, sqnorm, n)
    ok = accept_fix(True, True, 1e-6, 1e-4, 3.0, 4, 1e-3, 2.0, 7)
    assert ok.accepted and ok.chi2_limit == pytest.approx(lim) and ok.p_fail == 1e-6
    r = accept_fix(True, True, 2e-4, 1e-4, 3.0, 4, 1e-3, 2.0, 7)                     # too likely wrong
    assert not r.accepted and "failure probability 0.0002 > 0.0001" in r.reason
    r = accept_fix(True, True, 1e-6, 1e-4, lim + 0.01, 4, 1e-3, 2.0, 7)              # does not fit
    assert not r.accepted and "does not fit" in r.reason
    r = accept_fix(True, True, 1e-6, 1e-4, 3.0, 4, 1e-3, stats.chi2.ppf(1 - 1e-3, 7) + 0.01, 7)
    assert not r.accepted and "float solution inconsistent" in r.reason           # float too far
    r = accept_fix(True, False, 1e-6, 1e-4, 1.0, 4, 1e-3)
    assert not r.accepted and "budget" in r.reason
    r = accept_fix(False, True, math.nan, 1e-4, math.nan, 4, 1e-3)
    assert not r.accepted and "no integer vector" in r.reason
    assert not accept_fix(True, True, math.nan, 1e-4, 1.0, 4, 1e-3).accepted      # unknown p_fail
    # dof 0 / n 0: no absolute test, no consistency test
    assert accept_fix(True, True, 1e-6, 1e-4, 1e9, 0, 1e-3, 1e9, 0).accepted


def _geometry(prns=(3, 7, 11, 16, 20, 24, 29), ref=5):
    amb = {p: int(p * 7 - 40) for p in (*prns, ref)}
    return prns, ref, amb


def test_absolute_test_false_alarm_rate_is_alpha():
    """With the true integers the fixed-solution chi-square is chi2(n - 3): rejected at rate alpha
    (solve_fixed's residuals and this module's quantile agree)."""
    rng = np.random.default_rng(3)
    prns, ref, amb = _geometry()
    r = np.array([0.12, 0.15, 0.01])
    alpha, n_trials = 0.05, 4000
    rejected = 0
    for k in range(n_trials):
        dd = make_dd(float(k), prns, ref, r, amb, rng)
        fx = solve_fixed(dd, true_dd_amb(dd, amb))
        rejected += not accept_fix(True, True, 0.0, 1e-4, fx.chi2, fx.dof, alpha).accepted
    # binomial 4 sigma: 200 +- 55
    assert abs(rejected - alpha * n_trials) < 4 * math.sqrt(n_trials * alpha * (1 - alpha))


def test_check_length():
    assert check_length(0.2, 0.2, 0.10) == ""
    assert check_length(0.219, 0.2, 0.10) == ""
    assert "10.5 %" in check_length(0.221, 0.2, 0.10)
    assert check_length(0.179, 0.2, 0.10) != ""
    assert check_length(0.206, 0.2, 0.02) != ""                                      # tighter


def test_check_attitude_wraps_and_gates():
    d = math.radians
    # 359 deg vs 1 deg: 2 deg apart, not 358
    assert check_attitude("yaw", d(359.0), d(1.0), d(1.0), d(1.0), d(10.0), 5.0) == ""
    assert check_attitude("yaw", d(25.0), d(1.0), d(1.0), d(1.0), d(10.0), 5.0) != ""
    # the sigma term widens the gate beyond the floor: 5 * hypot(3, 4) = 25 deg
    assert check_attitude("yaw", d(21.0), d(3.0), d(0.0), d(4.0), d(10.0), 5.0) == ""
    assert check_attitude("yaw", d(26.0), d(3.0), d(0.0), d(4.0), d(10.0), 5.0) != ""
    # unknown inertial angle: no check
    assert check_attitude("pitch", d(40.0), d(1.0), math.nan, math.nan, d(10.0), 5.0) == ""


def test_check_residuals_finds_an_undetected_slip():
    rng = np.random.default_rng(5)
    prns, ref, amb = _geometry()
    r = np.array([-0.05, 0.19, 0.0])
    found, false_alarms = 0, 0
    for k in range(200):
        dd = make_dd(float(k), prns, ref, r, amb, rng)
        n_true = true_dd_amb(dd, amb).astype(float)
        fx = solve_fixed(dd, n_true)
        ok, _ = check_residuals(fx.residuals_cyc, dd.cov_phase_cyc2, dd.h_cyc_per_m, fx.chi2, fx.dof, 1e-4)
        false_alarms += not ok
        bad = k % dd.n
        slipped = dd.phase_cyc.copy()
        slipped[bad] += 1.0                                       # one cycle, not flagged
        fx2 = solve_fixed(dataclasses.replace(dd, phase_cyc=slipped), n_true)
        ok2, worst = check_residuals(fx2.residuals_cyc, dd.cov_phase_cyc2, dd.h_cyc_per_m, fx2.chi2, fx2.dof, 1e-4)
        assert not ok2
        found += worst == bad
    assert false_alarms <= 2
    assert found >= 190                      # the w-test points at the slipped DD (nearly always)


def test_check_residuals_without_redundancy_passes():
    assert check_residuals(np.zeros(3), np.eye(3), np.eye(3), 1e6, 0, 1e-4) == (True, -1)

