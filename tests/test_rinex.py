"""drivers.gnss.rinex: real Septentrio files against georinex / cssrlib (independent parsers),
RINEX 2 versions of the same records, LLI mapping, event records and corrupted input."""

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from drivers.gnss.rinex import RinexError, gps_time_from_calendar, read_nav, read_obs, ura_index_from_m
from analysis.shared_data import real_data

SEPT = str(real_data('septentrio_2rx_1m_static_matrtklib')) + '/'


@pytest.fixture(scope="module")
def base():
    return read_obs(SEPT + "base.obs", "a")


def test_gps_time():
    assert gps_time_from_calendar(1980, 1, 6, 0, 0, 0.0) == (0, 0.0)
    assert gps_time_from_calendar(2024, 6, 24, 8, 20, 0.0) == (2320, 116400.0)  # per rover_rtk.pos
    assert ura_index_from_m(2.0) == 0 and ura_index_from_m(2.5) == 1 and ura_index_from_m(1e5) == 15


def test_septentrio_pair_structure(base):
    rover = read_obs(SEPT + "rover.obs", "b")
    for obs in (base, rover):
        assert obs.version == 3.04 and obs.interval_s == 1.0
        assert len(obs.epochs) == 301 and sum(obs.rejected.values()) == 0
        assert obs.epochs[0].tow_s == 116400.0 and obs.epochs[-1].tow_s == 116700.0
        assert all(e.gps_week == 2320 for e in obs.epochs)
        assert all(11 <= e.count_by_system()["G"] <= 12 for e in obs.epochs)
        n = np.array([[e.count_by_system().get(s, 0) for s in "GECJR"] for e in obs.epochs])
        assert n.min(axis=0).tolist() >= [11, 8, 20, 3, 5] and n.sum(axis=1).min() >= 50
        assert obs.signals == {"G": ("1C",), "E": ("1C",), "C": ("2I",), "J": ("1C",), "R": ("1C",)}
        assert all({(s.system, s.signal) for s in e.sats} <= {("G", "1C"), ("E", "1C"), ("C", "2I"), ("J", "1C"),
                                                            ("R", "1C")} for e in obs.epochs)
        assert np.all(np.diff([e.t_rx_ns for e in obs.epochs]) == 1_000_000_000)
    assert base.approx_ecef_m == (-3817680.727, 3562839.5216, 3650159.2407)
    assert {e.receiver_id for e in base.epochs} == {"a"}
    g05 = base.epochs[0].sat("G05")          # first G05 line of base.obs, read by eye
    assert (g05.pseudorange_m, g05.carrier_phase_cyc, g05.doppler_hz, g05.cn0_dbhz) == (
        20437584.735, 107400233.901, 39.609, 47.031)
    assert g05.pr_valid and g05.cp_valid and not g05.slip and g05.half_cycle_resolved
    assert math.isnan(g05.lock_time_s)


@pytest.mark.filterwarnings("ignore::FutureWarning")
def test_values_equal_georinex(base):
    gr = pytest.importorskip("georinex")
    ds = gr.load(SEPT + "base.obs", use="G", meas=["C1C", "L1C", "D1C", "S1C"])
    svs = list(ds.sv.values)
    n = 0
    for k, ep in enumerate(base.epochs):
        gps = [s for s in ep.sats if s.system == "G"]
        seen = {s.sv for s in gps}
        want = {sv for sv in svs if any(np.isfinite(ds[v].values[k, svs.index(sv)])
                                        for v in ("C1C", "L1C", "D1C", "S1C"))}
        assert seen == want
        for s in gps:
            j = svs.index(s.sv)
            for var, mine in (("C1C", s.pseudorange_m), ("L1C", s.carrier_phase_cyc),
                              ("D1C", s.doppler_hz), ("S1C", s.cn0_dbhz)):
                ref = ds[var].values[k, j]
                assert (math.isnan(mine) and math.isnan(ref)) or mine == ref
                n += 1
    assert n > 4 * 3000


@pytest.mark.filterwarnings("ignore::FutureWarning")
def test_every_system_equals_georinex(base, tmp_path):
    """Galileo E1C, BeiDou B1I (C2I), QZSS L1C and GLONASS L1C of the first 30 epochs (a copy of
    the file cut after them: georinex takes ~10 s of CPU for the whole file) value for value."""
    gr = pytest.importorskip("georinex")
    lines = open(SEPT + "base.obs").read().splitlines(keepends=True)
    starts = [i for i, ln in enumerate(lines) if ln.startswith(">")]
    cut = tmp_path / "base30.obs"
    cut.write_text("".join(lines[:starts[30]]))
    ds = gr.load(cut, use=["E", "C", "J", "R"], meas=["C1C", "L1C", "D1C", "S1C", "C2I", "L2I", "D2I", "S2I"])
    svs = list(ds.sv.values)
    n = 0
    for k, ep in enumerate(base.epochs[:30]):
        others = [s for s in ep.sats if s.system != "G"]
        band = {"C": "2I"}
        want = {sv for sv in svs if any(np.isfinite(ds[t + band.get(sv[0], "1C")].values[k, svs.index(sv)])
                                        for t in "CLDS")}
        assert {s.sv for s in others} == want
        for s in others:
            j = svs.index(s.sv)
            for t, mine in (("C", s.pseudorange_m), ("L", s.carrier_phase_cyc), ("D", s.doppler_hz),
                            ("S", s.cn0_dbhz)):
                ref = ds[t + s.signal].values[k, j]
                assert (math.isnan(mine) and math.isnan(ref)) or mine == ref, (s.sv, t)
                n += 1
    assert n > 4 * 30 * 35
    assert base.glonass_k == {1: 1, 2: -4, 3: 5, 11: 0, 12: -1, 13: -2, 17: 4, 18: -3, 24: 2}
    r01 = base.epochs[0].sat("R01")
    assert r01.glonass_k == 1 and r01.signal == "1C"


def test_beidou_b1i_of_rinex_3_02_is_read_as_2i(tmp_path):
    """RINEX 3.02 names B1I C1I/L1I; 3.01 and 3.03+ C2I/L2I: one signal code, "2I", either way."""
    head = (_h("     3.02           OBSERVATION DATA    M", "RINEX VERSION / TYPE")
            + _h("C    2 C1I L1I", "SYS / # / OBS TYPES") + _h("E    4 C1X L1X C1C L1C", "SYS / # / OBS TYPES")
            + _h("", "END OF HEADER"))
    body = _epoch3(0, ["C06" + _obs_field(3.9e7) + _obs_field(2.0e8) + "\n",
                       "E11" + _obs_field(2.4e7) + _obs_field(1.3e8) + _obs_field(2.4e7 + 1) + _obs_field(1.3e8 + 1)
                       + "\n",
                       "E12" + _obs_field(2.4e7) + _obs_field(1.3e8) + " " * 32 + "\n"])
    p = tmp_path / "t302.obs"
    p.write_text(head + body)
    obs = read_obs(p)
    c06, e11, e12 = obs.epochs[0].sats
    assert (c06.sv, c06.signal, c06.carrier_phase_cyc) == ("C06", "2I", 2.0e8)
    assert (e11.signal, e11.carrier_phase_cyc) == ("1C", 1.3e8 + 1)                   # E1C preferred
    assert (e12.signal, e12.carrier_phase_cyc) == ("1X", 1.3e8)                       # E1C blank here
    assert obs.signals == {"C": ("2I",), "E": ("1C", "1X")}


def test_nav_equals_cssrlib():
    """Every GPS, Galileo (I/NAV), BeiDou and QZSS record of the mixed file field by field
    against cssrlib's reader; times in GPS time (cssrlib keeps BeiDou's toe in BDT, week
    and seconds: 14 s and 1356 weeks apart); GLONASS records and Galileo F/NAV are skipped
    and counted."""
    from cssrlib.gnss import Nav, sat2id, time2gpst
    from cssrlib.rinex import rnxdec
    nav = read_nav(SEPT + "base.nav")
    theirs = rnxdec().decode_nav(SEPT + "base.nav", Nav()).eph
    assert nav.rejected == 0 and nav.skipped == {"R": 19, "E F/NAV": 28}
    counts = {s: sum(e.system == s for e in nav.ephemerides) for s in "GECJ"}
    assert counts == {"G": 13, "E": 39, "C": 32, "J": 3}
    # the same records in file order (some Galileo ones repeat IODnav and toe with other BGDs)
    theirs = [x for x in theirs if sat2id(x.sat)[0] in "GCJ" or (sat2id(x.sat)[0] == "E" and x.code & 0b101)]
    assert len(theirs) == len(nav.ephemerides)
    for e, r in zip(nav.ephemerides, theirs):
        assert sat2id(r.sat) == e.sv and r.iode == e.iode and tuple(time2gpst(r.toe)) == (e.week, e.toe_s)
        week_c, toc_c = time2gpst(r.toc)
        pairs = [(e.af0_s, r.af0), (e.af1_sps, r.af1), (e.af2_sps2, r.af2), (e.crs_m, r.crs),
                 (e.delta_n_rps, r.deln), (e.m0_rad, r.M0), (e.cuc_rad, r.cuc), (e.e, r.e),
                 (e.cus_rad, r.cus), (e.sqrt_a_sqrtm ** 2, r.A), (e.cic_rad, r.cic),
                 (e.omega0_rad, r.OMG0), (e.cis_rad, r.cis), (e.i0_rad, r.i0), (e.crc_m, r.crc),
                 (e.omega_rad, r.omg), (e.omega_dot_rps, r.OMGd), (e.idot_rps, r.idot),
                 (e.tgd_s, r.tgd), (e.toc_s, toc_c + (week_c - e.week) * 604800.0)]
        if e.system in "GJ":
            pairs += [(e.week, r.week), (e.toe_s, r.toes), (e.iodc, r.iodc)]
        if e.system == "E":
            pairs += [(e.tgd2_s, r.tgd_b), (e.week, r.week), (e.toe_s, r.toes), (e.iodc, e.iode)]
        if e.system == "C":
            pairs += [(e.tgd2_s, r.tgd_b), (e.iodc, r.iodc), (e.toe_s, r.toes + 14.0), (e.week, r.week + 1356)]
        pairs.append((e.health & 0xEE if e.system == "J" else e.health, r.svh))
        for mine, ref in pairs:
            assert mine == pytest.approx(ref, rel=1e-12, abs=0), e.sv
    g15 = next(e for e in nav.ephemerides if e.sv == "G15")
    assert g15.toc_s == 122400.0 - 16.0                     # toc 09:59:44 in the file
    c01 = next(e for e in nav.ephemerides if e.sv == "C01")
    assert (c01.week, c01.toe_s, c01.toc_s) == (2320, 115214.0, 115214.0)   # 08:00 BDT = 08:00:14 GPST
    assert nav.iono.alpha == (1.8626e-08, 2.2352e-08, -1.1921e-07, -5.9605e-08)
    assert nav.iono.beta == (1.2902e05, 1.6384e05, -1.9661e05, -2.6214e05)


# ---- RINEX 2 and synthetic records -------------------------------------------------------

def _h(text, label):
    return f"{text:<60}{label:<20}\n"


NAV2 = (_h("     2.11           N: GPS NAV DATA", "RINEX VERSION / TYPE")
        + _h("    0.1863D-07  0.2235D-07 -0.1192D-06 -0.5960D-07", "ION ALPHA")
        + _h("    0.1290D+06  0.1638D+06 -0.1966D+06 -0.2621D+06", "ION BETA")
        + _h("", "END OF HEADER")
        + " 5 24  6 24 10  0  0.0-1.774230040610D-04-1.364242052659D-12 0.000000000000D+00\n"
        "    7.200000000000D+01-9.821875000000D+01 4.293035965037D-09 1.714815412488D+00\n"
        "   -5.291774868965D-06 5.927642923780D-03 1.830980181694D-06 5.153635631561D+03\n"
        "    1.224000000000D+05 3.352761268616D-08 2.520897825810D+00-5.774199962616D-08\n"
        "    9.719266524177D-01 3.536250000000D+02 1.273307347665D+00-8.275344701323D-09\n"
        "   -2.610823036973D-10 1.000000000000D+00 2.320000000000D+03 0.000000000000D+00\n"
        "    2.000000000000D+00 0.000000000000D+00-1.071020960808D-08 7.200000000000D+01\n"
        "    1.152180000000D+05 4.000000000000D+00\n")


def test_rinex2_nav_equals_rinex3_record(tmp_path):
    p = tmp_path / "t.24n"
    p.write_text(NAV2)
    v2 = read_nav(p)
    v3 = next(e for e in read_nav(SEPT + "base.nav").ephemerides if e.prn == 5)
    assert v2.rejected == 0 and v2.ephemerides == [v3]
    assert v2.iono.alpha[0] == 0.1863e-07


def _obs_field(v, lli=" ", ssi=" "):
    return (f"{v:14.3f}" if v is not None else " " * 14) + lli + ssi


OBS2_HEADER = (_h("     2.11           OBSERVATION DATA    G (GPS)", "RINEX VERSION / TYPE")
               + _h("TEST", "MARKER NAME")
               + _h("     6    C1    L1    D1    S1    P2    L2", "# / TYPES OF OBSERV")
               + _h("", "END OF HEADER"))


def test_rinex2_obs(tmp_path):
    sats = ["G05", "R07", "G11"]
    body = " 24  6 24  8 20  0.0000000  0  3" + "".join(sats) + "\n"
    for k, sv in enumerate(sats):
        rec = (_obs_field(2.0e7 + k) + _obs_field(1.0e8 + k, "1" if k == 2 else " ")
               + _obs_field(-100.0 * k) + _obs_field(45.0) + _obs_field(None) + "\n"
               + _obs_field(None) + "\n")
        body += rec
    body += " 24  6 24  8 20  1.0000000  4  1\n" + _h("event comment", "COMMENT")
    body += " 24  6 24  8 20  2.0000000  0  1G05\n" + _obs_field(2.0e7) + _obs_field(None) + "\n\n"
    p = tmp_path / "t.24o"
    p.write_text(OBS2_HEADER + body)
    obs = read_obs(p, "b")
    assert obs.marker == "TEST" and len(obs.epochs) == 2 and obs.rejected["event"] == 1
    e0, e1 = obs.epochs
    assert (e0.gps_week, e0.tow_s, e1.tow_s) == (2320, 116400.0, 116402.0)
    assert [s.prn for s in e0.sats] == [5, 11]
    g11 = e0.sat("G11")
    assert g11.pseudorange_m == 2.0e7 + 2 and g11.carrier_phase_cyc == 1.0e8 + 2 and g11.slip
    assert g11.doppler_hz == -200.0 and g11.cn0_dbhz == 45.0
    assert not e1.sats[0].cp_valid and e1.sats[0].pr_valid


OBS3_HEADER = (_h("     3.04           OBSERVATION DATA    M", "RINEX VERSION / TYPE")
               + _h("G    5 C1C L1C D1C S1C C2W", "SYS / # / OBS TYPES")
               + _h("E    2 C1C L1C", "SYS / # / OBS TYPES")
               + _h("", "END OF HEADER"))


def _epoch3(sec, recs, flag=0):
    return f"> 2024 06 24 08 20 {sec:10.7f}  {flag}{len(recs):3d}\n" + "".join(recs)


def _rec3(sv, pr, cp, lli=" "):
    return sv + _obs_field(pr) + _obs_field(cp, lli, "7") + _obs_field(-1.5) + _obs_field(40.0) + "\n"


def test_rinex3_lli_and_events(tmp_path):
    body = (_epoch3(0, [_rec3("G01", 2.1e7, 1.1e8, "1"), _rec3("E01", 2.3e7, 1.2e8),
                        _rec3("G02", 2.2e7, 1.2e8, "2"), _rec3("G03", 2.2e7, 1.2e8, "3")])
            + _epoch3(1, [_h("a comment", "COMMENT")], flag=4)
            + _epoch3(2, [_rec3("G01", 2.1e7, 1.1e8)], flag=1))
    p = tmp_path / "t.obs"
    p.write_text(OBS3_HEADER + body)
    obs = read_obs(p)
    assert [len(e.sats) for e in obs.epochs] == [4, 1] and obs.rejected["event"] == 1
    g1, g2, g3, e1 = obs.epochs[0].sats
    assert e1.sv == "E01" and e1.signal == "1C" and e1.pseudorange_m == 2.3e7
    assert g1.slip and g1.half_cycle_resolved
    assert not g2.slip and not g2.half_cycle_resolved
    assert g3.slip and not g3.half_cycle_resolved
    assert obs.epochs[1].clock_reset and obs.epochs[1].tow_s == 116402.0


def test_header_errors(tmp_path):
    p = tmp_path / "bad.obs"
    p.write_text("hello\n")
    with pytest.raises(RinexError, match="not a RINEX file"):
        read_obs(p)
    p.write_text(OBS3_HEADER.replace("END OF HEADER", "END OF HEADR"))
    with pytest.raises(RinexError, match="END OF HEADER"):
        read_obs(p)
    with pytest.raises(RinexError, match="cannot read"):
        read_obs(tmp_path / "missing.obs")
    with pytest.raises(RinexError, match="not an observation"):
        read_obs(SEPT + "base.nav")
    with pytest.raises(RinexError, match="navigation"):
        read_nav(SEPT + "base.obs")


GOOD3 = OBS3_HEADER + "".join(_epoch3(k, [_rec3("G01", 2.1e7 + k, 1.1e8 + k), _rec3("G02", 2.2e7, 1.2e8)])
                              for k in range(4))


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.data())
def test_fuzz_corrupted_obs_body(tmp_path, data):
    """Random damage to the first epoch: no exception escapes, later epochs are intact."""
    lines = GOOD3.splitlines(keepends=True)
    first_body = 4                                   # header is 4 lines; epoch 0 is lines 4..6
    k = data.draw(st.integers(first_body, first_body + 2))
    junk = data.draw(st.text(alphabet=st.characters(min_codepoint=32, max_codepoint=126), max_size=90))
    mode = data.draw(st.sampled_from(["replace", "insert", "truncate", "delete"]))
    if mode == "replace":
        lines[k] = junk + "\n"
    elif mode == "insert":
        lines.insert(k, junk + "\n")
    elif mode == "truncate":
        lines[k] = lines[k][:data.draw(st.integers(0, len(lines[k])))] + "\n"
    else:
        del lines[k]
    p = tmp_path / "f.obs"
    p.write_text("".join(lines))
    obs = read_obs(p)
    tows = [e.tow_s for e in obs.epochs]
    for t in (116401.0, 116402.0, 116403.0):
        assert t in tows
    last = obs.epochs[-1]
    assert last.tow_s == 116403.0 and [s.prn for s in last.sats] == [1, 2]
    assert last.sats[0].pseudorange_m == 2.1e7 + 3


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.integers(4, 11), st.text(alphabet="0123456789 .-+DEX", max_size=80))
def test_fuzz_corrupted_nav_record(tmp_path, k, junk):
    lines = (NAV2 + NAV2.split("END OF HEADER")[1].split("\n", 1)[1].replace(" 5 24", "11 24")).splitlines(keepends=True)
    lines[k] = junk + "\n"
    p = tmp_path / "f.24n"
    p.write_text("".join(lines))
    nav = read_nav(p)                                 # never raises for body damage
    assert 11 in [e.prn for e in nav.ephemerides]


def test_nav_week_goes_with_toe_across_the_week_boundary(tmp_path):
    """toc/toe Sunday 2024-06-30 00:00:00 = GPS week 2321, second 0 (week 2320 began Sunday
    2024-06-23: 2320 * 7 days after 1980-01-06). A writer that puts the week of transmission
    (2320, the upload was sent on Saturday) or the 10-bit week (2321 - 2048 = 273) must still
    give week 2321 with toe 0, not an orbit one week off."""
    lines = NAV2.splitlines()
    k = next(i for i, ln in enumerate(lines) if "END OF HEADER" in ln) + 1
    head, rec = "\n".join(lines[:k]) + "\n", lines[k:]
    rec[0] = " 5 24  6 30  0  0  0.0" + rec[0][22:]
    rec[3] = "    0.000000000000D+00" + rec[3][22:]                       # toe = 0 s
    for week_field in ("2.320000000000D+03", "2.321000000000D+03", "2.730000000000D+02"):
        line5 = rec[5][:41] + week_field.rjust(19) + rec[5][60:]
        p = tmp_path / "w.24n"
        p.write_text(head + "\n".join(rec[:5] + [line5] + rec[6:]) + "\n")
        nav = read_nav(p)
        assert nav.rejected == 0
        (e,) = nav.ephemerides
        assert (e.week, e.toe_s, e.toc_s) == (2321, 0.0, 0.0), week_field
