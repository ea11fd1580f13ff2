"""core.gnss.dd on synthetic epoch pairs with a known baseline, clocks and integer ambiguities
(tests/gnss_synth.py solves the light-time equation independently), plus slip, mask,
reference and pairing logic."""

import dataclasses
import math

import numpy as np
import pytest

from core.constants import LAMBDA_L1_M
from core.gnss.dd import DdBuilder, DdParams, SlipDetector, dd_covariance, pair_epochs
from core.gnss.orbit import EphemerisStore
from core.params import ParamError
from drivers.gnss.rinex import read_nav
from gnss_synth import pair, visible, SITE_LLH
from core.geodesy import geodetic_to_ecef
from analysis.shared_data import real_data

SEPT = str(real_data('septentrio_2rx_1m_static_matrtklib')) + '/'
WEEK, T0 = 2320, 116400.0
R_ENU = np.array([0.12, -0.15, 0.02])


@pytest.fixture(scope="module")
def world():
    nav = read_nav(SEPT + "base.nav")
    store = EphemerisStore()
    for e in nav.ephemerides:
        store.add(e)
    ephs = visible(nav.ephemerides, WEEK, T0, geodetic_to_ecef(*SITE_LLH), mask_deg=12.0)
    assert len(ephs) >= 7
    rng = np.random.default_rng(7)
    amb_a = {e.prn: int(rng.integers(-10**6, 10**6)) for e in ephs}
    amb_b = {e.prn: int(rng.integers(-10**6, 10**6)) for e in ephs}
    return store, ephs, amb_a, amb_b


def params(**kw):
    return DdParams(**{"cn0_mask_dbhz": 0.0, **kw})


def true_dd_int(dd, amb_a, amb_b):
    sd = {p: amb_a[p] - amb_b[p] for p in amb_a}
    return np.array([sd[p] - sd[dd.ref_prn] for p in dd.prns])


def test_error_free_dd_satisfies_eq1_despite_clock_offsets(world):
    store, ephs, amb_a, amb_b = world
    ea, eb = pair(ephs, WEEK, T0, R_ENU, dt_a=-2.4e-4, dt_b=2.7e-4, amb_a=amb_a, amb_b=amb_b)
    dd = DdBuilder(store, params()).build(ea, eb)
    assert dd is not None and dd.n == len(ephs) - 1
    assert dd.align_s == pytest.approx(5.1e-4, abs=1e-7)           # dt_b - dt_a
    resid = dd.phase_cyc - dd.h_cyc_per_m @ R_ENU - true_dd_int(dd, amb_a, amb_b)
    assert np.max(np.abs(resid)) < 2e-3                            # cycles
    code = dd.code_m - LAMBDA_L1_M * dd.h_cyc_per_m @ R_ENU
    assert np.max(np.abs(code)) < 2e-3                             # m
    # without the Doppler alignment the same DDs are off by a large part of a cycle
    raw = []
    for p in dd.prns + (dd.ref_prn,):
        raw.append(ea.sat(f"G{p:02d}").carrier_phase_cyc - eb.sat(f"G{p:02d}").carrier_phase_cyc)
    raw = np.array(raw[:-1]) - raw[-1]
    miss = raw - dd.h_cyc_per_m @ R_ENU - true_dd_int(dd, amb_a, amb_b)
    assert np.max(np.abs(miss)) > 0.3
    # geometry rows: unit vectors in ENU, reference is the highest satellite
    assert np.allclose(np.linalg.norm(dd.los_enu, axis=1), 1.0)
    assert np.allclose(dd.h_cyc_per_m, (dd.los_enu - dd.ref_los_enu) / LAMBDA_L1_M)
    assert dd.ref_el_rad >= dd.el_rad.max()
    assert dd.slip.all() and dd.prev_ref_prn is None               # first epoch: all new


def test_covariance_is_d_sigma_dt(world):
    store, ephs, amb_a, amb_b = world
    ea, eb = pair(ephs, WEEK, T0, R_ENU)
    p = params(sigma_phase_cyc=0.005, sigma_code_m=0.4)
    dd = DdBuilder(store, p).build(ea, eb)
    els = list(dd.el_rad) + [dd.ref_el_rad]
    n = dd.n
    # undifferenced: [a_1..a_n, a_M, b_1..b_n, b_M]; DD_i = a_i - b_i - a_M + b_M
    d = np.zeros((n, 2 * (n + 1)))
    for i in range(n):
        d[i, i], d[i, n], d[i, n + 1 + i], d[i, 2 * n + 1] = 1, -1, -1, 1
    sig = np.array([0.005 / math.sin(e) for e in els] * 2)
    assert np.allclose(dd.cov_phase_cyc2, d @ np.diag(sig ** 2) @ d.T, rtol=1e-12)
    sig = np.array([0.4 / math.sin(e) for e in els] * 2)
    assert np.allclose(dd.cov_code_m2, d @ np.diag(sig ** 2) @ d.T, rtol=1e-12)
    assert np.allclose(dd_covariance(np.array([1.0, 2.0]), 3.0), [[4, 3], [3, 5]])


def test_reference_kept_then_changed(world):
    store, ephs, amb_a, amb_b = world
    b = DdBuilder(store, params())
    d0 = b.build(*pair(ephs, WEEK, T0, R_ENU, amb_a=amb_a, amb_b=amb_b))
    ref = d0.ref_prn
    d1 = b.build(*pair(ephs, WEEK, T0 + 1, R_ENU, amb_a=amb_a, amb_b=amb_b))
    assert d1.ref_prn == ref and d1.prev_ref_prn is None and not d1.slip.any()
    rest = [e for e in ephs if e.prn != ref]                       # the reference sets
    d2 = b.build(*pair(rest, WEEK, T0 + 2, R_ENU, amb_a=amb_a, amb_b=amb_b))
    assert d2.prev_ref_prn == ref and d2.ref_prn != ref and ref not in d2.prns
    assert d2.ref_el_rad >= d2.el_rad.max() and not d2.slip.any()
    resid = d2.phase_cyc - d2.h_cyc_per_m @ R_ENU - true_dd_int(d2, amb_a, amb_b)
    assert np.max(np.abs(resid)) < 2e-3
    d3 = b.build(*pair(ephs, WEEK, T0 + 3, R_ENU, amb_a=amb_a, amb_b=amb_b))   # it rises again
    assert d3.ref_prn == d2.ref_prn                                # no switch back (hysteresis)
    assert d3.slip[d3.index(ref)] and d3.slip.sum() == 1           # re-appeared: new ambiguity


def test_slips_from_flags_lock_time_half_cycle_and_doppler(world):
    store, ephs, amb_a, amb_b = world
    b = DdBuilder(store, params())
    prns = [e.prn for e in ephs]
    lock = {p: {"lock_time_s": 100.0} for p in prns}
    b.build(*pair(ephs, WEEK, T0, R_ENU, amb_a=amb_a, amb_b=amb_b, flags_a=lock, flags_b=lock))
    d0 = b.build(*pair(ephs, WEEK, T0 + 1, R_ENU, amb_a=amb_a, amb_b=amb_b,
                       flags_a={p: {"lock_time_s": 101.0} for p in prns},
                       flags_b={p: {"lock_time_s": 101.0} for p in prns}))
    assert not d0.slip.any()
    others = [p for p in d0.prns]
    p_lli, p_lock, p_half, p_jump = others[:4]
    fa = {p: {"lock_time_s": 102.0} for p in prns}
    fb = {p: {"lock_time_s": 102.0} for p in prns}
    fb[p_lli]["slip"] = True
    fa[p_lock]["lock_time_s"] = 0.5                                # lock re-acquired
    fb[p_half]["half_cycle_resolved"] = False
    amb_b2 = dict(amb_b)
    amb_b2[p_jump] += 5                                            # silent 5-cycle slip
    d = b.build(*pair(ephs, WEEK, T0 + 2, R_ENU, amb_a=amb_a, amb_b=amb_b2, flags_a=fa, flags_b=fb))
    assert p_half not in d.prns                                    # left out while unresolved
    flagged = {p for p, s in zip(d.prns, d.slip) if s}
    assert flagged == {p_lli, p_lock, p_jump}
    assert b.slip_b.counts == {"lli": 1, "doppler": 1} and b.slip_a.counts == {"lock_time": 1}
    # half cycle resolved again: its ambiguity restarts
    fa = {p: {"lock_time_s": 103.0} for p in prns}
    d = b.build(*pair(ephs, WEEK, T0 + 3, R_ENU, amb_a=amb_a, amb_b=amb_b2, flags_a=fa, flags_b=fa))
    assert {p for p, s in zip(d.prns, d.slip) if s} == {p_half}


def test_clock_jump_is_not_a_slip(world):
    """A receiver clock jump moves every phase alike: the median removes it."""
    store, ephs, amb_a, amb_b = world
    b = DdBuilder(store, params())
    b.build(*pair(ephs, WEEK, T0, R_ENU, amb_a=amb_a, amb_b=amb_b))
    d = b.build(*pair(ephs, WEEK, T0 + 1, R_ENU, dt_b=2.7e-4 + 1e-3, amb_a=amb_a, amb_b=amb_b))
    assert not d.slip.any()
    resid = d.phase_cyc - d.h_cyc_per_m @ R_ENU - true_dd_int(d, amb_a, amb_b)
    assert np.max(np.abs(resid)) < 5e-3


def test_gap_and_masks(world):
    store, ephs, amb_a, amb_b = world
    b = DdBuilder(store, params(cn0_mask_dbhz=30.0, max_gap_s=2.5))
    b.build(*pair(ephs, WEEK, T0, R_ENU, amb_a=amb_a, amb_b=amb_b))
    d = b.build(*pair(ephs, WEEK, T0 + 5, R_ENU, amb_a=amb_a, amb_b=amb_b))
    assert d.slip.all() and d.ref_slip                            # 5 s gap: all restart
    d = b.build(*pair(ephs, WEEK, T0 + 6, R_ENU, amb_a=amb_a, amb_b=amb_b, cn0_b=20.0))
    assert d is None and b.rejected["satellites"] == 1            # C/N0 mask on b
    high = DdBuilder(store, params(elevation_mask_deg=40.0)).build(*pair(ephs, WEEK, T0, R_ENU))
    assert high.el_rad.min() >= math.radians(40.0) and high.n < len(ephs) - 1


def test_unpaired_and_params(world):
    store, ephs, _, _ = world
    b = DdBuilder(store, params())
    ea, _ = pair(ephs, WEEK, T0, R_ENU)
    _, eb = pair(ephs, WEEK, T0 + 1, R_ENU)
    assert b.build(ea, eb) is None and "unpaired" in b.last_reason
    ea2 = dataclasses.replace(ea, sats=ea.sats[:2])
    assert b.build(ea2, pair(ephs, WEEK, T0, R_ENU)[1]) is None and b.rejected["spp"] == 1
    with pytest.raises(ParamError):
        DdParams(sigma_phase_cyc=0.0)


def test_pair_epochs():
    from core.frames import GnssEpoch
    def ep(t):
        return GnssEpoch("x", WEEK, t, 0)
    a = [ep(t) for t in (0.0, 1.0, 2.0, 3.0, 5.0)]
    b = [ep(t) for t in (0.0005, 2.0, 2.9, 4.0, 5.2)]
    got = [(x.tow_s, y.tow_s) for x, y in pair_epochs(a, b, 0.05)]
    assert got == [(0.0, 0.0005), (2.0, 2.0)]


def test_slip_detector_first_epoch_and_missing_doppler():
    from core.frames import GnssEpoch, SatObservation
    det = SlipDetector(max_gap_s=2.0, threshold_cyc=1.0)
    e0 = GnssEpoch("x", WEEK, 0.0, 0, (SatObservation(1, 2e7, 1e8, math.nan),))
    e1 = GnssEpoch("x", WEEK, 1.0, 0, (SatObservation(1, 2e7, 1e8 + 1e3, math.nan),))
    assert det.update(e0) == {} and det.update(e1) == {}        # no Doppler: no test possible
    e2 = GnssEpoch("x", WEEK, 1.0, 0, (SatObservation(1, 2e7, 1e8, 0.0),))
    assert det.update(e2) == {1: "time"}
