"""core.gnss.spp: real Septentrio base against its published position, atmosphere models against
cssrlib (RTKLIB-derived, independent), and a synthetic epoch with known answer."""

import dataclasses
import math

import numpy as np
import pytest

from core.constants import C_MPS
from core.frames import GnssEpoch, KlobucharIono, SatObservation
from core.geodesy import ecef_to_enu, geodetic_to_ecef
from core.gnss.orbit import EphemerisStore
from core.gnss.spp import (SppParams, klobuchar_delay_m, receiver_clock, saastamoinen_delay_m, spp)
from core.params import ParamError
from drivers.gnss.rinex import read_nav, read_obs
from gnss_synth import obs_at
from analysis.shared_data import real_data

SEPT = str(real_data('septentrio_2rx_1m_static_matrtklib')) + '/'


def _llh_file(name):
    lat, lon, h = map(float, open(SEPT + name).read().split())
    return geodetic_to_ecef(math.radians(lat), math.radians(lon), h)


@pytest.fixture(scope="module")
def store():
    return read_nav(SEPT + "base.nav").ephemeris_store()


def test_base_within_10m_every_epoch(store):
    truth = _llh_file("base_position.txt")
    errs, nsat = [], []
    for ep in read_obs(SEPT + "base.obs", "a", "G").epochs:
        sol = spp(ep, store)
        assert sol.ok, sol.reason
        errs.append(ecef_to_enu(sol.pos_ecef_m, truth))
        nsat.append(len(sol.svs))
    errs = np.array(errs)
    d3 = np.linalg.norm(errs, axis=1)
    assert len(d3) == 301 and d3.max() < 10.0
    assert np.linalg.norm(errs[:, :2], axis=1).max() < 5.0
    assert min(nsat) >= 8


def test_base_with_every_system(store):
    """The base's four-system solution (GPS, Galileo, BeiDou, QZSS, 36-37 satellites above 10 deg, a clock each)
    against its published position, every 10th epoch; GLONASS observations are not used."""
    truth = _llh_file("base_position.txt")
    for ep in read_obs(SEPT + "base.obs", "a").epochs[::10]:
        sol = spp(ep, store)
        assert sol.ok and {q[0] for q in sol.svs} == set("GECJ") and len(sol.svs) >= 35
        assert np.linalg.norm(ecef_to_enu(sol.pos_ecef_m, truth)) < 4.0    # GPS alone: up to 4.8 m
        assert set(sol.clocks_m) == set("GECJ") and abs(sol.clocks_m["E"] - sol.clocks_m["G"]) < 30.0


def test_rover_and_clock_only_solution(store):
    truth = _llh_file("rover_position.txt")
    for ep in read_obs(SEPT + "rover.obs", "b").epochs[::30]:
        sol = spp(ep, store)
        assert np.linalg.norm(sol.pos_ecef_m - truth) < 10.0
        clk, n = receiver_clock(ep, store, truth)
        assert n >= 8 and abs(clk - sol.clock_bias_m) < 5.0      # clock at the true position
        assert abs(sol.clock_bias_s) < 1e-3                     # Septentrio keeps |dt| < 1 ms


def test_klobuchar_matches_cssrlib(store):
    from cssrlib.gnss import gpst2time
    from cssrlib.pntpos import ionKlobuchar
    rng = np.random.default_rng(3)
    ion = np.array([store.iono.alpha, store.iono.beta])
    for _ in range(300):
        lat, lon = rng.uniform(-1.4, 1.4), rng.uniform(-math.pi, math.pi)
        az, el = rng.uniform(0, 2 * math.pi), rng.uniform(0.05, math.pi / 2)
        tow = rng.uniform(0, 604800)
        ref = ionKlobuchar(gpst2time(2320, tow), np.array([lat, lon, 100.0]), az, el, ion)
        assert klobuchar_delay_m(store.iono, lat, lon, az, el, tow) == pytest.approx(ref, rel=1e-9, abs=1e-9)


def test_klobuchar_night_floor_and_zenith():
    iono = KlobucharIono((1e-8, 0.0, 0.0, 0.0), (72000.0, 0.0, 0.0, 0.0))
    # local midnight at lon 0: only the 5 ns night term, times the obliquity factor
    d = klobuchar_delay_m(iono, 0.0, 0.0, 0.0, math.pi / 2, 0.0)
    assert d == pytest.approx(C_MPS * 5e-9 * (1 + 16 * (0.53 - 0.5) ** 3), rel=1e-12)


def test_saastamoinen_matches_cssrlib():
    from cssrlib.gnss import tropmodelSaast
    for h in (0.0, 105.0, 1600.0, 4000.0):
        for el_deg in (5, 15, 45, 90):
            el = math.radians(el_deg)
            hs, wet, z = tropmodelSaast(None, np.array([0.61, 2.39, h]), el)
            assert saastamoinen_delay_m(0.61, h, el) == pytest.approx((hs + wet) / math.cos(z), rel=1e-12)
    assert 2.2 < saastamoinen_delay_m(0.61, 0.0, math.pi / 2) < 2.5            # ~2.3 m zenith
    assert saastamoinen_delay_m(0.61, 0.0, -0.1) == 0.0


def _synthetic(store, truth, week, tow, dt_r, systems="G", isb_s=None):
    """Error-free pseudoranges (gnss_synth.obs_at, independent of spp) of every satellite of the
    store's systems valid at tow; ``isb_s``: system -> extra receiver clock offset of that system."""
    sats = []
    for sv in store.svs():
        e = store.select(sv, week, tow)
        if e is None or e.system not in systems:
            continue
        pr, _ = obs_at(e, week, tow, truth, dt_r + (isb_s or {}).get(e.system, 0.0))
        sats.append(SatObservation(prn=e.prn, system=e.system, signal="2I" if e.system == "C" else "1C",
                                   pseudorange_m=pr))
    return GnssEpoch("x", week, tow + dt_r, 0, tuple(sats))


def test_synthetic_epoch_exact(store):
    """Error-free pseudoranges built independently of spp (gnss_synth.obs_at): recovered to < 1 mm
    and < 1e-12 s."""
    truth = geodetic_to_ecef(0.62, 2.38, 250.0)
    week, tow, dt_r = 2320, 116500.0, -2.5e-4
    ep = _synthetic(store, truth, week, tow, dt_r)
    sats = ep.sats
    p = SppParams(use_ionosphere=False, use_troposphere=False, elevation_mask_deg=-5.0)
    sol = spp(ep, store, p)
    assert sol.ok and len(sol.svs) >= 5
    assert np.linalg.norm(sol.pos_ecef_m - truth) < 1e-3
    assert sol.clock_bias_s == pytest.approx(dt_r, abs=1e-12)
    # a gross error on one satellite is excluded
    bad = list(sats)
    bad[0] = dataclasses.replace(bad[0], pseudorange_m=bad[0].pseudorange_m + 300.0)
    sol2 = spp(GnssEpoch("x", week, tow + dt_r, 0, tuple(bad)), store, p)
    assert len(sol.svs) > 5
    assert sol2.excluded == (bad[0].sv,) and np.linalg.norm(sol2.pos_ecef_m - truth) < 1e-3


def test_one_clock_per_system(store):
    """GPS, Galileo, BeiDou and QZSS with a different receiver clock offset each (inter-system
    biases of 30-900 ns): position < 1 mm, each clock to 1e-12 s; a system that loses all its
    satellites to the mask loses its clock term, the solution goes on; ``systems`` restricts."""
    truth = geodetic_to_ecef(0.62, 2.38, 250.0)
    week, tow, dt_r = 2320, 116500.0, -2.5e-4
    isb = {"E": 3.0e-8, "C": -9.0e-7, "J": 1.2e-7}
    ep = _synthetic(store, truth, week, tow, dt_r, "GECJ", isb)
    p = SppParams(use_ionosphere=False, use_troposphere=False, elevation_mask_deg=-5.0)
    sol = spp(ep, store, p)
    assert sol.ok and {q[0] for q in sol.svs} == set("GECJ") and len(sol.svs) >= 30
    assert np.linalg.norm(sol.pos_ecef_m - truth) < 1e-3 and sol.clock_system == "G"
    for s, off in dict(isb, G=0.0).items():
        assert sol.clocks_m[s] / C_MPS == pytest.approx(dt_r + off, abs=1e-12)
        clk, n = receiver_clock(ep, store, truth, p, system=s)
        assert clk / C_MPS == pytest.approx(dt_r + off, abs=1e-12) and n >= 1
    assert sol.cov_m2.shape == (7, 7)
    only = spp(ep, store, p, systems=("E", "C"))
    assert {q[0] for q in only.svs} == {"E", "C"} and only.clock_system == "E"
    assert only.clocks_m["E"] / C_MPS == pytest.approx(dt_r + isb["E"], abs=1e-12)
    # only Galileo satellites below a 10 deg mask: Galileo's clock term goes, the rest solves
    low_gal = [o for o in ep.sats if o.system != "E" or sol.el_rad[o.sv] < math.radians(5.0)]
    assert sum(o.system == "E" for o in low_gal) >= 3
    high = spp(dataclasses.replace(ep, sats=tuple(low_gal)), store, dataclasses.replace(p, elevation_mask_deg=10.0))
    assert high.ok and np.linalg.norm(high.pos_ecef_m - truth) < 1e-3
    assert set(high.clocks_m) == {"G", "C", "J"} and high.cov_m2.shape == (6, 6)


def test_failures_are_reported(store):
    ep = read_obs(SEPT + "base.obs", "a").epochs[0]
    few = dataclasses.replace(ep, sats=ep.sats[:3])
    sol = spp(few, store)
    assert not sol.ok and "need 4" in sol.reason
    sol = spp(ep, EphemerisStore())
    assert not sol.ok
    assert not spp(ep, store, SppParams(elevation_mask_deg=59.0)).ok
    with pytest.raises(ParamError):
        SppParams(sigma_code_m=0.0)


UBX_LOG = str(real_data('ubx_f9p_single_walk_rtklibexplorer', 'gnss_1730.ubx'))


def test_ublox_walk_agrees_with_nav_pvt():
    """SPP of the u-blox walk log (drivers.gnss.ubx frames) against the receiver's own NAV-PVT.

    Only 4 GPS satellites (10, 23, 27, 32) have a complete LNAV ephemeris in the 134 s log and
    the log carries no Klobuchar page, so the solution is exactly determined (no redundancy, no
    ionosphere): NAV-PVT (RTK-fixed per gnss_1730_sf.pos) is met to 10-14 m, not 10 m
    (docs/gnss-core.md). The bound here is what 4 satellites without ionosphere allow."""
    from core.frames import KeplerEphemeris, ReceiverPosition
    from drivers.gnss.ubx import UbxParser
    parser = UbxParser("a")
    data = open(UBX_LOG, "rb").read()
    frames = []
    for k in range(0, len(data), 4096):
        frames += parser.feed(data[k:k + 4096])
    epochs = [f for f in frames if isinstance(f, GnssEpoch)]
    pvts = {round(f.tow_s, 2): f for f in frames if isinstance(f, ReceiverPosition)}
    store = EphemerisStore()
    for f in frames:
        if isinstance(f, KeplerEphemeris):
            store.add(f)
    # the log's Galileo I/NAV and BeiDou D1/B-CNAV1 ephemerides too (healthy ones)
    assert [sv for sv in store.svs() if sv[0] == "G"] == ["G10", "G23", "G27", "G32"]
    assert len([sv for sv in store.svs() if sv[0] == "E"]) == 6 and len([sv for sv in store.svs() if sv[0] == "C"]) == 8
    errs = []
    for ep in epochs:
        sol = spp(ep, store, systems="G")
        pvt = pvts.get(round(ep.tow_s, 2)) or pvts.get(round(ep.tow_s + 0.002, 2))
        if not sol.ok:
            assert "need 4" in sol.reason                        # a satellite of the four lost
            continue
        errs.append(np.linalg.norm(sol.pos_ecef_m - np.array(pvt.ecef_m)))
    errs = np.array(errs)
    assert len(errs) >= 520
    assert np.median(errs) < 12.0 and errs.max() < 15.0
    # GPS, Galileo E1 C and BeiDou B1C together: about 16 satellites, every epoch solved; still no
    # ionosphere model, so the median stays near 11 m
    errs = []
    for ep in epochs:
        sol = spp(ep, store)
        pvt = pvts.get(round(ep.tow_s, 2)) or pvts.get(round(ep.tow_s + 0.002, 2))
        assert sol.ok and len(sol.svs) >= 10
        errs.append(np.linalg.norm(sol.pos_ecef_m - np.array(pvt.ecef_m)))
    assert len(errs) == 536 and np.median(errs) < 12.0 and max(errs) < 20.0
