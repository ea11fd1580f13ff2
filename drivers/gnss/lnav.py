"""GPS LNAV (L1 C/A) navigation message: subframes 1-3 <-> :class:`core.frames.KeplerEphemeris`.

Facts: IS-GPS-200 20.3.2 (word and subframe structure), 20.3.3.3 / 20.3.3.4 (subframe 1-3
fields, Tables 20-I/20-III scale factors) and Table 20-XIV (parity); the u-blox packing is in
../shared/reference/device-formats.md section 1.2.

Word format (u-blox RXM-SFRBX ``dwrd``, one 30-bit GPS word per U4). Checked on every GPS
L1 C/A word of the real F9 log (800 of 800 words, ``tests/test_lnav.py``):

    bits 29..6  d1..d24, the 24 *source* data bits (the receiver has undone the D30* inversion)
    bits  5..0  the six parity bits, also un-inverted: equal to parity(d, D29* ^ D30*, 0)
    bit  31     D29* ^ D30* of the previous transmitted word, bit 30 zero

i.e. the receiver takes the 32 bits [D29*, D30*, D1..D30] as they arrived and inverts all of
them when D30* = 1. :func:`subframe_dwrds` reproduces exactly that, so encoded subframes are
byte-identical to what a receiver would emit. Word 1 of a subframe follows word 10 of the
previous one, whose last two parity bits are always 0 (solved with the "t" bits).

Bit numbers in this module are the ICD's: bit 1 is the first (most significant) of a word's 24
data bits. Angles in the message are semicircles; they become radians with ``PI_GPS``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

from core.constants import PI_GPS, SECONDS_PER_WEEK
from core.frames import KeplerEphemeris

PREAMBLE = 0x8B
WORDS = 10
HALF_WEEK_S = SECONDS_PER_WEEK / 2
TOW_COUNTS_PER_WEEK = 100_800          # HOW TOW count unit is 6 s
MAX_SET_SPAN_S = 7200.0                # subframes further apart are not combined into one set

# Parity equations (IS-GPS-200 Table 20-XIV): for each of D25..D30 the data bits d1..d24 that
# enter it and which of D29*/D30* (index 0/1) of the previous word enters it.
_PARITY_TERMS = (
    (0, (1, 2, 3, 5, 6, 10, 11, 12, 13, 14, 17, 18, 20, 23)),
    (1, (2, 3, 4, 6, 7, 11, 12, 13, 14, 15, 18, 19, 21, 24)),
    (0, (1, 3, 4, 5, 7, 8, 12, 13, 14, 15, 16, 19, 20, 22)),
    (1, (2, 4, 5, 6, 8, 9, 13, 14, 15, 16, 17, 20, 21, 23)),
    (1, (1, 3, 5, 6, 7, 9, 10, 14, 15, 16, 17, 18, 21, 22, 24)),
    (0, (3, 5, 6, 8, 9, 10, 11, 13, 15, 19, 22, 23, 24)),
)
_PARITY_MASKS = tuple((star, sum(1 << (24 - b) for b in bits)) for star, bits in _PARITY_TERMS)


class LnavError(ValueError):
    """A subframe that cannot be decoded; ``reason`` is the counter name."""

    def __init__(self, reason: str, detail: str = ""):
        super().__init__(f"{reason}: {detail}" if detail else reason)
        self.reason = reason


def parity(d24: int, d29_prev: int, d30_prev: int) -> int:
    """The six parity bits D25..D30 (MSB first) of source data ``d24`` (IS-GPS-200 Table 20-XIV)."""
    star = (d29_prev & 1, d30_prev & 1)
    p = 0
    for s, mask in _PARITY_MASKS:
        p = (p << 1) | (star[s] ^ (bin(d24 & mask).count("1") & 1))
    return p


def dwrd_parity_ok(dwrd: int) -> bool:
    """Parity check of one u-blox SFRBX word (see the module docstring for the packing)."""
    return parity((dwrd >> 6) & 0xFFFFFF, (dwrd >> 31) & 1, (dwrd >> 30) & 1) == dwrd & 0x3F  # checksum-check


def _solve_t_bits(d24: int, d29_prev: int, d30_prev: int) -> int:
    """Set data bits 23-24 so that D29 = D30 = 0 (words 2 and 10, IS-GPS-200 20.3.5.2)."""
    base = d24 & ~0x3
    for t in range(4):
        if parity(base | t, d29_prev, d30_prev) & 0x3 == 0:
            return base | t
    raise AssertionError("no t bits solve the parity")   # cannot happen: D29/D30 are independent in t


def subframe_dwrds(data24: Sequence[int]) -> list[int]:
    """The 10 u-blox SFRBX words of one subframe from its 10 x 24 source data bits.

    The t bits (bits 23-24) of words 2 and 10 are (re)computed; word 1 assumes the previous
    word ended with D29 = D30 = 0, which the t bits of every word 10 guarantee.
    """
    if len(data24) != WORDS:
        raise ValueError(f"{len(data24)} data words, expected {WORDS}")
    out = []
    d29, d30 = 0, 0
    for k, d in enumerate(data24):
        d &= 0xFFFFFF
        if k in (1, 9):
            d = _solve_t_bits(d, d29, d30)
        p = parity(d, d29, d30)
        sent = ((d ^ (0xFFFFFF if d30 else 0)) << 6) | p          # the 30 bits on the air
        window = (d29 << 31) | (d30 << 30) | sent
        out.append(window ^ 0xFFFFFFFF if d30 else window)
        d29, d30 = (p >> 1) & 1, p & 1
    return out


# ---- field extraction / insertion ----------------------------------------------------------

def _get(d: Sequence[int], word: int, bit: int, n: int) -> int:
    """Unsigned ``n`` bits starting at ICD bit ``bit`` (1 = MSB) of data word ``word`` (1-based)."""
    return (d[word - 1] >> (25 - bit - n)) & ((1 << n) - 1)


def _put(d: list[int], word: int, bit: int, n: int, value: int) -> None:
    shift = 25 - bit - n
    mask = ((1 << n) - 1) << shift
    d[word - 1] = (d[word - 1] & ~mask) | ((value << shift) & mask)


def _signed(v: int, n: int) -> int:
    return v - (1 << n) if v & (1 << (n - 1)) else v


def _twos(v: int, n: int, name: str) -> int:
    if not -(1 << (n - 1)) <= v < (1 << (n - 1)):
        raise ValueError(f"{name} = {v} does not fit {n} signed bits")
    return v & ((1 << n) - 1)


def _unsigned(v: int, n: int, name: str) -> int:
    if not 0 <= v < (1 << n):
        raise ValueError(f"{name} = {v} does not fit {n} unsigned bits")
    return v


# ---- raw subframe contents (integers exactly as broadcast) -------------------------------

@dataclass(frozen=True, slots=True)
class How:
    """TLM and handover words (IS-GPS-200 20.3.3.1, 20.3.3.2)."""

    tow_count: int          # TOW of the *next* subframe's start, 6 s units (0..100799)
    subframe_id: int        # 1..5
    alert: int = 0
    anti_spoof: int = 1
    tlm_message: int = 0    # 14 bits
    integrity: int = 0      # integrity status flag


@dataclass(frozen=True, slots=True)
class Subframe1:
    wn: int                 # 10-bit week number of transmission
    l2_code: int
    ura: int
    health: int
    iodc: int               # 10 bits
    l2p: int
    tgd: int                # 2^-31 s, signed 8
    toc: int                # 2^4 s
    af2: int                # 2^-55 s/s^2, signed 8
    af1: int                # 2^-43 s/s, signed 16
    af0: int                # 2^-31 s, signed 22
    reserved: tuple[int, int, int, int] = (0, 0, 0, 0)   # word 4 bits 2-24, words 5, 6, word 7 bits 1-16


@dataclass(frozen=True, slots=True)
class Subframe2:
    iode: int
    crs: int                # 2^-5 m, signed 16
    delta_n: int            # 2^-43 semicircles/s, signed 16
    m0: int                 # 2^-31 semicircles, signed 32
    cuc: int                # 2^-29 rad, signed 16
    e: int                  # 2^-33, unsigned 32
    cus: int                # 2^-29 rad, signed 16
    sqrt_a: int             # 2^-19 sqrt(m), unsigned 32
    toe: int                # 2^4 s
    fit: int
    aodo: int


@dataclass(frozen=True, slots=True)
class Subframe3:
    cic: int                # 2^-29 rad, signed 16
    omega0: int             # 2^-31 semicircles, signed 32
    cis: int                # 2^-29 rad, signed 16
    i0: int                 # 2^-31 semicircles, signed 32
    crc: int                # 2^-5 m, signed 16
    omega: int              # 2^-31 semicircles, signed 32
    omega_dot: int          # 2^-43 semicircles/s, signed 24
    iode: int
    idot: int               # 2^-43 semicircles/s, signed 14


Body = Subframe1 | Subframe2 | Subframe3


def decode_subframe(dwrds: Sequence[int], check_parity: bool = True) -> tuple[How, Body | None]:
    """Split one subframe (10 SFRBX words) into its HOW and, for ids 1-3, its raw fields.

    Raises :class:`LnavError` with reason ``lnav_length``, ``lnav_preamble``, ``lnav_parity``
    or ``lnav_subframe_id``. Subframes 4 and 5 (almanac, pages) return ``(how, None)``.
    """
    if len(dwrds) != WORDS:
        raise LnavError("lnav_length", f"{len(dwrds)} words")
    if check_parity:
        for k, w in enumerate(dwrds):
            if not dwrd_parity_ok(w):
                raise LnavError("lnav_parity", f"word {k + 1}")
    d = [(w >> 6) & 0xFFFFFF for w in dwrds]
    if _get(d, 1, 1, 8) != PREAMBLE:
        raise LnavError("lnav_preamble", f"0x{_get(d, 1, 1, 8):02x}")
    how = How(tow_count=_get(d, 2, 1, 17), alert=_get(d, 2, 18, 1), anti_spoof=_get(d, 2, 19, 1),
              subframe_id=_get(d, 2, 20, 3), tlm_message=_get(d, 1, 9, 14), integrity=_get(d, 1, 23, 1))
    sid = how.subframe_id
    if not 1 <= sid <= 5 or how.tow_count >= TOW_COUNTS_PER_WEEK:
        raise LnavError("lnav_subframe_id", f"id {sid}, TOW count {how.tow_count}")
    if sid == 1:
        return how, Subframe1(
            wn=_get(d, 3, 1, 10), l2_code=_get(d, 3, 11, 2), ura=_get(d, 3, 13, 4),
            health=_get(d, 3, 17, 6), iodc=(_get(d, 3, 23, 2) << 8) | _get(d, 8, 1, 8),
            l2p=_get(d, 4, 1, 1), tgd=_signed(_get(d, 7, 17, 8), 8), toc=_get(d, 8, 9, 16),
            af2=_signed(_get(d, 9, 1, 8), 8), af1=_signed(_get(d, 9, 9, 16), 16),
            af0=_signed(_get(d, 10, 1, 22), 22),
            reserved=(_get(d, 4, 2, 23), d[4], d[5], _get(d, 7, 1, 16)))
    if sid == 2:
        return how, Subframe2(
            iode=_get(d, 3, 1, 8), crs=_signed(_get(d, 3, 9, 16), 16),
            delta_n=_signed(_get(d, 4, 1, 16), 16),
            m0=_signed((_get(d, 4, 17, 8) << 24) | d[4], 32),
            cuc=_signed(_get(d, 6, 1, 16), 16), e=(_get(d, 6, 17, 8) << 24) | d[6],
            cus=_signed(_get(d, 8, 1, 16), 16), sqrt_a=(_get(d, 8, 17, 8) << 24) | d[8],
            toe=_get(d, 10, 1, 16), fit=_get(d, 10, 17, 1), aodo=_get(d, 10, 18, 5))
    if sid == 3:
        return how, Subframe3(
            cic=_signed(_get(d, 3, 1, 16), 16), omega0=_signed((_get(d, 3, 17, 8) << 24) | d[3], 32),
            cis=_signed(_get(d, 5, 1, 16), 16), i0=_signed((_get(d, 5, 17, 8) << 24) | d[5], 32),
            crc=_signed(_get(d, 7, 1, 16), 16), omega=_signed((_get(d, 7, 17, 8) << 24) | d[7], 32),
            omega_dot=_signed(d[8], 24), iode=_get(d, 10, 1, 8), idot=_signed(_get(d, 10, 9, 14), 14))
    return how, None


def encode_subframe(how: How, body: Body) -> list[int]:
    """The 10 SFRBX words of one subframe 1-3; inverse of :func:`decode_subframe`.

    Raises ValueError for out-of-range fields.
    """
    d = [0] * WORDS
    _put(d, 1, 1, 8, PREAMBLE)
    _put(d, 1, 9, 14, _unsigned(how.tlm_message, 14, "tlm_message"))
    _put(d, 1, 23, 1, how.integrity)
    if not 0 <= how.tow_count < TOW_COUNTS_PER_WEEK:
        raise ValueError(f"tow_count = {how.tow_count} outside 0..{TOW_COUNTS_PER_WEEK - 1}")
    _put(d, 2, 1, 17, how.tow_count)
    _put(d, 2, 18, 1, how.alert)
    _put(d, 2, 19, 1, how.anti_spoof)
    _put(d, 2, 20, 3, how.subframe_id)
    b = body
    if isinstance(b, Subframe1):
        _put(d, 3, 1, 10, _unsigned(b.wn, 10, "wn"))
        _put(d, 3, 11, 2, b.l2_code)
        _put(d, 3, 13, 4, _unsigned(b.ura, 4, "ura"))
        _put(d, 3, 17, 6, _unsigned(b.health, 6, "health"))
        _put(d, 3, 23, 2, _unsigned(b.iodc, 10, "iodc") >> 8)
        _put(d, 4, 1, 1, b.l2p)
        r4, r5, r6, r7 = b.reserved
        _put(d, 4, 2, 23, r4)
        d[4], d[5] = r5 & 0xFFFFFF, r6 & 0xFFFFFF
        _put(d, 7, 1, 16, r7)
        _put(d, 7, 17, 8, _twos(b.tgd, 8, "tgd"))
        _put(d, 8, 1, 8, b.iodc & 0xFF)
        _put(d, 8, 9, 16, _unsigned(b.toc, 16, "toc"))
        _put(d, 9, 1, 8, _twos(b.af2, 8, "af2"))
        _put(d, 9, 9, 16, _twos(b.af1, 16, "af1"))
        _put(d, 10, 1, 22, _twos(b.af0, 22, "af0"))
    elif isinstance(b, Subframe2):
        m0, e, sa = _twos(b.m0, 32, "m0"), _unsigned(b.e, 32, "e"), _unsigned(b.sqrt_a, 32, "sqrt_a")
        _put(d, 3, 1, 8, _unsigned(b.iode, 8, "iode"))
        _put(d, 3, 9, 16, _twos(b.crs, 16, "crs"))
        _put(d, 4, 1, 16, _twos(b.delta_n, 16, "delta_n"))
        _put(d, 4, 17, 8, m0 >> 24)
        d[4] = m0 & 0xFFFFFF
        _put(d, 6, 1, 16, _twos(b.cuc, 16, "cuc"))
        _put(d, 6, 17, 8, e >> 24)
        d[6] = e & 0xFFFFFF
        _put(d, 8, 1, 16, _twos(b.cus, 16, "cus"))
        _put(d, 8, 17, 8, sa >> 24)
        d[8] = sa & 0xFFFFFF
        _put(d, 10, 1, 16, _unsigned(b.toe, 16, "toe"))
        _put(d, 10, 17, 1, b.fit)
        _put(d, 10, 18, 5, _unsigned(b.aodo, 5, "aodo"))
    elif isinstance(b, Subframe3):
        om0, i0, om = _twos(b.omega0, 32, "omega0"), _twos(b.i0, 32, "i0"), _twos(b.omega, 32, "omega")
        _put(d, 3, 1, 16, _twos(b.cic, 16, "cic"))
        _put(d, 3, 17, 8, om0 >> 24)
        d[3] = om0 & 0xFFFFFF
        _put(d, 5, 1, 16, _twos(b.cis, 16, "cis"))
        _put(d, 5, 17, 8, i0 >> 24)
        d[5] = i0 & 0xFFFFFF
        _put(d, 7, 1, 16, _twos(b.crc, 16, "crc"))
        _put(d, 7, 17, 8, om >> 24)
        d[7] = om & 0xFFFFFF
        d[8] = _twos(b.omega_dot, 24, "omega_dot")
        _put(d, 10, 1, 8, _unsigned(b.iode, 8, "iode"))
        _put(d, 10, 9, 14, _twos(b.idot, 14, "idot"))
    else:
        raise TypeError(f"not a subframe 1-3 body: {type(b).__name__}")
    return subframe_dwrds(d)


# ---- raw <-> SI ephemeris ------------------------------------------------------------------

def resolve_week(wn10: int, ref_week: int | None) -> int:
    """Full GPS week from a 10-bit week: nearest to ``ref_week`` (the receiver's own full week);
    without one, the current roll-over era (weeks 2048..3071, April 2019 .. November 2038)."""
    if ref_week is None:
        return 2048 + (wn10 % 1024)
    return ref_week + ((wn10 - ref_week + 512) % 1024) - 512


def toe_week(week_tx: int, toe_s: float, tow_tx_s: float) -> int:
    """Week of toe given the transmission week and time (toe may lie across a week boundary)."""
    if toe_s - tow_tx_s < -HALF_WEEK_S:
        return week_tx + 1
    if toe_s - tow_tx_s > HALF_WEEK_S:
        return week_tx - 1
    return week_tx


def transmission_week(week_toe: int, toe_s: float, tow_tx_s: float) -> int:
    """Inverse of :func:`toe_week`: the week of transmission time ``tow_tx_s``."""
    if toe_s - tow_tx_s < -HALF_WEEK_S:
        return week_toe - 1
    if toe_s - tow_tx_s > HALF_WEEK_S:
        return week_toe + 1
    return week_toe


def ephemeris_from_subframes(sf1: Subframe1, sf2: Subframe2, sf3: Subframe3, prn: int,
                             tow_tx_s: float, ref_week: int | None = None,
                             t_rx_ns: int = 0, system: str = "G") -> KeplerEphemeris:
    """SI ephemeris from raw subframes 1-3 (IS-GPS-200 Tables 20-I and 20-III scale factors).

    ``tow_tx_s`` is the transmission time of subframe 1 (for the toe week crossover). QZSS
    (``system`` "J", ``prn`` 1-10 = PRN 193-202) sends the same subframes (IS-QZSS-PNT 4.1.2).
    """
    toe_s = sf2.toe * 16.0
    week = toe_week(resolve_week(sf1.wn, ref_week), toe_s, tow_tx_s)
    return KeplerEphemeris(
        prn=prn, week=week, toe_s=toe_s, toc_s=sf1.toc * 16.0, iode=sf2.iode, iodc=sf1.iodc,
        sqrt_a_sqrtm=sf2.sqrt_a * 2.0 ** -19, e=sf2.e * 2.0 ** -33,
        i0_rad=sf3.i0 * 2.0 ** -31 * PI_GPS, omega0_rad=sf3.omega0 * 2.0 ** -31 * PI_GPS,
        omega_rad=sf3.omega * 2.0 ** -31 * PI_GPS, m0_rad=sf2.m0 * 2.0 ** -31 * PI_GPS,
        delta_n_rps=sf2.delta_n * 2.0 ** -43 * PI_GPS, idot_rps=sf3.idot * 2.0 ** -43 * PI_GPS,
        omega_dot_rps=sf3.omega_dot * 2.0 ** -43 * PI_GPS,
        cuc_rad=sf2.cuc * 2.0 ** -29, cus_rad=sf2.cus * 2.0 ** -29,
        crc_m=sf3.crc * 2.0 ** -5, crs_m=sf2.crs * 2.0 ** -5,
        cic_rad=sf3.cic * 2.0 ** -29, cis_rad=sf3.cis * 2.0 ** -29,
        af0_s=sf1.af0 * 2.0 ** -31, af1_sps=sf1.af1 * 2.0 ** -43, af2_sps2=sf1.af2 * 2.0 ** -55,
        tgd_s=sf1.tgd * 2.0 ** -31, ura_index=sf1.ura, health=sf1.health,
        fit_interval_flag=sf2.fit, t_rx_ns=t_rx_ns, system=system)


def subframes_from_ephemeris(eph: KeplerEphemeris, week_tx: int) -> tuple[Subframe1, Subframe2, Subframe3]:
    """Raw subframes 1-3 of ``eph`` (values rounded to the broadcast LSB; ValueError if out of range)."""
    def q(value: float, lsb: float) -> int:
        return int(round(value / lsb))

    sc = PI_GPS
    sf1 = Subframe1(wn=week_tx % 1024, l2_code=1, ura=eph.ura_index, health=eph.health,
                    iodc=eph.iodc, l2p=0, tgd=q(eph.tgd_s, 2.0 ** -31), toc=q(eph.toc_s, 16.0),
                    af2=q(eph.af2_sps2, 2.0 ** -55), af1=q(eph.af1_sps, 2.0 ** -43),
                    af0=q(eph.af0_s, 2.0 ** -31))
    sf2 = Subframe2(iode=eph.iode, crs=q(eph.crs_m, 2.0 ** -5), delta_n=q(eph.delta_n_rps / sc, 2.0 ** -43),
                    m0=q(eph.m0_rad / sc, 2.0 ** -31), cuc=q(eph.cuc_rad, 2.0 ** -29),
                    e=q(eph.e, 2.0 ** -33), cus=q(eph.cus_rad, 2.0 ** -29),
                    sqrt_a=q(eph.sqrt_a_sqrtm, 2.0 ** -19), toe=q(eph.toe_s, 16.0),
                    fit=eph.fit_interval_flag, aodo=0)
    sf3 = Subframe3(cic=q(eph.cic_rad, 2.0 ** -29), omega0=q(eph.omega0_rad / sc, 2.0 ** -31),
                    cis=q(eph.cis_rad, 2.0 ** -29), i0=q(eph.i0_rad / sc, 2.0 ** -31),
                    crc=q(eph.crc_m, 2.0 ** -5), omega=q(eph.omega_rad / sc, 2.0 ** -31),
                    omega_dot=q(eph.omega_dot_rps / sc, 2.0 ** -43), iode=eph.iode,
                    idot=q(eph.idot_rps / sc, 2.0 ** -43))
    return sf1, sf2, sf3


def encode_subframes(eph: KeplerEphemeris, tow_s: float) -> list[list[int]]:
    """Subframes 1, 2, 3 of ``eph`` as 3 x 10 u-blox SFRBX words with correct parity.

    ``tow_s`` is the GPS time of week at which subframe 1 starts (a multiple of 6 s); subframes
    2 and 3 follow at +6 s and +12 s, as on the air. The transmission week is the toe week,
    moved by one when toe and ``tow_s`` lie on different sides of a week boundary
    (:func:`transmission_week`). ``decode`` of the result gives back ``eph`` exactly when ``eph`` holds
    broadcast-representable values (e.g. one that was itself decoded), except ``t_rx_ns``.
    """
    if tow_s % 6.0 != 0.0:
        raise ValueError(f"subframe start {tow_s} s is not a multiple of 6 s")
    bodies = subframes_from_ephemeris(eph, transmission_week(eph.week, eph.toe_s, tow_s))
    start = int(tow_s) // 6
    return [encode_subframe(How(tow_count=(start + k) % TOW_COUNTS_PER_WEEK, subframe_id=k), body)
            for k, body in zip((1, 2, 3), bodies)]


def data_words(eph: KeplerEphemeris, tow_count: int = 0) -> tuple[int, list[list[int]]]:
    """The parity-free form of subframes 1-3 (u-blox AID-EPH, :mod:`drivers.gnss.ubx`): the 24 data
    bits of the HOW of subframe 1 (TOW count ``tow_count``) and of words 3..10 of each subframe.

    The week in subframe 1 is the toe week (AID-EPH: "already modified to match the TOE").
    Words 10 keep their t bits as :func:`subframe_dwrds` sets them.
    """
    bodies = subframes_from_ephemeris(eph, eph.week)
    sfs = [encode_subframe(How(tow_count=tow_count, subframe_id=k), body) for k, body in zip((1, 2, 3), bodies)]
    return (sfs[0][1] >> 6) & 0xFFFFFF, [[(w >> 6) & 0xFFFFFF for w in sf[2:]] for sf in sfs]


def ephemeris_from_data_words(prn: int, words: Sequence[Sequence[int]], ref_week: int | None = None,
                              t_rx_ns: int = 0) -> KeplerEphemeris:
    """Ephemeris from the 24 data bits of words 3..10 of subframes 1, 2, 3 (parity removed, as
    u-blox AID-EPH sends them; bits above 23 are ignored). Inverse of :func:`data_words`.

    The TLM (preamble) and HOW (subframe id, TOW count 0: AID-EPH's TOW count "is not valid")
    are rebuilt, :func:`subframe_dwrds` adds the parity, and :func:`decode_subframe` /
    :func:`ephemeris_from_subframes` decode the fields as for a broadcast subframe. The 10-bit
    week of subframe 1 is taken as the week of toe, resolved against ``ref_week``.
    Raises :class:`LnavError` / ValueError for a malformed set.
    """
    if len(words) != 3 or any(len(w) != WORDS - 2 for w in words):
        raise LnavError("lnav_length", "AID-EPH needs 3 x 8 data words")
    bodies = []
    for k, sf in enumerate(words, 1):
        d = [0] * WORDS
        _put(d, 1, 1, 8, PREAMBLE)
        _put(d, 2, 20, 3, k)
        d[2:] = [w & 0xFFFFFF for w in sf]
        bodies.append(decode_subframe(subframe_dwrds(d))[1])
    sf1, sf2, sf3 = bodies
    if not (sf2.iode == sf3.iode == (sf1.iodc & 0xFF)):
        raise LnavError("lnav_sets_inconsistent", f"IODC {sf1.iodc}, IODE {sf2.iode}/{sf3.iode}")
    toe_s = sf2.toe * 16.0
    return ephemeris_from_subframes(sf1, sf2, sf3, prn, toe_s, ref_week, t_rx_ns)


# ---- assembling complete, consistent sets --------------------------------------------------

class LnavAssembler:
    """Collects subframes 1-3 per PRN and issues an ephemeris when a set is complete and consistent.

    A set is consistent when IODE of subframe 2 = IODE of subframe 3 = the 8 LSBs of IODC of
    subframe 1 (IS-GPS-200 20.3.4.4) and its subframes were sent within 2 h of each other.
    A subframe replaces the stored one of the same id, so a new upload (new IODE) completes as
    soon as all three of its subframes have arrived; a set whose (IODE, IODC, toe) was already
    issued for that PRN is not issued again (counted as ``eph_repeats``). ``system`` is the
    system of the ephemerides issued: "G", or "J" for QZSS.
    """

    def __init__(self, system: str = "G"):
        self.system = system
        self._store: dict[int, dict[int, tuple[Body, float, int]]] = {}
        self._issued: dict[int, tuple[int, int, int, int]] = {}
        self.counters = {"lnav_subframes": 0, "lnav_parity": 0, "lnav_preamble": 0,
                         "lnav_subframe_id": 0, "lnav_length": 0, "lnav_almanac_pages": 0,
                         "lnav_sets_inconsistent": 0, "lnav_values": 0,
                         "ephemerides": 0, "eph_repeats": 0}

    def push(self, prn: int, dwrds: Sequence[int], ref_week: int | None = None,
             t_rx_ns: int = 0) -> KeplerEphemeris | None:
        """One subframe of ``prn``; returns a new ephemeris when this subframe completes a set."""
        c = self.counters
        try:
            how, body = decode_subframe(dwrds)
        except LnavError as e:
            c[e.reason] += 1
            return None
        c["lnav_subframes"] += 1
        if body is None:
            c["lnav_almanac_pages"] += 1
            return None
        # Transmission time of this subframe's start, on a continuous scale (weeks included).
        t_tx = (ref_week or 0) * SECONDS_PER_WEEK + (how.tow_count - 1) * 6.0
        store = self._store.setdefault(prn, {})
        store[how.subframe_id] = (body, t_tx, t_rx_ns)
        if len(store) < 3:
            return None
        (sf1, t1, _), (sf2, t2, _), (sf3, t3, _) = store[1], store[2], store[3]
        if not (sf2.iode == sf3.iode == (sf1.iodc & 0xFF)) or max(t1, t2, t3) - min(t1, t2, t3) > MAX_SET_SPAN_S:
            c["lnav_sets_inconsistent"] += 1
            return None
        key = (sf1.iodc, sf2.iode, sf2.toe, sf1.wn)
        if self._issued.get(prn) == key:
            c["eph_repeats"] += 1
            return None
        if sf2.sqrt_a == 0:                 # an all-zero (dummy) set; not an orbit
            c["lnav_values"] += 1
            return None
        tow_tx1 = t1 % SECONDS_PER_WEEK
        eph = ephemeris_from_subframes(sf1, sf2, sf3, prn, tow_tx1, ref_week, t_rx_ns, self.system)
        self._issued[prn] = key
        c["ephemerides"] += 1
        return eph

