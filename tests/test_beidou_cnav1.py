"""BeiDou B-CNAV1 (B1C): real u-blox subframes (CRC, bit-exact re-encoding, the packing),
ephemerides against cssrlib's decoder and orbit, against the same satellites' D1 orbits (an
independent message), and the real B1C pseudoranges; the encoder round trip."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from cssrlib.ephemeris import eph2pos
from cssrlib.gnss import bdt2gpst, gpst2time, prn2sat, time2gpst, uGNSS
from cssrlib.rawnav import RawNav
from hypothesis import given, settings, strategies as st

from core.constants import C_MPS
from core.frames import GnssEpoch, KeplerEphemeris, ReceiverPosition
from core.gnss.orbit import range_sagnac, sat_state, sat_state_at_transmit
from drivers.gnss import beidou_cnav1 as C
from drivers.gnss import beidou_d1d2 as D
from drivers.gnss import ubx
from tests.real_nav import DATA, RX_WEEK, be32, real_sfrbx


def subframes():
    return real_sfrbx(3, 6)


def real_ephemerides() -> dict[int, KeplerEphemeris]:
    asm = C.Cnav1Assembler()
    out = {}
    for f in subframes():
        eph = asm.push(f.sv_id, f.words)
        if eph is not None:
            out.setdefault(f.sv_id, eph)
    return out


def cssrlib_b1c() -> dict:
    """cssrlib's decode_bds_b1c on its buffer (subframe 2, subframe 3 of page type 1, SOH), the
    way cssrlib's own u-blox reader fills it from these frames (it needs a page of type 1, which
    C22 and C36 do not send within the log). Its toe and toc are GPS time already."""
    nav, sf2, sf3, out = RawNav(), {}, {}, {}
    for f in subframes():
        if len(f.words) == C.SF2_WORDS:
            sf2[f.sv_id] = be32(f.words)
        elif len(f.words) == C.SF3_WORDS and f.words[0] >> 26 == 1:
            sf3[f.sv_id] = be32(f.words)[:33]
        if f.sv_id in sf2 and f.sv_id in sf3 and f.sv_id not in out:
            e = nav.decode_bds_b1c(RX_WEEK, None, prn2sat(uGNSS.BDS, f.sv_id), sf2[f.sv_id] + sf3[f.sv_id] + bytes(15))
            if e is not None:
                out[f.sv_id] = e
    return out


def test_real_subframes_pass_the_crc_and_reencode_bit_exactly():
    fs = subframes()
    counts = {}
    for f in fs:
        sf = C.decode_subframe(f.words)
        counts[sf.number] = counts.get(sf.number, 0) + 1
        assert C.encode_subframe(sf) == list(f.words)
        if sf.number == 1:
            assert sf.fields["prn"] == f.sv_id and 0 <= sf.fields["soh"] < 200 and sf.extra == 0
    assert counts == {1: 65, 2: 51, 3: 32}
    # SOH counts the 18 s frames of the hour: one more per frame of each satellite
    soh = {}
    for f in fs:
        if len(f.words) == C.SF1_WORDS:
            soh.setdefault(f.sv_id, []).append(C.decode_subframe(f.words).fields["soh"])
    assert all(v == list(range(v[0], v[0] + len(v))) for v in soh.values())
    assert soh[21][0] == 102                    # BDT 408 636 s - 113 h = 1 836 s = 102 x 18 s


@given(st.integers(0, 147), st.floats(0.0, 0.999))
@settings(max_examples=200, deadline=None)
def test_any_single_bit_error_the_crc_covers_is_found(k, where):
    f = subframes()[k]
    n = {C.SF2_WORDS: C.SF2_BITS, C.SF3_WORDS: C.SF3_BITS}.get(len(f.words))
    if n is None:
        return                                   # subframe 1: no CRC in the u-blox form
    pos = int(where * n)
    words = list(f.words)
    words[pos // 32] ^= 1 << (31 - pos % 32)
    with pytest.raises(C.Cnav1Error) as e:
        C.decode_subframe(words)
    assert e.value.reason == "cnav1_crc"


def test_layouts_cover_every_bit_once():
    for layout, n in ((C.SF2_LAYOUT, C.SF2_BITS), (C.SF3_LAYOUT, C.SF3_BITS)):
        bits = [b for _, parts, _ in layout for pos, k in parts for b in range(pos, pos + k)]
        assert sorted(bits) == list(range(n))


def test_real_ephemerides_match_cssrlib_field_by_field():
    ours, theirs = real_ephemerides(), cssrlib_b1c()
    assert sorted(ours) == [21, 22, 34, 36, 42, 43, 44, 50]
    assert sorted(theirs) == [21, 34, 42, 43, 44, 50]
    for prn, b in theirs.items():
        a = ours[prn]
        assert (a.week, a.toe_s) == time2gpst(b.toe) and a.toc_s == time2gpst(b.toc)[1]
        assert (a.iode, a.iodc, a.health) == (b.iode, b.iodc, b.svh)
        pairs = [(a.sqrt_a_sqrtm ** 2, b.A), (a.e, b.e), (a.i0_rad, b.i0), (a.omega0_rad, b.OMG0),
                 (a.omega_rad, b.omg), (a.m0_rad, b.M0), (a.delta_n_rps, b.deln), (a.idot_rps, b.idot),
                 (a.omega_dot_rps, b.OMGd), (a.cuc_rad, b.cuc), (a.cus_rad, b.cus), (a.crc_m, b.crc),
                 (a.crs_m, b.crs), (a.cic_rad, b.cic), (a.cis_rad, b.cis), (a.af0_s, b.af0),
                 (a.af1_sps, b.af1), (a.af2_sps2, b.af2), (a.tgd_s, b.tgd), (a.tgd2_s, b.tgd_b),
                 (a.a_dot_mps, b.Adot), (a.delta_n_dot_rps2, b.delnd)]
        for mine, ref in pairs:
            assert mine == pytest.approx(ref, rel=1e-13, abs=1e-300)
    assert ours[50].health == 1


def test_real_orbits_against_cssrlib_and_against_the_same_satellites_d1():
    """Our B-CNAV1 decoding + core.gnss.orbit (CNAV-type rates) against cssrlib's decoding and
    eph2pos (< 1 mm), and against the D1 ephemerides of the same satellites (another message
    on another signal, B3I; decoded by the other decoder): the two broadcast orbits agree to the
    few metres their accuracy allows, the clocks to the group-delay difference (ns)."""
    ours, theirs = real_ephemerides(), cssrlib_b1c()
    d1 = {}
    asm = D.BdsAssembler()
    for f in real_sfrbx(3, 4):
        eph = asm.push(f.sv_id, f.words)
        if eph is not None:
            d1.setdefault(f.sv_id, eph)
    for prn, eph in ours.items():
        for tow in (408640.0, 410400.0):
            mine = sat_state(eph, RX_WEEK, tow)
            if prn in theirs:
                rs, dts = eph2pos(gpst2time(RX_WEEK, tow), theirs[prn])
                assert np.linalg.norm(mine.pos_m - rs) < 1e-3
                assert mine.clock_s + eph.tgd_s == pytest.approx(dts, abs=1e-12)
            if prn in d1:
                other = sat_state(d1[prn], RX_WEEK, tow)
                assert np.linalg.norm(mine.pos_m - other.pos_m) < 5.0
                assert abs(mine.clock_s - other.clock_s) < 30e-9
    assert len(set(ours) & set(d1)) == 7


def test_real_ephemerides_explain_the_real_b1c_pseudoranges():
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
            assert s.signal == "1P"
            sv = sat_state_at_transmit(eph, ep.gps_week, ep.tow_s, s.pseudorange_m)
            rho, _ = range_sagnac(sv.pos_m, np.array(fix.ecef_m))
            res[s.prn] = s.pseudorange_m - rho + C_MPS * sv.clock_s
        assert len(res) >= 4
        clock = float(np.median(list(res.values())))
        assert max(abs(r - clock) for r in res.values()) < 15.0
        n += 1
    assert n >= 7


@given(st.integers(0, 8191), st.integers(0, 1023), st.integers(0, 2015), st.sampled_from([1, 2, 3]),
       st.integers(-2 ** 25, 2 ** 25 - 1), st.integers(-2 ** 32, 2 ** 32 - 1), st.integers(0, 2 ** 33 - 1),
       st.integers(-2 ** 22, 2 ** 22 - 1), st.integers(0, 3), st.integers(-2 ** 24, 2 ** 24 - 1))
@settings(max_examples=150, deadline=None)
def test_subframes_round_trip(wn, iodc, toe, sat_type, delta_a, m0, e, dn_dot, hs, a0):
    f = {"wn": wn, "how": toe * 300 // 3600, "iodc": iodc, "iode": iodc & 0xFF, "toe": toe, "sat_type": sat_type,
         "delta_a": delta_a, "a_dot": -delta_a // 4, "delta_n0": 1234, "delta_n0_dot": dn_dot, "m0": m0,
         "e": e, "omega": -m0 - 1, "omega0": m0 // 2, "i0": m0 // 3, "omega_dot": -5000, "idot": 77,
         "cis": 1, "cic": -1, "crs": 2 ** 20, "crc": -(2 ** 20), "cus": 3, "cuc": -3, "toc": toe, "a0": a0,
         "a1": (-a0 - 1) >> 4, "a2": 2, "tgd_b2ap": -12, "isc_b1cd": 4, "tgd_b1cp": 33, "rev": 0}
    sf2 = C.decode_subframe(C.encode_subframe(C.Cnav1Subframe(2, f)))
    assert sf2.fields == {**f, "crc24": sf2.fields["crc24"]}
    prn = 1 if sat_type == C.SAT_GEO else 30
    if e == 0:
        return
    eph = C.ephemeris_from_fields(f, hs, prn)
    if C.sat_type_of(eph) != sat_type:
        return                                   # an IGSO/MEO guess by A that the broadcast type contradicts
    asm = C.Cnav1Assembler()
    got = [asm.push(prn, w) for w in C.encode_frame(eph, (f["how"] * 3600) // 18 * 18)]
    assert got[:2] == [None, None] and got[2] == dataclasses.replace(eph) == C.broadcast(eph, f["how"] * 3600)
