"""BeiDou D1 (MEO/IGSO) and D2 (GEO) navigation messages <-> :class:`KeplerEphemeris`.

Facts: BDS-SIS-ICD-B1I-3.0 5.1-5.3 (the B3I ICD has the same D1/D2 messages), as quoted with
bit positions checked against RTKLIB, GNSS-SDR and cssrlib in ../shared/reference/multi-gnss.md
section 3; the word packing and the BCH check were confirmed on real bytes (below).

**Words.** A subframe is 10 words of 30 bits. Word 1: preamble 11100010010 (11), reserved (4),
FraID (3), SOW MSBs (8) and 4 BCH parity bits over the 11 bits FraID + SOW MSBs (the first 15
are not encoded). Words 2-10: 22 information bits as two BCH(15,11) codewords. On the air the
two codewords are interleaved bit by bit; u-blox RXM-SFRBX delivers each word de-interleaved
with its parity (2 pad bits, then info 1 (11), info 2 (11), parity 1 (4), parity 2 (4)): all 153
BeiDou D1 subframes of the real F9-class log (B3I, sigId 4) pass this check, preamble included.
BCH(15,11): generator g(x) = x^4 + x + 1, parity = info * x^4 mod g(x).

**Field positions** are 0-based bit numbers in the 300-bit subframe *with* the parity bits (as
RTKLIB and cssrlib count them): word k starts at bit 30(k-1). Every information bit of a
subframe or page is in its table (named fields, the rest in ``reserved``), so a subframe
decoded and encoded again is the same bits.

* D1: ephemeris and clock in subframes 1-3, 6 s apart (one frame: SOW2 = SOW1 + 6, SOW3 =
  SOW2 + 6), toe split over subframes 2 (2 MSBs) and 3 (15 LSBs); RTKLIB's check toc = toe
  holds on every real set. Subframes 4 and 5 (almanac) are counted, not decoded.
* D2: ephemeris and clock over subframe 1, pages 1-10 (page number at bits 42-45; page 2 holds
  no ephemeris field), one page every 3 s (SOW of page k = SOW of page 1 + 3 (k - 1)).

GEO satellites (PRN 1-5, 59-63) broadcast D2, the others D1 (``core.gnss.signals.is_beidou_geo``);
the decoder goes by the PRN, since u-blox 8 SFRBX has no sigId.

**Time.** SOW and toe/toc are BDT; GPST = BDT + 14 s, GPS week = BDT week + 1356
(``core.gnss.timescales.gps_from_bdt``); the week of toe is the broadcast WN moved by one
when toe and the subframe-1 SOW are more than half a week apart.

Ephemeris fields: ``iode`` = AODE, ``iodc`` = AODC, ``health`` = SatH1, ``ura_index`` = URAI,
``tgd_s`` = TGD1 (B1I), ``tgd2_s`` = TGD2 (B2I), both 0.1 ns units. AODE/AODC are ages of data,
not issue counters; a set is issued again only when some field changed.
"""

from __future__ import annotations

from typing import Sequence

from core.constants import PI_GPS, SECONDS_PER_WEEK
from core.frames import KeplerEphemeris
from core.gnss.signals import is_beidou_geo
from core.gnss.timescales import BDT_TO_GPST_S, bdt_from_gps, gps_from_bdt
from drivers.gnss import bitfields as B

PREAMBLE = 0b11100010010
WORDS = 10
BITS = 300
HALF_WEEK_S = SECONDS_PER_WEEK / 2
_G = 0b10011                         # x^4 + x + 1


class BdsError(ValueError):
    """A subframe that cannot be used; ``reason`` is the counter name."""

    def __init__(self, reason: str, detail: str = ""):
        super().__init__(f"{reason}: {detail}" if detail else reason)
        self.reason = reason


# ---- BCH(15,11) and the word packing -------------------------------------------------------

def bch_parity(info11: int) -> int:
    """The 4 parity bits of 11 information bits: info * x^4 mod (x^4 + x + 1)."""
    r = (info11 & 0x7FF) << 4
    for i in range(14, 3, -1):
        if r >> i & 1:
            r ^= _G << (i - 4)
    return r


def word_parity_ok(w30: int, first: bool) -> bool:
    """BCH check of one 30-bit word in u-blox's de-interleaved order (module docstring)."""
    if first:
        pairs = ((w30 >> 4) & 0x7FF, w30 & 0xF),
    else:
        pairs = ((w30 >> 19) & 0x7FF, (w30 >> 4) & 0xF), ((w30 >> 8) & 0x7FF, w30 & 0xF)
    return all(bch_parity(info) == par for info, par in pairs)  # checksum-check


def _word_with_parity(w30: int, first: bool) -> int:
    if first:
        return (w30 & ~0xF) | bch_parity((w30 >> 4) & 0x7FF)
    i1, i2 = (w30 >> 19) & 0x7FF, (w30 >> 8) & 0x7FF
    return (i1 << 19) | (i2 << 8) | (bch_parity(i1) << 4) | bch_parity(i2)


def subframe_bits(dwrds: Sequence[int], check_parity: bool = True) -> int:
    """10 SFRBX words -> the 300-bit subframe (BdsError ``bds_length``, ``bds_parity``, ``bds_preamble``)."""
    if len(dwrds) != WORDS:
        raise BdsError("bds_length", f"{len(dwrds)} words")
    words = [w & 0x3FFFFFFF for w in dwrds]
    if check_parity:
        for k, w in enumerate(words):
            if not word_parity_ok(w, k == 0):
                raise BdsError("bds_parity", f"word {k + 1}")
    v = B.concat(words, 30)
    if B.get(v, BITS, 0, 11) != PREAMBLE:
        raise BdsError("bds_preamble", f"0x{B.get(v, BITS, 0, 11):03x}")
    return v


def subframe_dwrds(v: int) -> list[int]:
    """The 10 SFRBX words of the 300-bit subframe ``v`` (parity recomputed, pad bits 0)."""
    return [_word_with_parity(w, k == 0) for k, w in enumerate(B.split(v, BITS, 30))]


# ---- layouts ---------------------------------------------------------------------------------

def _info_bits() -> set[int]:
    out = set(range(0, 26))
    for k in range(1, WORDS):
        out.update(range(30 * k, 30 * k + 22))
    return out


_INFO = _info_bits()


def _runs(bits: set[int]) -> tuple[tuple[int, int], ...]:
    out: list[list[int]] = []
    for b in sorted(bits):
        if out and out[-1][0] + out[-1][1] == b:
            out[-1][1] += 1
        else:
            out.append([b, 1])
    return tuple((p, n) for p, n in out)


def _layout(*fields) -> tuple:
    """The header, ``fields`` and a ``reserved`` field of every information bit left over."""
    named = (("preamble", ((0, 11),), False), ("rev", ((11, 4),), False), ("fraid", ((15, 3),), False),
             ("sow", ((18, 8), (30, 12)), False)) + fields
    rest = _INFO - B.covered(named)
    return named + ((("reserved", _runs(rest), False),) if rest else ())


def _u(name, *parts):
    return (name, tuple(parts), False)


def _s(name, *parts):
    return (name, tuple(parts), True)


D1_LAYOUTS = {
    1: _layout(_u("sath1", (42, 1)), _u("aodc", (43, 5)), _u("urai", (48, 4)), _u("wn", (60, 13)),
               _u("toc", (73, 9), (90, 8)), _s("tgd1", (98, 10)), _s("tgd2", (108, 4), (120, 6)),
               _s("alpha0", (126, 8)), _s("alpha1", (134, 8)), _s("alpha2", (150, 8)), _s("alpha3", (158, 8)),
               _s("beta0", (166, 6), (180, 2)), _s("beta1", (182, 8)), _s("beta2", (190, 8)),
               _s("beta3", (198, 4), (210, 4)), _s("a2", (214, 11)), _s("a0", (225, 7), (240, 17)),
               _s("a1", (257, 5), (270, 17)), _u("aode", (287, 5))),
    2: _layout(_s("delta_n", (42, 10), (60, 6)), _s("cuc", (66, 16), (90, 2)), _s("m0", (92, 20), (120, 12)),
               _u("e", (132, 10), (150, 22)), _s("cus", (180, 18)), _s("crc", (198, 4), (210, 14)),
               _s("crs", (224, 8), (240, 10)), _u("sqrt_a", (250, 12), (270, 20)), _u("toe_msb", (290, 2))),
    3: _layout(_u("toe_lsb", (42, 10), (60, 5)), _s("i0", (65, 17), (90, 15)), _s("cic", (105, 7), (120, 11)),
               _s("omega_dot", (131, 11), (150, 13)), _s("cis", (163, 9), (180, 9)),
               _s("idot", (189, 13), (210, 1)), _s("omega0", (211, 21), (240, 11)),
               _s("omega", (251, 11), (270, 21))),
}
_PNUM = _u("pnum", (42, 4))
D2_PAGE_LAYOUTS = {
    1: _layout(_PNUM, _u("sath1", (46, 1)), _u("aodc", (47, 5)), _u("urai", (60, 4)), _u("wn", (64, 13)),
               _u("toc", (77, 5), (90, 12)), _s("tgd1", (102, 10)), _s("tgd2", (120, 10))),
    2: _layout(_PNUM),
    3: _layout(_PNUM, _s("a0", (100, 12), (120, 12)), _s("a1_msb", (132, 4))),
    4: _layout(_PNUM, _u("a1_lsb", (46, 6), (60, 12)), _s("a2", (72, 10), (90, 1)), _u("aode", (91, 5)),
               _s("delta_n", (96, 16)), _s("cuc_msb", (120, 14))),
    5: _layout(_PNUM, _u("cuc_lsb", (46, 4)), _s("m0", (50, 2), (60, 22), (90, 8)), _s("cus", (98, 14), (120, 4)),
               _u("e_msb", (124, 10))),
    6: _layout(_PNUM, _u("e_lsb", (46, 6), (60, 16)), _u("sqrt_a", (76, 6), (90, 22), (120, 4)),
               _s("cic_msb", (124, 10))),
    7: _layout(_PNUM, _u("cic_lsb", (46, 6), (60, 2)), _s("cis", (62, 18)), _u("toe", (80, 2), (90, 15)),
               _s("i0_msb", (105, 7), (120, 14))),
    8: _layout(_PNUM, _u("i0_lsb", (46, 6), (60, 5)), _s("crc", (65, 17), (90, 1)), _s("crs", (91, 18)),
               _s("omega_dot_msb", (109, 3), (120, 16))),
    9: _layout(_PNUM, _u("omega_dot_lsb", (46, 5)), _s("omega0", (51, 1), (60, 22), (90, 9)),
               _s("omega_msb", (99, 13), (120, 14))),
    10: _layout(_PNUM, _u("omega_lsb", (46, 5)), _s("idot", (51, 1), (60, 13))),
}
# D2 fields split over two pages: name -> (MSB part, LSB part, bits of the LSB part)
_D2_SPLIT = {"a1": ("a1_msb", "a1_lsb", 18), "cuc": ("cuc_msb", "cuc_lsb", 4), "e": ("e_msb", "e_lsb", 22),
             "cic": ("cic_msb", "cic_lsb", 8), "i0": ("i0_msb", "i0_lsb", 11),
             "omega_dot": ("omega_dot_msb", "omega_dot_lsb", 5), "omega": ("omega_msb", "omega_lsb", 5)}


def decode_subframe(dwrds: Sequence[int], geo: bool) -> tuple[int, int, dict[str, int] | None]:
    """(FraID, D2 page number or 0, raw fields or None) of one subframe.

    Fields for D1 subframes 1-3 and D2 subframe 1 pages 1-10; None for the others (almanac,
    D2 subframes 2-5). BdsError for a bad length, parity, preamble or subframe/page number.
    """
    v = subframe_bits(dwrds)
    fraid = B.get(v, BITS, 15, 3)
    if not 1 <= fraid <= 5:
        raise BdsError("bds_subframe_id", f"FraID {fraid}")
    if not geo:
        layout = D1_LAYOUTS.get(fraid)
        return fraid, 0, (None if layout is None else B.unpack(v, BITS, layout))
    if fraid != 1:
        return fraid, 0, None
    pnum = B.get(v, BITS, 42, 4)
    if pnum not in D2_PAGE_LAYOUTS:
        raise BdsError("bds_subframe_id", f"D2 page {pnum}")
    return fraid, pnum, B.unpack(v, BITS, D2_PAGE_LAYOUTS[pnum])


def encode_subframe(fields: dict[str, int], geo: bool) -> list[int]:
    """The 10 SFRBX words of a D1 subframe 1-3 or a D2 subframe-1 page; inverse of
    :func:`decode_subframe` (preamble set, parity computed)."""
    layout = D2_PAGE_LAYOUTS[fields["pnum"]] if geo else D1_LAYOUTS[fields["fraid"]]
    return subframe_dwrds(B.pack({**fields, "preamble": PREAMBLE}, BITS, layout))


# ---- raw fields <-> ephemeris ----------------------------------------------------------------

def _combine(msb: int, lsb: int, n_lsb: int) -> int:
    return (msb << n_lsb) | lsb


def _toe_week(wn: int, toe_s: float, sow_s: float) -> int:
    if toe_s - sow_s < -HALF_WEEK_S:
        return wn + 1
    if toe_s - sow_s > HALF_WEEK_S:
        return wn - 1
    return wn


def _near(t_s: float, ref_s: float) -> float:
    """``t_s`` moved by whole weeks to within half a week of ``ref_s``."""
    return t_s + SECONDS_PER_WEEK * round((ref_s - t_s) / SECONDS_PER_WEEK)


def _ephemeris(f: dict[str, int], prn: int, sow1: int, t_rx_ns: int) -> KeplerEphemeris:
    """SI ephemeris from the merged raw fields of one set (BDS-SIS-ICD-B1I-3.0 Tables 5-9/5-11)."""
    sc = PI_GPS
    toe_bdt = f["toe"] * 8.0
    wn_toe = _toe_week(f["wn"], toe_bdt, float(sow1))
    week, toe_s = gps_from_bdt(wn_toe, toe_bdt)
    toc_s = _near(f["toc"] * 8.0 + BDT_TO_GPST_S, toe_s)
    return KeplerEphemeris(
        prn=prn, week=week, toe_s=toe_s, toc_s=toc_s, iode=f["aode"], iodc=f["aodc"],
        sqrt_a_sqrtm=f["sqrt_a"] * 2.0 ** -19, e=f["e"] * 2.0 ** -33,
        i0_rad=f["i0"] * 2.0 ** -31 * sc, omega0_rad=f["omega0"] * 2.0 ** -31 * sc,
        omega_rad=f["omega"] * 2.0 ** -31 * sc, m0_rad=f["m0"] * 2.0 ** -31 * sc,
        delta_n_rps=f["delta_n"] * 2.0 ** -43 * sc, idot_rps=f["idot"] * 2.0 ** -43 * sc,
        omega_dot_rps=f["omega_dot"] * 2.0 ** -43 * sc,
        cuc_rad=f["cuc"] * 2.0 ** -31, cus_rad=f["cus"] * 2.0 ** -31,
        crc_m=f["crc"] * 2.0 ** -6, crs_m=f["crs"] * 2.0 ** -6,
        cic_rad=f["cic"] * 2.0 ** -31, cis_rad=f["cis"] * 2.0 ** -31,
        af0_s=f["a0"] * 2.0 ** -33, af1_sps=f["a1"] * 2.0 ** -50, af2_sps2=f["a2"] * 2.0 ** -66,
        tgd_s=f["tgd1"] * 1e-10, tgd2_s=f["tgd2"] * 1e-10, ura_index=f["urai"], health=f["sath1"],
        t_rx_ns=t_rx_ns, system="C")


def merged_d1(sfs: dict[int, dict[str, int]]) -> dict[str, int]:
    """The raw fields of D1 subframes 1-3 as one set (toe joined from its two parts)."""
    f = {**sfs[3], **sfs[2], **sfs[1]}
    f["toe"] = _combine(sfs[2]["toe_msb"], sfs[3]["toe_lsb"], 15)
    return f


def merged_d2(pages: dict[int, dict[str, int]]) -> dict[str, int]:
    """The raw fields of D2 pages 1-10 as one set (the fields split over two pages joined)."""
    f: dict[str, int] = {}
    for k in range(10, 0, -1):
        if k in pages:
            f.update(pages[k])
    for name, (msb, lsb, n) in _D2_SPLIT.items():
        f[name] = _combine(f[msb], f[lsb], n)
    return f


def ephemeris_from_d1(sfs: dict[int, dict[str, int]], prn: int, t_rx_ns: int = 0) -> KeplerEphemeris:
    return _ephemeris(merged_d1(sfs), prn, sfs[1]["sow"], t_rx_ns)


def ephemeris_from_d2(pages: dict[int, dict[str, int]], prn: int, t_rx_ns: int = 0) -> KeplerEphemeris:
    return _ephemeris(merged_d2(pages), prn, pages[1]["sow"], t_rx_ns)


def _raw(eph: KeplerEphemeris, sow1_bdt: int) -> dict[str, int]:
    """The raw integers of ``eph`` (rounded to the broadcast LSB), WN the transmission week."""
    def q(value: float, lsb: float) -> int:
        return int(round(value / lsb))

    sc = PI_GPS
    wn_toe, toe_bdt = bdt_from_gps(eph.week, eph.toe_s)
    toc_bdt = (eph.toc_s - BDT_TO_GPST_S) % SECONDS_PER_WEEK
    return {"wn": wn_toe - _toe_week(0, toe_bdt, float(sow1_bdt)), "toe": q(toe_bdt, 8.0),
            "toc": q(toc_bdt, 8.0), "aode": eph.iode, "aodc": eph.iodc, "sath1": eph.health,
            "urai": eph.ura_index, "tgd1": q(eph.tgd_s, 1e-10), "tgd2": q(eph.tgd2_s, 1e-10),
            "sqrt_a": q(eph.sqrt_a_sqrtm, 2.0 ** -19), "e": q(eph.e, 2.0 ** -33),
            "i0": q(eph.i0_rad / sc, 2.0 ** -31), "omega0": q(eph.omega0_rad / sc, 2.0 ** -31),
            "omega": q(eph.omega_rad / sc, 2.0 ** -31), "m0": q(eph.m0_rad / sc, 2.0 ** -31),
            "delta_n": q(eph.delta_n_rps / sc, 2.0 ** -43), "idot": q(eph.idot_rps / sc, 2.0 ** -43),
            "omega_dot": q(eph.omega_dot_rps / sc, 2.0 ** -43), "cuc": q(eph.cuc_rad, 2.0 ** -31),
            "cus": q(eph.cus_rad, 2.0 ** -31), "crc": q(eph.crc_m, 2.0 ** -6), "crs": q(eph.crs_m, 2.0 ** -6),
            "cic": q(eph.cic_rad, 2.0 ** -31), "cis": q(eph.cis_rad, 2.0 ** -31),
            "a0": q(eph.af0_s, 2.0 ** -33), "a1": q(eph.af1_sps, 2.0 ** -50), "a2": q(eph.af2_sps2, 2.0 ** -66)}


def _split_msb(x: int, n_lsb: int) -> tuple[int, int]:
    return x >> n_lsb, x & ((1 << n_lsb) - 1)


def d1_fields(eph: KeplerEphemeris, sow1_bdt: int) -> dict[int, dict[str, int]]:
    """Raw subframes 1-3 of ``eph`` for a frame whose subframe 1 starts at BDT ``sow1_bdt``."""
    r = _raw(eph, sow1_bdt)
    toe_msb, toe_lsb = _split_msb(r["toe"], 15)
    out = {k: {**r, "fraid": k, "sow": sow1_bdt + 6 * (k - 1)} for k in (1, 2, 3)}
    out[2]["toe_msb"], out[3]["toe_lsb"] = toe_msb, toe_lsb
    return out


def d2_fields(eph: KeplerEphemeris, sow1_bdt: int) -> dict[int, dict[str, int]]:
    """Raw subframe-1 pages 1-10 of ``eph`` for a cycle whose page 1 starts at BDT ``sow1_bdt``."""
    r = _raw(eph, sow1_bdt)
    for name, (msb, lsb, n) in _D2_SPLIT.items():
        r[msb], r[lsb] = _split_msb(r[name], n)
    return {k: {**r, "fraid": 1, "pnum": k, "sow": sow1_bdt + 3 * (k - 1)} for k in range(1, 11)}


def encode_frames(eph: KeplerEphemeris, sow1_bdt: int) -> list[list[int]]:
    """SFRBX words of ``eph``: D1 subframes 1-3, or (GEO) the D2 subframe-1 pages 1-10."""
    geo = is_beidou_geo("C", eph.prn)
    fields = d2_fields(eph, sow1_bdt) if geo else d1_fields(eph, sow1_bdt)
    return [encode_subframe(fields[k], geo) for k in sorted(fields)]


def broadcast(eph: KeplerEphemeris, sow1_bdt: int) -> KeplerEphemeris:
    """``eph`` with every value on the D1/D2 grid (what a receiver decodes from the air)."""
    if is_beidou_geo("C", eph.prn):
        return ephemeris_from_d2(d2_fields(eph, sow1_bdt), eph.prn, eph.t_rx_ns)
    return ephemeris_from_d1(d1_fields(eph, sow1_bdt), eph.prn, eph.t_rx_ns)


# ---- assembling ------------------------------------------------------------------------------

class BdsAssembler:
    """Collects D1 subframes 1-3 or D2 pages 1-10 per satellite; issues an ephemeris when a set of
    one frame (D1: SOW 6 s apart; D2: pages 3 s apart) is complete and has toc = toe. A set
    already issued with the same fields is not issued again (``bds_eph_repeats``)."""

    def __init__(self):
        self._store: dict[int, dict[int, dict[str, int]]] = {}
        self._issued: dict[int, tuple] = {}
        self.counters = {"bds_subframes": 0, "bds_parity": 0, "bds_preamble": 0, "bds_subframe_id": 0,
                         "bds_length": 0, "bds_other_subframes": 0, "bds_sets_inconsistent": 0,
                         "bds_values": 0, "bds_ephemerides": 0, "bds_eph_repeats": 0}

    def push(self, prn: int, dwrds: Sequence[int], t_rx_ns: int = 0) -> KeplerEphemeris | None:
        c = self.counters
        geo = is_beidou_geo("C", prn)
        try:
            fraid, pnum, fields = decode_subframe(dwrds, geo)
        except BdsError as e:
            c[e.reason] += 1
            return None
        c["bds_subframes"] += 1
        if fields is None:
            c["bds_other_subframes"] += 1
            return None
        store = self._store.setdefault(prn, {})
        key = pnum if geo else fraid
        store[key] = fields
        need = (1, 3, 4, 5, 6, 7, 8, 9, 10) if geo else (1, 2, 3)
        if any(k not in store for k in need):
            return None
        step = 3 if geo else 6
        base = store[1]["sow"]
        if any(store[k]["sow"] != base + step * (k - 1) for k in need):
            return None                           # pieces of different frames: wait
        f = merged_d2(store) if geo else merged_d1(store)
        if f["toc"] != f["toe"]:
            c["bds_sets_inconsistent"] += 1
            return None
        eph = _ephemeris(f, prn, base, t_rx_ns)
        if eph.sqrt_a_sqrtm == 0.0:
            c["bds_values"] += 1
            return None
        issued = tuple(sorted((k, v) for s in need for k, v in store[s].items() if k not in ("sow", "pnum", "fraid")))
        if self._issued.get(prn) == issued:
            c["bds_eph_repeats"] += 1
            return None
        self._issued[prn] = issued
        c["bds_ephemerides"] += 1
        return eph
