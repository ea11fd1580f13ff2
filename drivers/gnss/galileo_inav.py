"""Galileo I/NAV (E1-B) navigation message: u-blox page pairs <-> words <-> :class:`KeplerEphemeris`.

Facts: Galileo OS SIS ICD (issue 2.x) 4.3.2 (page layout), 4.3.3.2 (CRC-24Q), 4.3.5 (word types
1-5, Tables 40-44) and 5.1.2 (GST), as quoted and cross-checked against three implementations in
../shared/reference/multi-gnss.md sections 1.5 and 2.

u-blox delivers one nominal page (its even and odd parts, which the receiver has paired) per
RXM-SFRBX of 8 words, read as one 256-bit big-endian string (checked on all 396 E1-B pages of the
real F9-class log: every CRC passes at these positions, the pad bytes are zero)::

    bits   0..119  even part: E/O = 0, page type, word bits 1..112, tail (6)
    bits 120..127  pad
    bits 128..247  odd part:  E/O = 1, page type, word bits 113..128, reserved 1 (40, OSNMA on
                              E1-B), SAR (22), spare (2), CRC (24), reserved 2 (8, SSP), tail (6)
    bits 248..255  pad

The CRC-24Q covers the even part without its tail (114 bits) followed by the odd part up to and
including the spare bits (82 bits): 196 bits. Page type 1 is an alert page (no word). The tails
are not protected by the CRC and are kept as received (three real pages carry non-zero tails).

A word is 128 bits: word type (6) and 122 data bits. Word types 1-4 carry the ephemeris and
clock, each with the 10-bit IODnav; word type 5 the BGDs, health and the transmission time (GST
week, time of week). An ephemeris is assembled when words 1-4 of one satellite carry the same
IODnav and a word 5 has arrived (:class:`InavAssembler`).

Time: GST seconds of week are GPS seconds of week, GPS week = GST week + 1024
(``core.gnss.timescales.gps_from_gst``); the week of toe is the word-5 week, moved by one when
toe and the word-5 time of week are more than half a week apart. GGTO (a few ns) is ignored.

Health in :attr:`KeplerEphemeris.health` uses the RINEX 3 packing (bit 0 E1-B DVS, bits 1-2 E1-B
HS, bits 6 / 7-8 E5b DVS / HS; the E5a bits 3-5 belong to F/NAV and are 0 here);
``tgd_s`` = BGD(E1, E5b), ``tgd2_s`` = BGD(E1, E5a), ``ura_index`` = SISA(E1, E5b).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

from core.constants import PI_GPS, SECONDS_PER_WEEK
from core.frames import KeplerEphemeris
from core.gnss.timescales import GST_WEEK_OFFSET
from drivers.gnss import bitfields as B
from drivers.gnss.crc24q import crc24q

PAGE_WORDS = 8                      # u-blox SFRBX words per page
PAGE_BITS = 32 * PAGE_WORDS
WORD_BITS = 128
HALF_WEEK_S = SECONDS_PER_WEEK / 2
MAX_TIME_JUMP_S = 7200.0            # a longer gap in a satellite's GST drops its stored words
EPHEMERIS_WORDS = (1, 2, 3, 4, 5)


class InavError(ValueError):
    """A page that cannot be used; ``reason`` is the counter name."""

    def __init__(self, reason: str, detail: str = ""):
        super().__init__(f"{reason}: {detail}" if detail else reason)
        self.reason = reason


# ---- pages ---------------------------------------------------------------------------------

@dataclass(frozen=True, slots=True)
class InavPage:
    """One nominal page as u-blox delivers it; ``word`` is the 128-bit word it carries."""

    word: int
    reserved1: int = 0              # 40 bits (OSNMA on E1-B)
    sar: int = 0                    # 22 bits
    spare: int = 0                  # 2 bits
    ssp: int = 0                    # 8 bits (reserved 2)
    even_tail: int = 0              # 6 bits each, not covered by the CRC
    odd_tail: int = 0

    @property
    def word_type(self) -> int:
        return self.word >> (WORD_BITS - 6)


def _crc_input(v: int) -> int:
    return (B.get(v, PAGE_BITS, 0, 114) << 82) | B.get(v, PAGE_BITS, 128, 82)


def decode_page(dwrds: Sequence[int]) -> InavPage:
    """8 SFRBX words -> :class:`InavPage`; :class:`InavError` ``inav_length``, ``inav_even_odd``,
    ``inav_crc`` or ``inav_alert`` (an alert page, page type 1)."""
    if len(dwrds) != PAGE_WORDS:
        raise InavError("inav_length", f"{len(dwrds)} words")
    v = B.concat(dwrds, 32)
    if B.get(v, PAGE_BITS, 0, 1) != 0 or B.get(v, PAGE_BITS, 128, 1) != 1:
        raise InavError("inav_even_odd")
    ok = crc24q(_crc_input(v), 196) == B.get(v, PAGE_BITS, 210, 24)  # checksum-check
    if not ok:
        raise InavError("inav_crc")
    if B.get(v, PAGE_BITS, 1, 1) or B.get(v, PAGE_BITS, 129, 1):
        raise InavError("inav_alert")
    word = (B.get(v, PAGE_BITS, 2, 112) << 16) | B.get(v, PAGE_BITS, 130, 16)
    return InavPage(word=word, reserved1=B.get(v, PAGE_BITS, 146, 40), sar=B.get(v, PAGE_BITS, 186, 22),
                    spare=B.get(v, PAGE_BITS, 208, 2), ssp=B.get(v, PAGE_BITS, 234, 8),
                    even_tail=B.get(v, PAGE_BITS, 114, 6), odd_tail=B.get(v, PAGE_BITS, 242, 6))


def encode_page(page: InavPage) -> list[int]:
    """The 8 SFRBX words of a nominal page (CRC computed); inverse of :func:`decode_page`."""
    v = 0
    v = B.put(v, PAGE_BITS, 128, 1, 1)                       # odd part: E/O = 1; page types 0
    v = B.put(v, PAGE_BITS, 2, 112, page.word >> 16)
    v = B.put(v, PAGE_BITS, 130, 16, page.word & 0xFFFF)
    for pos, n, x, name in ((146, 40, page.reserved1, "reserved1"), (186, 22, page.sar, "sar"),
                            (208, 2, page.spare, "spare"), (234, 8, page.ssp, "ssp"),
                            (114, 6, page.even_tail, "even_tail"), (242, 6, page.odd_tail, "odd_tail")):
        if not 0 <= x < (1 << n):
            raise ValueError(f"{name} = {x} does not fit {n} bits")
        v = B.put(v, PAGE_BITS, pos, n, x)
    v = B.put(v, PAGE_BITS, 210, 24, crc24q(_crc_input(v), 196))
    return B.split(v, PAGE_BITS, 32)


# ---- words ---------------------------------------------------------------------------------
# (name, ((0-based position in the 128-bit word, bits),), signed); positions are the ICD's
# 1-based ones minus 1 (multi-gnss.md section 2 table). Every bit of a word is in its table.

def _f(name: str, pos1: int, n: int, signed: bool = False):
    return (name, ((pos1 - 1, n),), signed)


WORD_LAYOUTS: dict[int, tuple] = {
    0: (_f("type", 1, 6), _f("time", 7, 2), _f("spare", 9, 88), _f("wn", 97, 12), _f("tow", 109, 20)),
    1: (_f("type", 1, 6), _f("iodnav", 7, 10), _f("toe", 17, 14), _f("m0", 31, 32, True),
        _f("e", 63, 32), _f("sqrt_a", 95, 32), _f("reserved", 127, 2)),
    2: (_f("type", 1, 6), _f("iodnav", 7, 10), _f("omega0", 17, 32, True), _f("i0", 49, 32, True),
        _f("omega", 81, 32, True), _f("idot", 113, 14, True), _f("reserved", 127, 2)),
    3: (_f("type", 1, 6), _f("iodnav", 7, 10), _f("omega_dot", 17, 24, True), _f("delta_n", 41, 16, True),
        _f("cuc", 57, 16, True), _f("cus", 73, 16, True), _f("crc", 89, 16, True), _f("crs", 105, 16, True),
        _f("sisa", 121, 8)),
    4: (_f("type", 1, 6), _f("iodnav", 7, 10), _f("svid", 17, 6), _f("cic", 23, 16, True),
        _f("cis", 39, 16, True), _f("toc", 55, 14), _f("af0", 69, 31, True), _f("af1", 100, 21, True),
        _f("af2", 121, 6, True), _f("spare", 127, 2)),
    5: (_f("type", 1, 6), _f("ai0", 7, 11), _f("ai1", 18, 11, True), _f("ai2", 29, 14, True),
        _f("region", 43, 5), _f("bgd_e1e5a", 48, 10, True), _f("bgd_e1e5b", 58, 10, True),
        _f("e5b_hs", 68, 2), _f("e1b_hs", 70, 2), _f("e5b_dvs", 72, 1), _f("e1b_dvs", 73, 1),
        _f("wn", 74, 12), _f("tow", 86, 20), _f("spare", 106, 23)),
}


def decode_word(word: int) -> dict[str, int] | None:
    """The raw fields of a word of type 0-5 (None for the other types)."""
    layout = WORD_LAYOUTS.get(word >> (WORD_BITS - 6))
    return None if layout is None else B.unpack(word, WORD_BITS, layout)


def encode_word(fields: dict[str, int]) -> int:
    """The 128-bit word of ``fields`` (its ``type`` 0-5); ValueError for a field that does not fit."""
    return B.pack(fields, WORD_BITS, WORD_LAYOUTS[fields["type"]])


def word_time(fields: dict[str, int]) -> tuple[int, int] | None:
    """(GST week, time of week) a word type 5, or a type 0 with time field 2, carries."""
    if fields["type"] == 5 or (fields["type"] == 0 and fields["time"] == 2):
        return fields["wn"], fields["tow"]
    return None


# ---- words 1-5 <-> ephemeris ---------------------------------------------------------------

def _toe_week(wn: int, toe_s: float, tow_s: float) -> int:
    if toe_s - tow_s < -HALF_WEEK_S:
        return wn + 1
    if toe_s - tow_s > HALF_WEEK_S:
        return wn - 1
    return wn


def _near(t_s: float, ref_s: float) -> float:
    """``t_s`` moved by whole weeks to within half a week of ``ref_s``."""
    return t_s + SECONDS_PER_WEEK * round((ref_s - t_s) / SECONDS_PER_WEEK)


def ephemeris_from_words(words: dict[int, dict[str, int]], prn: int, t_rx_ns: int = 0) -> KeplerEphemeris:
    """SI ephemeris (GPS time) from the raw fields of words 1-5 (OS SIS ICD Tables 40-44 scales)."""
    w1, w2, w3, w4, w5 = (words[k] for k in EPHEMERIS_WORDS)
    sc = PI_GPS
    toe_s = w1["toe"] * 60.0
    week = _toe_week(w5["wn"], toe_s, float(w5["tow"])) + GST_WEEK_OFFSET
    health = (w5["e1b_dvs"] | (w5["e1b_hs"] << 1) | (w5["e5b_dvs"] << 6) | (w5["e5b_hs"] << 7))
    return KeplerEphemeris(
        prn=prn, week=week, toe_s=toe_s, toc_s=_near(w4["toc"] * 60.0, toe_s), iode=w1["iodnav"],
        iodc=w1["iodnav"], sqrt_a_sqrtm=w1["sqrt_a"] * 2.0 ** -19, e=w1["e"] * 2.0 ** -33,
        i0_rad=w2["i0"] * 2.0 ** -31 * sc, omega0_rad=w2["omega0"] * 2.0 ** -31 * sc,
        omega_rad=w2["omega"] * 2.0 ** -31 * sc, m0_rad=w1["m0"] * 2.0 ** -31 * sc,
        delta_n_rps=w3["delta_n"] * 2.0 ** -43 * sc, idot_rps=w2["idot"] * 2.0 ** -43 * sc,
        omega_dot_rps=w3["omega_dot"] * 2.0 ** -43 * sc,
        cuc_rad=w3["cuc"] * 2.0 ** -29, cus_rad=w3["cus"] * 2.0 ** -29,
        crc_m=w3["crc"] * 2.0 ** -5, crs_m=w3["crs"] * 2.0 ** -5,
        cic_rad=w4["cic"] * 2.0 ** -29, cis_rad=w4["cis"] * 2.0 ** -29,
        af0_s=w4["af0"] * 2.0 ** -34, af1_sps=w4["af1"] * 2.0 ** -46, af2_sps2=w4["af2"] * 2.0 ** -59,
        tgd_s=w5["bgd_e1e5b"] * 2.0 ** -32, tgd2_s=w5["bgd_e1e5a"] * 2.0 ** -32,
        ura_index=w3["sisa"], health=health, t_rx_ns=t_rx_ns, system="E")


def words_from_ephemeris(eph: KeplerEphemeris, tow_s: float) -> dict[int, dict[str, int]]:
    """Raw words 1-5 of ``eph`` for a word 5 sent at GPS (= GST) time of week ``tow_s``
    (values rounded to the broadcast LSB; ValueError if out of range). The week in word 5 is the
    transmission week: the toe week, moved by one when toe and ``tow_s`` straddle a week end.
    I/NAV carries the E1-B and E5b health bits only: the E5a ones (F/NAV's) are dropped."""
    def q(value: float, lsb: float) -> int:
        return int(round(value / lsb))

    if eph.iode != eph.iodc:
        raise ValueError(f"Galileo IODnav: iode {eph.iode} != iodc {eph.iodc}")
    sc = PI_GPS
    toe_s = eph.toe_s
    wn_toe = eph.week - GST_WEEK_OFFSET
    wn_tx = wn_toe - (_toe_week(0, toe_s, tow_s))            # inverse of _toe_week
    iod = eph.iode
    toc = q(eph.toc_s % SECONDS_PER_WEEK, 60.0)
    return {
        1: {"type": 1, "iodnav": iod, "toe": q(toe_s, 60.0), "m0": q(eph.m0_rad / sc, 2.0 ** -31),
            "e": q(eph.e, 2.0 ** -33), "sqrt_a": q(eph.sqrt_a_sqrtm, 2.0 ** -19)},
        2: {"type": 2, "iodnav": iod, "omega0": q(eph.omega0_rad / sc, 2.0 ** -31),
            "i0": q(eph.i0_rad / sc, 2.0 ** -31), "omega": q(eph.omega_rad / sc, 2.0 ** -31),
            "idot": q(eph.idot_rps / sc, 2.0 ** -43)},
        3: {"type": 3, "iodnav": iod, "omega_dot": q(eph.omega_dot_rps / sc, 2.0 ** -43),
            "delta_n": q(eph.delta_n_rps / sc, 2.0 ** -43), "cuc": q(eph.cuc_rad, 2.0 ** -29),
            "cus": q(eph.cus_rad, 2.0 ** -29), "crc": q(eph.crc_m, 2.0 ** -5), "crs": q(eph.crs_m, 2.0 ** -5),
            "sisa": eph.ura_index},
        4: {"type": 4, "iodnav": iod, "svid": eph.prn, "cic": q(eph.cic_rad, 2.0 ** -29),
            "cis": q(eph.cis_rad, 2.0 ** -29), "toc": toc, "af0": q(eph.af0_s, 2.0 ** -34),
            "af1": q(eph.af1_sps, 2.0 ** -46), "af2": q(eph.af2_sps2, 2.0 ** -59)},
        5: {"type": 5, "bgd_e1e5a": q(eph.tgd2_s, 2.0 ** -32), "bgd_e1e5b": q(eph.tgd_s, 2.0 ** -32),
            "e1b_dvs": eph.health & 1, "e1b_hs": (eph.health >> 1) & 3, "e5b_dvs": (eph.health >> 6) & 1,
            "e5b_hs": (eph.health >> 7) & 3, "wn": wn_tx % 4096, "tow": int(tow_s)},
    }


def broadcast(eph: KeplerEphemeris, tow_s: float) -> KeplerEphemeris:
    """``eph`` with every value on the I/NAV grid (what a receiver decodes from the air)."""
    return ephemeris_from_words(words_from_ephemeris(eph, tow_s), eph.prn, eph.t_rx_ns)


def encode_pages(eph: KeplerEphemeris, tow_s: float) -> list[list[int]]:
    """Words 1-5 of ``eph`` as five pages of 8 SFRBX words (word 5 at time of week ``tow_s``)."""
    words = words_from_ephemeris(eph, tow_s)
    return [encode_page(InavPage(encode_word(words[k]))) for k in EPHEMERIS_WORDS]


# ---- assembling ----------------------------------------------------------------------------

class InavAssembler:
    """Collects the words of each satellite and issues an ephemeris when words 1-4 carry one IODnav
    and a word 5 is there. A new word replaces the stored one of its type; a jump of more than
    2 h (or backwards) in a satellite's GST drops its stored words. A set already issued (same
    IODnav, toe, toc, week) is not issued again (``inav_eph_repeats``)."""

    def __init__(self):
        self._words: dict[int, dict[int, dict[str, int]]] = {}
        self._time: dict[int, float] = {}
        self._issued: dict[int, tuple] = {}
        self.counters = {"inav_pages": 0, "inav_crc": 0, "inav_even_odd": 0, "inav_alert": 0,
                         "inav_length": 0, "inav_other_words": 0, "inav_sets_inconsistent": 0,
                         "inav_values": 0, "inav_ephemerides": 0, "inav_eph_repeats": 0}

    def push(self, svid: int, dwrds: Sequence[int], t_rx_ns: int = 0) -> KeplerEphemeris | None:
        c = self.counters
        try:
            page = decode_page(dwrds)
        except InavError as e:
            c[e.reason] += 1
            return None
        c["inav_pages"] += 1
        fields = decode_word(page.word)
        if fields is None:
            c["inav_other_words"] += 1
            return None
        store = self._words.setdefault(svid, {})
        t = word_time(fields)
        if t is not None:
            t_s = t[0] * SECONDS_PER_WEEK + t[1]
            last = self._time.get(svid)
            if last is not None and not 0.0 <= t_s - last <= MAX_TIME_JUMP_S:
                store.clear()
            self._time[svid] = t_s
        wt = fields["type"]
        if wt not in EPHEMERIS_WORDS:
            c["inav_other_words"] += 1
            return None
        store[wt] = fields
        if len([k for k in EPHEMERIS_WORDS if k in store]) < len(EPHEMERIS_WORDS):
            return None
        if len({store[k]["iodnav"] for k in (1, 2, 3, 4)}) != 1:
            c["inav_sets_inconsistent"] += 1
            return None
        if store[4]["svid"] != svid or store[1]["sqrt_a"] == 0:
            c["inav_values"] += 1
            return None
        eph = ephemeris_from_words(store, svid, t_rx_ns)
        key = (eph.iode, eph.toe_s, eph.toc_s, eph.week, eph.health, eph.tgd_s, eph.tgd2_s)
        if self._issued.get(svid) == key:
            c["inav_eph_repeats"] += 1
            return None
        self._issued[svid] = key
        c["inav_ephemerides"] += 1
        return eph
