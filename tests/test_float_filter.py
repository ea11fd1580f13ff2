"""core.gnss.float_filter on simulated DD epochs with exactly known statistics: NIS and NEES
consistency (chi-square), reference change as a pure re-parameterisation, rising/setting/slip
bookkeeping, and the integer hooks."""

import math

import numpy as np
import pytest

from core.gnss.float_filter import FloatFilter, FloatFilterParams
from core.params import ParamError
from gnss_synth import make_dd, true_dd_amb

L_M = 0.5


PRNS = ["G02", "G05", "G07", "G11", "G13", "G17", "G20", "G24", "G28"]


# the measurement errors these tests draw are white; the default filter assumes multipath memory
WHITE = dict(code_correlation_s=0.0, phase_correlation_s=0.0)


@pytest.mark.parametrize("motion", [0.01, 2.0])
def test_nis_and_nees_are_chi_square(motion):
    """Monte Carlo: truth r drawn from the filter's prior and random walk. NIS/dof averages to 1
    over all updates; NEES/dim of r and of the ambiguities, across independent runs at fixed
    epochs, average to 1 (the chi-square of a consistent filter)."""
    p = FloatFilterParams(**WHITE, baseline_length_m=L_M, motion_lengths_per_s=motion)
    nis, nees_a, nees_r = [], [], []
    for run in range(40):
        rng = np.random.default_rng(100 + run)
        ff = FloatFilter(p)
        amb_sd = {q: int(rng.integers(-50, 50)) for q in PRNS}
        r = rng.normal(0, L_M, 3)
        for k in range(60):
            if k:
                r = r + rng.normal(0, motion * L_M, 3)
            dd = make_dd(float(k), PRNS[1:], PRNS[0], r, amb_sd, rng)
            nis.append(ff.update(dd) / ff.dof)
            if k in (9, 29, 59):
                e = ff.ambiguities_cyc - true_dd_amb(dd, amb_sd)
                nees_a.append(e @ np.linalg.solve(ff.cov_aa, e) / len(e))
                er = ff.baseline_enu_m - r
                nees_r.append(er @ np.linalg.solve(ff.cov_rr, er) / 3)
    assert ff.dof == 2 * len(PRNS[1:]) and ff.updates == 60
    assert np.mean(nis) == pytest.approx(1.0, abs=0.06)           # 2400 x 16 dof
    assert np.mean(nees_a) == pytest.approx(1.0, abs=0.2)         # 120 x 8 dof
    assert np.mean(nees_r) == pytest.approx(1.0, abs=0.3)         # 120 x 3 dof


def test_phase_only_and_static_convergence():
    rng = np.random.default_rng(2)
    ff = FloatFilter(FloatFilterParams(**WHITE, baseline_length_m=L_M, motion_lengths_per_s=0.0, use_code=False))
    amb_sd = {q: int(rng.integers(-50, 50)) for q in PRNS}
    r = np.array([0.3, -0.35, 0.1])
    for k in range(0, 3000, 10):                       # geometry change makes r observable
        dd = make_dd(float(k), PRNS[1:], PRNS[0], r, amb_sd, rng)
        ff.update(dd)
    assert ff.dof == len(PRNS) - 1
    assert np.linalg.norm(ff.baseline_enu_m - r) < 5 * math.sqrt(np.trace(ff.cov_rr))
    assert np.allclose(ff.ambiguities_cyc, true_dd_amb(dd, amb_sd), atol=0.5)


def test_reference_change_is_a_reparameterisation():
    """Same measurements, reference M or K: identical baseline, transformed ambiguities."""
    rng = np.random.default_rng(5)
    amb_sd = {q: int(rng.integers(-50, 50)) for q in PRNS}
    r = np.array([0.2, 0.4, -0.1])
    fa, fb = FloatFilter(FloatFilterParams(**WHITE, baseline_length_m=L_M)), FloatFilter(FloatFilterParams(**WHITE, baseline_length_m=L_M))
    m, k = PRNS[0], PRNS[3]
    for t in range(20):
        state = rng.bit_generator.state
        dd_m = make_dd(float(t), PRNS[1:], m, r, amb_sd, rng)
        if t < 10:
            dd_b = dd_m
        else:                                           # the same noise draw, referenced to K
            rng.bit_generator.state = state
            dd_b = make_dd(float(t), [q for q in PRNS if q != k], k, r, amb_sd, rng,
                           prev_ref=m if t == 10 else None)
        fa.update(dd_m)
        fb.update(dd_b)
        if t >= 10:
            assert np.allclose(fa.baseline_enu_m, fb.baseline_enu_m, atol=1e-9)
            assert np.allclose(fa.cov_rr, fb.cov_rr, atol=1e-12)
            n_mk = fa.ambiguities_cyc[fa.svs.index(k)]
            want = {q: fa.ambiguities_cyc[fa.svs.index(q)] - n_mk for q in fa.svs if q != k}
            want[m] = -n_mk
            assert fb.refs == {"G": k} and set(fb.svs) == set(want)
            assert np.allclose([want[q] for q in fb.svs], fb.ambiguities_cyc, atol=1e-8)
            # covariance: T P T^T built independently
            t_mat = np.zeros((len(fb.svs), len(fa.svs)))
            for i, q in enumerate(fb.svs):
                if q != m:
                    t_mat[i, fa.svs.index(q)] = 1.0
                t_mat[i, fa.svs.index(k)] = -1.0
            assert np.allclose(fb.cov_aa, t_mat @ fa.cov_aa @ t_mat.T, atol=1e-9)
    assert fb.events["ref_change"] == 1


def test_rising_setting_and_slips():
    rng = np.random.default_rng(9)
    amb_sd = {q: int(rng.integers(-50, 50)) for q in PRNS}
    r = np.array([0.1, 0.2, 0.3])
    ff = FloatFilter(FloatFilterParams(**WHITE, baseline_length_m=L_M, motion_lengths_per_s=0.01))
    ref = PRNS[0]
    for t in range(30):
        ff.update(make_dd(float(t), PRNS[1:-1], ref, r, amb_sd, rng))
    var_before = dict(zip(ff.svs, np.diag(ff.cov_aa)))
    rising = PRNS[-1]
    setting = PRNS[1]
    slipped = PRNS[2]
    amb_sd[slipped] += 7
    prns = [q for q in PRNS[1:] if q != setting]
    ff.update(make_dd(30.0, prns, ref, r, amb_sd, rng, slip=(slipped,)))
    assert ff.svs == tuple(prns)
    var = dict(zip(ff.svs, np.diag(ff.cov_aa)))
    est = dict(zip(ff.svs, ff.ambiguities_cyc))
    assert var[PRNS[3]] < 1.5 * var_before[PRNS[3]]
    for q in (rising, slipped):                          # restarted states follow the new truth
        assert abs(est[q] - (amb_sd[q] - amb_sd[ref])) < 1.0
    assert ff.events["removed"] == 1 and ff.events["added"] == 2
    for t in range(31, 80):
        ff.update(make_dd(float(t), prns, ref, r, amb_sd, rng))
    dd = make_dd(80.0, prns, ref, r, amb_sd, rng)
    ff.update(dd)
    assert np.max(np.abs(ff.ambiguities_cyc - true_dd_amb(dd, amb_sd))) < 1.0
    # a slip of the reference restarts every ambiguity
    amb_sd[ref] += 3
    dd = make_dd(81.0, prns, ref, r, amb_sd, rng, ref_slip=True)
    ff.update(dd)
    assert ff.events["ref_slip"] == 1
    assert np.max(np.abs(ff.ambiguities_cyc - true_dd_amb(dd, amb_sd))) < 1.0


def test_integer_hooks_and_reset():
    rng = np.random.default_rng(4)
    amb_sd = {q: int(rng.integers(-50, 50)) for q in PRNS}
    r = np.array([-0.2, 0.4, 0.05])
    ff = FloatFilter(FloatFilterParams(**WHITE, baseline_length_m=L_M, motion_lengths_per_s=0.05))
    for t in range(40):
        dd = make_dd(float(t), PRNS[1:], PRNS[0], r, amb_sd, rng)
        ff.update(dd)
    n_true = true_dd_amb(dd, amb_sd)
    r_c, p_c = ff.conditional_baseline(n_true)
    assert np.linalg.norm(r_c - r) < 0.01 and np.all(np.diag(p_c) < np.diag(ff.cov_rr))
    # the same by a Kalman pseudo-measurement (independent computation)
    ff.hold(n_true, sigma_cyc=1e-7)
    assert np.allclose(ff.baseline_enu_m, r_c, atol=1e-6)
    assert np.allclose(ff.cov_rr, p_c, atol=1e-9)
    assert np.allclose(ff.ambiguities_cyc, n_true, atol=1e-6)
    with pytest.raises(ValueError):
        ff.hold(n_true[:-1])
    ff.reset_ambiguities([PRNS[1]])
    assert PRNS[1] not in ff.svs and len(ff.x) == 3 + len(PRNS) - 2
    ff.reset()
    assert ff.svs == () and ff.refs == {} and np.allclose(ff.cov_rr, np.eye(3) * L_M ** 2)


def test_time_handling_and_params():
    rng = np.random.default_rng(1)
    amb_sd = {q: 0 for q in PRNS}
    ff = FloatFilter(FloatFilterParams(**WHITE, baseline_length_m=L_M, max_dt_s=10.0))
    ff.update(make_dd(0.0, PRNS[1:], PRNS[0], np.zeros(3), amb_sd, rng))
    ff.update(make_dd(100.0, PRNS[1:], PRNS[0], np.zeros(3), amb_sd, rng))
    assert ff.events == {"added": 1}                   # restarted after the 100 s pause
    assert FloatFilterParams(code_correlation_s=10.0).code_correlation_s == 10.0
    for bad in (dict(baseline_length_m=0.0), dict(motion_lengths_per_s=-1.0),
                dict(sigma_ambiguity_init_cyc=0.1), dict(code_correlation_s=-1.0)):
        with pytest.raises(ParamError):
            FloatFilterParams(**bad)


def test_config_section_registered():
    from service.config import from_dict
    cfg = from_dict({"gnss_float": {"baseline_length_m": 0.2, "motion_lengths_per_s": 1.0}})
    assert cfg.section("gnss_float") == FloatFilterParams(baseline_length_m=0.2, motion_lengths_per_s=1.0)


# ---- several systems ---------------------------------------------------------------------------

MIXED = ["G02", "G05", "G07", "G11", "G13", "E04", "E11", "E19", "E27", "C06", "C09", "C21", "C23", "J02"]
MIXED_REFS = {"G": "G13", "E": "E19", "C": "C09", "J": "J02"}


def test_several_systems_are_chi_square():
    """Rows of four systems, each against its own reference, two wavelengths (B1I 0.192 m): the
    same NIS/NEES consistency as one system (exact statistics, block-diagonal covariance)."""
    p = FloatFilterParams(**WHITE, baseline_length_m=L_M, motion_lengths_per_s=0.01)
    rows = [q for q in MIXED if q not in MIXED_REFS.values()]
    nis, nees_a = [], []
    for run in range(20):
        rng = np.random.default_rng(300 + run)
        ff = FloatFilter(p)
        amb_sd = {q: int(rng.integers(-50, 50)) for q in MIXED}
        r = rng.normal(0, L_M, 3)
        for k in range(30):
            r = r + rng.normal(0, 0.01 * L_M, 3) if k else r
            dd = make_dd(float(k), rows, MIXED_REFS, r, amb_sd, rng)
            nis.append(ff.update(dd) / ff.dof)
        e = ff.ambiguities_cyc - true_dd_amb(dd, amb_sd)
        nees_a.append(e @ np.linalg.solve(ff.cov_aa, e) / len(e))
    assert set(np.round(dd.wavelength_m, 4)) == {0.1903, 0.192}
    assert dd.cov_phase_cyc2[dd.index("G02"), dd.index("E04")] == 0.0      # groups do not correlate
    assert np.mean(nis) == pytest.approx(1.0, abs=0.08)
    assert np.mean(nees_a) == pytest.approx(1.0, abs=0.3)


def test_reference_change_in_one_system_leaves_the_others():
    """Same measurements, Galileo referenced to E19 (filter a) or from t = 10 on to E04 (filter
    b): identical baseline; b's Galileo ambiguities are a's re-referenced (N_iK = N_iM - N_KM,
    N_MK = -N_KM), every other system's equal to a's. A new Galileo reference without a state
    restarts Galileo's ambiguities only."""
    rng = np.random.default_rng(8)
    amb_sd = {q: int(rng.integers(-50, 50)) for q in MIXED + ["E33"]}
    r = np.array([0.2, 0.4, -0.1])
    fa, fb = FloatFilter(FloatFilterParams(**WHITE, baseline_length_m=L_M)), FloatFilter(FloatFilterParams(**WHITE, baseline_length_m=L_M))
    refs_b = dict(MIXED_REFS, E="E04")
    for t in range(14):
        state = rng.bit_generator.state
        dd_a = make_dd(float(t), [q for q in MIXED if q not in MIXED_REFS.values()], MIXED_REFS, r, amb_sd, rng)
        if t >= 10:
            rng.bit_generator.state = state
            dd_b = make_dd(float(t), [q for q in MIXED if q not in refs_b.values()], refs_b, r, amb_sd, rng,
                           prev_ref={"E": "E19"} if t == 10 else None)
        fa.update(dd_a)
        fb.update(dd_a if t < 10 else dd_b)
        if t >= 10:
            assert np.allclose(fa.baseline_enu_m, fb.baseline_enu_m, atol=1e-9)
            a = dict(zip(fa.svs, fa.ambiguities_cyc))
            b = dict(zip(fb.svs, fb.ambiguities_cyc))
            assert set(b) == set(a) - {"E04"} | {"E19"}
            for q in b:
                want = (a[q] - a["E04"]) if q in ("E11", "E27") else -a["E04"] if q == "E19" else a[q]
                assert b[q] == pytest.approx(want, abs=1e-8), q
    assert fb.events["ref_change"] == 1 and fb.refs == refs_b
    # E33 rises as the new reference: no state to move, Galileo's ambiguities restart, the others
    # keep their values and covariance exactly
    x0, p0, svs0 = fb.x.copy(), fb.P.copy(), fb.svs
    fb._change_reference("E04", "E33")
    keep = [3 + i for i, q in enumerate(svs0) if q[0] != "E"]
    assert fb.svs == tuple(q for q in svs0 if q[0] != "E") and fb.events["ref_change_restart"] == 1
    assert np.array_equal(fb.x[3:], x0[keep]) and np.array_equal(fb.P[3:, 3:], p0[np.ix_(keep, keep)])
    refs_c = dict(refs_b, E="E33")
    fb.refs = refs_c
    fb.update(make_dd(14.0, [q for q in MIXED if q not in refs_c.values()], refs_c, r, amb_sd, rng))
    assert fb.events["ref_change_restart"] == 1 and fb.events["added"] == 2
