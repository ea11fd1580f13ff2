"""The UBX parser with every system: RAWX signal mapping (u-blox 9 sigIds, u-blox 8 by gnssId),
GLONASS channels against the real navigation file, SFRBX dispatch per message, QZSS LNAV from
the real file's records, the emitted-systems filter and the per-system counters."""

from __future__ import annotations

import dataclasses
import math

import pytest
from cssrlib.gnss import prn2sat, time2gpst, uGNSS
from cssrlib.rawnav import RawNav

from core.frames import GnssEpoch, KeplerEphemeris, SatObservation
from drivers.gnss import beidou_d1d2, galileo_inav, lnav, ubx
from drivers.gnss.rinex import read_nav
from analysis.shared_data import real_data
from tests.real_nav import DATA, be32, real_sfrbx

NAV = real_data("septentrio_2rx_1m_static_matrtklib", "base.nav")
TINY = DATA.parent / "ubx_tiny_pyubx2_rawx" / "pygpsdata-RXMRAWX.log"


def _meas(gnss, sv, sig, freq=0, **kw):
    base = dict(pr_m=2.2e7 + sv, cp_cyc=1.15e8, do_hz=-1000.0, gnss_id=gnss, sv_id=sv, sig_id=sig,
                freq_id=freq, locktime_ms=5000, cno_dbhz=40, pr_std=4, cp_std=2, do_std=5, trk_stat=0x07)
    base.update(kw)
    return ubx.RawxMeas(**base)


def _epoch(*meas, version=1, **parser_kw):
    frame = ubx.encode_rawx(ubx.RawxRaw(100.0, 2381, 18, 1, version, tuple(meas)))
    p = ubx.UbxParser("a", **parser_kw)
    return p.feed(frame)[0], p.counters


def test_u_blox_9_signals_map_to_the_rinex_codes_one_per_satellite():
    ep, c = _epoch(_meas(0, 5, 0), _meas(0, 5, 3),                       # GPS L1 C/A, L2 CL (dropped)
                   _meas(2, 11, 1), _meas(2, 11, 0),                     # E11 E1 B then C: C preferred
                   _meas(3, 3, 1), _meas(3, 30, 5), _meas(3, 30, 0),     # C03 B1I D2; C30 B1C then B1I
                   _meas(3, 40, 6), _meas(5, 2, 0), _meas(5, 2, 1),      # C40 B1C data; J02 L1 C/A, L1S
                   _meas(6, 9, 0, freq=2), _meas(6, 255, 0, freq=7),     # R09 k = -5; unknown slot
                   _meas(6, 10, 0, freq=14), _meas(1, 133, 0), _meas(7, 2, 0))   # bad channel, SBAS, NavIC
    got = [(s.sv, s.signal, s.glonass_k) for s in ep.sats]
    assert got == [("G05", "1C", None), ("E11", "1C", None), ("C03", "2I", None), ("C30", "2I", None),
                   ("C40", "1D", None), ("J02", "1C", None), ("R09", "1C", -5)]
    assert ep.sat("E11").pseudorange_m == 2.2e7 + 11
    assert (c["obs_gps"], c["obs_galileo"], c["obs_beidou"], c["obs_qzss"], c["obs_glonass"]) == (1, 1, 3, 1, 1)
    assert c["glonass_unknown"] == 2 and c["other_signals"] == 15 - 7


def test_u_blox_8_rawx_has_no_sig_id_the_signal_follows_from_the_system():
    ep, _ = _epoch(_meas(0, 5, 0), _meas(2, 11, 0), _meas(3, 7, 0), _meas(5, 1, 0), _meas(6, 3, 0, freq=12),
                   version=0)
    assert [(s.sv, s.signal, s.glonass_k) for s in ep.sats] == [
        ("G05", "1C", None), ("E11", "1X", None), ("C07", "2I", None), ("J01", "1C", None), ("R03", "1C", 5)]


def test_emitted_systems_filter_observations_but_all_are_counted():
    ep, c = _epoch(_meas(0, 5, 0), _meas(2, 11, 0), _meas(3, 30, 5), systems=("G", "C"))
    assert [s.sv for s in ep.sats] == ["G05", "C30"] and c["obs_galileo"] == 1
    with pytest.raises(ValueError):
        ubx.UbxParser("a", systems=("G", "X"))
    assert ubx.parser("a").systems == frozenset(ubx.ALL_SYSTEMS) == frozenset("GECJR")


def test_glonass_channels_equal_the_real_navigation_files():
    """The pyubx2 sample log's GLONASS freqId - 7 against the frequency numbers of the real
    Septentrio navigation file, for the slots in both (channels belong to slots for years)."""
    if not NAV.exists():
        pytest.skip("shared real data not on this machine")
    ours = {s.sv: s.glonass_k for e in ubx.UbxParser("a").feed(TINY.read_bytes()) for s in e.sats if s.system == "R"}
    rinex = {}
    lines = NAV.read_text().splitlines()
    for i, line in enumerate(lines):
        if line.startswith("R") and line[1:3].isdigit() and line[3] == " ":
            rinex[line[:3]] = int(float(lines[i + 2][61:80].replace("D", "E")))
    common = sorted(set(ours) & set(rinex))
    assert len(common) >= 6
    assert {sv: ours[sv] for sv in common} == {sv: rinex[sv] for sv in common}


def test_epoch_with_every_system_round_trips_through_rawx():
    sats = (SatObservation(prn=3, pseudorange_m=2.0e7, carrier_phase_cyc=1.05e8, doppler_hz=-12.5, cn0_dbhz=40.0,
                           lock_time_s=3.0, pr_std_m=0.16, cp_std_cyc=0.008, doppler_std_hz=0.064),
            SatObservation(prn=11, pseudorange_m=2.3e7, carrier_phase_cyc=1.2e8, doppler_hz=100.25, cn0_dbhz=38.0,
                           lock_time_s=1.0, pr_std_m=0.32, cp_std_cyc=0.012, doppler_std_hz=0.128, system="E"),
            SatObservation(prn=2, pseudorange_m=3.7e7, carrier_phase_cyc=1.9e8, doppler_hz=1.5, cn0_dbhz=41.0,
                           lock_time_s=2.0, pr_std_m=0.64, cp_std_cyc=0.016, doppler_std_hz=0.256, system="C",
                           signal="2I"),
            SatObservation(prn=30, pseudorange_m=2.2e7, carrier_phase_cyc=1.16e8, doppler_hz=-3.5, cn0_dbhz=44.0,
                           lock_time_s=2.0, pr_std_m=0.64, cp_std_cyc=0.016, doppler_std_hz=0.256, system="C",
                           signal="1P"),
            SatObservation(prn=1, pseudorange_m=3.8e7, carrier_phase_cyc=2.0e8, doppler_hz=7.0, cn0_dbhz=35.0,
                           lock_time_s=9.0, pr_std_m=1.28, cp_std_cyc=0.02, doppler_std_hz=0.512, system="J"),
            SatObservation(prn=9, pseudorange_m=2.1e7, carrier_phase_cyc=1.12e8, doppler_hz=-70.0, cn0_dbhz=39.0,
                           lock_time_s=4.0, pr_std_m=0.16, cp_std_cyc=0.004, doppler_std_hz=0.064, system="R",
                           glonass_k=-7))
    raw = ubx.rawx_from_epoch(GnssEpoch("a", 2381, 408640.0, 0, sats))
    assert [(m.gnss_id, m.sig_id, m.freq_id) for m in raw.meas] == [(0, 0, 0), (2, 0, 0), (3, 1, 0), (3, 5, 0),
                                                                    (5, 0, 0), (6, 0, 0)]
    got = ubx.UbxParser("a").feed(ubx.encode_rawx(raw))[0]
    for a, b in zip(got.sats, sats):
        for f in dataclasses.fields(SatObservation):
            x, y = getattr(a, f.name), getattr(b, f.name)
            assert x == pytest.approx(y, rel=1e-12, nan_ok=True) if isinstance(y, float) else x == y, f.name
    with pytest.raises(ValueError):
        ubx.rawx_from_epoch(GnssEpoch("a", 2381, 0.0, 0, (SatObservation(prn=1, system="G", signal="2W"),)))


def _sfrbx(gnss, sv, sig, words):
    return ubx.encode_sfrbx(ubx.SfrbxRaw(gnss, sv, sig, 0, 1, 2, tuple(words)))


def test_sfrbx_dispatch_per_message_and_u_blox_8_sig_id_zero():
    """Each (gnssId, sigId) goes to its decoder; u-blox 8 (sigId 0) Galileo pages and BeiDou
    subframes are read as I/NAV and D1/D2; F/NAV, E6, B-CNAV2, SBAS, GLONASS and wrong word
    counts are counted, not decoded."""
    gal = [(2, 7, 1, f.words) for f in real_sfrbx(2, 1) if f.sv_id == 7]
    bds = [(3, 21, 4, f.words) for f in real_sfrbx(3, 4) if f.sv_id == 21]
    m8 = [(g, sv, 0, w) for g, sv, _, w in gal + bds]
    for stream in (gal + bds, m8):
        p = ubx.UbxParser("a")
        out = p.feed(b"".join(_sfrbx(*x) for x in stream))
        assert sorted(e.sv for e in out) == ["C21", "E07"]
        assert (p.counters["sfrbx_galileo_inav"], p.counters["sfrbx_beidou_d1d2"]) == (len(gal), len(bds))
    others = [_sfrbx(2, 7, 3, [0] * 8), _sfrbx(2, 7, 8, [0] * 16), _sfrbx(3, 21, 8, [0] * 9), _sfrbx(1, 133, 0, [0] * 8),
              _sfrbx(6, 3, 0, [0] * 4), _sfrbx(2, 7, 1, [0] * 10), _sfrbx(3, 70, 4, [0] * 10)]
    p = ubx.UbxParser("a")
    assert p.feed(b"".join(others)) == [] and p.counters["sfrbx_other"] == len(others) == p.counters["frames"]
    p = ubx.UbxParser("a", systems=("G",))
    assert p.feed(b"".join(_sfrbx(*x) for x in gal)) == []
    assert p.counters["sfrbx_not_emitted"] == len(gal) and p.counters["inav_pages"] == 0


def test_real_log_ephemerides_per_system_from_the_parser():
    data = (DATA / "gnss_1730_gal_bds_sfrbx.ubx").read_bytes() + (DATA / "gnss_1730_gps_l1_sfrbx.ubx").read_bytes()
    p = ubx.UbxParser("a", week_hint=2381)
    ephs = [f for f in p.feed(data) if isinstance(f, KeplerEphemeris)]
    by = {s: sorted(e.prn for e in ephs if e.system == s) for s in "GEC"}
    assert by == {"G": [10, 23, 27, 32], "E": [7, 8, 13, 14, 26, 29, 33],
                  "C": sorted([11, 21, 22, 34, 42, 43, 44, 50] + [21, 22, 34, 36, 42, 43, 44, 50])}
    c = p.counters
    assert (c["ephemerides_gps"], c["ephemerides_galileo"], c["ephemerides_beidou"]) == (4, 7, 16)
    assert c["ephemerides"] == 27 and c["inav_crc"] == c["bds_parity"] == c["cnav1_crc"] == 0


@pytest.mark.skipif(not NAV.exists(), reason="shared real data not on this machine")
def test_qzss_lnav_from_the_real_files_records():
    """The QZSS records of the real mixed file (J02, J03, J07: LNAV, health 1 as QZSS sends it)
    as SFRBX gnssId 5: the parser gives them back on the LNAV grid as system J, and cssrlib's
    LNAV decoder reads the same words to the same values."""
    recs = [e for e in read_nav(NAV).ephemerides if e.system == "J"]
    assert sorted(e.prn for e in recs) == [2, 3, 7] and all(e.health == 1 for e in recs)
    for rec in recs:
        tow = rec.toe_s - rec.toe_s % 30 - 600.0
        words = lnav.encode_subframes(rec, tow)
        p = ubx.UbxParser("a", week_hint=rec.week)
        out = [f for f in p.feed(b"".join(_sfrbx(5, rec.prn, 0, w) for w in words)) if isinstance(f, KeplerEphemeris)]
        assert len(out) == 1 and out[0].sv == rec.sv and p.counters["qzss_lnav_subframes"] == 3
        for f in dataclasses.fields(KeplerEphemeris):
            a, b = getattr(out[0], f.name), getattr(rec, f.name)
            assert a == pytest.approx(b, rel=2e-11, abs=1e-19) if isinstance(b, float) else a == b, (rec.sv, f.name)
        nav, theirs = RawNav(), None
        for w in words:
            theirs = nav.decode_gps_lnav(rec.week, None, prn2sat(uGNSS.QZS, 192 + rec.prn), be32(w)) or theirs
        assert (out[0].week, out[0].toe_s) == time2gpst(theirs.toe)
        assert (out[0].sqrt_a_sqrtm ** 2, out[0].m0_rad, out[0].af0_s) == pytest.approx(
            (theirs.A, theirs.M0, theirs.af0), rel=1e-15)


def test_a_wrong_navigation_bit_is_counted_per_message():
    gal = [f.words for f in real_sfrbx(2, 1) if f.sv_id == 7]
    bad = list(gal[0])
    bad[2] ^= 1 << 7
    d1 = [f.words for f in real_sfrbx(3, 4) if f.sv_id == 21]
    bad_d1 = list(d1[0])
    bad_d1[4] ^= 1 << 20
    p = ubx.UbxParser("a")
    p.feed(_sfrbx(2, 7, 1, bad) + _sfrbx(3, 21, 4, bad_d1))
    assert (p.counters["inav_crc"], p.counters["bds_parity"]) == (1, 1)
    assert math.isfinite(galileo_inav.PAGE_BITS) and beidou_d1d2.WORDS == 10
