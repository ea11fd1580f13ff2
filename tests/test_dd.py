"""core.gnss.dd on synthetic epoch pairs with a known baseline, clocks and integer ambiguities
(tests/gnss_synth.py solves the light-time equation independently), plus slip, mask,
reference and pairing logic."""

import dataclasses
import math

import numpy as np
import pytest

from core.constants import LAMBDA_L1_M
from core.frames import GnssEpoch, SatObservation
from core.gnss.dd import DdBuilder, DdParams, SlipDetector, dd_covariance, pair_epochs
from core.gnss.engine import GnssEngine
from core.gnss.orbit import EphemerisStore
from core.gnss.signals import wavelength_m
from core.params import ParamError
from service.config import ConfigError, from_dict
from drivers.gnss.rinex import read_nav
from gnss_synth import pair, sv_of, visible, SITE_LLH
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
    ephs = visible([e for e in nav.ephemerides if e.system == "G"], WEEK, T0, geodetic_to_ecef(*SITE_LLH),
                   mask_deg=12.0)
    assert len(ephs) >= 7
    rng = np.random.default_rng(7)
    amb_a = {e.prn: int(rng.integers(-10**6, 10**6)) for e in ephs}
    amb_b = {e.prn: int(rng.integers(-10**6, 10**6)) for e in ephs}
    return store, ephs, amb_a, amb_b


def params(**kw):
    return DdParams(**{"cn0_mask_dbhz": 0.0, **kw})


def true_dd_int(dd, amb_a, amb_b):
    sd = {sv_of(p): amb_a[p] - amb_b[p] for p in amb_a}
    return np.array([sd[q] - sd[m] for q, m in zip(dd.svs, dd.row_ref)])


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
    ref = dd.refs["G"]
    for p in dd.svs + (ref,):
        raw.append(ea.sat(p).carrier_phase_cyc - eb.sat(p).carrier_phase_cyc)
    raw = np.array(raw[:-1]) - raw[-1]
    miss = raw - dd.h_cyc_per_m @ R_ENU - true_dd_int(dd, amb_a, amb_b)
    assert np.max(np.abs(miss)) > 0.3
    # geometry rows: unit vectors in ENU, reference is the highest satellite
    assert np.allclose(np.linalg.norm(dd.los_enu, axis=1), 1.0)
    assert np.allclose(dd.h_cyc_per_m, (dd.los_enu - dd.ref_los_enu[ref]) / LAMBDA_L1_M)
    assert dd.ref_el_rad[ref] >= dd.el_rad.max() and set(dd.row_ref) == {ref}
    assert dd.slip.all() and dd.prev_refs == {}                    # first epoch: all new


def test_covariance_is_d_sigma_dt(world):
    store, ephs, amb_a, amb_b = world
    ea, eb = pair(ephs, WEEK, T0, R_ENU)
    p = params(sigma_phase_cyc=0.005, sigma_code_m=0.4)
    dd = DdBuilder(store, p).build(ea, eb)
    els = list(dd.el_rad) + [dd.ref_el_rad[dd.refs["G"]]]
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
    ref = d0.refs["G"]
    d1 = b.build(*pair(ephs, WEEK, T0 + 1, R_ENU, amb_a=amb_a, amb_b=amb_b))
    assert d1.refs == {"G": ref} and d1.prev_refs == {} and not d1.slip.any()
    rest = [e for e in ephs if e.sv != ref]                        # the reference sets
    d2 = b.build(*pair(rest, WEEK, T0 + 2, R_ENU, amb_a=amb_a, amb_b=amb_b))
    assert d2.prev_refs == {"G": ref} and d2.refs["G"] != ref and ref not in d2.svs
    assert d2.ref_el_rad[d2.refs["G"]] >= d2.el_rad.max() and not d2.slip.any()
    resid = d2.phase_cyc - d2.h_cyc_per_m @ R_ENU - true_dd_int(d2, amb_a, amb_b)
    assert np.max(np.abs(resid)) < 2e-3
    d3 = b.build(*pair(ephs, WEEK, T0 + 3, R_ENU, amb_a=amb_a, amb_b=amb_b))   # it rises again
    assert d3.refs == d2.refs                                      # no switch back (hysteresis)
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
    others = [int(q[1:]) for q in d0.svs]
    p_lli, p_lock, p_half, p_jump = others[:4]
    fa = {p: {"lock_time_s": 102.0} for p in prns}
    fb = {p: {"lock_time_s": 102.0} for p in prns}
    fb[p_lli]["slip"] = True
    fa[p_lock]["lock_time_s"] = 0.5                                # lock re-acquired
    fb[p_half]["half_cycle_resolved"] = False
    amb_b2 = dict(amb_b)
    amb_b2[p_jump] += 5                                            # silent 5-cycle slip
    d = b.build(*pair(ephs, WEEK, T0 + 2, R_ENU, amb_a=amb_a, amb_b=amb_b2, flags_a=fa, flags_b=fb))
    assert sv_of(p_half) not in d.svs                              # left out while unresolved
    flagged = {int(q[1:]) for q, s in zip(d.svs, d.slip) if s}
    assert flagged == {p_lli, p_lock, p_jump}
    assert b.slip_b.counts == {"lli": 1, "doppler": 1} and b.slip_a.counts == {"lock_time": 1}
    # half cycle resolved again: its ambiguity restarts
    fa = {p: {"lock_time_s": 103.0} for p in prns}
    d = b.build(*pair(ephs, WEEK, T0 + 3, R_ENU, amb_a=amb_a, amb_b=amb_b2, flags_a=fa, flags_b=fa))
    assert {q for q, s in zip(d.svs, d.slip) if s} == {sv_of(p_half)}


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
    assert d.slip.all() and d.ref_slips == {"G"}                  # 5 s gap: all restart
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
    def ep(t):
        return GnssEpoch("x", WEEK, t, 0)
    a = [ep(t) for t in (0.0, 1.0, 2.0, 3.0, 5.0)]
    b = [ep(t) for t in (0.0005, 2.0, 2.9, 4.0, 5.2)]
    got = [(x.tow_s, y.tow_s) for x, y in pair_epochs(a, b, 0.05)]
    assert got == [(0.0, 0.0005), (2.0, 2.0)]


def test_slip_detector_first_epoch_and_missing_doppler():
    det = SlipDetector(max_gap_s=2.0, threshold_cyc=1.0)
    e0 = GnssEpoch("x", WEEK, 0.0, 0, (SatObservation(1, 2e7, 1e8, math.nan),))
    e1 = GnssEpoch("x", WEEK, 1.0, 0, (SatObservation(1, 2e7, 1e8 + 1e3, math.nan),))
    assert det.update(e0) == {} and det.update(e1) == {}        # no Doppler: no test possible
    e2 = GnssEpoch("x", WEEK, 1.0, 0, (SatObservation(1, 2e7, 1e8, 0.0),))
    assert det.update(e2) == {"G01": "time"}


# ---- several systems ----------------------------------------------------------------------------

@pytest.fixture(scope="module")
def world_all():
    nav = read_nav(SEPT + "base.nav")
    store = nav.ephemeris_store()
    ok = [store.select(e.sv, WEEK, T0) for e in nav.ephemerides]
    ephs = visible(sorted({e.sv: e for e in ok if e is not None}.values(), key=lambda e: e.sv), WEEK, T0,
                   geodetic_to_ecef(*SITE_LLH), mask_deg=12.0)
    rng = np.random.default_rng(17)
    amb_a = {e.sv: int(rng.integers(-10**6, 10**6)) for e in ephs}
    amb_b = {e.sv: int(rng.integers(-10**6, 10**6)) for e in ephs}
    return store, ephs, amb_a, amb_b


def _with_glonass(ep):
    """The epoch plus two GLONASS observations (tracked, counted, never differenced)."""
    glo = tuple(SatObservation(prn=k, system="R", signal="1C", glonass_k=k - 5, pseudorange_m=2.1e7,
                               carrier_phase_cyc=1.1e8, doppler_hz=-100.0, cn0_dbhz=45.0) for k in (3, 4))
    return dataclasses.replace(ep, sats=ep.sats + glo)


def test_every_system_against_its_own_reference(world_all):
    """Eq. (1) on every row with the row's own wavelength (BeiDou B1I 0.192 m), one reference per
    system, no covariance across systems; GLONASS is tracked, counted and left out."""
    store, ephs, amb_a, amb_b = world_all
    systems = {e.system for e in ephs}
    assert systems == {"G", "E", "C", "J"} and len(ephs) >= 25
    ea, eb = pair(ephs, WEEK, T0, R_ENU, amb_a=amb_a, amb_b=amb_b)
    dd = DdBuilder(store, params()).build(_with_glonass(ea), _with_glonass(eb))
    assert set(dd.refs) == systems and all(m[0] == g for g, m in dd.refs.items())
    assert dd.n == len(ephs) - 4 and dd.tracked["R"] == 2 and not any(q[0] == "R" for q in dd.svs)
    assert all(m == dd.refs[q[0]] for q, m in zip(dd.svs, dd.row_ref))
    lam = np.array([wavelength_m(q[0], "2I" if q[0] == "C" else "1C") for q in dd.svs])
    assert np.array_equal(dd.wavelength_m, lam) and abs(lam.max() - 0.192039486) < 1e-9
    resid = dd.phase_cyc - dd.h_cyc_per_m @ R_ENU - true_dd_int(dd, amb_a, amb_b)
    assert np.max(np.abs(resid)) < 2e-3                              # cycles of each row
    assert np.max(np.abs(dd.code_m - dd.wavelength_m * (dd.h_cyc_per_m @ R_ENU))) < 2e-3
    for g, m in dd.refs.items():                                      # highest of each system
        assert dd.ref_el_rad[m] >= max(e for q, e in zip(dd.svs, dd.el_rad) if q[0] == g)
    same = np.array([[a[0] == b[0] for b in dd.svs] for a in dd.svs])
    assert np.all(dd.cov_phase_cyc2[~same] == 0.0) and np.all(dd.cov_phase_cyc2[same] > 0.0)
    assert dd.satellites_by_system() == {s: sum(e.system == s for e in ephs) for s in sorted(systems)}


def test_system_subset_and_inter_system_option(world_all):
    store, ephs, amb_a, amb_b = world_all
    ea, eb = pair(ephs, WEEK, T0, R_ENU, amb_a=amb_a, amb_b=amb_b)
    b = DdBuilder(store, params(systems=("qzss", "galileo")))
    dd = b.build(ea, eb)
    assert {q[0] for q in dd.svs} == {"E", "J"} and set(dd.refs) == {"E", "J"}
    assert set(b.last_spp.clocks_m) == {"E", "J"} and b.last_spp.clock_system == "E"
    assert dd.align_s == pytest.approx(5.1e-4, abs=1e-6)
    # one reference for GPS, Galileo and QZSS (one carrier), BeiDou apart
    dd = DdBuilder(store, params(inter_system=True)).build(ea, eb)
    assert set(dd.refs) == {"GEJ", "C"}
    assert np.max(np.abs(dd.phase_cyc - dd.h_cyc_per_m @ R_ENU - true_dd_int(dd, amb_a, amb_b))) < 2e-3
    gej = [i for i, q in enumerate(dd.svs) if q[0] in "GEJ"]
    assert np.all(dd.cov_phase_cyc2[np.ix_(gej, gej)] > 0.0)


def test_a_satellite_on_different_signals_is_left_out(world_all):
    """E1C on one receiver and E1B on the other differ by a half cycle: not differenced."""
    store, ephs, amb_a, amb_b = world_all
    gal = next(e.sv for e in ephs if e.system == "E")
    ea, eb = pair(ephs, WEEK, T0, R_ENU, amb_a=amb_a, amb_b=amb_b, flags_b={gal: {"signal": "1B"}})
    dd = DdBuilder(store, params()).build(ea, eb)
    assert gal not in dd.svs and gal not in dd.refs.values() and dd.tracked["E"] == sum(e.system == "E" for e in ephs)


def test_systems_are_checked():
    for bad in (("gps", "glonass"), ("gps", "gps"), ()):
        with pytest.raises(ParamError, match="systems"):
            DdParams(systems=bad)
    assert DdParams(systems=("beidou", "gps")).system_letters == ("G", "C")
    with pytest.raises(ConfigError) as e:
        from_dict({"gnss_dd": {"systems": ["gps", "galileo", "compass"]}})
    assert str(e.value) == ("<dict>: gnss_dd.systems: expected systems among gps, galileo, beidou, qzss, "
                            "got 'compass'")
    assert from_dict({"gnss_dd": {"systems": ["qzss", "gps"]}}).section("gnss_dd").system_letters == ("G", "J")


def test_phase_sigma_per_system(world_all):
    """sigma_phase_scale multiplies one system's phase sigmas (its rows and its reference), the
    other systems' covariance and everything else stay as they were."""
    store, ephs, amb_a, amb_b = world_all
    ea, eb = pair(ephs, WEEK, T0, R_ENU, amb_a=amb_a, amb_b=amb_b)
    d1 = DdBuilder(store, params()).build(ea, eb)
    d2 = DdBuilder(store, params(sigma_phase_scale={"beidou": 2.0})).build(ea, eb)
    c = np.array([q[0] == "C" for q in d1.svs])
    assert np.allclose(d2.cov_phase_cyc2[np.ix_(c, c)], 4.0 * d1.cov_phase_cyc2[np.ix_(c, c)], rtol=1e-12)
    assert np.array_equal(d2.cov_phase_cyc2[np.ix_(~c, ~c)], d1.cov_phase_cyc2[np.ix_(~c, ~c)])
    assert np.array_equal(d2.cov_code_m2, d1.cov_code_m2) and np.array_equal(d2.phase_cyc, d1.phase_cyc)
    for bad in ({"glonass": 2.0}, {"beidou": 0.0}, {"bds": 1.5}):
        with pytest.raises(ParamError, match="sigma_phase_scale"):
            DdParams(sigma_phase_scale=bad)
    assert from_dict({"gnss_dd": {"sigma_phase_scale": {"beidou": 1.7}}}).section("gnss_dd").sigma_phase_scale \
        == {"beidou": 1.7}


def test_engine_counts_observations_and_ephemerides_per_system(world_all):
    store, ephs, amb_a, amb_b = world_all
    eng = GnssEngine()
    for e in ephs:
        eng.on_frame(e)
    ea, eb = pair(ephs, WEEK, T0, R_ENU, amb_a=amb_a, amb_b=amb_b)
    (ev,) = eng.on_frame(_with_glonass(ea)) + eng.on_frame(_with_glonass(eb))
    st = eng.status()
    want = {n: sum(e.system == s for e in ephs) for n, s in (("gps", "G"), ("galileo", "E"), ("beidou", "C"),
                                                            ("qzss", "J"))}
    assert st["observations_by_system"]["a"] == {**want, "glonass": 2} == st["observations_by_system"]["b"]
    assert st["ephemerides_by_system"] == want
    assert ev.satellites_by_system == {s: sum(e.system == s for e in ephs) for s in "CEGJ"}
    assert ev.tracked_by_system["R"] == 2 and ev.n_sats == len(ephs)
