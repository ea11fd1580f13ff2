"""The real Septentrio pair (1 m static baseline, GPS L1 C/A) through RINEX input, DD builder,
float filter and fixed solution. Integers come from the ambiguity function method
(tests/gnss_afm.py), independent of any LAMBDA code. Truth: SOURCE.txt of the data set."""

import math

import numpy as np
import pytest

from core.constants import LAMBDA_L1_M
from core.gnss.dd import DdBuilder, DdParams, pair_epochs
from core.gnss.fixed_baseline import select_primary, solve_fixed
from core.gnss.float_filter import FloatFilter, FloatFilterParams
from drivers.gnss.rinex import read_nav, read_obs
from gnss_afm import afm_ambiguities
from analysis.shared_data import real_data

SEPT = str(real_data('septentrio_2rx_1m_static_matrtklib')) + '/'
TRUTH_ENU = np.array([-0.2232, -0.9647, 0.0096])
LENGTH_M = 0.9902
YAW_DEG = 193.03
# Undifferenced zenith sigmas fitted to this pair (DD residuals against the truth baseline,
# sigma(el) = sigma / sin(el)); see docs/gnss-core.md.
PAIR_PARAMS = DdParams(sigma_phase_cyc=0.003, sigma_code_m=0.12, systems=("gps",))


@pytest.fixture(scope="module")
def dds():
    store = read_nav(SEPT + "base.nav").ephemeris_store()
    a = read_obs(SEPT + "base.obs", "a", "G").epochs
    b = read_obs(SEPT + "rover.obs", "b", "G").epochs
    builder = DdBuilder(store, PAIR_PARAMS)
    out = [builder.build(ea, eb) for ea, eb in pair_epochs(a, b)]
    assert builder.rejected == {} and all(d is not None for d in out) and len(out) == 301
    return out


def test_dd_structure(dds):
    assert {d.refs["G"] for d in dds} == {"G13"} and all(len(d.refs) == 1 for d in dds)  # highest, kept
    assert all(d.n == 8 for d in dds)
    assert dds[0].slip.all() and not any(d.slip.any() for d in dds[1:])   # no false slips
    # the receivers sample 0.51..0.54 ms apart (unsteered clocks): Doppler alignment is needed
    assert all(5.0e-4 < d.align_s < 5.5e-4 for d in dds)


def test_fixed_baseline_every_epoch_within_1cm_and_yaw_within_half_degree(dds):
    errs, yaw_err, n_sets = [], [], set()
    for d in dds:
        n_int, _, _ = afm_ambiguities(d.phase_cyc, d.h_cyc_per_m, LENGTH_M)
        n_sets.add(tuple(n_int))
        fx = solve_fixed(d, n_int)
        errs.append(np.linalg.norm(fx.r_enu_m - TRUTH_ENU))
        yaw_err.append(math.degrees(fx.yaw_rad) - YAW_DEG)
        assert fx.length_m == pytest.approx(LENGTH_M, abs=0.01)
        assert abs(math.degrees(fx.sigma_yaw_rad)) < 0.5
    assert len(n_sets) == 1                                        # one integer set all session
    assert max(errs) < 0.01
    assert max(abs(e) for e in yaw_err) < 0.5
    # the AFM integers are those the truth baseline gives directly
    d = dds[150]
    assert np.array_equal(np.round(d.phase_cyc - d.h_cyc_per_m @ TRUTH_ENU), np.array(next(iter(n_sets))))


def test_code_dd_agrees_with_truth(dds):
    res = np.concatenate([d.code_m - LAMBDA_L1_M * d.h_cyc_per_m @ TRUTH_ENU for d in dds])
    assert np.sqrt(np.mean(res ** 2)) < 0.5 and np.max(np.abs(res)) < 2.5


def test_float_filter_nis_consistent(dds):
    # the NIS of one-step predictions tests the white part of the model (the default filter
    # discounts later epochs for multipath memory, which lowers it)
    ff = FloatFilter(FloatFilterParams(baseline_length_m=LENGTH_M, code_correlation_s=0.0, phase_correlation_s=0.0))
    nis = np.array([ff.update(d) / ff.dof for d in dds])
    # A static baseline under the 2 l/s motion noise leaves 3 of 2n = 16 dof unexcited:
    # expected mean NIS/dof 13/16 = 0.81 for a correct measurement model.
    assert 0.6 < nis.mean() < 1.1
    a_int, _, _ = afm_ambiguities(dds[-1].phase_cyc, dds[-1].h_cyc_per_m, LENGTH_M)
    assert np.max(np.abs(ff.ambiguities_cyc - a_int)) < 1.0        # float within a cycle
    assert np.linalg.norm(ff.baseline_enu_m - TRUTH_ENU) < 0.2     # code-limited float baseline
    r_c, _ = ff.conditional_baseline(a_int)
    assert np.linalg.norm(r_c - TRUTH_ENU) < 0.01
    sel = select_primary(dds[-1].h_cyc_per_m, dds[-1].cov_phase_cyc2)
    r_p = sel.h_p_inv @ (dds[-1].phase_cyc[list(sel.indices)] - a_int[list(sel.indices)])
    assert np.linalg.norm(r_p - TRUTH_ENU) < 0.03                  # eq. (2) with 3 DDs only
