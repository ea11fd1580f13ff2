"""Simulated GPS observables: double differences against the truth baseline are integers plus
noise (checked with the project's own DD builder and fixed solution, core.gnss.dd and
core.gnss.fixed_baseline, not with the simulator's geometry), noise and multipath have their
configured statistics, the fixed static solution reproduces the paper's Table 4, and scripted
events (slips, signal loss, outages, half cycles, sampling offsets) do what they say."""

from __future__ import annotations

import math
import tomllib
from pathlib import Path

import numpy as np
import pytest

from core.constants import LAMBDA_L1_M
from core.geodesy import azimuth_elevation, geodetic_to_ecef
from core.gnss.orbit import sat_state, usable_health
from core.gnss.dd import DdBuilder, DdParams
from core.gnss.fixed_baseline import solve_fixed
from service.config import ConfigError
from sim.constellation import Constellation, gps_time_add
from sim.scenario import load_scenario
from sim.world import _Generator

REPO = Path(__file__).resolve().parent.parent


def _gen(duration_s=60.0, seed=1, **gnss):
    sc = load_scenario({"scenario": {"duration_s": duration_s, "seed": seed}, "gnss": gnss})
    return _Generator(sc, Path.cwd(), 0)


def _dd_series(gen, n_epochs):
    """(DdEpoch, EpochOutput, truth integers in the DdEpoch's order and reference) per epoch."""
    b = DdBuilder(gen.con.store, DdParams())
    for k in range(n_epochs):
        eo = gen.gnss.epoch(k)
        dd = b.build(eo.epochs["a"], eo.epochs["b"])
        if dd is None:
            continue
        tr = eo.truth
        n = np.array([truth_n(tr, q, m) for q, m in zip(dd.svs, dd.row_ref)], float)
        yield dd, eo, n


def truth_n(tr, sv, ref):
    """The true DD integer of sv against ref from the simulator's truth (its own references)."""
    n = tr.dd_cycles
    return (0 if sv == tr.refs[sv[0]] else n[sv]) - (0 if ref == tr.refs[ref[0]] else n[ref])


def test_dd_phase_minus_truth_baseline_is_integer_plus_noise():
    gen = _gen()
    frac, count = [], 0
    for dd, eo, n in _dd_series(gen, 61):
        res = dd.phase_cyc - dd.h_cyc_per_m @ eo.truth.baseline_enu_m          # eq. (1): = N + noise
        assert np.array_equal(np.round(res), n), (eo.truth.index, res, n)
        frac.extend(res - n)
        count += 1
    frac = np.array(frac)
    assert count == 61 and frac.size > 61 * 5
    assert 0.005 < np.std(frac) < 0.06                                        # mm-level noise, not zero


def test_fixed_static_solution_reproduces_table4():
    # the paper's static campaign: 15 min at 20 cm; Table 4: yaw sd 1.02 deg, pitch sd 3.60 deg
    gen = _gen(duration_s=900.0)
    yaw, pitch, length = [], [], []
    for dd, eo, n in _dd_series(gen, 901):
        f = solve_fixed(dd, n)                                                # eqs. (25), (26)
        yaw.append(f.yaw_rad)
        pitch.append(f.pitch_rad)
        length.append(f.length_m)
    yaw, pitch = np.degrees(np.unwrap(yaw)), np.degrees(pitch)
    print(f"\nfixed static solution, {len(yaw)} epochs: yaw {yaw.mean():.2f} +- {yaw.std():.2f} deg, "
          f"pitch {pitch.mean():.2f} +- {pitch.std():.2f} deg, length {np.mean(length) * 100:.2f} "
          f"+- {np.std(length) * 100:.2f} cm, max |yaw err| {np.max(np.abs(yaw - 6.53)):.2f} deg")
    assert len(yaw) == 901
    assert abs(yaw.mean() - 6.53) < 0.5
    assert 0.8 < yaw.std() < 1.3
    assert 2.4 < pitch.std() < 4.5
    assert abs(np.mean(length) - 0.20) < 0.005


QUIET = {"iono_scale": 0.0, "troposphere": False, "cn0_zenith_dbhz": 60.0, "cn0_sat_sd_db": 0.0,
         "dll_bandwidth_hz": 1e-4, "code_floor_m": 0.0}


def test_multipath_is_gauss_markov_with_the_configured_time_constant():
    # code minus carrier with no ionosphere and no code noise isolates the code multipath of
    # each satellite and antenna: P - lambda Phi = mp_code / sin(el) - lambda N (+ mm of phase noise)
    sigma, tau = 0.5, 30.0
    gen = _gen(duration_s=1800.0, noise={**QUIET, "multipath_code_m": sigma, "multipath_tau_s": tau,
                                         "multipath_phase_mm": 0.0})
    series: dict[tuple, list] = {}
    for k in range(1801):
        eo = gen.gnss.epoch(k)
        for r in "ab":
            for s in eo.epochs[r].sats:
                el = math.radians(eo.el_az_deg[r][s.sv][0])
                cmc = s.pseudorange_m - LAMBDA_L1_M * s.carrier_phase_cyc
                series.setdefault((r, s.sv), []).append((k, cmc * math.sin(el) / sigma))
    num = den = 0.0
    var = []
    for pts in series.values():
        k, x = np.array(pts).T
        if len(x) < 600 or np.any(np.diff(k) != 1):
            continue
        x = x - x.mean()                         # the ambiguity term is constant over the lock
        num += np.sum(x[1:] * x[:-1])
        den += np.sum(x * x)
        var.append(np.mean(x * x))
    rho1 = num / den
    tau_est = -1.0 / math.log(rho1)
    assert len(var) >= 12
    assert tau_est == pytest.approx(tau, rel=0.12)
    assert np.mean(var) == pytest.approx(1.0, rel=0.15)                      # unit variance after scaling


def test_phase_noise_matches_the_reported_sigmas():
    # no multipath: DD phase minus truth minus N, normalised by the sigmas the receivers report
    gen = _gen(duration_s=300.0, noise={"iono_scale": 0.0, "multipath_phase_mm": 0.0, "multipath_code_m": 0.0})
    z = []
    for dd, eo, n in _dd_series(gen, 301):
        sd = {r: {s.sv: s.cp_std_cyc for s in eo.epochs[r].sats} for r in "ab"}
        ref = dd.refs["G"]
        var_ref = sd["a"][ref] ** 2 + sd["b"][ref] ** 2
        res = dd.phase_cyc - dd.h_cyc_per_m @ eo.truth.baseline_enu_m - n
        for i, p in enumerate(dd.svs):
            z.append(res[i] / math.sqrt(sd["a"][p] ** 2 + sd["b"][p] ** 2 + var_ref))
    z = np.array(z)
    # DDs of one epoch share the reference satellite (correlation 1/2 at equal sigmas): the
    # standard deviation of all normalised residuals is still 1
    assert np.std(z) == pytest.approx(1.0, rel=0.05)


def test_scripted_slip_changes_the_truth_integer_and_restarts_lock():
    gen = _gen(slips=[{"t_s": 10.5, "receiver": "b", "prn": 18, "cycles": 7}])
    rows = [gen.gnss.epoch(k) for k in range(15)]
    before, after = rows[10], rows[11]
    ref = before.truth.refs["G"]
    assert ref != "G18" and after.truth.refs == {"G": ref}
    assert after.truth.dd_cycles["G18"] - before.truth.dd_cycles["G18"] == -7       # N_b grew by 7
    assert after.truth.slips["b"] == ["G18"]
    lt = {s.sv: s.lock_time_s for s in after.epochs["b"].sats}
    assert lt["G18"] < 0.01 and min(v for p, v in lt.items() if p != "G18") > 50.0
    # the phase really jumped by 7 cycles (beyond the noise)
    def sd(eo, sv):
        return {s.sv: s.carrier_phase_cyc for s in eo.epochs["a"].sats}[sv] - \
            {s.sv: s.carrier_phase_cyc for s in eo.epochs["b"].sats}[sv]
    jump = (sd(after, "G18") - sd(after, ref)) - (sd(before, "G18") - sd(before, ref))
    assert abs(jump + 7) < 0.2


def test_outage_and_single_signal_loss():
    gen = _gen(outages=[{"t_start_s": 4.5, "t_end_s": 7.5}],
               losses=[{"t_start_s": 12.0, "t_end_s": 20.0, "prns": [5], "receivers": "a"}],
               acquisition_s=2.0)
    rows = [gen.gnss.epoch(k) for k in range(25)]
    for k in range(5, 8):
        assert rows[k].truth.outage == {"a": True, "b": True}
        assert not rows[k].epochs["a"].sats and not rows[k].epochs["b"].sats
        assert rows[k].truth.refs == {}
    assert rows[8].truth.outage == {"a": True, "b": True}                    # reacquisition takes 2 s
    assert rows[10].truth.n_sats["a"] > 4
    assert all(5 not in [s.prn for s in rows[k].epochs["a"].sats] for k in range(12, 22))
    assert all(5 in [s.prn for s in rows[k].epochs["b"].sats] for k in range(12, 22))
    back = {s.prn: s for s in rows[22].epochs["a"].sats}[5]
    assert back.lock_time_s < 0.01 and back.slip


def test_half_cycle_ambiguity_until_resolved():
    gen = _gen(half_cycle_probability=1.0, half_cycle_resolve_s=4.0, acquisition_s=0.0,
               losses=[{"t_start_s": 3.0, "t_end_s": 4.0, "prns": [18], "receivers": "a"}])
    rows = [gen.gnss.epoch(k) for k in range(12)]
    s4 = {s.sv: s for s in rows[4].epochs["a"].sats}["G18"]
    assert not s4.half_cycle_resolved and rows[4].truth.half_dd.get("G18") == 0.5
    s9 = {s.sv: s for s in rows[9].epochs["a"].sats}["G18"]
    assert s9.half_cycle_resolved and "G18" not in rows[9].truth.half_dd
    assert rows[9].half_sub["a"]["G18"]                                       # u-blox subHalfCyc
    # the phase carried the half cycle and lost it at resolution
    def sd18(eo):
        a = {s.sv: s.carrier_phase_cyc for s in eo.epochs["a"].sats}
        b = {s.sv: s.carrier_phase_cyc for s in eo.epochs["b"].sats}
        ref = eo.truth.refs["G"]
        return (a["G18"] - b["G18"]) - (a[ref] - b[ref])
    d = sd18(rows[9]) - sd18(rows[7])
    assert abs(d + 0.5) < 0.1


def test_measurement_time_offset_moves_the_sampling_instant():
    base = [_gen(seed=3).gnss.epoch(k) for k in range(3)]
    off = [_gen(seed=3, b={"measurement_time_offset_s": 0.002}).gnss.epoch(k) for k in range(3)]
    for e0, e1 in zip(base, off):
        p0 = {s.prn: s for s in e0.epochs["b"].sats}
        for s in e1.epochs["b"].sats:
            # measured 2 ms earlier: range smaller by rho_dot * 2 ms = +Doppler * lambda * 2 ms
            expect = p0[s.prn].doppler_hz * LAMBDA_L1_M * 0.002
            assert s.pseudorange_m - p0[s.prn].pseudorange_m == pytest.approx(expect, abs=2e-3)
        assert e1.epochs["a"].sats == e0.epochs["a"].sats                       # receiver a untouched


def test_outage_scenario_drops_gnss_from_200_to_500_s():
    import tomllib
    data = tomllib.loads((REPO / "sim" / "scenarios" / "outage.toml").read_text())
    data.pop("source")
    gen = _Generator(load_scenario(data), Path.cwd(), 0)
    rows = [gen.gnss.epoch(k) for k in range(506)]
    n = [min(r.truth.n_sats.values()) for r in rows]
    assert min(n[:200]) >= 5 and max(n[201:500]) == 0 and n[505] >= 5


# ---- several systems ----------------------------------------------------------------------------

ALL = ["gps", "galileo", "beidou", "qzss"]


def test_every_system_flown_is_integer_plus_noise_on_its_own_wavelength():
    """GPS, Galileo E1, BeiDou B1I and QZSS L1: each DD (against the system's own reference) is
    the truth baseline over the row's wavelength plus the truth integer plus noise, BeiDou's on
    0.192 m; the GPS observables are those of the GPS-only scenario (streams per system)."""
    gen = _gen(duration_s=20.0, systems=ALL)
    count = 0
    for dd, eo, n in _dd_series(gen, 21):
        assert set(dd.refs) == {"G", "E", "C", "J"} and dd.n >= 30
        res = dd.phase_cyc - dd.h_cyc_per_m @ eo.truth.baseline_enu_m
        assert np.array_equal(np.round(res), n), (eo.truth.index, res - n)
        assert np.std(res - n) < 0.06
        lam = {q[0]: w for q, w in zip(dd.svs, dd.wavelength_m)}
        assert lam["C"] == pytest.approx(0.192039486, abs=1e-9) and lam["G"] == LAMBDA_L1_M
        count += 1
    assert count == 21
    e_all = _gen(duration_s=5.0, systems=ALL).gnss.epoch(0)
    e_gps = _gen(duration_s=5.0).gnss.epoch(0)
    for r in "ab":
        assert tuple(s for s in e_all.epochs[r].sats if s.system == "G") == e_gps.epochs[r].sats
        assert {s.signal for s in e_all.epochs[r].sats if s.system == "C"} == {"2I"}


def test_systems_and_events_of_other_systems_are_checked():
    with pytest.raises(ConfigError, match="gnss.systems"):
        load_scenario({"gnss": {"systems": ["gps", "glonass"]}})
    with pytest.raises(ConfigError, match="prn"):
        load_scenario({"gnss": {"slips": [{"t_s": 1.0, "receiver": "a", "prn": 40, "system": "galileo"}]}})
    gen = _gen(systems=ALL, slips=[{"t_s": 5.5, "receiver": "b", "prn": 6, "system": "beidou", "cycles": 3}])
    rows = [gen.gnss.epoch(k) for k in range(8)]
    assert rows[6].truth.slips["b"] == ["C06"]
    assert rows[6].truth.dd_cycles["C06"] - rows[5].truth.dd_cycles["C06"] == -3


def test_shipped_navigation_file_covers_every_shipped_scenario_with_every_system():
    """sim/data/mixed_2024_06_24.nav (sim/data/SOURCE.txt): for every shipped scenario that flies
    GNSS, flown with all four systems, at every minute of its duration every satellite above the
    scenario's mask (placed by any of its ephemerides; the unhealthy ones, which no receiver
    uses, left out) has an ephemeris in its fit window, and
    each system has enough satellites for double differences (GPS, Galileo, BeiDou >= 4, QZSS >= 2)."""
    flown = 0
    for path in sorted((REPO / "sim" / "scenarios").glob("*.toml")):
        data = tomllib.loads(path.read_text())
        if data.pop("source", "world") != "world":
            continue                                    # an IMU-only scenario (no sky)
        data.setdefault("gnss", {})["systems"] = ALL
        sc = load_scenario(data)
        assert sc.sky.nav_file in (None, "")            # the shipped file
        con = Constellation.from_file(None, systems=("G", "E", "C", "J"))
        any_eph = {e.sv: e for e in con.ephemerides if usable_health(e)}
        week0, tow0 = sc.scenario.start_week_tow()
        rx = geodetic_to_ecef(*sc.site.llh())
        mask = math.radians(sc.sky.elevation_mask_deg)
        for dt in range(0, int(sc.scenario.duration_s) + 60, 60):
            week, tow = gps_time_add(week0, tow0, min(dt, sc.scenario.duration_s))
            count = dict.fromkeys("GECJ", 0)
            for sv, e in any_eph.items():
                _, el = azimuth_elevation(sat_state(e, week, tow).pos_m, rx)
                if el >= mask:
                    assert con.ephemeris(sv, week, tow) is not None, (path.name, dt, sv)
                    count[sv[0]] += 1
            assert min(count["G"], count["E"], count["C"]) >= 4 and count["J"] >= 2, (path.name, dt, count)
        flown += 1
    assert flown >= 3                                   # paper-static, paper-dynamic, outage
