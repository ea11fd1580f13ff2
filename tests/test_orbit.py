"""core.gnss.orbit against an independent implementation (cssrlib, RTKLIB-derived), numerical
differentiation, a second Sagnac/relativity formula and ephemeris hand-over consistency."""

import dataclasses
import math
import os

import numpy as np
import pytest

from core.constants import C_MPS, OMEGA_E_RPS
from core.gnss.orbit import (EphemerisStore, range_sagnac, sagnac_rotate, sat_state,
                        sat_state_at_transmit)
from drivers.gnss.rinex import read_nav
from analysis.shared_data import real_data

SEPT = str(real_data('septentrio_2rx_1m_static_matrtklib')) + '/'
NAV = SEPT + "base.nav"


@pytest.fixture(scope="module")
def ephs():
    return read_nav(NAV).ephemerides


def cssrlib_nav_path(name):
    cssrlib = pytest.importorskip("cssrlib")
    return os.path.join(os.path.dirname(cssrlib.__file__), "data", name)


def test_position_and_clock_match_cssrlib(ephs):
    from cssrlib.ephemeris import eph2pos, findeph
    from cssrlib.gnss import Nav, gpst2time, prn2sat, uGNSS
    from cssrlib.rinex import rnxdec
    nav = rnxdec().decode_nav(NAV, Nav())
    n = 0
    for e in ephs:
        for dt in (-7000.0, -3600.0, 0.0, 1800.0, 7100.0):
            t = gpst2time(e.week, e.toe_s + dt)
            ref = findeph(nav.eph, t, prn2sat(uGNSS.GPS, e.prn))
            rs, dts = eph2pos(t, ref)
            st = sat_state(e, e.week, e.toe_s + dt)
            assert np.max(np.abs(rs - st.pos_m)) < 1e-4                  # 0.1 mm
            assert abs(dts - (st.clock_s + e.tgd_s)) < 1e-15          # cssrlib leaves TGD out
            n += 1
    assert n == 5 * len(ephs) and len(ephs) == 13


def test_velocity_and_clock_rate_equal_numerical_derivative(ephs):
    for e in ephs:
        t, h = e.toe_s - 3000.0, 0.5
        st = sat_state(e, e.week, t)
        p1, p0 = sat_state(e, e.week, t + h), sat_state(e, e.week, t - h)
        assert np.max(np.abs((p1.pos_m - p0.pos_m) / (2 * h) - st.vel_mps)) < 1e-4
        assert abs((p1.clock_s - p0.clock_s) / (2 * h) - st.clock_rate_sps) < 1e-18
        assert 3.8e3 > np.linalg.norm(st.vel_mps) > 2.0e3                  # ECEF speed of a GPS SV
        assert 2.55e7 < np.linalg.norm(st.pos_m) < 2.70e7


def test_relativistic_term_equals_minus_2_r_dot_v_over_c2(ephs):
    """F e sqrt(A) sin E is -2 r.v/c^2 in inertial coordinates (second, independent formula)."""
    for e in ephs:
        st = sat_state(e, e.week, e.toe_s + 1234.0)
        v_inertial = st.vel_mps + np.cross([0, 0, OMEGA_E_RPS], st.pos_m)
        rel2 = -2.0 * (st.pos_m @ v_inertial) / C_MPS ** 2
        assert abs(st.rel_s - rel2) < 0.2e-9                    # harmonic terms: < 0.2 ns
        assert abs(st.rel_s) < 50e-9


def test_week_crossover(ephs):
    """toe early in week W+1 used late in week W: same state whichever week the time names."""
    e = dataclasses.replace(ephs[0], week=ephs[0].week + 1, toe_s=600.0, toc_s=600.0)
    a = sat_state(e, e.week - 1, 604800.0 - 300.0)
    b = sat_state(e, e.week, -300.0)
    assert np.allclose(a.pos_m, b.pos_m, atol=1e-9) and a.clock_s == b.clock_s
    c, d = sat_state(e, e.week, 0.5), sat_state(e, e.week - 1, 604799.5)   # continuous
    assert np.allclose(c.pos_m, d.pos_m + d.vel_mps, atol=0.01)
    st = sat_state_at_transmit(e, e.week, 0.01, 2.2e7)
    assert st.week == e.week - 1 and 604799.9 < st.tow_s < 604800.0


def test_hand_over_consecutive_ephemerides_agree():
    """Two consecutive uploads of the same satellite give the same orbit at the change-over."""
    nav = read_nav(cssrlib_nav_path("SEPT078M.21P"))
    by = {}
    for e in nav.ephemerides:
        by.setdefault(e.prn, []).append(e)
    pairs = 0
    for lst in by.values():
        lst.sort(key=lambda x: x.toe_s)
        for a, b in zip(lst, lst[1:]):
            t = 0.5 * (a.toe_s + b.toe_s)
            sa, sb = sat_state(a, a.week, t), sat_state(b, b.week, t)
            assert np.linalg.norm(sa.pos_m - sb.pos_m) < 3.0
            assert abs(sa.clock_s - sb.clock_s) * C_MPS < 5.0
            pairs += 1
    assert pairs >= 10


def test_sagnac_against_linearised_formula(ephs):
    rx = np.array([-3817680.727, 3562839.5216, 3650159.2407])
    for e in ephs:
        st = sat_state(e, e.week, e.toe_s)
        rho, los = range_sagnac(st.pos_m, rx)
        plain = np.linalg.norm(st.pos_m - rx)
        sagnac = OMEGA_E_RPS / C_MPS * (st.pos_m[0] * rx[1] - st.pos_m[1] * rx[0])
        assert rho == pytest.approx(plain + sagnac, abs=2e-3)
        assert np.linalg.norm(los) == pytest.approx(1.0)
        assert np.allclose(sagnac_rotate(sagnac_rotate(st.pos_m, 0.07), -0.07), st.pos_m, atol=1e-6)


def test_transmit_time_closes_the_range_equation(ephs):
    """A synthetic pseudorange built from a known receiver and clocks is reproduced."""
    rx = np.array([-3817680.727, 3562839.5216, 3650159.2407])
    dt_rx = 3.1e-4
    for e in ephs:
        t_true = e.toe_s - 5000.0
        # solve the light-time equation by brute fixed-point on true transmit time
        tau = 0.07
        for _ in range(10):
            tau = np.linalg.norm(sagnac_rotate(sat_state(e, e.week, t_true - tau).pos_m, tau) - rx) / C_MPS
        st_true = sat_state(e, e.week, t_true - tau)
        pr = C_MPS * (tau + dt_rx - st_true.clock_s)
        st = sat_state_at_transmit(e, e.week, t_true + dt_rx, pr)
        assert st.tow_s == pytest.approx(t_true - tau, abs=1e-9)
        rho, _ = range_sagnac(st.pos_m, rx)
        assert rho + C_MPS * (dt_rx - st.clock_s) == pytest.approx(pr, abs=1e-4)


def test_store_selection_rules(ephs):
    e = ephs[0]
    store = EphemerisStore()
    assert store.add(e) and not store.add(e)
    assert store.rejected["duplicate"] == 1
    assert not store.add(dataclasses.replace(e, prn=6, health=1)) and store.rejected["unhealthy"] == 1
    assert not store.add(dataclasses.replace(e, prn=7, sqrt_a_sqrtm=6500.0))
    assert not store.add(dataclasses.replace(e, prn=7, sqrt_a_sqrtm=math.nan))
    assert store.rejected["implausible"] == 2
    w, toe = e.week, e.toe_s
    assert store.select(e.prn, w, toe + 7199.0) is e
    assert store.select(e.prn, w, toe - 7201.0) is None            # outside the 4 h fit
    assert store.select(99, w, toe) is None
    later = dataclasses.replace(e, toe_s=toe + 7200.0, toc_s=toe + 7200.0, iode=e.iode + 1)
    assert store.add(later)
    assert store.select(e.prn, w, toe + 3000.0) is e
    assert store.select(e.prn, w, toe + 4000.0) is later
    upload = dataclasses.replace(later, iode=later.iode + 1)        # same toe, new issue: replaces
    assert store.add(upload) and store.select(e.prn, w, toe + 7200.0) is upload
    assert len(store) == 2
    long_fit = dataclasses.replace(e, prn=9, fit_interval_flag=1)
    store.add(long_fit)
    assert store.select(9, w, toe + 10000.0) is long_fit


def test_store_bounded():
    base = read_nav(NAV).ephemerides[0]
    store = EphemerisStore(keep_per_prn=3)
    for k in range(6):
        store.add(dataclasses.replace(base, toe_s=base.toe_s + 7200.0 * k, iode=k))
    assert len(store.all(base.prn)) == 3
    assert min(x.iode for x in store.all(base.prn)) == 3
