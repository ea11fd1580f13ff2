"""Fuzzing the GNSS parsers with interleaved UBX / Ashtech / NMEA / garbage streams.

Each example is a random sequence of good frames of both protocols, valid NMEA sentences,
random garbage, truncated frames and frames with one byte changed, cut into random reads.
Both parsers read the same stream. Properties:

* no exception, every byte counted;
* the result does not depend on how the stream is cut into reads;
* every good frame of the parser's protocol passes its checks and its typed frame comes out,
  in order, and nothing else passes -- unless a false frame passed every check (a truncated
  frame whose 16-bit checksum matches by chance, about once in 65536); that can swallow the
  frames it covers, so such examples only keep the first two properties.
"""

from __future__ import annotations

import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from core.frames import GnssEpoch, KeplerEphemeris, ReceiverPosition, SatObservation
from drivers.gnss import ashtech as A
from drivers.gnss import lnav, ubx

WEEK = 2381
T0 = 408600.0
ANCHOR = A.encode_pbn(A.pbn_from_position(ReceiverPosition("a", T0, (1.2e6, -4.7e6, 4.1e6))))
# Filler at the end: whatever a false header still waits for has then arrived (a live stream
# never ends; the parsers hold back at most MAX_PAYLOAD bytes behind a false UBX header).
TAIL = b"\x00" * (ubx.MAX_PAYLOAD + 16)
NMEA = [b"$GNGGA,173021.75,4005.80,N,10508.82,W,4,12,0.6,1601.4,M,-21.4,M,1.0,0000*5A\r\n",
        b"$GNTXT,01,01,02,u-blox AG - www.u-blox.com*4E\r\n", b"$PASHR,ACK*3D\r\n"]
EPH = lnav.ephemeris_from_subframes(
    lnav.Subframe1(wn=WEEK % 1024, l2_code=1, ura=0, health=0, iodc=0, l2p=0, tgd=3, toc=25650,
                   af2=0, af1=-12, af0=-70000),
    lnav.Subframe2(iode=0, crs=-600, delta_n=12000, m0=123456789, cuc=-950, e=80_000_000, cus=9000,
                   sqrt_a=2_702_000_000, toe=25650, fit=0, aodo=0),
    lnav.Subframe3(cic=50, omega0=-800_000_000, cis=-30, i0=660_000_000, crc=8000, omega=100_000_000,
                   omega_dot=-22000, iode=0, idot=-10),
    prn=1, tow_tx_s=T0, ref_week=WEEK)


def _sats(k: int) -> tuple[SatObservation, ...]:
    return tuple(SatObservation(prn=p, pseudorange_m=2.0e7 + 17.0 * k + p, carrier_phase_cyc=1.05e8 + k,
                                doppler_hz=-1000.0 + p, cn0_dbhz=40.0, lock_time_s=float(k))
                 for p in (2, 9, 30)[: 1 + k % 3])


def good_frame(kind: str, k: int) -> tuple[bytes, str, tuple]:
    """(bytes, protocol, key of the frame the parser must return); ``k`` makes it unique."""
    tow = T0 + 1.0 + k
    if kind == "ack":
        return ubx.encode_ack(0x06, k % 256, k % 3 != 0), "ubx", ("ack", 0x06, k % 256, k % 3 != 0)
    if kind == "rawx":
        raw = ubx.rawx_from_epoch(GnssEpoch("a", WEEK, tow, 0, _sats(k)))
        meas = raw.meas + (ubx.RawxMeas(2.1e7, 1.1e8, 5.0, 2, 11, 0, 0, 100, 40, 3, 2, 3, 7),)
        return ubx.encode_rawx(ubx.RawxRaw(tow, WEEK, 18, 1, 1, meas)), "ubx", ("epoch", tow)
    if kind == "pvt":
        pos = ReceiverPosition("a", tow, (-1.288e6, -4.72e6, 4.08e6))
        return ubx.encode_nav_pvt(ubx.nav_pvt_from_position(pos, WEEK)), "ubx", ("pos", tow)
    if kind == "subframes":                     # a complete, new set: one ephemeris
        prn, iode = 1 + k % 32, k % 256
        eph = KeplerEphemeris(**{**{f: getattr(EPH, f) for f in EPH.__slots__}, "prn": prn,
                              "iode": iode, "iodc": iode})
        words = lnav.encode_subframes(eph, T0 - T0 % 30)
        return b"".join(ubx.encode_sfrbx(ubx.SfrbxRaw(0, prn, 0, 0, 3, 2, tuple(w))) for w in words), \
            "ubx", ("eph", prn, iode)
    if kind == "mca":
        ep = GnssEpoch("a", WEEK, tow, 0, _sats(k)[:1])
        return A.encode_mca(A.mca_records_from_epoch(ep)[0]), "ashtech", ("epoch", tow)
    if kind == "pbn":
        pos = ReceiverPosition("a", tow, (1.2e6, -4.7e6, 4.1e6), 3.0)
        return A.encode_pbn(A.pbn_from_position(pos)), "ashtech", ("pos", tow)
    if kind == "snv":
        eph = KeplerEphemeris(**{**{f: getattr(EPH, f) for f in EPH.__slots__}, "prn": 1 + k % 32,
                              "iode": k % 256, "iodc": k % 256})
        return A.encode_snv(A.snv_from_ephemeris(eph, T0)), "ashtech", ("eph", eph.prn, eph.iode)
    assert kind == "reply"
    return A.reply_bytes(k % 2 == 0), "ashtech", ("reply", k % 2 == 0)


GOOD = ("ack", "rawx", "pvt", "subframes", "mca", "pbn", "snv", "reply")

element = st.one_of(
    st.tuples(st.just("good"), st.sampled_from(GOOD)),
    st.tuples(st.just("nmea"), st.sampled_from(range(len(NMEA)))),
    st.tuples(st.just("garbage"), st.binary(min_size=1, max_size=80)),
    st.tuples(st.just("truncated"), st.sampled_from(GOOD), st.floats(0.0, 0.999)),
    st.tuples(st.just("corrupted"), st.sampled_from(GOOD), st.floats(0.0, 0.999), st.integers(1, 255)),
)


def build(elements) -> tuple[bytes, dict[str, list], dict[str, list]]:
    out, expected = [ANCHOR], {"ubx": [], "ashtech": [("pos", T0)]}
    units = {"ubx": [], "ashtech": wire_units(ANCHOR, "ashtech")}
    for k, e in enumerate(elements):
        if e[0] == "good":
            data, proto, key = good_frame(e[1], k)
            out.append(data)
            expected[proto].append(key)
            units[proto] += wire_units(data, proto)
        elif e[0] == "nmea":
            out.append(NMEA[e[1]])
            if NMEA[e[1]].startswith(b"$PASHR,ACK"):
                expected["ashtech"].append(("reply", True))
        elif e[0] == "garbage":
            out.append(e[1])
        elif e[0] == "truncated":
            data = good_frame(e[1], k)[0]
            out.append(data[:int(e[2] * len(data))])
        else:
            data = bytearray(good_frame(e[1], k)[0])
            i = int(e[2] * len(data))
            data[i] ^= e[3]
            out.append(bytes(data))
    out.append(TAIL)
    return b"".join(out), expected, units


def key(frame) -> tuple:
    if isinstance(frame, ubx.UbxAck):
        return ("ack", frame.cls, frame.msg_id, frame.ack)
    if isinstance(frame, A.AshtechReply):
        return ("reply", frame.ok)
    if isinstance(frame, GnssEpoch):
        return ("epoch", frame.tow_s)
    if isinstance(frame, ReceiverPosition):
        return ("pos", frame.tow_s)
    if isinstance(frame, KeplerEphemeris):
        return ("eph", frame.prn, frame.iode)
    return ("?", type(frame).__name__)


class SpyUbx(ubx.UbxParser):
    """Records every frame that passed all checks (to tell a lost frame's cause)."""

    def __init__(self):
        super().__init__("a")
        self.accepted: list[bytes] = []

    def _dispatch(self, cls, mid, payload, t_rx_ns, out):
        ok = super()._dispatch(cls, mid, payload, t_rx_ns, out)
        if ok:
            self.accepted.append(bytes((cls, mid)) + payload)
        return ok


class SpyAshtech(A.AshtechParser):
    def __init__(self):
        super().__init__("a", week_hint=WEEK)
        self.accepted: list[bytes] = []

    def _binary(self, mid, body, t_rx_ns, out):
        ok = super()._binary(mid, body, t_rx_ns, out)
        if ok:
            self.accepted.append(mid + body)
        return ok


def wire_units(data: bytes, proto: str) -> list[bytes]:
    """What the spy records for a good frame's bytes (several for a subframe set)."""
    if proto == "ashtech":
        return [data[7:10] + data[11:-2]] if data[7:10] in A.LENGTHS else []
    units, pos = [], 0
    while pos < len(data):
        n = 8 + (data[pos + 4] | data[pos + 5] << 8)
        units.append(data[pos + 2:pos + 4] + data[pos + 6:pos + n - 2])
        pos += n
    return units


def run_parser(make, data: bytes, cuts: list[int]):
    p = make()
    frames = []
    last = 0
    for c in sorted(set(cuts)) + [len(data)]:
        frames += p.feed(data[last:c])
        last = c
    assert p.counters["bytes"] == len(data)
    return frames, p


def check(elements, cuts_frac):
    data, expected, good_units = build(elements)
    cuts = [int(f * len(data)) for f in cuts_frac]
    for proto, make in (("ubx", SpyUbx), ("ashtech", SpyAshtech)):
        frames, p = run_parser(make, data, cuts)
        whole, _ = run_parser(make, data, [])
        assert frames == whole                       # independent of how reads cut the stream
        false = [a for a in p.accepted if a not in good_units[proto]]
        if false:                                    # a checksum matched by chance: may swallow
            continue
        assert p.accepted == good_units[proto]
        got = [key(f) for f in frames]
        i = 0
        for g in got:                                # every expected frame, in order
            if i < len(expected[proto]) and g == expected[proto][i]:
                i += 1
        assert i == len(expected[proto]), (got, expected[proto])


FUZZ = dict(deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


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
    for make in (ubx.UbxParser, A.AshtechParser):
        run_parser(make, data, cuts)
    words = [int.from_bytes(data[k:k + 4].ljust(4, b"\0"), "little") for k in range(0, 40, 4)]
    lnav.LnavAssembler().push(5, words, WEEK)


def test_every_good_kind_round_trips_alone():
    """The fuzz generator itself: each good frame alone yields exactly its key."""
    for k, kind in enumerate(GOOD):
        data, proto, want = good_frame(kind, k)
        frames, _ = run_parser(SpyUbx if proto == "ubx" else SpyAshtech, ANCHOR + data, [])
        got = [key(f) for f in frames]
        assert got[-1] == want, kind
