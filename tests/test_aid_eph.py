"""u-blox AID-EPH (cold start without the broadcast subframes) and the ephemerides in the
daemon's saved state.

* decode against a hand-built message: the fields are placed at IS-GPS-200's absolute bit
  positions of subframes 1-3 (Tables 20-I..20-III, 300-bit subframes with parity bits
  numbered), the parity bits dropped, and the SI values computed here from the integers and
  the scale factors -- not with drivers.gnss.lnav's word/bit helpers;
* against the LNAV decoder: the same ephemeris broadcast as SFRBX subframes and answered as
  AID-EPH decodes to the same KeplerEphemeris, and AID-EPH's data words are the broadcast words'
  24 data bits (pyubx2 1.4.0 is the independent reader of the frame);
* the u-blox 8 configuration polls after its commands; u-blox 9 does not;
* the simulated u-blox 8 answers the poll with its current ephemerides.
"""

from __future__ import annotations

import dataclasses
import math

import pytest
from pyubx2 import UBXReader

from core.frames import KeplerEphemeris
from drivers.gnss import ubx
from drivers.gnss.lnav import LnavAssembler, encode_subframes

PI_GPS = 3.1415926535898          # IS-GPS-200 20.3.3.4.3.1


# ---- a hand-built AID-EPH ----------------------------------------------------------------

def _twos(v: int, n: int) -> int:
    return v & ((1 << n) - 1)


def _subframe_data_words(fields: list[tuple[list[tuple[int, int]], int]]) -> list[int]:
    """Words 3..10 (24 data bits each) from fields given as (absolute bit ranges, value): the
    value's bits fill the ranges in order, MSB first (IS-GPS-200 bit numbering, 1..300)."""
    bits = [0] * 301
    for ranges, value in fields:
        n = sum(b - a + 1 for a, b in ranges)
        k = n - 1
        for a, b in ranges:
            for pos in range(a, b + 1):
                bits[pos] = (value >> k) & 1
                k -= 1
    words = []
    for w in range(3, 11):
        first = 30 * (w - 1) + 1
        words.append(sum(bits[first + i] << (23 - i) for i in range(24)))
    return words


RAW = dict(wn=2320 % 1024, ura=2, health=0, iodc=333, tgd=-12, toc=24300, af2=-3, af1=-37,
           af0=-123456, iode=333 & 0xFF, crs=-1234, delta_n=11111, m0=-123456789, cuc=-2222,
           e=0x01234567, cus=3333, sqrt_a=2_702_000_000, toe=24300, fit=0, aodo=0,
           cic=321, omega0=-987654321, cis=-45, i0=660_000_000, crc=7000, omega=-1_200_000_000,
           omega_dot=-25000, idot=-300)


def _hand_built_words(r=RAW) -> list[int]:
    sf1 = _subframe_data_words([
        ([(61, 70)], r["wn"]), ([(71, 72)], 1), ([(73, 76)], r["ura"]), ([(77, 82)], r["health"]),
        ([(83, 84), (211, 218)], r["iodc"]), ([(197, 204)], _twos(r["tgd"], 8)),
        ([(219, 234)], r["toc"]), ([(241, 248)], _twos(r["af2"], 8)),
        ([(249, 264)], _twos(r["af1"], 16)), ([(271, 292)], _twos(r["af0"], 22))])
    sf2 = _subframe_data_words([
        ([(61, 68)], r["iode"]), ([(69, 84)], _twos(r["crs"], 16)), ([(91, 106)], _twos(r["delta_n"], 16)),
        ([(107, 114), (121, 144)], _twos(r["m0"], 32)), ([(151, 166)], _twos(r["cuc"], 16)),
        ([(167, 174), (181, 204)], r["e"]), ([(211, 226)], _twos(r["cus"], 16)),
        ([(227, 234), (241, 264)], r["sqrt_a"]), ([(271, 286)], r["toe"]), ([(287, 287)], r["fit"]),
        ([(288, 292)], r["aodo"])])
    sf3 = _subframe_data_words([
        ([(61, 76)], _twos(r["cic"], 16)), ([(77, 84), (91, 114)], _twos(r["omega0"], 32)),
        ([(121, 136)], _twos(r["cis"], 16)), ([(137, 144), (151, 174)], _twos(r["i0"], 32)),
        ([(181, 196)], _twos(r["crc"], 16)), ([(197, 204), (211, 234)], _twos(r["omega"], 32)),
        ([(241, 264)], _twos(r["omega_dot"], 24)), ([(271, 278)], r["iode"]),
        ([(279, 292)], _twos(r["idot"], 14))])
    return sf1 + sf2 + sf3


def _frame(svid: int, how: int, words) -> bytes:
    import struct
    payload = struct.pack("<II", svid, how) + b"".join(struct.pack("<I", w) for w in words)
    return ubx.encode_frame(0x0B, 0x31, payload)


def test_aid_eph_decodes_a_hand_built_message():
    # bits 31..24 are "to be ignored": fill them with garbage
    words = [w | (0xA5 << 24) for w in _hand_built_words()]
    p = ubx.UbxParser()
    out = p.feed(_frame(17, 0x123456, words))
    assert p.counters["aid_eph"] == 1 and p.counters["frames"] == 1 and len(out) == 1
    e, r = out[0], RAW
    sc = PI_GPS
    expect = dict(prn=17, week=2320, toe_s=24300 * 16.0, toc_s=24300 * 16.0, iode=77, iodc=333,
                  sqrt_a_sqrtm=r["sqrt_a"] / 2 ** 19, e=r["e"] / 2 ** 33, i0_rad=r["i0"] / 2 ** 31 * sc,
                  omega0_rad=r["omega0"] / 2 ** 31 * sc, omega_rad=r["omega"] / 2 ** 31 * sc,
                  m0_rad=r["m0"] / 2 ** 31 * sc, delta_n_rps=r["delta_n"] / 2 ** 43 * sc,
                  idot_rps=r["idot"] / 2 ** 43 * sc, omega_dot_rps=r["omega_dot"] / 2 ** 43 * sc,
                  cuc_rad=r["cuc"] / 2 ** 29, cus_rad=r["cus"] / 2 ** 29, crc_m=r["crc"] / 32.0,
                  crs_m=r["crs"] / 32.0, cic_rad=r["cic"] / 2 ** 29, cis_rad=r["cis"] / 2 ** 29,
                  af0_s=r["af0"] / 2 ** 31, af1_sps=r["af1"] / 2 ** 43, af2_sps2=r["af2"] / 2 ** 55,
                  tgd_s=r["tgd"] / 2 ** 31, ura_index=2, health=0, fit_interval_flag=0)
    for k, v in expect.items():
        got = getattr(e, k)
        assert (got == v) if isinstance(v, int) else math.isclose(got, v, rel_tol=1e-13), k
    assert math.isclose(e.sqrt_a_sqrtm, 5153.6, rel_tol=1e-4) and e.m0_rad < 0 and e.af0_s < 0
    # the frame read by pyubx2 gives the same svid, how and words
    m = UBXReader.parse(_frame(17, 0x123456, words))
    assert m.identity == "AID-EPH" and (m.svid, m.how) == (17, 0x123456)
    assert [getattr(m, f"sf{s}d{i}_01") for s in (1, 2, 3) for i in range(1, 9)] == words


def test_aid_eph_empty_bad_and_polls_are_counted():
    p = ubx.UbxParser()
    words = _hand_built_words()
    bad_iode = words[:8] + [words[8] ^ (1 << 23)] + words[9:]       # IODE of subframe 2 changed
    stream = (_frame(3, 0, []) + _frame(4, 0, words) + _frame(40, 1, words) + _frame(5, 1, bad_iode)
              + ubx.aid_eph_poll() + ubx.aid_eph_poll(7) + _frame(6, 9, words))
    out = []
    for i in range(0, len(stream), 7):                               # cut into small reads
        out += p.feed(stream[i:i + 7])
    c = p.counters
    assert (c["aid_eph"], c["aid_eph_empty"], c["aid_eph_bad"], c["other_messages"]) == (1, 2, 2, 2)
    assert [e.prn for e in out] == [6]
    assert c["frames"] == 7 and c["skipped_bytes"] == c["crc_errors"] == c["bad_length"] == 0
    # a length AID-EPH cannot have is rejected before its payload is awaited
    assert p.feed(_frame(6, 9, words[:5]))[:1] == [] and p.counters["bad_length"] == 1


def _sim_ephemeris():
    from sim.constellation import Constellation
    from sim.world import broadcast_ephemerides
    raw = Constellation.from_file(None).ephemerides
    return broadcast_ephemerides(raw[:12], raw[0].week, raw[0].toe_s)


def test_aid_eph_equals_the_lnav_decoding_of_the_broadcast_subframes():
    for eph in _sim_ephemeris():
        tow = (eph.toe_s - 600.0) // 30.0 * 30.0                   # a frame ~10 min before toe
        sfs = encode_subframes(eph, tow)
        asm = LnavAssembler()
        lnav = [asm.push(eph.prn, w, eph.week) for w in sfs][-1]
        assert lnav is not None
        frame = ubx.encode_aid_eph(ubx.aid_eph_from_ephemeris(lnav, int(tow) // 6))
        p = ubx.UbxParser()
        (aid,) = p.feed(frame, 99)
        assert aid == dataclasses.replace(lnav, t_rx_ns=99)
        m = UBXReader.parse(frame)
        data = [getattr(m, f"sf{s}d{i}_01") for s in (1, 2, 3) for i in range(1, 9)]
        assert data == [(w >> 6) & 0xFFFFFF for sf in sfs for w in sf[2:]]   # the broadcast data bits
        assert m.svid == eph.prn and (m.how >> 2) & 7 == 1                  # HOW of subframe 1


class _FakeUblox:
    """Answers CFG (u-blox 8 NAKs CFG-VALSET) and records every command."""

    def __init__(self, generation: str):
        self.generation = generation
        self.commands: list[bytes] = []
        self.parser = ubx.UbxParser()

    def write(self, data: bytes) -> None:
        i = 0
        while i < len(data):
            n = 8 + (data[i + 4] | data[i + 5] << 8)
            frame = data[i:i + n]
            self.commands.append(frame)
            if frame[2] == ubx.CLS_CFG:
                self.parser.feed(ubx.encode_ack(frame[2], frame[3], not (self.generation == "8" and frame[3] == 0x8A)))
            i += n


@pytest.mark.parametrize("generation, polled", [("8", True), ("9", False)])
def test_configuration_polls_aid_eph_on_u_blox_8_only(generation, polled):
    from drivers.gnss.replies import ReplyQueue
    from drivers.gnss.ubx.config import run_configuration
    fake = _FakeUblox(generation)
    fake.parser.replies = ReplyQueue()
    st = run_configuration(fake.write, fake.parser.replies, timeout_s=0.5)
    assert st["state"] == "ok" and st["generation"] == generation and st["aid_eph_poll"] is polled
    polls = [c for c in fake.commands if c[2:4] == b"\x0b\x31"]
    assert polls == ([ubx.aid_eph_poll()] if polled else [])
    if polled:
        assert fake.commands[-1] == ubx.aid_eph_poll()                  # after the configuration
        assert UBXReader.parse(polls[0], msgmode=2).identity == "AID-EPH"
    fake = _FakeUblox("8")
    fake.parser.replies = ReplyQueue()
    st = run_configuration(fake.write, fake.parser.replies, timeout_s=0.5, poll_ephemerides=False)
    assert st["aid_eph_poll"] is False and all(c[2] == ubx.CLS_CFG for c in fake.commands)


# ---- the simulated receiver --------------------------------------------------------------

def _world(generation: str):
    from sim.scenario import load_scenario
    from sim.world import WorldSource
    sc = load_scenario({"scenario": {"duration_s": 40.0, "seed": 3},
                        "gnss": {"ephemeris_at_start": False, "a": {"ubx_generation": generation},
                                 "b": {"ubx_generation": generation}}})
    return WorldSource(sc)


def test_simulated_u_blox_8_answers_the_poll_with_its_ephemerides():
    src = _world("8")
    parsers = {"gnss_a": ubx.UbxParser("a")}
    from_sfrbx, from_aid, acks = {}, {}, []
    polled = False
    for ev in src.events(0):
        if ev.port != "gnss_a":
            continue
        for f in parsers["gnss_a"].feed(ev.data, ev.t_ns):
            if isinstance(f, ubx.UbxAck):
                acks.append(f)
            elif isinstance(f, KeplerEphemeris):
                (from_aid if ev.data[2:4] == b"\x0b\x31" else from_sfrbx).setdefault(f.prn, f)
        if not polled and ev.t_ns > 2e9:
            polled = True
            src.on_input("gnss_a", ubx.aid_eph_poll() + ubx.encode_frame(0x06, 0x8A, b"\x00" * 4))
    c = parsers["gnss_a"].counters
    assert c["aid_eph"] == len(from_aid) >= 6 and c["aid_eph"] + c["aid_eph_empty"] == 32
    assert [(a.cls, a.msg_id, a.ack) for a in acks] == [(0x06, 0x8A, False)]      # u-blox 8 NAKs VALSET
    # later the same sets arrive as broadcast subframes: identical orbits
    common = set(from_aid) & set(from_sfrbx)
    assert len(common) >= 6
    for prn in common:
        assert dataclasses.replace(from_aid[prn], t_rx_ns=0) == dataclasses.replace(from_sfrbx[prn], t_rx_ns=0)


def test_simulated_u_blox_9_has_no_aid_eph():
    src = _world("9")
    p = ubx.UbxParser("a")
    acks = []
    for ev in src.events(0, 5.0):
        if ev.port == "gnss_a":
            acks += [f for f in p.feed(ev.data) if isinstance(f, ubx.UbxAck)]
            if ev.t_ns > 1e9 and not acks and p.counters["rawx"] == 2:
                src.on_input("gnss_a", ubx.aid_eph_poll() + ubx.encode_frame(0x06, 0x8A, b"\x00" * 4))
    assert p.counters["aid_eph"] == p.counters["aid_eph_empty"] == 0
    assert [(a.msg_id, a.ack) for a in acks] == [(0x8A, True)]
