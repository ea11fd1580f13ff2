"""Galileo I/NAV: real u-blox E1-B pages (CRC, bit-exact re-encoding), ephemerides against
cssrlib's decoder and orbit, the real E1 C pseudoranges, RINEX records through the encoder."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from cssrlib.ephemeris import eph2pos
from cssrlib.gnss import gpst2time, prn2sat, time2gpst, uGNSS
from cssrlib.rawnav import RawNav
from hypothesis import given, settings, strategies as st

from core.constants import C_MPS
from core.frames import GnssEpoch, KeplerEphemeris, ReceiverPosition
from core.gnss.orbit import range_sagnac, sat_state, sat_state_at_transmit
from drivers.gnss import bitfields as B
from drivers.gnss import galileo_inav as G
from drivers.gnss import ubx
from drivers.gnss.crc24q import crc24q
from drivers.gnss.rinex import read_nav
from analysis.shared_data import real_data
from tests.real_nav import DATA, RX_WEEK, be32, inav_for_cssrlib, real_sfrbx

NAV = real_data("septentrio_2rx_1m_static_matrtklib", "base.nav")


def pages():
    return real_sfrbx(2, 1)


def real_ephemerides() -> dict[int, KeplerEphemeris]:
    asm = G.InavAssembler()
    out = {}
    for f in pages():
        eph = asm.push(f.sv_id, f.words)
        if eph is not None:
            out.setdefault(f.sv_id, eph)
    return out


def cssrlib_ephemerides() -> dict:
    nav = RawNav()
    out = {}
    for f in pages():
        e = nav.decode_gal_inav(RX_WEEK, None, prn2sat(uGNSS.GAL, f.sv_id), 0, inav_for_cssrlib(f.words))
        if e is not None:
            out.setdefault(f.sv_id, e)
    return out


# ---- CRC-24Q and the page layout --------------------------------------------------------------

def test_crc24q_check_value_and_a_bitwise_definition():
    # CRC-24/LTE-A catalogue entry: poly 0x864CFB, init 0, no reflection, check 0xCDE703
    assert crc24q(int.from_bytes(b"123456789", "big"), 72) == 0xCDE703
    rng = np.random.default_rng(5)
    for n in (1, 7, 24, 196, 576):
        v = int(rng.integers(0, 2 ** 62)) ** 10 % (1 << n)

        def bitwise(v=v, n=n):                  # the shift-register definition, one bit at a time
            crc = 0
            for k in range(n - 1, -1, -1):
                crc ^= ((v >> k) & 1) << 23
                crc = ((crc << 1) ^ 0x1864CFB) & 0xFFFFFF if crc & 0x800000 else (crc << 1) & 0xFFFFFF
            return crc
        assert crc24q(v, n) == bitwise()


def test_real_pages_pass_the_crc_and_reencode_bit_exactly():
    fs = pages()
    assert len(fs) == 396
    types = set()
    for f in fs:
        page = G.decode_page(f.words)
        assert G.encode_page(page) == list(f.words)
        fields = G.decode_word(page.word)
        if fields is not None:
            assert G.encode_word(fields) == page.word
        types.add(page.word_type)
    assert {0, 1, 2, 3, 4, 5, 6, 16} <= types


@given(st.integers(0, 395), st.sampled_from(list(range(0, 114)) + list(range(128, 234))))
@settings(max_examples=200, deadline=None)
def test_any_single_bit_error_the_crc_covers_is_found(k, pos):
    words = list(pages()[k].words)
    words[pos // 32] ^= 1 << (31 - pos % 32)
    with pytest.raises(G.InavError) as e:
        G.decode_page(words)
    assert e.value.reason in ("inav_crc", "inav_even_odd")


def test_word_layouts_cover_each_word_bit_once():
    for wt, layout in G.WORD_LAYOUTS.items():
        bits = [b for _, parts, _ in layout for pos, n in parts for b in range(pos, pos + n)]
        assert sorted(bits) == list(range(128)), wt


def test_alert_and_even_odd_pages_are_refused():
    words = G.encode_page(G.InavPage(G.encode_word({"type": 0, "time": 2, "wn": 1357, "tow": 408600})))
    v = B.concat(words, 32)
    alert = B.split(B.put(v, 256, 1, 1, 1), 256, 32)
    with pytest.raises(G.InavError) as e:
        G.decode_page(alert)                    # the CRC does cover the page type: fails first
    assert e.value.reason == "inav_crc"
    swapped = B.split(B.put(B.put(v, 256, 0, 1, 1), 256, 128, 1, 0), 256, 32)
    with pytest.raises(G.InavError) as e:
        G.decode_page(swapped)
    assert e.value.reason == "inav_even_odd"


# ---- ephemerides against cssrlib ---------------------------------------------------------------

def test_real_ephemerides_match_cssrlib_field_by_field():
    ours, theirs = real_ephemerides(), cssrlib_ephemerides()
    assert sorted(ours) == sorted(theirs) == [7, 8, 13, 14, 26, 29, 33]
    for prn, a in ours.items():
        b = theirs[prn]
        assert a.sv == f"E{prn:02d}"
        assert (a.week, a.toe_s) == time2gpst(b.toe) and a.toc_s == time2gpst(b.toc)[1]
        assert (a.iode, a.iodc) == (b.iode, b.iodc)
        # RTKLIB/cssrlib pack health as E5bHS<<7 | E5bDVS<<6 | E1BHS<<1 | E1BDVS: the RINEX packing
        assert a.health == b.svh
        pairs = [(a.sqrt_a_sqrtm ** 2, b.A), (a.e, b.e), (a.i0_rad, b.i0), (a.omega0_rad, b.OMG0),
                 (a.omega_rad, b.omg), (a.m0_rad, b.M0), (a.delta_n_rps, b.deln), (a.idot_rps, b.idot),
                 (a.omega_dot_rps, b.OMGd), (a.cuc_rad, b.cuc), (a.cus_rad, b.cus), (a.crc_m, b.crc),
                 (a.crs_m, b.crs), (a.cic_rad, b.cic), (a.cis_rad, b.cis), (a.af0_s, b.af0),
                 (a.af1_sps, b.af1), (a.af2_sps2, b.af2), (a.tgd_s, b.tgd_b), (a.tgd2_s, b.tgd)]
        for mine, ref in pairs:
            assert mine == pytest.approx(ref, rel=1e-13, abs=1e-300)
        assert 0.16 * a.ura_index - 14.0 == pytest.approx(b.sva)       # SISA index 100..125 -> m
    assert ours[14].health == 0b10000010      # E14 (eccentric orbit): E1-B and E5b HS = 1
    assert all(e.health == 0 for p, e in ours.items() if p != 14)


def test_real_ephemerides_orbit_against_cssrlib_orbit():
    """Our decoding + core.gnss.orbit (Galileo constants) versus cssrlib's decoding + its eph2pos."""
    ours, theirs = real_ephemerides(), cssrlib_ephemerides()
    for prn, eph in ours.items():
        if eph.e > 0.1:                         # E14 (e = 0.16): cssrlib stops its Kepler iteration
            continue                            # early there (cm); docs/gnss-drivers.md
        for tow in (408640.0, 410400.0, 414000.0):
            mine = sat_state(eph, RX_WEEK, tow)
            rs, dts = eph2pos(gpst2time(RX_WEEK, tow), theirs[prn])
            assert np.linalg.norm(mine.pos_m - rs) < 1e-3
            # cssrlib's clock has no group delay; sat_state subtracts BGD(E1, E5b) for E1 users
            assert mine.clock_s + eph.tgd_s == pytest.approx(dts, abs=1e-12)


def test_real_ephemerides_explain_the_real_e1c_pseudoranges():
    """Galileo E1 C pseudoranges of the head excerpt against our orbits and clocks at the
    receiver's NAV-PVT position: after one receiver clock, metres (atmosphere), not kilometres."""
    ephs = real_ephemerides()
    frames = ubx.UbxParser("a").feed((DATA / "gnss_1730_head.ubx").read_bytes())
    epochs = [f for f in frames if isinstance(f, GnssEpoch)]
    fixes = [f for f in frames if isinstance(f, ReceiverPosition)]
    n = 0
    for ep in epochs:
        fix = min(fixes, key=lambda f: abs(f.tow_s - ep.tow_s))
        if abs(fix.tow_s - ep.tow_s) > 0.01:
            continue
        res = {}
        for s in ep.sats:
            eph = ephs.get(s.prn) if s.system == "E" else None
            if eph is None or not s.pr_valid or eph.health:
                continue
            assert s.signal == "1C"
            sv = sat_state_at_transmit(eph, ep.gps_week, ep.tow_s, s.pseudorange_m)
            rho, _ = range_sagnac(sv.pos_m, np.array(fix.ecef_m))
            res[s.prn] = s.pseudorange_m - rho + C_MPS * sv.clock_s
        assert len(res) >= 4
        clock = float(np.median(list(res.values())))
        assert max(abs(r - clock) for r in res.values()) < 15.0
        n += 1
    assert n >= 7


# ---- the encoder ------------------------------------------------------------------------------

def rinex_inav():
    return [e for e in read_nav(NAV).ephemerides if e.system == "E"]


@pytest.mark.skipif(not NAV.exists(), reason="shared real data not on this machine")
def test_rinex_records_round_trip_through_pages_and_cssrlib_reads_them():
    """Each Galileo I/NAV record of the real mixed navigation file, encoded as five pages: our
    decoder gives back the record's values on the I/NAV grid (the record's own values to their
    12 printed digits), and cssrlib's decoder reads the same values from our pages."""
    recs = rinex_inav()
    assert len(recs) >= 20
    for rec in recs:
        rec = dataclasses.replace(rec, ura_index=107)               # a SISA index (3.12 m)
        tow = (rec.toe_s + 600.0) % 604800.0
        asm, nav = G.InavAssembler(), RawNav()
        out, theirs = None, None
        for words in G.encode_pages(rec, tow):
            out = asm.push(rec.prn, words) or out
            theirs = nav.decode_gal_inav(rec.week, None, prn2sat(uGNSS.GAL, rec.prn), 0,
                                         inav_for_cssrlib(words)) or theirs
        assert out == G.broadcast(rec, tow)
        for f in dataclasses.fields(KeplerEphemeris):
            a, b = getattr(out, f.name), getattr(rec, f.name)
            if isinstance(b, float):
                assert a == pytest.approx(b, rel=2e-11, abs=1e-19), (rec.sv, f.name)
            else:
                assert a == b, (rec.sv, f.name)
        assert (out.week, out.toe_s) == time2gpst(theirs.toe)
        assert out.sqrt_a_sqrtm ** 2 == pytest.approx(theirs.A, rel=1e-15)
        assert (out.m0_rad, out.omega_rad, out.af0_s, out.tgd_s) == pytest.approx(
            (theirs.M0, theirs.omg, theirs.af0, theirs.tgd_b), rel=1e-15)


@given(st.integers(0, 1023), st.integers(0, 10079), st.integers(-2 ** 31, 2 ** 31 - 1), st.integers(0, 2 ** 32 - 1),
       st.integers(1, 2 ** 32 - 1), st.integers(-2 ** 30, 2 ** 30 - 1), st.integers(-2 ** 20, 2 ** 20 - 1),
       st.integers(0, 255), st.integers(0, 3), st.integers(0, 4095), st.integers(0, 604799))
@settings(max_examples=150, deadline=None)
def test_words_round_trip(iod, toe, m0, e, sqrt_a, af0, af1, sisa, hs, wn, tow):
    words = {1: {"type": 1, "iodnav": iod, "toe": toe, "m0": m0, "e": e, "sqrt_a": sqrt_a},
             2: {"type": 2, "iodnav": iod, "omega0": -m0 - 1, "i0": m0, "omega": m0 // 3, "idot": 5},
             3: {"type": 3, "iodnav": iod, "omega_dot": -77, "delta_n": 12, "cuc": -5, "cus": 6, "crc": 7,
                 "crs": -8, "sisa": sisa},
             4: {"type": 4, "iodnav": iod, "svid": 11, "cic": 1, "cis": -1, "toc": toe, "af0": af0,
                 "af1": af1, "af2": -3},
             5: {"type": 5, "bgd_e1e5a": -12, "bgd_e1e5b": 13, "e1b_hs": hs, "e1b_dvs": hs & 1,
                 "e5b_hs": 3 - hs, "e5b_dvs": 0, "wn": wn, "tow": tow}}
    eph = G.ephemeris_from_words({k: G.decode_word(G.encode_word(w)) for k, w in words.items()}, 11)
    asm = G.InavAssembler()
    got = [asm.push(11, p) for p in G.encode_pages(eph, float(tow))]
    assert got[:4] == [None] * 4 and got[4] == eph


def test_assembly_needs_one_iodnav_and_a_word_5():
    eph = G.broadcast(rinex_inav()[0], 120_000.0) if NAV.exists() else None
    if eph is None:
        pytest.skip("shared real data not on this machine")
    p1, p2, p3, p4, p5 = G.encode_pages(eph, 120_000.0)
    other = G.encode_pages(dataclasses.replace(eph, iode=eph.iode + 1, iodc=eph.iode + 1), 120_000.0)
    asm = G.InavAssembler()
    assert [asm.push(eph.prn, p) for p in (p1, p2, other[2], p4, p5)] == [None] * 5
    assert asm.counters["inav_sets_inconsistent"] == 1            # once word 5 is there too
    assert asm.push(eph.prn, p3) == eph                       # the set is whole again
    assert asm.push(eph.prn, p5) is None and asm.counters["inav_eph_repeats"] == 1
    # a jump of more than 2 h in the satellite's GST drops its words
    late = G.encode_pages(eph, 120_000.0 + 7300.0)[4]
    assert asm.push(eph.prn, late) is None and asm.push(eph.prn, p1) is None
