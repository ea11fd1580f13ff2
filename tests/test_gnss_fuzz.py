"""Fuzzing the GNSS parsers with interleaved UBX / Ashtech / NMEA / garbage streams, judged
against the ground truth the generator keeps.

Each example is a random sequence of good frames of both protocols, valid NMEA sentences,
random garbage, truncated frames and frames or sentences with one byte changed, cut into random
reads. Both parsers read the same stream. The generator records where every frame and sentence
it wrote whole lies in the stream (a damaged piece keeps the frames of it that are still whole:
the first subframes of a truncated SFRBX set), and what each good message must decode to.

Chance frames: a damaged frame completed by the bytes that follow it can pass its checksum by
chance (a 16-bit UBX or Ashtech sum: about once in 65536). An independent check in this file
(its own Fletcher, XOR and word sums, its own sentence rule) finds every place in the stream
where a frame or sentence that the generator did not write would pass. In such a stream (about
8 in 1000 of the slow run's 10^5) only this is checked: every written frame and good message
that does not overlap such a place comes out, in order. In every other stream the properties
are exact:

* no exception, every byte counted: bytes = written frame bytes + sentence bytes + skipped bytes;
* the result does not depend on how the stream is cut into reads;
* the parser accepts exactly the written frames of its protocol (``frames``), counts exactly
  the written sentences (``nmea``), and emits exactly the typed frames of the good messages, in
  order (each with its decoded content: epoch time and satellites, position, ephemeris id, ACK).

A parser whose checksum check is disabled accepts the damaged frames and fails the last property;
``tests/mutation_probe.py`` shows it per checksum line (marked ``# checksum-check``).
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field

import pytest
from hypothesis import HealthCheck, event, example, given, settings, strategies as st

import dataclasses

from core.frames import GnssEpoch, KeplerEphemeris, ReceiverPosition, SatObservation
from drivers.gnss import ashtech as A
from drivers.gnss import beidou_cnav1, beidou_d1d2, galileo_inav, lnav, ubx

WEEK = 2381
T0 = 408600.0
ANCHOR_POS = (1.2e6, -4.7e6, 4.1e6)
ANCHOR = A.encode_pbn(A.pbn_from_position(ReceiverPosition("a", T0, ANCHOR_POS)))
# Filler at the end: whatever a false header still waits for has then arrived (a live stream
# never ends; the parsers hold back at most MAX_PAYLOAD bytes behind a false UBX header).
TAIL = b"\x00" * (ubx.MAX_PAYLOAD + 16)
NMEA = [b"$GNGGA,173021.75,4005.80,N,10508.82,W,4,12,0.6,1601.4,M,-21.4,M,1.0,0000*5C\r\n",
        b"$GNTXT,01,01,02,u-blox AG - www.u-blox.com*4E\r\n", b"$PASHR,ACK*3D\r\n"]
EPH = lnav.ephemeris_from_subframes(
    lnav.Subframe1(wn=WEEK % 1024, l2_code=1, ura=0, health=0, iodc=0, l2p=0, tgd=3, toc=25650,
                   af2=0, af1=-12, af0=-70000),
    lnav.Subframe2(iode=0, crs=-600, delta_n=12000, m0=123456789, cuc=-950, e=80_000_000, cus=9000,
                   sqrt_a=2_702_000_000, toe=25650, fit=0, aodo=0),
    lnav.Subframe3(cic=50, omega0=-800_000_000, cis=-30, i0=660_000_000, crc=8000, omega=100_000_000,
                   omega_dot=-22000, iode=0, idot=-10),
    prn=1, tow_tx_s=T0, ref_week=WEEK)
UBX_SATS = (("G", 2, "1C", None), ("E", 9, "1C", None), ("C", 30, "1P", None), ("C", 3, "2I", None),
            ("J", 2, "1C", None), ("R", 5, "1C", -3), ("G", 30, "1C", None))
# the satellites of the other navigation messages get orbits on their own LSB grids (toe/toc in
# BDT multiples of 300 s for BeiDou, A within B-CNAV1's range of its reference)
BDS_SOW0 = 408_600                                          # BDT, a multiple of 30 s and of 18 s
EPH_E = galileo_inav.broadcast(dataclasses.replace(EPH, system="E"), T0)
EPH_C = dataclasses.replace(EPH, system="C", toe_s=410_414.0, toc_s=410_414.0,
                            sqrt_a_sqrtm=(beidou_cnav1.A_REF_MEO_M + 1234.5) ** 0.5)
NAV_KINDS = ("subframes", "qzss", "inav", "d1", "d2", "cnav1")
GEO_PRNS = (1, 2, 3, 4, 5, 59, 60, 61, 62, 63)


# ---- an independent statement of what passes each protocol's checks -------------------------

def fletcher8(body: bytes) -> bytes:
    """UBX checksum (u-blox interface description, "UBX Checksum"): the 8-bit Fletcher sums."""
    a = b = 0
    for x in body:
        a = (a + x) & 0xFF
        b = (b + a) & 0xFF
    return bytes((a, b))


ASHTECH_LENGTHS = {b"MCA": 50, b"PBN": 69, b"SNV": 145}      # G12/DG14 layouts on the wire
SENTENCE = re.compile(rb"\$([\x20-\x23\x25-\x29\x2b-\x7e]*)\*([0-9A-Fa-f]{2})\r?\n")


def ashtech_passes(frame: bytes) -> bool:
    """A whole $PASHR,MCA/PBN/SNV frame of the layout length: CR LF and checksum."""
    body = frame[11:-2]
    if frame[-2:] != b"\r\n":
        return False
    if frame[7:10] == b"MCA":                              # 1-byte XOR of the 36-byte body
        x = 0
        for v in body[:-1]:
            x ^= v
        return x == body[-1]
    words = [body[i] << 8 | body[i + 1] for i in range(0, len(body) - 2, 2)]
    return sum(words) & 0xFFFF == body[-2] << 8 | body[-1]   # low 16 bits of the BE short sum


def sentence_at(data: bytes, p: int) -> int | None:
    """End of the valid text sentence starting at ``data[p] == "$"`` (XOR of the bytes between
    ``$`` and ``*``), or None."""
    nl = data.find(b"\n", p, p + 256)
    m = SENTENCE.fullmatch(data, p, nl + 1) if nl >= 0 else None
    if m is None:
        return None
    x = 0
    for v in m.group(1):
        x ^= v
    return nl + 1 if x == int(m.group(2), 16) else None


def chance_frames(data: bytes, truth_starts: set[int]) -> dict[str, list[tuple[int, int]]]:
    """Spans of every frame or sentence that would pass its checks but was not written."""
    out: dict[str, list[tuple[int, int]]] = {"ubx": [], "ashtech": [], "text": []}
    p = data.find(ubx.SYNC)
    while p >= 0:
        if p not in truth_starts and p + 6 <= len(data):
            end = p + 8 + (data[p + 4] | data[p + 5] << 8)
            if end <= len(data) and fletcher8(data[p + 2:end - 2]) == data[end - 2:end]:
                out["ubx"].append((p, end))
        p = data.find(ubx.SYNC, p + 1)
    p = data.find(b"$")
    while p >= 0:
        if p not in truth_starts:
            n = ASHTECH_LENGTHS.get(data[p + 7:p + 10])
            if (data.startswith(b"$PASHR,", p) and n and data[p + 10:p + 11] == b","
                    and p + n <= len(data) and ashtech_passes(data[p:p + n])):
                out["ashtech"].append((p, p + n))
            end = sentence_at(data, p)
            if end is not None:
                out["text"].append((p, end))
        p = data.find(b"$", p + 1)
    return out


# ---- the generator ---------------------------------------------------------------------------

def _sats(k: int) -> tuple[SatObservation, ...]:
    return tuple(SatObservation(prn=p, pseudorange_m=2.0e7 + 17.0 * k + p, carrier_phase_cyc=1.05e8 + k,
                                doppler_hz=-1000.0 + p, cn0_dbhz=40.0, lock_time_s=float(k), system=sys,
                                signal=sig, glonass_k=kk)
                 for sys, p, sig, kk in UBX_SATS[: 1 + k % len(UBX_SATS)])


def _eph(prn: int, iode: int, base: KeplerEphemeris = EPH, iodc: int | None = None) -> KeplerEphemeris:
    return dataclasses.replace(base, prn=prn, iode=iode, iodc=iode if iodc is None else iodc)


def _sfrbx(gnss: int, prn: int, sig: int, pieces) -> bytes:
    return b"".join(ubx.encode_sfrbx(ubx.SfrbxRaw(gnss, prn, sig, 0, 3, 2, tuple(w))) for w in pieces)


def nav_set(kind: str, k: int) -> tuple[bytes, tuple]:
    """The SFRBX frames of one complete navigation-message set of ``kind`` (one ephemeris), and
    that ephemeris' key; ``k`` makes satellite, issue of data and (BeiDou) time unique."""
    if kind == "subframes":                     # GPS LNAV
        prn, iode = 1 + k % 32, k % 256
        return _sfrbx(0, prn, 0, lnav.encode_subframes(_eph(prn, iode), T0 - T0 % 30)), ("eph", f"G{prn:02d}", iode)
    if kind == "qzss":                          # QZSS LNAV
        prn, iode = 1 + k % 10, k % 256
        eph = dataclasses.replace(_eph(prn, iode), system="J")
        return _sfrbx(5, prn, 0, lnav.encode_subframes(eph, T0 - T0 % 30)), ("eph", f"J{prn:02d}", iode)
    if kind == "inav":
        prn, iod = 1 + k % 36, k % 1024
        return _sfrbx(2, prn, 1, galileo_inav.encode_pages(_eph(prn, iod, EPH_E), T0)), ("eph", f"E{prn:02d}", iod)
    if kind == "d1":
        prn, aode = 6 + k % 53, k % 32
        eph = _eph(prn, aode, EPH_C, iodc=(k // 32) % 32)
        return _sfrbx(3, prn, 4, beidou_d1d2.encode_frames(eph, BDS_SOW0 + 30 * k)), ("eph", f"C{prn:02d}", aode)
    if kind == "d2":
        prn, aode = GEO_PRNS[k % len(GEO_PRNS)], k % 32
        eph = _eph(prn, aode, EPH_C, iodc=(k // 32) % 32)
        return _sfrbx(3, prn, 1, beidou_d1d2.encode_frames(eph, BDS_SOW0 + 30 * k)), ("eph", f"C{prn:02d}", aode)
    assert kind == "cnav1"
    prn, iode = 19 + k % 27, k % 256
    eph = _eph(prn, iode, EPH_C, iodc=iode + 256 * (k % 4))
    return _sfrbx(3, prn, 6, beidou_cnav1.encode_frame(eph, BDS_SOW0 + 18 * k)), ("eph", f"C{prn:02d}", iode)


def needed(kind: str, j: int) -> bool:
    """Whether frame ``j`` of a set of ``kind`` is needed for its ephemeris: all but B-CNAV1's
    subframe 1 (PRN and SOH only) and D2's page 2 (none of the ephemeris fields)."""
    return not ((kind == "cnav1" and j == 0) or (kind == "d2" and j == 1))


def _protected_bits(kind: str, num_words: int) -> list[tuple[int, int]]:
    """(word, bit) positions of a frame's data words that a parity or CRC check covers (bit 0 =
    the LSB of the U4): LNAV the 30 low bits of each word, D1/D2 too but for the preamble and the
    reserved bits of word 1 (not BCH-coded); an I/NAV page its CRC-covered
    even/odd bits and the CRC; B-CNAV1 subframes 2 and 3 their 600 / 264 bits (subframe 1: none)."""
    if kind in ("subframes", "qzss"):
        return [(w, b) for w in range(num_words) for b in range(30)]
    if kind in ("d1", "d2"):                    # word 1: its first 15 bits are not BCH-coded
        return [(w, b) for w in range(num_words) for b in range(15 if w == 0 else 30)]
    if kind == "inav":
        msb_first = list(range(0, 114)) + list(range(128, 234))
    elif num_words == beidou_cnav1.SF2_WORDS:
        msb_first = list(range(beidou_cnav1.SF2_BITS))
    elif num_words == beidou_cnav1.SF3_WORDS:
        msb_first = list(range(beidou_cnav1.SF3_BITS))
    else:
        return []
    return [(p // 32, 31 - p % 32) for p in msb_first]


def nav_bit_error(kind: str, k: int, where: float, bit: float) -> bytes:
    """A navigation set of ``kind`` whose data words carry one wrong bit that its parity or CRC
    covers, in a frame that is still a valid UBX frame (the receiver passed it on, as u-blox
    does with pages "as received, including error checking bits")."""
    data, _ = nav_set(kind, k)
    frames = [data[a:e] for a, e in units(data, "ubx")]
    candidates = [j for j, f in enumerate(frames) if _protected_bits(kind, f[10]) and needed(kind, j)]
    j = candidates[int(where * len(candidates))]
    raw = ubx.decode_sfrbx(frames[j][6:-2])
    spots = _protected_bits(kind, len(raw.words))
    w, b = spots[int(bit * len(spots))]
    words = list(raw.words)
    words[w] ^= 1 << b
    frames[j] = ubx.encode_sfrbx(dataclasses.replace(raw, words=tuple(words)))
    return b"".join(frames)


def good_frame(kind: str, k: int) -> tuple[bytes, str, tuple]:
    """(bytes, protocol, key of the typed frame the parser must return); ``k`` makes it unique."""
    tow = T0 + 1.0 + k
    if kind == "ack":
        return ubx.encode_ack(0x06, k % 256, k % 3 != 0), "ubx", ("ack", 0x06, k % 256, k % 3 != 0)
    if kind == "rawx":
        raw = ubx.rawx_from_epoch(GnssEpoch("a", WEEK, tow, 0, _sats(k)))
        meas = raw.meas + (ubx.RawxMeas(2.1e7, 1.1e8, 5.0, 0, 11, 3, 0, 100, 40, 3, 2, 3, 7),)  # GPS L2 CL: dropped
        prs = tuple((s.sv, s.pseudorange_m) for s in _sats(k))
        return ubx.encode_rawx(ubx.RawxRaw(tow, WEEK, 18, 1, 1, meas)), "ubx", ("epoch", tow, prs)
    if kind == "pvt":
        xyz = (-1.288e6, -4.72e6, 4.08e6)
        pos = ReceiverPosition("a", tow, xyz)
        return ubx.encode_nav_pvt(ubx.nav_pvt_from_position(pos, WEEK)), "ubx", ("pos", tow, xyz)
    if kind in NAV_KINDS:                       # a complete, new set: one ephemeris
        data, key = nav_set(kind, k)
        return data, "ubx", key
    if kind == "mca":
        ep = GnssEpoch("a", WEEK, tow, 0, _sats(k)[:1])
        s = ep.sats[0]
        return A.encode_mca(A.mca_records_from_epoch(ep)[0]), "ashtech", ("epoch", tow, ((s.sv, s.pseudorange_m),))
    if kind == "pbn":
        xyz = (1.2e6, -4.7e6 - k, 4.1e6)
        pos = ReceiverPosition("a", tow, xyz, 3.0)
        return A.encode_pbn(A.pbn_from_position(pos)), "ashtech", ("pos", tow, xyz)
    if kind == "snv":
        eph = _eph(1 + k % 32, k % 256)
        return A.encode_snv(A.snv_from_ephemeris(eph, T0)), "ashtech", ("eph", eph.sv, eph.iode)
    assert kind == "reply"
    return A.reply_bytes(k % 2 == 0), "text", ("reply", k % 2 == 0)


GOOD = ("ack", "rawx", "pvt", *NAV_KINDS, "mca", "pbn", "snv", "reply")

element = st.one_of(
    st.tuples(st.just("good"), st.sampled_from(GOOD)),
    st.tuples(st.just("nmea"), st.sampled_from(range(len(NMEA)))),
    st.tuples(st.just("garbage"), st.binary(min_size=1, max_size=80)),
    st.tuples(st.just("truncated"), st.sampled_from(GOOD), st.floats(0.0, 0.999)),
    st.tuples(st.just("corrupted"), st.sampled_from(GOOD), st.floats(0.0, 0.999), st.integers(1, 255)),
    st.tuples(st.just("corrupted_nmea"), st.sampled_from(range(len(NMEA))), st.floats(0.0, 0.999),
              st.integers(1, 255)),
    st.tuples(st.just("nav_bit"), st.sampled_from(NAV_KINDS), st.floats(0.0, 0.999), st.floats(0.0, 0.999)),
)


def units(data: bytes, proto: str) -> list[tuple[int, int]]:
    """Spans of the frames in one good piece (several for a subframe set; a sentence is one)."""
    if proto != "ubx":
        return [(0, len(data))]
    out, pos = [], 0
    while pos < len(data):
        n = 8 + (data[pos + 4] | data[pos + 5] << 8)
        out.append((pos, pos + n))
        pos += n
    return out


@dataclass
class Stream:
    data: bytes = b""
    frames: dict[str, list[tuple[int, int]]] = field(default_factory=lambda: {"ubx": [], "ashtech": [], "text": []})
    # per parser: (typed-frame key, span of the bytes it comes from) of every good message
    expected: dict[str, list[tuple[tuple, tuple[int, int]]]] = field(
        default_factory=lambda: {"ubx": [], "ashtech": []})
    replies: int = 0                            # whole $PASHR,ACK/NAK sentences among the text

    def add(self, data: bytes, proto: str, intact=lambda start, end: True, cut: int | None = None,
            written: bytes | None = None) -> None:
        """Append the good piece ``data`` (its first ``cut`` bytes, or the damaged copy
        ``written``); its frames for which ``intact(start, end)`` holds are written whole."""
        base = len(self.data)
        for s, e in units(data, proto):
            if intact(s, e) and (cut is None or e <= cut):
                self.frames[proto].append((base + s, base + e))
                if data[s:e].startswith((b"$PASHR,ACK*", b"$PASHR,NAK*")):
                    self.replies += 1
        self.data += (data if written is None else written)[:cut]


def build(elements) -> Stream:
    out = Stream()
    out.expected["ashtech"].append((("pos", T0, ANCHOR_POS), (0, len(ANCHOR))))
    out.add(ANCHOR, "ashtech")
    for k, e in enumerate(elements):
        if e[0] == "good":
            data, proto, key = good_frame(e[1], k)
            span = (len(out.data), len(out.data) + len(data))
            out.expected["ashtech" if proto == "text" else proto].append((key, span))
            out.add(data, proto)
        elif e[0] == "nmea":
            if NMEA[e[1]].startswith(b"$PASHR,ACK"):
                out.expected["ashtech"].append((("reply", True), (len(out.data), len(out.data) + len(NMEA[e[1]]))))
            out.add(NMEA[e[1]], "text")
        elif e[0] == "garbage":
            out.data += e[1]
        elif e[0] == "nav_bit":                 # well-formed frames, no ephemeris
            out.add(nav_bit_error(e[1], k, e[2], e[3]), "ubx")
        elif e[0] == "truncated":
            data, proto, _ = good_frame(e[1], k)
            out.add(data, proto, cut=int(e[2] * len(data)))     # the frames before the cut stay whole
        else:
            data, proto = (good_frame(e[1], k)[:2] if e[0] == "corrupted" else (NMEA[e[1]], "text"))
            bad = bytearray(data)
            i = int(e[2] * len(data))
            bad[i] ^= e[3]
            if e[0] == "corrupted" and e[1] in NAV_KINDS:
                j = next(n for n, (a, b) in enumerate(units(data, proto)) if a <= i < b)
                if not needed(e[1], j):         # the set is complete without the lost frame
                    key = good_frame(e[1], k)[2]
                    out.expected["ubx"].append((key, (len(out.data), len(out.data) + len(data))))
            out.add(data, proto, lambda start, end: not start <= i < end, written=bytes(bad))
    out.data += TAIL
    return out


def key(frame) -> tuple:
    """What a typed frame must match in the generator's expectation."""
    if isinstance(frame, ubx.UbxAck):
        return ("ack", frame.cls, frame.msg_id, frame.ack)
    if isinstance(frame, A.AshtechReply):
        return ("reply", frame.ok)
    if isinstance(frame, GnssEpoch):
        return ("epoch", frame.tow_s, tuple((s.sv, round(s.pseudorange_m, 3)) for s in frame.sats))
    if isinstance(frame, ReceiverPosition):
        return ("pos", frame.tow_s, tuple(round(x) for x in frame.ecef_m))
    if isinstance(frame, KeplerEphemeris):
        return ("eph", frame.sv, frame.iode)
    return ("?", type(frame).__name__)


def _normal(k: tuple) -> tuple:
    """An expected key with the quantisation of the wire: pseudoranges to the millimetre (MCA
    carries them as float64 seconds), positions to the metre (NAV-PVT: 1e-7 deg, 1 mm)."""
    if k[0] == "epoch":
        return ("epoch", k[1], tuple((p, round(pr, 3)) for p, pr in k[2]))
    if k[0] == "pos":
        return ("pos", k[1], tuple(round(x) for x in k[2]))
    return k


def run_parser(make, data: bytes, cuts: list[int]):
    p = make()
    frames = []
    last = 0
    for c in sorted(set(cuts)) + [len(data)]:
        frames += p.feed(data[last:c])
        last = c
    assert p.counters["bytes"] == len(data)
    return frames, p


PARSERS = {"ubx": lambda: ubx.UbxParser("a"), "ashtech": lambda: A.AshtechParser("a", week_hint=WEEK)}


def _overlaps(span, spans) -> bool:
    return any(span[0] < e and s < span[1] for s, e in spans)


def _subsequence(want: list, got: list) -> bool:
    it = iter(got)
    return all(any(w == g for g in it) for w in want)


def check(elements, cuts_frac) -> None:
    s = build(elements)
    data = s.data
    cuts = [int(f * len(data)) for f in cuts_frac]
    starts = {a for spans in s.frames.values() for a, _ in spans}
    chance = chance_frames(data, starts)
    n_text = len(s.frames["text"])
    text_bytes = sum(e - a for a, e in s.frames["text"])
    for proto in ("ubx", "ashtech"):
        frames, p = run_parser(PARSERS[proto], data, cuts)
        whole, _ = run_parser(PARSERS[proto], data, [])
        assert frames == whole                       # independent of how reads cut the stream
        got = [key(f) for f in frames]
        want = [_normal(k) for k, _ in s.expected[proto]]
        own = s.frames[proto]
        c = p.counters
        risky = chance[proto] + chance["text"]
        if risky:                                    # a frame passed its checks by chance
            event(f"{proto}: chance frame in the stream")
            # only what overlaps a chance frame may be lost
            assert c["frames"] >= len([f for f in own if not _overlaps(f, risky)])
            assert _subsequence([_normal(k) for k, span in s.expected[proto] if not _overlaps(span, risky)], got)
            continue
        event(f"{proto}: exact")
        framed = sum(e - a for a, e in own)
        if proto == "ubx":
            assert c["frames"] == len(own)
            assert c["nmea"] == n_text
        else:
            assert c["frames"] == len(own) + n_text  # binary frames and text sentences
            assert c["nmea"] == n_text - s.replies
        assert c["bytes"] == framed + text_bytes + c["skipped_bytes"]
        assert got == want, (got, want)


FUZZ = dict(deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


# one explicit example per checksum: a frame with one payload byte changed, between good ones;
# one navigation-message bit error per parity / CRC
@example([("corrupted", "ack", 0.4375, 2)], [])      # the length field changed
@example([("good", "pbn"), ("corrupted", "rawx", 0.5, 0x40), ("good", "rawx")], [])
@example([("corrupted", "subframes", 0.2, 1), ("corrupted", "ack", 0.7, 3), ("good", "ack")], [])
@example([("corrupted", "mca", 0.5, 0x11), ("good", "mca"), ("corrupted", "pbn", 0.5, 2)], [])
@example([("corrupted", "snv", 0.4, 0x80), ("good", "snv")], [0.3])
@example([("corrupted_nmea", 1, 0.5, 1), ("corrupted", "reply", 0.75, 1), ("good", "reply")], [])
# one wrong navigation bit per message kind, each in a field or parity bit: no ephemeris may come
@example([("nav_bit", "subframes", 0.4, 0.5), ("nav_bit", "qzss", 0.7, 0.6), ("nav_bit", "inav", 0.0, 0.5),
          ("nav_bit", "d1", 0.5, 0.3), ("nav_bit", "d2", 0.45, 0.4), ("nav_bit", "cnav1", 0.9, 0.5),
          ("good", "inav")], [])
@given(st.lists(element, max_size=14), st.lists(st.floats(0.0, 1.0), max_size=6))
@settings(max_examples=200, **FUZZ)
def test_interleaved_streams(elements, cuts):
    check(elements, cuts)


@pytest.mark.slow
@given(st.lists(element, max_size=20), st.lists(st.floats(0.0, 1.0), max_size=10))
@settings(max_examples=100_000, **FUZZ)
def test_interleaved_streams_long(elements, cuts):
    check(elements, cuts)


@given(st.binary(max_size=2000), st.lists(st.integers(0, 2000), max_size=8))
@settings(max_examples=200, deadline=None)
def test_pure_garbage_never_raises(data, cuts):
    for make in PARSERS.values():
        run_parser(make, data, cuts)
    words = [int.from_bytes(data[k:k + 4].ljust(4, b"\0"), "little") for k in range(0, 40, 4)]
    lnav.LnavAssembler().push(5, words, WEEK)


def test_every_good_kind_round_trips_alone():
    """The generator itself: each good frame alone yields exactly its key."""
    for k, kind in enumerate(GOOD):
        data, proto, want = good_frame(kind, k)
        frames, _ = run_parser(PARSERS["ubx" if proto == "ubx" else "ashtech"], ANCHOR + data, [])
        got = [key(f) for f in frames]
        assert got[-1] == _normal(want), kind


def test_independent_checks_agree_with_the_encoders():
    """The checks of this file pass every encoded frame and fail one with a changed byte."""
    for k, kind in enumerate(GOOD):
        data, proto, _ = good_frame(kind, k)
        for a, e in units(data, proto):
            frame = data[a:e]
            assert chance_frames(frame, set())[proto] == [(0, len(frame))], kind
            bad = bytearray(frame)
            bad[len(frame) // 2] ^= 0x01
            assert chance_frames(bytes(bad), set()) == {"ubx": [], "ashtech": [], "text": []}, kind
    assert fletcher8(b"\x06\x01\x03\x00\xf0\x01\x00") == b"\xfb\x11"   # CFG-MSG NMEA GLL off
