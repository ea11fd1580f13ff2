"""BeiDou B-CNAV1 (the B1C data component) <-> :class:`KeplerEphemeris` (CNAV-type orbit).

Facts: BDS-SIS-ICD-B1C-1.0 section 6 (frame, subframes 2 and 3, CRC-24Q; Ephemeris I/II and
Clock parameter layouts, shared with B-CNAV2) as cssrlib 1.4 ``rawnav.decode_bds_b1c`` and
GNSS-SDR's B-CNAV2 type-10/11 decoder read them; the u-blox packing was worked out on the real
F9-class log (BeiDou sigId 6, ``tests/test_beidou_cnav1.py``).

A B-CNAV1 frame lasts 18 s: subframe 1 (PRN and SOH, seconds of the hour / 18), subframe 2
(600 bits: WN, HOW, IODC, IODE, Ephemeris I, Ephemeris II, Clock, group delays, CRC-24Q over
the first 576 bits), subframe 3 (264 bits: page type, health HS, integrity flags DIF/SIF/AIF,
SISMAI, a page body, CRC-24Q over the first 240 bits). u-blox sends each subframe, already
LDPC-decoded, as its own RXM-SFRBX, first bit first:

=========  =========  ==================================================================
subframe   numWords   bits
=========  =========  ==================================================================
1          3          the BCH(21,6) codeword of the PRN, the BCH(51,8) codeword of SOH
                      (each message first, then its parity), 24 zero bits (``extra``)
2          19         the 600 bits, then 8 bits unread (``extra``)
3          9          the 264 bits, then 24 bits unread (``extra``)
=========  =========  ==================================================================

(all 51 subframes 2 and 32 subframes 3 of the real log pass their CRC at these positions; every
subframe 1 carries its satellite's PRN, and its SOH counts up by one per frame). The two
subframe-1 codes are systematic cyclic codes; their generators were not in the sources at
hand and are computed from the real codewords (the GF(2) greatest common divisor of the 10
PRN and 7 SOH codewords of the log, of degree exactly 15 and 43 = n - k, so each is the
generator, and every real codeword is its message times x^(n-k) plus the remainder).
cssrlib 1.4 reads SOH at bit 6 (inside the PRN parity); the SOH is at bit 21. The receiver
sends the subframes 3 and 2 of a frame together at its end.

**Orbit.** The CNAV-type parameters: the semi-major axis at toe is A0 = A_ref + dA with A_ref =
27 906 100 m (MEO) or 42 162 200 m (IGSO, GEO) by the broadcast SatType; ``sqrt_a_sqrtm`` =
sqrt(A0), ``a_dot_mps`` = Adot, ``delta_n_rps`` = dn0 and ``delta_n_dot_rps2`` = its rate (the
user algorithm, BDS-SIS-ICD-B1C 7.2.1, is the core's). Time: WN and toe/toc are BDT (toe, toc
in 300 s units); GPS week and seconds as for D1/D2 (BDT + 14 s, week + 1356), the week of toe
moved by one when toe and the hour of week are more than half a week apart.

Ephemeris fields: ``iode``/``iodc`` = IODE/IODC (IODE is the 8 LSBs of IODC, checked),
``health`` = HS of subframe 3, ``tgd_s`` = TGD_B1Cp, ``tgd2_s`` = TGD_B2ap (2^-34 s);
ISC_B1Cd, SISAI and SISMAI are not kept (``ura_index`` 0). An ephemeris is issued from a
subframe 2 once a subframe 3 of the satellite (its health) has arrived.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

from core.constants import PI_GPS, SECONDS_PER_WEEK
from core.frames import KeplerEphemeris
from core.gnss.signals import is_beidou_geo
from core.gnss.timescales import BDT_TO_GPST_S, bdt_from_gps, gps_from_bdt
from drivers.gnss import bitfields as B
from drivers.gnss.crc24q import crc24q

SF1_WORDS, SF2_WORDS, SF3_WORDS = 3, 19, 9
SF2_BITS, SF3_BITS = 600, 264
HALF_WEEK_S = SECONDS_PER_WEEK / 2
A_REF_MEO_M = 27_906_100.0
A_REF_IGSO_GEO_M = 42_162_200.0
SAT_GEO, SAT_IGSO, SAT_MEO = 1, 2, 3
# generators of the subframe-1 codes (module docstring): BCH(21,6) for the PRN, BCH(51,8) for SOH
G_PRN = 0b1010010011001011
G_SOH = 0b11110011101010010000010110110100101111100011


class Cnav1Error(ValueError):
    """A subframe that cannot be used; ``reason`` is the counter name."""

    def __init__(self, reason: str, detail: str = ""):
        super().__init__(f"{reason}: {detail}" if detail else reason)
        self.reason = reason


def _f(name: str, pos: int, n: int, signed: bool = False):
    return (name, ((pos, n),), signed)


# 0-based bit positions in subframe 2 (600 bits); every bit is in the table
SF2_LAYOUT = (
    _f("wn", 0, 13), _f("how", 13, 8), _f("iodc", 21, 10), _f("iode", 31, 8),
    # Ephemeris I (203 bits)
    _f("toe", 39, 11), _f("sat_type", 50, 2), _f("delta_a", 52, 26, True), _f("a_dot", 78, 25, True),
    _f("delta_n0", 103, 17, True), _f("delta_n0_dot", 120, 23, True), _f("m0", 143, 33, True),
    _f("e", 176, 33), _f("omega", 209, 33, True),
    # Ephemeris II (222 bits)
    _f("omega0", 242, 33, True), _f("i0", 275, 33, True), _f("omega_dot", 308, 19, True),
    _f("idot", 327, 15, True), _f("cis", 342, 16, True), _f("cic", 358, 16, True),
    _f("crs", 374, 24, True), _f("crc", 398, 24, True), _f("cus", 422, 21, True), _f("cuc", 443, 21, True),
    # Clock (69 bits), group delays
    _f("toc", 464, 11), _f("a0", 475, 25, True), _f("a1", 500, 22, True), _f("a2", 522, 11, True),
    _f("tgd_b2ap", 533, 12, True), _f("isc_b1cd", 545, 12, True), _f("tgd_b1cp", 557, 12, True),
    _f("rev", 569, 7), _f("crc24", 576, 24),
)
SF3_LAYOUT = (
    _f("page_type", 0, 6), _f("hs", 6, 2), _f("dif", 8, 1), _f("sif", 9, 1), _f("aif", 10, 1),
    _f("sismai", 11, 4), _f("body", 15, 225), _f("crc24", 240, 24),
)


@dataclass(frozen=True, slots=True)
class Cnav1Subframe:
    """One decoded subframe: ``number`` 1, 2 or 3, its fields, the trailing bits u-blox adds."""

    number: int
    fields: dict
    extra: int = 0


def _gf2_mod(v: int, g: int) -> int:
    while v.bit_length() >= g.bit_length():
        v ^= g << (v.bit_length() - g.bit_length())
    return v


def _codeword(message: int, g: int) -> int:
    shift = g.bit_length() - 1
    return (message << shift) | _gf2_mod(message << shift, g)


def decode_subframe(dwrds: Sequence[int]) -> Cnav1Subframe:
    """3, 19 or 9 SFRBX words -> :class:`Cnav1Subframe`; Cnav1Error ``cnav1_length``,
    ``cnav1_crc`` (subframes 2, 3) or ``cnav1_sf1_code`` (a subframe-1 codeword that is none)."""
    n = len(dwrds)
    v = B.concat(dwrds, 32)
    if n == SF1_WORDS:
        total = 32 * n
        prn_cw, soh_cw = B.get(v, total, 0, 21), B.get(v, total, 21, 51)
        if _gf2_mod(prn_cw, G_PRN) or _gf2_mod(soh_cw, G_SOH):
            raise Cnav1Error("cnav1_sf1_code")
        return Cnav1Subframe(1, {"prn": prn_cw >> 15, "soh": soh_cw >> 43}, B.get(v, total, 72, total - 72))
    if n not in (SF2_WORDS, SF3_WORDS):
        raise Cnav1Error("cnav1_length", f"{n} words")
    bits, layout, number = (SF2_BITS, SF2_LAYOUT, 2) if n == SF2_WORDS else (SF3_BITS, SF3_LAYOUT, 3)
    extra_bits = 32 * n - bits
    body = v >> extra_bits
    ok = crc24q(body >> 24, bits - 24) == body & 0xFFFFFF  # checksum-check
    if not ok:
        raise Cnav1Error("cnav1_crc", f"subframe {number}")
    return Cnav1Subframe(number, B.unpack(body, bits, layout), v & ((1 << extra_bits) - 1))


def encode_subframe(sf: Cnav1Subframe) -> list[int]:
    """The SFRBX words of a subframe (CRC computed for 2 and 3); inverse of :func:`decode_subframe`."""
    if sf.number == 1:
        total = 32 * SF1_WORDS
        prn, soh = sf.fields["prn"], sf.fields["soh"]
        if not (0 <= prn < 64 and 0 <= soh < 256 and 0 <= sf.extra < (1 << (total - 72))):
            raise ValueError(f"B-CNAV1 subframe 1: PRN {prn}, SOH {soh}, extra {sf.extra}")
        v = B.put(B.put(0, total, 0, 21, _codeword(prn, G_PRN)), total, 21, 51, _codeword(soh, G_SOH))
        return B.split(v | sf.extra, total, 32)
    bits, layout, n = (SF2_BITS, SF2_LAYOUT, SF2_WORDS) if sf.number == 2 else (SF3_BITS, SF3_LAYOUT, SF3_WORDS)
    body = B.pack({**sf.fields, "crc24": 0}, bits, layout)
    body |= crc24q(body >> 24, bits - 24)
    extra_bits = 32 * n - bits
    if not 0 <= sf.extra < (1 << extra_bits):
        raise ValueError(f"extra = {sf.extra} does not fit {extra_bits} bits")
    return B.split((body << extra_bits) | sf.extra, 32 * n, 32)


# ---- raw fields <-> ephemeris ----------------------------------------------------------------

def a_ref_m(sat_type: int) -> float:
    return A_REF_MEO_M if sat_type == SAT_MEO else A_REF_IGSO_GEO_M


def _toe_week(wn: int, toe_s: float, t_tx_s: float) -> int:
    if toe_s - t_tx_s < -HALF_WEEK_S:
        return wn + 1
    if toe_s - t_tx_s > HALF_WEEK_S:
        return wn - 1
    return wn


def _near(t_s: float, ref_s: float) -> float:
    return t_s + SECONDS_PER_WEEK * round((ref_s - t_s) / SECONDS_PER_WEEK)


def ephemeris_from_fields(sf2: dict, hs: int, prn: int, t_rx_ns: int = 0) -> KeplerEphemeris:
    """SI ephemeris (GPS time) from the raw subframe-2 fields and the HS of a subframe 3."""
    sc = PI_GPS
    toe_bdt = sf2["toe"] * 300.0
    wn_toe = _toe_week(sf2["wn"], toe_bdt, sf2["how"] * 3600.0)
    week, toe_s = gps_from_bdt(wn_toe, toe_bdt)
    a0 = a_ref_m(sf2["sat_type"]) + sf2["delta_a"] * 2.0 ** -9
    return KeplerEphemeris(
        prn=prn, week=week, toe_s=toe_s, toc_s=_near(sf2["toc"] * 300.0 + BDT_TO_GPST_S, toe_s),
        iode=sf2["iode"], iodc=sf2["iodc"], sqrt_a_sqrtm=a0 ** 0.5, e=sf2["e"] * 2.0 ** -34,
        i0_rad=sf2["i0"] * 2.0 ** -32 * sc, omega0_rad=sf2["omega0"] * 2.0 ** -32 * sc,
        omega_rad=sf2["omega"] * 2.0 ** -32 * sc, m0_rad=sf2["m0"] * 2.0 ** -32 * sc,
        delta_n_rps=sf2["delta_n0"] * 2.0 ** -44 * sc, idot_rps=sf2["idot"] * 2.0 ** -44 * sc,
        omega_dot_rps=sf2["omega_dot"] * 2.0 ** -44 * sc,
        cuc_rad=sf2["cuc"] * 2.0 ** -30, cus_rad=sf2["cus"] * 2.0 ** -30,
        crc_m=sf2["crc"] * 2.0 ** -8, crs_m=sf2["crs"] * 2.0 ** -8,
        cic_rad=sf2["cic"] * 2.0 ** -30, cis_rad=sf2["cis"] * 2.0 ** -30,
        af0_s=sf2["a0"] * 2.0 ** -34, af1_sps=sf2["a1"] * 2.0 ** -50, af2_sps2=sf2["a2"] * 2.0 ** -66,
        tgd_s=sf2["tgd_b1cp"] * 2.0 ** -34, tgd2_s=sf2["tgd_b2ap"] * 2.0 ** -34, health=hs,
        t_rx_ns=t_rx_ns, system="C", a_dot_mps=sf2["a_dot"] * 2.0 ** -21,
        delta_n_dot_rps2=sf2["delta_n0_dot"] * 2.0 ** -57 * sc)


def sat_type_of(eph: KeplerEphemeris) -> int:
    """GEO by PRN, else IGSO above 35 000 km semi-major axis, else MEO."""
    if is_beidou_geo("C", eph.prn):
        return SAT_GEO
    return SAT_IGSO if eph.sqrt_a_sqrtm ** 2 > 35.0e6 else SAT_MEO


def fields_from_ephemeris(eph: KeplerEphemeris, how: int) -> dict:
    """Raw subframe-2 fields of ``eph`` sent in BDT hour of week ``how`` (LSB-rounded;
    ValueError if out of range)."""
    def q(value: float, lsb: float) -> int:
        return int(round(value / lsb))

    if eph.iode != eph.iodc & 0xFF:
        raise ValueError(f"B-CNAV1 IODE {eph.iode} is not the 8 LSBs of IODC {eph.iodc}")
    sc = PI_GPS
    wn_toe, toe_bdt = bdt_from_gps(eph.week, eph.toe_s)
    st = sat_type_of(eph)
    return {"wn": wn_toe - _toe_week(0, toe_bdt, how * 3600.0), "how": how, "iodc": eph.iodc,
            "iode": eph.iode, "toe": q(toe_bdt, 300.0), "sat_type": st,
            "delta_a": q(eph.sqrt_a_sqrtm ** 2 - a_ref_m(st), 2.0 ** -9), "a_dot": q(eph.a_dot_mps, 2.0 ** -21),
            "delta_n0": q(eph.delta_n_rps / sc, 2.0 ** -44),
            "delta_n0_dot": q(eph.delta_n_dot_rps2 / sc, 2.0 ** -57), "m0": q(eph.m0_rad / sc, 2.0 ** -32),
            "e": q(eph.e, 2.0 ** -34), "omega": q(eph.omega_rad / sc, 2.0 ** -32),
            "omega0": q(eph.omega0_rad / sc, 2.0 ** -32), "i0": q(eph.i0_rad / sc, 2.0 ** -32),
            "omega_dot": q(eph.omega_dot_rps / sc, 2.0 ** -44), "idot": q(eph.idot_rps / sc, 2.0 ** -44),
            "cis": q(eph.cis_rad, 2.0 ** -30), "cic": q(eph.cic_rad, 2.0 ** -30), "crs": q(eph.crs_m, 2.0 ** -8),
            "crc": q(eph.crc_m, 2.0 ** -8), "cus": q(eph.cus_rad, 2.0 ** -30), "cuc": q(eph.cuc_rad, 2.0 ** -30),
            "toc": q((eph.toc_s - BDT_TO_GPST_S) % SECONDS_PER_WEEK, 300.0), "a0": q(eph.af0_s, 2.0 ** -34),
            "a1": q(eph.af1_sps, 2.0 ** -50), "a2": q(eph.af2_sps2, 2.0 ** -66),
            "tgd_b1cp": q(eph.tgd_s, 2.0 ** -34), "tgd_b2ap": q(eph.tgd2_s, 2.0 ** -34)}


def encode_frame(eph: KeplerEphemeris, sow_bdt: int) -> list[list[int]]:
    """Subframes 1, 3 and 2 (u-blox's order) of a frame that starts at BDT ``sow_bdt`` (a
    multiple of 18 s); subframe 3 is a page of type 1 with HS = ``eph.health``, body zero."""
    if sow_bdt % 18:
        raise ValueError(f"B-CNAV1 frame start {sow_bdt} s is not a multiple of 18 s")
    if not 0 <= eph.health < 4:
        raise ValueError(f"B-CNAV1 HS {eph.health} does not fit 2 bits")
    sf1 = Cnav1Subframe(1, {"prn": eph.prn, "soh": (sow_bdt % 3600) // 18})
    sf3 = Cnav1Subframe(3, {"page_type": 1, "hs": eph.health})
    sf2 = Cnav1Subframe(2, fields_from_ephemeris(eph, sow_bdt // 3600))
    return [encode_subframe(s) for s in (sf1, sf3, sf2)]


def broadcast(eph: KeplerEphemeris, sow_bdt: int) -> KeplerEphemeris:
    """``eph`` with every value on the B-CNAV1 grid (what a receiver decodes from the air)."""
    return ephemeris_from_fields(fields_from_ephemeris(eph, int(sow_bdt) // 3600), eph.health,
                                 eph.prn, eph.t_rx_ns)


# ---- assembling ------------------------------------------------------------------------------

class Cnav1Assembler:
    """Issues an ephemeris per satellite from its latest subframe 2 once a subframe 3 (health)
    has arrived; a subframe 2 whose IODE is not the 8 LSBs of its IODC is counted
    ``cnav1_values``, a set already issued (same fields and health) ``cnav1_eph_repeats``."""

    def __init__(self):
        self._sf2: dict[int, dict] = {}
        self._hs: dict[int, int] = {}
        self._issued: dict[int, tuple] = {}
        self.counters = {"cnav1_subframes": 0, "cnav1_crc": 0, "cnav1_length": 0, "cnav1_sf1_code": 0,
                         "cnav1_values": 0,
                         "cnav1_ephemerides": 0, "cnav1_eph_repeats": 0}

    def push(self, prn: int, dwrds: Sequence[int], t_rx_ns: int = 0) -> KeplerEphemeris | None:
        c = self.counters
        try:
            sf = decode_subframe(dwrds)
        except Cnav1Error as e:
            c[e.reason] += 1
            return None
        c["cnav1_subframes"] += 1
        if sf.number == 1:
            return None
        if sf.number == 3:
            self._hs[prn] = sf.fields["hs"]
        else:
            f = sf.fields
            if f["iode"] != f["iodc"] & 0xFF or f["e"] == 0:
                c["cnav1_values"] += 1
                return None
            self._sf2[prn] = f
        if prn not in self._sf2 or prn not in self._hs:
            return None
        f, hs = self._sf2[prn], self._hs[prn]
        key = (tuple(sorted((k, v) for k, v in f.items() if k not in ("how", "crc24"))), hs)
        if self._issued.get(prn) == key:
            c["cnav1_eph_repeats"] += 1
            return None
        self._issued[prn] = key
        c["cnav1_ephemerides"] += 1
        return ephemeris_from_fields(f, hs, prn, t_rx_ns)
