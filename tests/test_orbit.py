"""core.gnss.orbit against an independent implementation (cssrlib, RTKLIB-derived), numerical
differentiation, a second Sagnac/relativity formula and ephemeris hand-over consistency; every
system of the real mixed navigation file (GPS, Galileo, BeiDou MEO/IGSO/GEO, QZSS)."""

import dataclasses
import math
import os

import cssrlib.ephemeris
import numpy as np
import pytest
from cssrlib.gnss import Nav, gpst2time, sat2id, time2gpst
from cssrlib.rinex import rnxdec

from core.constants import C_MPS, OMEGA_E_RPS
from core.geodesy import ecef_to_geodetic
from core.gnss.orbit import (ORBIT_CONSTANTS, EphemerisStore, range_sagnac, sagnac_rotate, sat_state,
                             sat_state_at_transmit, usable_health)
from core.gnss.signals import is_beidou_geo
from drivers.gnss.rinex import read_nav
from analysis.shared_data import real_data

SEPT = str(real_data('septentrio_2rx_1m_static_matrtklib')) + '/'
NAV = SEPT + "base.nav"


@pytest.fixture(scope="module")
def all_ephs():
    return read_nav(NAV).ephemerides


@pytest.fixture(scope="module")
def ephs(all_ephs):
    return [e for e in all_ephs if e.system == "G"]


@pytest.fixture(scope="module")
def cssrlib_nav():
    return rnxdec().decode_nav(NAV, Nav())


def _cssrlib_eph(nav, e):
    """cssrlib's record of the same ephemeris (its Galileo I/NAV records carry data-source bit 9)."""
    got = [x for x in nav.eph if sat2id(x.sat) == e.sv and tuple(time2gpst(x.toe)) == (e.week, e.toe_s)
           and x.iode == e.iode and (e.system != "E" or (x.code >> 9) & 1)]
    assert len(got) >= 1, e.sv
    return got[0]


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
        by.setdefault(e.sv, []).append(e)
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
    assert store.select(e.sv, w, toe + 7199.0) is e
    assert store.select(e.sv, w, toe - 7201.0) is None            # outside the 4 h fit
    assert store.select("G99", w, toe) is None
    assert store.select(dataclasses.replace(e, system="E").sv, w, toe) is None   # E05 is not G05
    later = dataclasses.replace(e, toe_s=toe + 7200.0, toc_s=toe + 7200.0, iode=e.iode + 1)
    assert store.add(later)
    assert store.select(e.sv, w, toe + 3000.0) is e
    assert store.select(e.sv, w, toe + 4000.0) is later
    upload = dataclasses.replace(later, iode=later.iode + 1)        # same toe, new issue: replaces
    assert store.add(upload) and store.select(e.sv, w, toe + 7200.0) is upload
    assert len(store) == 2
    long_fit = dataclasses.replace(e, prn=9, fit_interval_flag=1)
    store.add(long_fit)
    assert store.select("G09", w, toe + 10000.0) is long_fit


def test_store_bounded():
    base = read_nav(NAV).ephemerides[0]
    store = EphemerisStore(keep_per_prn=3)
    for k in range(6):
        store.add(dataclasses.replace(base, toe_s=base.toe_s + 7200.0 * k, iode=k))
    assert len(store.all(base.sv)) == 3
    assert min(x.iode for x in store.all(base.sv)) == 3


# ---- Galileo, BeiDou, QZSS --------------------------------------------------------------------

def _converged_kepler(m, e):
    """cssrlib's fixed-point Kepler iteration run to convergence (it stops after 10 steps)."""
    ek = m
    for _ in range(200):
        ek_new = m + e * math.sin(ek)
        if abs(ek_new - ek) < 1e-15:
            break
        ek = ek_new
    return ek_new, math.sin(ek_new)


def test_every_system_matches_cssrlib(all_ephs, cssrlib_nav, monkeypatch):
    """Position < 1 mm and clock < 1e-14 s against cssrlib for all 87 GPS, Galileo I/NAV, BeiDou
    (GEO included) and QZSS ephemerides of the real file over +-2 h about toe (largest seen: 0.05
    mm). E18 (e = 0.16, unhealthy) needs cssrlib's Kepler solution converged: its 10 fixed-point
    steps leave e^10 ~ 1e-8 rad, 4 cm; with it converged, E18 agrees like the others."""
    systems = {e.system for e in all_ephs}
    assert systems == {"G", "E", "C", "J"} and len(all_ephs) == 87
    assert sum(is_beidou_geo(e.system, e.prn) for e in all_ephs) >= 5
    worst = 0.0
    for converged in (False, True):
        if converged:
            monkeypatch.setattr(cssrlib.ephemeris, "eccentricAnomaly", _converged_kepler)
        for e in all_ephs:
            if (e.e > 0.1) != converged:
                continue
            ref = _cssrlib_eph(cssrlib_nav, e)
            for dt in np.arange(-7200.0, 7201.0, 1200.0):
                rs, dts = cssrlib.ephemeris.eph2pos(gpst2time(e.week, e.toe_s + dt), ref)
                st = sat_state(e, e.week, e.toe_s + dt)
                worst = max(worst, float(np.linalg.norm(rs - st.pos_m)))
                assert np.linalg.norm(rs - st.pos_m) < 1e-3, (e.sv, dt)
                assert abs(dts - (st.clock_s + e.tgd_s)) < 1e-14           # cssrlib leaves the group delay out
    assert worst < 1e-4


def test_velocity_is_the_derivative_of_the_position_every_system(all_ephs):
    """Analytic velocity (GEO rotation included) and clock rate against central differences."""
    for e in all_ephs:
        t, h = e.toe_s - 2000.0, 0.5
        st = sat_state(e, e.week, t)
        p1, p0 = sat_state(e, e.week, t + h), sat_state(e, e.week, t - h)
        assert np.max(np.abs((p1.pos_m - p0.pos_m) / (2 * h) - st.vel_mps)) < 1e-4, e.sv
        assert abs((p1.clock_s - p0.clock_s) / (2 * h) - st.clock_rate_sps) < 1e-18


def test_beidou_geos_hang_still(all_ephs):
    """A BeiDou GEO keeps its longitude within 0.1 deg over 3 h at geostationary height, and the
    GEO algorithm matters: the MEO/IGSO formula on the same ephemeris is > 1000 km off."""
    seen = 0
    for e in all_ephs:
        if not (is_beidou_geo(e.system, e.prn) and usable_health(e)):
            continue
        lons = []
        for dt in (-5400.0, 0.0, 5400.0):
            st = sat_state(e, e.week, e.toe_s + dt)
            lat, lon, h = ecef_to_geodetic(st.pos_m)
            lons.append(math.degrees(lon))
            assert 35.7e6 < h < 35.9e6 and abs(math.degrees(lat)) < 5.0   # inclination up to ~4 deg
            assert np.linalg.norm(st.vel_mps) < 250.0                 # the daily N-S figure eight
            as_meo = sat_state(dataclasses.replace(e, prn=30), e.week, e.toe_s + dt)
            assert np.linalg.norm(as_meo.pos_m - st.pos_m) > 1.0e5
        assert max(lons) - min(lons) < 0.1, (e.sv, lons)
        seen += 1
    assert seen >= 7


def test_relativistic_term_every_system(all_ephs):
    """F e sqrt(A) sin E = -2 r.v/c^2 (inertial velocity) with each system's own constants."""
    for e in all_ephs:
        st = sat_state(e, e.week, e.toe_s + 1234.0)
        v_inertial = st.vel_mps + np.cross([0, 0, ORBIT_CONSTANTS[e.system][1]], st.pos_m)
        rel2 = -2.0 * (st.pos_m @ v_inertial) / C_MPS ** 2
        assert abs(st.rel_s - rel2) < 0.3e-9, e.sv


def test_health_per_system(all_ephs):
    """GPS all bits; QZSS bit 0 is not a fault (every operational QZS sends 1); Galileo only the
    E1-B flags; BeiDou SatH1. The real file's E18 (E1-B HS = 1) and the SatH1 = 1 BeiDou are out."""
    bad = sorted({e.sv for e in all_ephs if not usable_health(e)})
    assert bad == ["C56", "C58", "C62", "E18"]
    assert all(e.health == 1 for e in all_ephs if e.system == "J")
    j, g, gal = (next(e for e in all_ephs if e.system == s) for s in "JGE")
    assert not usable_health(dataclasses.replace(j, health=0b11)) and usable_health(dataclasses.replace(j, health=0))
    assert not usable_health(dataclasses.replace(g, health=1))
    assert usable_health(dataclasses.replace(gal, health=0b111111000))      # E5a/E5b flags only
    assert not usable_health(dataclasses.replace(gal, health=0b001))        # E1-B DVS
    store = EphemerisStore()
    for e in all_ephs:
        store.add(e)
    assert store.count_by_system() == {"G": 13, "E": 13, "C": 29, "J": 3}
    assert store.rejected["unhealthy"] == 7


def test_cnav_rates_enter_the_orbit(all_ephs):
    """A_dot and delta_n_dot (B-CNAV1): A_k = A + A_dot tk, n = n0 + dn + dn_dot tk / 2 -- the same
    orbit as a legacy ephemeris whose sqrt(A) and dn are those values at that tk."""
    e = next(x for x in all_ephs if x.system == "C" and not is_beidou_geo("C", x.prn))
    tk = 1500.0
    cnav = dataclasses.replace(e, a_dot_mps=0.02, delta_n_dot_rps2=1e-13)
    st = sat_state(cnav, e.week, e.toe_s + tk)
    assert np.linalg.norm(st.pos_m - sat_state(e, e.week, e.toe_s + tk).pos_m) > 10.0
    h = 0.5
    p1, p0 = sat_state(cnav, e.week, e.toe_s + tk + h), sat_state(cnav, e.week, e.toe_s + tk - h)
    assert np.max(np.abs((p1.pos_m - p0.pos_m) / (2 * h) - st.vel_mps)) < 1e-4
