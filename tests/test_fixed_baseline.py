"""core.gnss.fixed_baseline: exact recovery, covariance and angle sigmas against Monte Carlo, and
the primary-triple selection against a brute-force DOP computed independently."""

from itertools import combinations
import math

import numpy as np
import pytest

from core.gnss.fixed_baseline import baseline_angles, select_primary, solve_fixed
from gnss_synth import make_dd, true_dd_amb

PRNS = [3, 6, 9, 12, 14, 19, 22, 25]
R = np.array([0.05, 0.19, 0.012])                 # 20 cm, yaw ~14.8 deg, pitch ~3.5 deg


def test_exact_recovery_and_angles():
    rng = np.random.default_rng(0)
    amb = {q: int(rng.integers(-40, 40)) for q in PRNS}
    dd = make_dd(100.0, PRNS[1:], PRNS[0], R, amb, rng, sp=1e-9)
    fx = solve_fixed(dd, true_dd_amb(dd, amb))
    assert np.allclose(fx.r_enu_m, R, atol=1e-8) and np.max(np.abs(fx.residuals_cyc)) < 1e-7
    assert fx.dof == len(PRNS) - 4
    assert fx.length_m == pytest.approx(np.linalg.norm(R))
    assert fx.yaw_rad == pytest.approx(math.atan2(R[0], R[1]))
    assert fx.pitch_rad == pytest.approx(math.asin(R[2] / np.linalg.norm(R)))
    wrong = true_dd_amb(dd, amb)
    wrong[2] += 1
    assert solve_fixed(dd, wrong).chi2 > 100 * max(fx.chi2, 1e-6)
    with pytest.raises(ValueError):
        solve_fixed(dd, wrong[:-1])


def test_angle_conventions():
    for r, yaw_deg in [((0, 1, 0), 0), ((1, 0, 0), 90), ((0, -1, 0), 180), ((-1, 0, 0), 270),
                                  ((-0.2232, -0.9647, 0.0096), 193.03)]:
        _, _, yaw, _, _, _ = baseline_angles(np.array(r, dtype=float), np.eye(3) * 1e-6)
        assert math.degrees(yaw) == pytest.approx(yaw_deg, abs=0.01)
    _, _, _, _, pitch, _ = baseline_angles(np.array([0, 1.0, -1.0]), np.eye(3))
    assert math.degrees(pitch) == pytest.approx(-45.0)


def test_covariance_and_sigmas_match_monte_carlo():
    rng = np.random.default_rng(1)
    amb = {q: int(rng.integers(-40, 40)) for q in PRNS}
    sols = []
    for _ in range(3000):
        dd = make_dd(100.0, PRNS[1:], PRNS[0], R, amb, rng, sp=0.004)
        sols.append(solve_fixed(dd, true_dd_amb(dd, amb)))
    r = np.array([s.r_enu_m for s in sols])
    cov_mc = np.cov(r.T)
    cov = sols[0].cov_m2
    assert np.allclose(np.diag(cov_mc), np.diag(cov), rtol=0.1)
    assert np.allclose(cov_mc, cov, atol=0.1 * np.sqrt(np.outer(np.diag(cov), np.diag(cov))).max())
    for attr, sig in (("yaw_rad", "sigma_yaw_rad"), ("pitch_rad", "sigma_pitch_rad"),
                      ("length_m", "sigma_length_m")):
        vals = np.array([getattr(s, attr) for s in sols])
        assert np.std(vals) == pytest.approx(getattr(sols[0], sig), rel=0.1)
    assert np.mean([s.chi2 for s in sols]) == pytest.approx(sols[0].dof, rel=0.1)


def _dop_bruteforce(h, cov, idx):
    hp = h[list(idx)]
    inv = np.linalg.inv(hp)
    c = np.eye(3) if cov is None else cov[np.ix_(idx, idx)]
    return math.sqrt(np.trace(inv @ c @ inv.T))


def test_primary_selection_is_the_lowest_dop_triple():
    rng = np.random.default_rng(2)
    dd = make_dd(100.0, PRNS[1:], PRNS[0], R, {q: 0 for q in PRNS}, rng)
    for cov in (None, dd.cov_phase_cyc2):
        sel = select_primary(dd.h_cyc_per_m, cov)
        best = min(combinations(range(dd.n), 3), key=lambda t: _dop_bruteforce(dd.h_cyc_per_m, cov, t))
        assert sel.indices == tuple(best)
        assert sel.dop == pytest.approx(_dop_bruteforce(dd.h_cyc_per_m, cov, best))
        assert np.allclose(sel.h_p @ sel.h_p_inv, np.eye(3))
        # eq. (2): the three primary DDs alone give back the baseline
        n_p = true_dd_amb(dd, {q: 0 for q in PRNS})[list(sel.indices)]
        r_p = sel.h_p_inv @ (dd.phase_cyc[list(sel.indices)] - n_p)
        assert np.linalg.norm(r_p - R) < 0.02


def test_primary_selection_degenerate_rows():
    h = np.array([[1.0, 0, 0], [2.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0]])
    sel = select_primary(h)
    assert 1 not in sel.indices or 0 not in sel.indices
    with pytest.raises(ValueError):
        select_primary(h[:2])
    with pytest.raises(ValueError):
        select_primary(np.array([[1.0, 0, 0], [2.0, 0, 0], [3.0, 0, 0]]))
