"""GPS LNAV subframes <-> ephemerides, checked against real receiver words and cssrlib."""

from __future__ import annotations

import dataclasses
import math
import struct
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from core.constants import C_MPS, PI_GPS
from core.frames import GnssEpoch, KeplerEphemeris, ReceiverPosition
from drivers.gnss import lnav
from drivers.gnss.ubx import UbxParser, decode_sfrbx

DATA = Path(__file__).parent / "data" / "ubx_f9p_walk"
RX_WEEK = 2381


def real_subframes() -> list[tuple[int, list[int]]]:
    """(prn, 10 dwrds) of the 80 real GPS L1 C/A subframes, in file order."""
    raw = (DATA / "gnss_1730_gps_l1_sfrbx.ubx").read_bytes()
    out = []
    for k in range(0, len(raw), 56):
        frame = raw[k:k + 56]
        assert frame[:4] == b"\xb5\x62\x02\x13"
        sf = decode_sfrbx(frame[6:-2])
        out.append((sf.sv_id, list(sf.words)))
    return out


def real_ephemerides() -> dict[int, KeplerEphemeris]:
    asm = lnav.LnavAssembler()
    ephs = {}
    for prn, words in real_subframes():
        eph = asm.push(prn, words, RX_WEEK)
        if eph is not None:
            ephs[prn] = eph
    return ephs


# ---- word level: parity and the u-blox packing, against the real receiver --------------------

def test_real_words_pass_parity_and_repack_bit_exactly():
    subframes = real_subframes()
    assert len(subframes) == 80
    for _, words in subframes:
        assert all(lnav.dwrd_parity_ok(w) for w in words)
        # the receiver's 32-bit words, pad bits included, follow from the 24 data bits alone
        assert lnav.subframe_dwrds([(w >> 6) & 0xFFFFFF for w in words]) == words


def test_real_subframes_decode_and_encode_back_exactly():
    ids = []
    for _, words in real_subframes():
        how, body = lnav.decode_subframe(words)
        ids.append(how.subframe_id)
        if body is not None:
            assert lnav.encode_subframe(how, body) == words
    assert sorted(set(ids)) == [1, 2, 3, 4, 5]


@given(st.integers(0, 79), st.integers(0, 9), st.integers(0, 29))
@settings(max_examples=200, deadline=None)
def test_any_single_bit_error_fails_parity(k, word, bit):
    words = real_subframes()[k][1]
    assert not lnav.dwrd_parity_ok(words[word] ^ (1 << bit))


def test_parity_check_rejects_a_corrupted_subframe():
    prn, words = real_subframes()[0]
    bad = list(words)
    bad[4] ^= 1 << 17
    with pytest.raises(lnav.LnavError) as e:
        lnav.decode_subframe(bad)
    assert e.value.reason == "lnav_parity"
    asm = lnav.LnavAssembler()
    assert asm.push(prn, bad, RX_WEEK) is None and asm.counters["lnav_parity"] == 1


# ---- ephemerides from the real log versus an independent decoder (cssrlib.rawnav) -------------

def test_real_ephemerides_match_cssrlib_field_by_field():
    from cssrlib.gnss import gpst2time, prn2sat, time2gpst, uGNSS
    from cssrlib.rawnav import RawNav

    ours = real_ephemerides()
    assert sorted(ours) == [10, 23, 27, 32]
    nav = RawNav()
    theirs = {}
    for prn, words in real_subframes():
        msg = b"".join(struct.pack(">I", w) for w in words)
        e = nav.decode_gps_lnav(RX_WEEK, gpst2time(RX_WEEK, 408700.0), prn2sat(uGNSS.GPS, prn), msg)
        if e is not None:
            theirs.setdefault(prn, e)
    assert sorted(theirs) == sorted(ours)
    for prn, a in ours.items():
        b = theirs[prn]
        week_toe, toe = time2gpst(b.toe)
        assert (a.week, a.toe_s, a.toc_s) == (week_toe, toe, time2gpst(b.toc)[1])
        assert (a.iode, a.iodc, a.health, a.fit_interval_flag) == (b.iode, b.iodc, b.svh, b.fit)
        pairs = [(a.sqrt_a_sqrtm ** 2, b.A), (a.e, b.e), (a.i0_rad, b.i0), (a.omega0_rad, b.OMG0),
                 (a.omega_rad, b.omg), (a.m0_rad, b.M0), (a.delta_n_rps, b.deln), (a.idot_rps, b.idot),
                 (a.omega_dot_rps, b.OMGd), (a.cuc_rad, b.cuc), (a.cus_rad, b.cus), (a.crc_m, b.crc),
                 (a.crs_m, b.crs), (a.cic_rad, b.cic), (a.cis_rad, b.cis), (a.af0_s, b.af0),
                 (a.af1_sps, b.af1), (a.af2_sps2, b.af2), (a.tgd_s, b.tgd)]
        for mine, ref in pairs:
            assert mine == pytest.approx(ref, rel=1e-13, abs=1e-300)


def test_real_ephemerides_orbit_against_cssrlib_orbit():
    """Our decoding + core.gnss.orbit versus cssrlib's decoding + cssrlib's orbit, same instants."""
    from cssrlib.ephemeris import eph2pos
    from cssrlib.gnss import gpst2time, prn2sat, uGNSS
    from cssrlib.rawnav import RawNav
    from core.gnss.orbit import sat_state

    ours = real_ephemerides()
    nav = RawNav()
    theirs = {}
    for prn, words in real_subframes():
        e = nav.decode_gps_lnav(RX_WEEK, gpst2time(RX_WEEK, 408700.0), prn2sat(uGNSS.GPS, prn),
                                b"".join(struct.pack(">I", w) for w in words))
        if e is not None:
            theirs.setdefault(prn, e)
    for prn, eph in ours.items():
        for tow in (408640.0, 410400.0, 414000.0):
            mine = sat_state(eph, RX_WEEK, tow)
            rs, dts = eph2pos(gpst2time(RX_WEEK, tow), theirs[prn])
            assert np.linalg.norm(mine.pos_m - rs) < 1e-3
            # cssrlib's dts excludes the group delay that sat_state subtracts for L1 C/A users
            assert mine.clock_s + eph.tgd_s == pytest.approx(dts, abs=1e-12)


def test_real_ephemerides_explain_the_real_pseudoranges():
    """Satellite positions and clocks from the decoded ephemerides versus the receiver's own
    pseudoranges and NAV-PVT position: after the common receiver clock, what is left is the
    unmodelled atmosphere and multipath (a few metres), not decoding errors (km)."""
    from core.gnss.orbit import range_sagnac, sat_state_at_transmit

    ephs = real_ephemerides()
    frames = UbxParser().feed((DATA / "gnss_1730_head.ubx").read_bytes())
    epochs = [f for f in frames if isinstance(f, GnssEpoch)]
    fixes = [f for f in frames if isinstance(f, ReceiverPosition)]
    assert len(epochs) == 8 and len(fixes) >= 7
    per_prn: dict[int, list[float]] = {}
    for ep in epochs:
        fix = min(fixes, key=lambda f: abs(f.tow_s - ep.tow_s))
        if abs(fix.tow_s - ep.tow_s) > 0.01:
            continue
        res = {}
        for s in ep.sats:
            eph = ephs.get(s.prn)
            if eph is None or not s.pr_valid:
                continue
            sv = sat_state_at_transmit(eph, ep.gps_week, ep.tow_s, s.pseudorange_m)
            rho, _ = range_sagnac(sv.pos_m, np.array(fix.ecef_m))
            res[s.prn] = s.pseudorange_m - rho + C_MPS * sv.clock_s
        assert len(res) == 4
        clock = float(np.median(list(res.values())))
        for prn, r in res.items():
            assert abs(r - clock) < 15.0
            per_prn.setdefault(prn, []).append(r - clock)
    for prn, v in per_prn.items():
        assert len(v) >= 7 and np.std(v) < 1.5        # no drift between epochs either


# ---- round trips and assembly rules -----------------------------------------------------------

def _raw_strategy():
    s16, s8 = st.integers(-2 ** 15, 2 ** 15 - 1), st.integers(-128, 127)
    sf1 = st.builds(lnav.Subframe1, wn=st.integers(0, 1023), l2_code=st.integers(0, 3),
                    ura=st.integers(0, 15), health=st.integers(0, 63), iodc=st.integers(0, 1023),
                    l2p=st.integers(0, 1), tgd=s8, toc=st.integers(0, 37799), af2=s8, af1=s16,
                    af0=st.integers(-2 ** 21, 2 ** 21 - 1))
    sf2 = st.builds(lnav.Subframe2, iode=st.just(0), crs=s16, delta_n=s16,
                    m0=st.integers(-2 ** 31, 2 ** 31 - 1), cuc=s16, e=st.integers(0, 2 ** 32 - 1),
                    cus=s16, sqrt_a=st.integers(1, 2 ** 32 - 1), toe=st.integers(0, 37799),
                    fit=st.integers(0, 1), aodo=st.just(0))
    sf3 = st.builds(lnav.Subframe3, cic=s16, omega0=st.integers(-2 ** 31, 2 ** 31 - 1), cis=s16,
                    i0=st.integers(-2 ** 31, 2 ** 31 - 1), crc=s16,
                    omega=st.integers(-2 ** 31, 2 ** 31 - 1), omega_dot=st.integers(-2 ** 23, 2 ** 23 - 1),
                    iode=st.just(0), idot=st.integers(-2 ** 13, 2 ** 13 - 1))
    return st.tuples(sf1, sf2, sf3, st.integers(1, 32), st.integers(0, 100799))


@given(_raw_strategy())
@settings(max_examples=150, deadline=None)
def test_encode_then_assemble_gives_the_same_ephemeris(args):
    sf1, sf2, sf3, prn, count = args
    sf2 = dataclasses.replace(sf2, iode=sf1.iodc & 0xFF)
    sf3 = dataclasses.replace(sf3, iode=sf1.iodc & 0xFF)
    tow = (count // 5) * 30.0                       # subframe 1 starts a 30 s frame
    week_tx = lnav.resolve_week(sf1.wn, RX_WEEK)
    eph = lnav.ephemeris_from_subframes(sf1, sf2, sf3, prn, tow, RX_WEEK)
    assert lnav.transmission_week(eph.week, eph.toe_s, tow) == week_tx
    words = lnav.encode_subframes(eph, tow)
    asm = lnav.LnavAssembler()
    got = [asm.push(prn, w, week_tx) for w in words]
    assert got[:2] == [None, None]
    assert got[2] == eph
    for w, (how, _) in zip(words, map(lnav.decode_subframe, words)):
        assert all(lnav.dwrd_parity_ok(x) for x in w)
    assert [lnav.decode_subframe(w)[0].tow_count for w in words] == [
        (int(tow) // 6 + k) % 100800 for k in (1, 2, 3)]


def test_scale_factors_on_known_values():
    """IS-GPS-200 LSBs: one count of each field, semicircles through PI_GPS."""
    ones = lnav.ephemeris_from_subframes(
        lnav.Subframe1(wn=0, l2_code=0, ura=0, health=0, iodc=0, l2p=0, tgd=1, toc=1, af2=1, af1=1, af0=1),
        lnav.Subframe2(iode=0, crs=1, delta_n=1, m0=1, cuc=1, e=1, cus=1, sqrt_a=1, toe=1, fit=0, aodo=0),
        lnav.Subframe3(cic=1, omega0=1, cis=1, i0=1, crc=1, omega=1, omega_dot=1, iode=0, idot=1),
        prn=1, tow_tx_s=0.0, ref_week=RX_WEEK)
    assert (ones.tgd_s, ones.af0_s, ones.af1_sps, ones.af2_sps2) == (2 ** -31, 2 ** -31, 2 ** -43, 2 ** -55)
    assert (ones.toc_s, ones.toe_s, ones.crs_m, ones.crc_m) == (16.0, 16.0, 2 ** -5, 2 ** -5)
    assert (ones.cuc_rad, ones.cus_rad, ones.cic_rad, ones.cis_rad) == (2 ** -29,) * 4
    assert (ones.e, ones.sqrt_a_sqrtm) == (2 ** -33, 2 ** -19)
    for v in (ones.m0_rad, ones.omega0_rad, ones.i0_rad, ones.omega_rad):
        assert v == 2 ** -31 * PI_GPS
    for v in (ones.delta_n_rps, ones.omega_dot_rps, ones.idot_rps):
        assert v == 2 ** -43 * PI_GPS


def test_week_number_rollover_and_toe_across_the_week():
    assert lnav.resolve_week(2381 % 1024, 2381) == 2381
    assert lnav.resolve_week(1023, 2048) == 2047          # just before a roll-over
    assert lnav.resolve_week(0, 2047) == 2048
    assert lnav.resolve_week(333, None) == 2048 + 333
    # ephemeris sent late on Saturday with toe early next week
    assert lnav.toe_week(2381, 7200.0, 604000.0) == 2382
    assert lnav.toe_week(2381, 597600.0, 1000.0) == 2380
    assert lnav.toe_week(2381, 410400.0, 408640.0) == 2381


def test_assembler_waits_for_a_consistent_set_and_issues_once():
    ephs = real_ephemerides()
    eph = dataclasses.replace(ephs[10], t_rx_ns=0)
    sf = lnav.encode_subframes(eph, 408600.0)
    new = dataclasses.replace(eph, iode=98, iodc=98, toe_s=417600.0, toc_s=417600.0)
    sf_new = lnav.encode_subframes(new, 408630.0)
    asm = lnav.LnavAssembler()
    assert asm.push(10, sf[0], RX_WEEK) is None
    assert asm.push(10, sf[1], RX_WEEK) is None
    assert asm.push(10, sf[2], RX_WEEK, t_rx_ns=7) == dataclasses.replace(eph, t_rx_ns=7)
    # the same set again: not issued twice
    for w in sf:
        assert asm.push(10, w, RX_WEEK) is None
    assert asm.counters["eph_repeats"] == 3
    # an upload in progress: new subframes 1 and 2 with the old 3 are inconsistent
    assert asm.push(10, sf_new[0], RX_WEEK) is None
    assert asm.push(10, sf_new[1], RX_WEEK) is None
    assert asm.counters["lnav_sets_inconsistent"] == 2
    assert asm.push(10, sf_new[2], RX_WEEK) == new
    # subframes of another PRN do not mix in
    assert asm.push(11, sf[0], RX_WEEK) is None and asm.counters["ephemerides"] == 2


def test_assembler_does_not_combine_subframes_hours_apart():
    eph = real_ephemerides()[23]
    early = lnav.encode_subframes(eph, 400000.0 - 400000.0 % 30)
    late = lnav.encode_subframes(eph, 410000.0 - 410000.0 % 30)
    asm = lnav.LnavAssembler()
    asm.push(23, early[0], RX_WEEK)
    asm.push(23, early[1], RX_WEEK)
    assert asm.push(23, late[2], RX_WEEK) is None
    assert asm.counters["lnav_sets_inconsistent"] == 1


def test_encoder_rejects_unrepresentable_values():
    eph = real_ephemerides()[27]
    with pytest.raises(ValueError):
        lnav.encode_subframes(dataclasses.replace(eph, crs_m=5000.0), 408600.0)
    with pytest.raises(ValueError):
        lnav.encode_subframes(eph, 408601.0)
    assert math.isfinite(eph.m0_rad)
