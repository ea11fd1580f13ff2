"""BeiDou D1/D2: the BCH(15,11) code, real u-blox D1 subframes (B3I) against cssrlib and the
real pseudoranges, D1 and D2 (GEO) records of the real mixed navigation file through the encoder."""

from __future__ import annotations

import dataclasses
import itertools

import numpy as np
import pytest
from cssrlib.ephemeris import eph2pos
from cssrlib.gnss import bdt2gpst, gpst2time, prn2sat, time2gpst, uGNSS
from cssrlib.rawnav import RawNav
from hypothesis import given, settings, strategies as st

from core.constants import C_MPS
from core.frames import GnssEpoch, KeplerEphemeris, ReceiverPosition
from core.gnss.orbit import range_sagnac, sat_state, sat_state_at_transmit
from core.gnss.signals import is_beidou_geo
from drivers.gnss import beidou_d1d2 as D
from drivers.gnss import bitfields as B
from drivers.gnss import ubx
from drivers.gnss.rinex import read_nav
from analysis.shared_data import real_data
from tests.real_nav import DATA, RX_WEEK, pack30, real_sfrbx

NAV = real_data("septentrio_2rx_1m_static_matrtklib", "base.nav")


def subframes():
    return real_sfrbx(3, 4)                     # B3I D1: the log's receiver tracks no B1I


def real_ephemerides() -> dict[int, KeplerEphemeris]:
    asm = D.BdsAssembler()
    out = {}
    for f in subframes():
        eph = asm.push(f.sv_id, f.words)
        if eph is not None:
            out.setdefault(f.sv_id, eph)
    return out


def cssrlib_d1() -> dict:
    nav = RawNav()
    out = {}
    for f in subframes():
        e = nav.decode_bds_d1(RX_WEEK, None, prn2sat(uGNSS.BDS, f.sv_id), pack30(f.words))
        if e is not None:
            out.setdefault(f.sv_id, e)
    return out


# ---- BCH(15,11) --------------------------------------------------------------------------------

def _poly_mod(v: int, g: int = 0b10011) -> int:
    """v mod g over GF(2), written out differently from the module (degree by bit length)."""
    while v.bit_length() >= g.bit_length():
        v ^= g << (v.bit_length() - g.bit_length())
    return v


def test_bch_code_is_the_cyclic_code_of_x4_x_1_and_finds_every_single_error():
    codewords = set()
    for info in range(2 ** 11):
        cw = (info << 4) | D.bch_parity(info)
        assert _poly_mod(cw) == 0                # a multiple of g(x) = x^4 + x + 1
        codewords.add(cw)
    assert len(codewords) == 2 ** 11
    # minimum distance 3: no single error turns one codeword into another
    for cw in itertools.islice(codewords, 300):
        assert all((cw ^ (1 << b)) not in codewords for b in range(15))
    # x^15 - 1 is divisible by g: the code is cyclic (g primitive of degree 4)
    assert _poly_mod((1 << 15) | 1) == 0


def test_real_subframes_pass_parity_and_reencode_bit_exactly():
    fs = subframes()
    assert len(fs) == 153
    n_fields = 0
    for f in fs:
        assert all(D.word_parity_ok(w & 0x3FFFFFFF, k == 0) for k, w in enumerate(f.words))
        assert all(w >> 30 == 0 for w in f.words)                    # the 2 pad bits
        assert D.subframe_dwrds(D.subframe_bits(f.words)) == list(f.words)
        fraid, pnum, fields = D.decode_subframe(f.words, is_beidou_geo("C", f.sv_id))
        assert pnum == 0 and 1 <= fraid <= 5
        if fields is not None:
            assert D.encode_subframe(fields, False) == list(f.words)
            n_fields += 1
    assert n_fields == 90


@given(st.integers(0, 152), st.integers(0, 9), st.integers(0, 29))
@settings(max_examples=200, deadline=None)
def test_any_single_bit_error_is_found(k, word, bit):
    words = list(subframes()[k].words)
    if word == 0 and bit >= 15:                  # preamble and reserved bits are not BCH-coded
        bit -= 15
    words[word] ^= 1 << bit
    with pytest.raises(D.BdsError) as e:
        D.subframe_bits(words)
    assert e.value.reason == "bds_parity"


def test_layouts_cover_every_information_bit_once():
    info = {b for b in range(26)} | {b for k in range(1, 10) for b in range(30 * k, 30 * k + 22)}
    for layout in list(D.D1_LAYOUTS.values()) + list(D.D2_PAGE_LAYOUTS.values()):
        bits = [b for _, parts, _ in layout for pos, n in parts for b in range(pos, pos + n)]
        assert sorted(bits) == sorted(info)


# ---- D1 ephemerides against cssrlib ------------------------------------------------------------

def test_real_d1_ephemerides_match_cssrlib_field_by_field():
    ours, theirs = real_ephemerides(), cssrlib_d1()
    assert sorted(ours) == sorted(theirs) == [11, 21, 22, 34, 42, 43, 44, 50]
    for prn, a in ours.items():
        b = theirs[prn]
        assert a.sv == f"C{prn:02d}"
        # cssrlib keeps BeiDou toe/toc in BDT; ours are GPS time (+14 s)
        assert (a.week, a.toe_s) == time2gpst(bdt2gpst(b.toe))
        assert a.toc_s == time2gpst(bdt2gpst(b.toc))[1]
        assert (a.iode, a.iodc, a.health) == (b.iode, b.iodc, b.svh)
        pairs = [(a.sqrt_a_sqrtm ** 2, b.A), (a.e, b.e), (a.i0_rad, b.i0), (a.omega0_rad, b.OMG0),
                 (a.omega_rad, b.omg), (a.m0_rad, b.M0), (a.delta_n_rps, b.deln), (a.idot_rps, b.idot),
                 (a.omega_dot_rps, b.OMGd), (a.cuc_rad, b.cuc), (a.cus_rad, b.cus), (a.crc_m, b.crc),
                 (a.crs_m, b.crs), (a.cic_rad, b.cic), (a.cis_rad, b.cis), (a.af0_s, b.af0),
                 (a.af1_sps, b.af1), (a.af2_sps2, b.af2), (a.tgd_s, b.tgd), (a.tgd2_s, b.tgd_b)]
        for mine, ref in pairs:
            assert mine == pytest.approx(ref, rel=1e-13, abs=1e-300)
    assert ours[50].health == 1 and all(e.health == 0 for p, e in ours.items() if p != 50)


def test_real_d1_orbits_against_cssrlib_orbit():
    ours, theirs = real_ephemerides(), cssrlib_d1()
    for prn, eph in ours.items():
        b = theirs[prn]
        b.toe, b.toc = bdt2gpst(b.toe), bdt2gpst(b.toc)             # cssrlib's eph2pos wants GPST
        for tow in (408640.0, 410400.0, 414000.0):
            mine = sat_state(eph, RX_WEEK, tow)
            rs, dts = eph2pos(gpst2time(RX_WEEK, tow), b)
            assert np.linalg.norm(mine.pos_m - rs) < 1e-3
            assert mine.clock_s + eph.tgd_s == pytest.approx(dts, abs=1e-12)


def test_d1_ephemerides_explain_the_real_b1c_pseudoranges():
    """The receiver tracks B1C on these satellites; the D1 orbit is the satellite's, the clock
    differs from B1C's only by the group delays (a few ns): residuals of metres, not kilometres."""
    ephs = real_ephemerides()
    frames = ubx.UbxParser("a").feed((DATA / "gnss_1730_head.ubx").read_bytes())
    epochs = [f for f in frames if isinstance(f, GnssEpoch)]
    fixes = [f for f in frames if isinstance(f, ReceiverPosition)]
    n = 0
    for ep in epochs:
        fix = min(fixes, key=lambda f: abs(f.tow_s - ep.tow_s))
        res = {}
        for s in ep.sats:
            eph = ephs.get(s.prn) if s.system == "C" else None
            if eph is None or not s.pr_valid or eph.health:
                continue
            sv = sat_state_at_transmit(eph, ep.gps_week, ep.tow_s, s.pseudorange_m)
            rho, _ = range_sagnac(sv.pos_m, np.array(fix.ecef_m))
            res[s.prn] = s.pseudorange_m - rho + C_MPS * sv.clock_s
        assert len(res) >= 4
        clock = float(np.median(list(res.values())))
        assert max(abs(r - clock) for r in res.values()) < 20.0
        n += 1
    assert n >= 7


# ---- RINEX records through the encoder (D1 and the GEOs' D2) ----------------------------------

def rinex_bds():
    return [e for e in read_nav(NAV).ephemerides if e.system == "C"]


@pytest.mark.skipif(not NAV.exists(), reason="shared real data not on this machine")
def test_rinex_records_round_trip_through_d1_and_d2():
    """Every BeiDou record of the real mixed file (8 GEOs with D2, 24 MEO/IGSO with D1), encoded
    for the frame starting 30 s after toe: our decoder gives the record's values on the message's
    grid (its own values to their printed digits); cssrlib reads the D1 subframes the same."""
    recs = rinex_bds()
    assert sum(is_beidou_geo("C", e.prn) for e in recs) == 8 and len(recs) == 32
    for rec in recs:
        sow1 = int(rec.toe_s - 14.0) // 30 * 30 + 30
        asm = D.BdsAssembler()
        out = None
        for words in D.encode_frames(rec, sow1):
            out = asm.push(rec.prn, words) or out
        assert out == D.broadcast(rec, sow1), rec.sv
        for f in dataclasses.fields(KeplerEphemeris):
            a, b = getattr(out, f.name), getattr(rec, f.name)
            if isinstance(b, float):
                assert a == pytest.approx(b, rel=2e-11, abs=1e-19), (rec.sv, f.name)
            else:
                assert a == b, (rec.sv, f.name)
        if not is_beidou_geo("C", rec.prn):
            e = None
            nav = RawNav()
            for words in D.encode_frames(rec, sow1):
                e = nav.decode_bds_d1(rec.week, None, prn2sat(uGNSS.BDS, rec.prn), pack30(words)) or e
            assert (out.week, out.toe_s) == time2gpst(bdt2gpst(e.toe))
            assert (out.sqrt_a_sqrtm ** 2, out.m0_rad, out.omega0_rad, out.af0_s) == pytest.approx(
                (e.A, e.M0, e.OMG0, e.af0), rel=1e-15)


@pytest.mark.skipif(not NAV.exists(), reason="shared real data not on this machine")
def test_cssrlib_d2_reads_our_geo_pages_except_its_two_misplaced_fields():
    """cssrlib 1.4's decode_bds_d2 reads the D2 pages we encode to the same values, except M0
    (it takes 12 bits of page 5 word 3 instead of 22) and sqrt(A) (it takes the 4 LSBs from
    page 1 bit 120 instead of page 6): RTKLIB's decode_bds_d2 reads 22 bits and i+120. Both
    misreadings are shown on the pages themselves."""
    recs = [e for e in rinex_bds() if is_beidou_geo("C", e.prn)]
    for rec in recs:
        sow1 = int(rec.toe_s - 14.0) // 30 * 30 + 30
        pages = D.encode_frames(rec, sow1)
        nav, e = RawNav(), None
        for words in pages:
            e = nav.decode_bds_d2(rec.week, None, prn2sat(uGNSS.BDS, rec.prn), pack30(words)) or e
        ours = D.broadcast(rec, sow1)
        assert (ours.week, ours.toe_s) == time2gpst(bdt2gpst(e.toe))
        same = [(ours.e, e.e), (ours.i0_rad, e.i0), (ours.omega0_rad, e.OMG0), (ours.omega_rad, e.omg),
                (ours.delta_n_rps, e.deln), (ours.idot_rps, e.idot), (ours.omega_dot_rps, e.OMGd),
                (ours.cuc_rad, e.cuc), (ours.cus_rad, e.cus), (ours.crc_m, e.crc), (ours.crs_m, e.crs),
                (ours.cic_rad, e.cic), (ours.cis_rad, e.cis), (ours.af0_s, e.af0), (ours.af1_sps, e.af1),
                (ours.af2_sps2, e.af2), (ours.tgd_s, e.tgd), (ours.tgd2_s, e.tgd_b)]
        for mine, ref in same:
            assert mine == pytest.approx(ref, rel=1e-13, abs=1e-300), rec.sv
        f5 = D.decode_subframe(pages[4], True)[2]
        v5, v6, v1 = (D.subframe_bits(pages[k]) for k in (4, 5, 0))
        m0_cssrlib = (B.get_field(v5, 300, ((50, 2),), True) << 20 | B.get(v5, 300, 60, 12) << 8
                      | B.get(v5, 300, 90, 8))
        assert e.M0 == pytest.approx(m0_cssrlib * 2.0 ** -31 * 3.1415926535898, rel=1e-15)
        assert f5["m0"] * 2.0 ** -31 * 3.1415926535898 == pytest.approx(ours.m0_rad, rel=1e-15)
        sqrt_a_cssrlib = (B.get(v6, 300, 76, 6) << 26 | B.get(v6, 300, 90, 22) << 4 | B.get(v1, 300, 120, 4))
        assert e.A == pytest.approx((sqrt_a_cssrlib * 2.0 ** -19) ** 2, rel=1e-15)


def test_assembly_needs_one_frame_and_toc_equal_to_toe():
    eph = dataclasses.replace(real_ephemerides()[21], t_rx_ns=0)
    sf1, sf2, sf3 = D.encode_frames(eph, 408_630)
    later = D.encode_frames(eph, 408_660)
    asm = D.BdsAssembler()
    assert [asm.push(21, w) for w in (sf1, later[1], sf3)] == [None] * 3     # SOW not one frame
    assert asm.push(21, sf2) == eph
    assert asm.push(21, later[0]) is None                # the same fields again: not issued twice
    fields = D.d1_fields(eph, 408_690)
    fields[1]["toc"] += 1
    asm = D.BdsAssembler()
    for k in (1, 2, 3):
        assert asm.push(21, D.encode_subframe(fields[k], False)) is None
    assert asm.counters["bds_sets_inconsistent"] == 1


@given(st.sampled_from([1, 2, 3, 4, 5, 59, 60, 61, 62, 63]), st.integers(0, 31), st.integers(0, 8191),
       st.integers(0, 20150), st.integers(-2 ** 31, 2 ** 31 - 1), st.integers(1, 2 ** 32 - 1),
       st.integers(-2 ** 23, 2 ** 23 - 1), st.integers(-2 ** 21, 2 ** 21 - 1), st.integers(-2 ** 17, 2 ** 17 - 1))
@settings(max_examples=120, deadline=None)
def test_d2_pages_round_trip(prn, aode, wn, sow30, m0, sqrt_a, a0, a1, cuc):
    """Any raw D2 set through pages and the assembler; the page order does not matter."""
    sow1 = 30 * sow30
    raw = {"wn": wn, "toe": sow1 // 8 + 10, "toc": sow1 // 8 + 10, "aode": aode, "aodc": 31 - aode,
           "sath1": aode & 1, "urai": 3, "tgd1": -7, "tgd2": 9, "sqrt_a": sqrt_a, "e": sqrt_a >> 1,
           "i0": m0 // 5, "omega0": -m0 - 1, "omega": m0, "m0": m0, "delta_n": -4, "idot": 17,
           "omega_dot": a0 // 2, "cuc": cuc, "cus": -cuc - 1, "crc": 100, "crs": -100, "cic": cuc // 2,
           "cis": 5, "a0": a0, "a1": a1, "a2": -1}
    pages = {}
    for k in range(1, 11):
        f = {**raw, "fraid": 1, "pnum": k, "sow": sow1 + 3 * (k - 1)}
        for name, (msb, lsb, n) in D._D2_SPLIT.items():
            f[msb], f[lsb] = raw[name] >> n, raw[name] & ((1 << n) - 1)
        pages[k] = D.encode_subframe(f, True)
    want = D.ephemeris_from_d2({k: D.decode_subframe(w, True)[2] for k, w in pages.items()}, prn)
    asm = D.BdsAssembler()
    got = [asm.push(prn, pages[k]) for k in (10, 2, 3, 1, 5, 4, 7, 6, 9, 8)]
    assert got[:-1] == [None] * 9 and got[-1] == want
    assert D.broadcast(want, sow1) == want
