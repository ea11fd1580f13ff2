"""UBX parser and encoders: real logs (field by field against pyubx2), round trips, slips."""

from __future__ import annotations

import dataclasses
import math
import struct
from collections import Counter, defaultdict
from functools import reduce
from operator import xor
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from pyubx2 import GET, UBXMessage, UBXReader
from pyubx2.ubxtypes_decodes import SIGID

from core.frames import GnssEpoch, KeplerEphemeris, ReceiverPosition, SatObservation
from core.geodesy import ecef_to_geodetic
from core.gnss.signals import PREFERRED_SIGNALS
from drivers.gnss import ubx
from drivers.parser import REQUIRED_COUNTERS, FrameParser
from analysis.shared_data import real_data

DATA = Path(__file__).parent / "data"
HEAD = DATA / "ubx_f9p_walk" / "gnss_1730_head.ubx"
TINY = DATA / "ubx_tiny_pyubx2_rawx" / "pygpsdata-RXMRAWX.log"
FULL = real_data('ubx_f9p_single_walk_rtklibexplorer', 'gnss_1730.ubx')


def ubx_frames(data: bytes) -> list[bytes]:
    """The raw UBX frames of a log, split by their own length fields (NMEA lines skipped)."""
    out, pos = [], 0
    while pos < len(data):
        if data[pos:pos + 2] == ubx.SYNC:
            n = 8 + struct.unpack_from("<H", data, pos + 4)[0]
            out.append(data[pos:pos + n])
            pos += n
        else:
            pos = data.index(b"\n", pos) + 1
    return out


def test_parser_follows_the_shared_interface():
    p = ubx.UbxParser("a")
    assert isinstance(p, FrameParser)
    assert all(k in p.counters for k in REQUIRED_COUNTERS)


def test_checksum_and_frame_against_pyubx2():
    for msg in (UBXMessage("CFG", "CFG-RATE", 1, measRate=1000, navRate=1, timeRef=1),
                UBXMessage("ACK", "ACK-NAK", GET, clsID=6, msgID=0x8A)):
        raw = msg.serialize()
        assert ubx.encode_frame(raw[2], raw[3], raw[6:-2]) == raw


# The L1-band signals by pyubx2's names (ubxtypes_decodes.SIGID) -> RINEX system letter: what
# the parser must keep, read from pyubx2's table rather than the driver's
_L1_NAMES = {"L1_C/A", "E1_C", "E1_B", "B1_ID1", "B1I_D2", "B1_Cp", "B1_Cd", "L1_OF"}
_LETTER = {0: "G", 2: "E", 3: "C", 5: "J", 6: "R"}
PYUBX2_L1 = {ids: _LETTER[ids[0]] for ids, name in SIGID.items() if name in _L1_NAMES and ids[0] in _LETTER}
PYUBX2_RINEX = {"L1_C/A": "1C", "E1_C": "1C", "E1_B": "1B", "B1_ID1": "2I", "B1I_D2": "2I", "B1_Cp": "1P",
                "B1_Cd": "1D", "L1_OF": "1C"}


def log_contents(data: bytes) -> dict:
    """What a walk through a log by the frames' own length fields and the sentences' line ends
    finds, independent of the parser: UBX frames per (class, id), NMEA sentences (each with a
    valid XOR checksum), GPS L1 C/A measurements of the RAWX (gnssId 0, sigId 0: payload
    offsets 20 and 22 of each 32-byte block), and the subframe id of each GPS L1 C/A SFRBX (the
    HOW, word 2, data bits 20-22 = bits 10..8 of the right-aligned 30-bit word: IS-GPS-200
    20.3.3.2, ../shared/reference/device-formats.md 1.2) per PRN."""
    out = {"frames": Counter(), "nmea": 0, "gps_l1_obs": 0, "l1_sats": [], "subframes": defaultdict(list)}
    pos = 0
    while pos < len(data):
        if data[pos:pos + 2] == ubx.SYNC:
            n = 8 + struct.unpack_from("<H", data, pos + 4)[0]
            frame = data[pos:pos + n]
            pos += n
            out["frames"][frame[2:4]] += 1
            payload = frame[6:-2]
            if frame[2:4] == b"\x02\x15":
                out["gps_l1_obs"] += sum(payload[16 + 32 * k + 20] == 0 and payload[16 + 32 * k + 22] == 0
                                         for k in range(payload[11]))
                out["l1_sats"].append(Counter(sv[0] for sv in {
                    PYUBX2_L1[(payload[16 + 32 * k + 20], payload[16 + 32 * k + 22])] + str(payload[16 + 32 * k + 21])
                    for k in range(payload[11]) if (payload[16 + 32 * k + 20], payload[16 + 32 * k + 22]) in PYUBX2_L1}))
            elif frame[2:4] == b"\x02\x13" and payload[0] == 0 and payload[2] == 0:
                how = struct.unpack_from("<I", payload, 8 + 4)[0]
                out["subframes"][payload[1]].append((how >> 8) & 7)
        else:
            end = data.index(b"\n", pos) + 1
            body, _, ck = data[pos + 1:end].rstrip(b"\r\n").partition(b"*")
            assert data[pos:pos + 1] == b"$" and int(ck, 16) == reduce(xor, body, 0)
            out["nmea"] += 1
            pos = end
    return out


@pytest.mark.skipif(not FULL.exists(), reason="shared real data not on this machine")
def test_full_real_log_parses_completely():
    data = FULL.read_bytes()
    p = ubx.UbxParser("a")
    frames = []
    for k in range(0, len(data), 4096):                 # serial-sized reads
        frames += p.feed(data[k:k + 4096])
    c = p.counters
    log = log_contents(data)
    n = log["frames"]
    assert (c["rawx"], c["sfrbx"], c["nav_pvt"]) == (n[b"\x02\x15"], n[b"\x02\x13"], n[b"\x01\x07"]) \
        == (536, 2328, 536)                             # as the shared SOURCE.txt lists them
    assert c["nmea"] == log["nmea"] == 2010             # 536 x RMC/GGA/GLL + 402 TXT (tests/data SOURCE.txt)
    assert c["frames"] == sum(n.values()) and c["bytes"] == len(data)
    assert c["crc_errors"] == c["skipped_bytes"] == c["resyncs"] == c["bad_length"] == c["bad_class"] == 0
    assert c["other_messages"] == 0
    sf = log["subframes"]
    n_l1 = sum(map(len, sf.values()))
    assert (c["sfrbx_gps_l1"], c["lnav_subframes"], c["lnav_parity"]) == (n_l1, n_l1, 0) == (80, 80, 0)
    # subframes 4 and 5 are almanac pages; the PRNs with all of subframes 1-3 give ephemerides
    assert c["lnav_almanac_pages"] == sum(i in (4, 5) for ids in sf.values() for i in ids)
    complete = sorted(prn for prn, ids in sf.items() if {1, 2, 3} <= set(ids))
    assert c["ephemerides_gps"] == len(complete)
    gps = [f for f in frames if isinstance(f, KeplerEphemeris) and f.system == "G"]
    assert sorted(f.prn for f in gps) == complete == [10, 23, 27, 32]
    assert c["ephemerides"] == sum(isinstance(f, KeplerEphemeris) for f in frames)
    assert c["obs_gps"] == log["gps_l1_obs"]            # 7.2 GPS L1 C/A per epoch (SOURCE.txt)
    kinds = [type(f) for f in frames]
    assert kinds.count(GnssEpoch) == 536 and kinds.count(ReceiverPosition) == 536
    epochs = [f for f in frames if isinstance(f, GnssEpoch)]
    assert epochs[0].gps_week == 2381 and epochs[0].tow_s == pytest.approx(408639.748, abs=1e-3)
    assert epochs[-1].tow_s == pytest.approx(408773.498, abs=1e-3)
    per_epoch = [Counter(s.system for s in e.sats) for e in epochs]
    assert per_epoch == log["l1_sats"]                  # one observation per satellite and epoch
    assert (c["obs_gps"], c["obs_galileo"], c["obs_beidou"]) == (3842, 3199, 4174)
    assert min(n["G"] for n in per_epoch) == 5 and c["obs_qzss"] == c["obs_glonass"] == 0
    # Galileo I/NAV and BeiDou D1 (on B3I) and B-CNAV1 (B1C) ephemerides too (test_galileo_inav,
    # test_beidou_d1d2, test_beidou_cnav1 check them field by field)
    assert (c["ephemerides_galileo"], c["ephemerides_beidou"]) == (7, 16)
    assert (c["inav_crc"], c["bds_parity"], c["cnav1_crc"]) == (0, 0, 0)
    # a handheld walk: the receiver restarts carrier lock often; each slip is a lock-time restart
    assert c["slips"] == sum(s.slip for e in epochs for s in e.sats) > 0


@pytest.mark.parametrize("path", [HEAD, TINY], ids=["f9p_walk_head", "pyubx2_rawx"])
def test_rawx_matches_pyubx2_field_by_field(path):
    """Every L1-band signal kept (GPS, Galileo E1 C, BeiDou B1C on the F9 excerpt), one per
    satellite by the contract's preference, each field equal to pyubx2's decoding of it."""
    data = path.read_bytes()
    ours = [f for f in ubx.UbxParser("a").feed(data) if isinstance(f, GnssEpoch)]
    theirs = [UBXReader.parse(f) for f in ubx_frames(data) if f[2:4] == b"\x02\x15"]
    assert len(ours) == len(theirs) > 0
    n_checked = Counter()
    for ep, msg in zip(ours, theirs):
        assert (ep.gps_week, ep.tow_s) == (msg.week, msg.rcvTow)
        assert ep.clock_reset == bool(msg.clkReset)
        ref = {}
        for i in range(1, msg.numMeas + 1):
            g = lambda name, i=i: getattr(msg, f"{name}_{i:02d}")
            ids = (g("gnssId"), g("sigId"))
            if ids not in PYUBX2_L1:
                continue
            sv, sig = f"{PYUBX2_L1[ids]}{g('svId'):02d}", PYUBX2_RINEX[SIGID[ids]]
            rank = PREFERRED_SIGNALS[sv[0]].index(sig)
            if sv not in ref or rank < ref[sv][0]:
                ref[sv] = (rank, sig, g)
        assert [s.sv for s in ep.sats] == list(ref)
        for s in ep.sats:
            _, sig, g = ref[s.sv]
            assert s.signal == sig
            assert s.glonass_k == (g("freqId") - 7 if s.system == "R" else None)
            assert s.pr_valid == bool(g("prValid")) and s.cp_valid == bool(g("cpValid"))
            assert s.half_cycle_resolved == bool(g("halfCyc"))
            if s.pr_valid:
                assert s.pseudorange_m == g("prMes")
            if s.cp_valid:
                assert s.carrier_phase_cyc == g("cpMes")
            assert s.doppler_hz == pytest.approx(g("doMes"), rel=1e-6)
            assert s.cn0_dbhz == g("cno") and s.lock_time_s == pytest.approx(g("locktime") / 1000.0, rel=1e-15)
            assert s.pr_std_m == pytest.approx(0.01 * 2 ** g("prStd"))
            assert s.doppler_std_hz == pytest.approx(0.002 * 2 ** g("doStd"))
            if g("cpStd") != 15:
                assert s.cp_std_cyc == pytest.approx(0.004 * g("cpStd"))
            n_checked[(s.system, s.signal)] += 1
    assert sum(n_checked.values()) > 40
    # the F9 excerpt: GPS, Galileo E1 C, BeiDou B1C pilot; pyubx2's sample: GPS, Galileo E1 C,
    # BeiDou B1I, GLONASS L1OF (with its frequency channels)
    assert set(n_checked) == ({("G", "1C"), ("E", "1C"), ("C", "1P")} if path == HEAD
                              else {("G", "1C"), ("E", "1C"), ("C", "2I"), ("R", "1C")})


def test_nav_pvt_matches_pyubx2():
    data = HEAD.read_bytes()
    ours = [f for f in ubx.UbxParser("a").feed(data) if isinstance(f, ReceiverPosition)]
    theirs = [UBXReader.parse(f) for f in ubx_frames(data) if f[2:4] == b"\x01\x07"]
    assert len(ours) == len(theirs) > 0
    for pos, msg in zip(ours, theirs):
        assert pos.tow_s == msg.iTOW / 1000.0
        lat, lon, h = ecef_to_geodetic(pos.ecef_m)
        assert math.degrees(lat) == pytest.approx(msg.lat, abs=1e-10)
        assert math.degrees(lon) == pytest.approx(msg.lon, abs=1e-10)
        assert h == pytest.approx(msg.height / 1000.0, abs=1e-6)
        assert math.isnan(pos.clock_bias_m)


@pytest.mark.parametrize("path", [HEAD, TINY], ids=["f9p_walk_head", "pyubx2_rawx"])
def test_real_frames_reencode_byte_exactly(path):
    decoders = {b"\x02\x15": (ubx.decode_rawx, ubx.encode_rawx), b"\x02\x13": (ubx.decode_sfrbx, ubx.encode_sfrbx),
                b"\x01\x07": (ubx.decode_nav_pvt, ubx.encode_nav_pvt)}
    n = 0
    for frame in ubx_frames(path.read_bytes()):
        dec, enc = decoders[frame[2:4]]
        assert enc(dec(frame[6:-2])) == frame
        n += 1
    assert n > 10


def _meas(**kw) -> ubx.RawxMeas:
    base = dict(pr_m=2.2e7, cp_cyc=1.15e8, do_hz=-1000.0, gnss_id=0, sv_id=5, sig_id=0, freq_id=0,
                locktime_ms=5000, cno_dbhz=40, pr_std=4, cp_std=2, do_std=5, trk_stat=0x07)
    base.update(kw)
    return ubx.RawxMeas(**base)


def _rawx(tow: float, *meas: ubx.RawxMeas, rec_stat: int = 1) -> bytes:
    return ubx.encode_rawx(ubx.RawxRaw(tow, 2381, 18, rec_stat, 1, tuple(meas)))


def test_rawx_encoder_agrees_with_pyubx2_decoding():
    frame = _rawx(100.5, _meas(), _meas(gnss_id=2, sv_id=11, sig_id=0),
                  _meas(sv_id=9, trk_stat=0x01, cp_std=15), rec_stat=3)
    msg = UBXReader.parse(frame)
    assert (msg.rcvTow, msg.week, msg.leapS, msg.numMeas, msg.clkReset) == (100.5, 2381, 18, 3, 1)
    assert (msg.svId_01, msg.gnssId_02, msg.svId_03, msg.cpValid_03, msg.cpStd_03) == (5, 2, 9, 0, 15)
    assert (msg.prMes_01, msg.doMes_01, msg.locktime_01, msg.cno_01) == (2.2e7, -1000.0, 5000, 40)
    ep = ubx.UbxParser("b").feed(frame)[0]
    assert ep.receiver_id == "b" and ep.clock_reset and [s.sv for s in ep.sats] == ["G05", "E11", "G09"]
    assert ubx.UbxParser("b", systems=("G",)).feed(frame)[0].sats == (ep.sats[0], ep.sats[2])
    s9 = ep.sat("G09")
    assert not s9.cp_valid and math.isnan(s9.carrier_phase_cyc) and math.isnan(s9.cp_std_cyc)


rawx_meas = st.builds(
    ubx.RawxMeas, pr_m=st.floats(allow_nan=False), cp_cyc=st.floats(allow_nan=False),
    do_hz=st.floats(width=32, allow_nan=False), gnss_id=st.integers(0, 6), sv_id=st.integers(0, 255),
    sig_id=st.integers(0, 7), freq_id=st.integers(0, 13), locktime_ms=st.integers(0, 64500),
    cno_dbhz=st.integers(0, 63), pr_std=st.integers(0, 15), cp_std=st.integers(0, 15),
    do_std=st.integers(0, 15), trk_stat=st.integers(0, 15))


@given(st.floats(0, 604799.999), st.integers(0, 4095), st.integers(-128, 127), st.integers(0, 3),
       st.lists(rawx_meas, max_size=12))
@settings(max_examples=150, deadline=None)
def test_rawx_raw_round_trip(tow, week, leap, rec, meas):
    r = ubx.RawxRaw(tow, week, leap, rec, 1, tuple(meas))
    frame = ubx.encode_rawx(r)
    assert ubx.decode_rawx(frame[6:-2]) == r
    assert len(ubx.UbxParser().feed(frame)) == 1


def test_epoch_round_trip_through_rawx():
    sats = (SatObservation(prn=3, pseudorange_m=20_123_456.789, carrier_phase_cyc=105_750_000.25,
                           doppler_hz=-1234.5, cn0_dbhz=45.0, lock_time_s=12.345, pr_std_m=0.16,
                           cp_std_cyc=0.008, doppler_std_hz=0.064),
            SatObservation(prn=17, pseudorange_m=23_000_001.5, carrier_phase_cyc=math.nan,
                           doppler_hz=250.25, cn0_dbhz=31.0, lock_time_s=0.0, cp_valid=False,
                           half_cycle_resolved=False, pr_std_m=1.28, cp_std_cyc=math.nan,
                           doppler_std_hz=0.512))
    ep = GnssEpoch("a", 2381, 408640.0, 123, sats, clock_reset=True)
    got = ubx.UbxParser("a").feed(ubx.encode_rawx(ubx.rawx_from_epoch(ep)), t_rx_ns=123)[0]
    assert got.gps_week == ep.gps_week and got.tow_s == ep.tow_s and got.clock_reset
    for a, b in zip(got.sats, ep.sats):
        for f in dataclasses.fields(SatObservation):
            x, y = getattr(a, f.name), getattr(b, f.name)
            if isinstance(y, float):
                assert x == pytest.approx(y, rel=1e-12, nan_ok=True), f.name
            else:
                assert x == y, f.name


def test_nav_pvt_round_trip_and_no_fix():
    pos = ReceiverPosition("a", 408640.25, (-1288000.123, -4720000.456, 4080000.789))
    rec = ubx.nav_pvt_from_position(pos, 2381)
    frame = ubx.encode_nav_pvt(rec)
    assert ubx.decode_nav_pvt(frame[6:-2]) == rec
    msg = UBXReader.parse(frame)
    assert (msg.fixType, msg.gnssFixOk, msg.height) == (3, 1, rec.height_mm)
    got = ubx.UbxParser("a").feed(frame)[0]
    assert got.tow_s == pos.tow_s
    assert np.allclose(got.ecef_m, pos.ecef_m, atol=0.02)          # 1e-7 deg and 1 mm rounding
    p = ubx.UbxParser("a")
    assert p.feed(ubx.encode_nav_pvt(dataclasses.replace(rec, fix_type=0, flags=0))) == []
    assert p.counters["pvt_no_fix"] == 1


def test_ack_frames():
    p = ubx.UbxParser()
    got = p.feed(ubx.encode_ack(0x06, 0x8A, True) + ubx.encode_ack(0x06, 0x01, False))
    assert got == [ubx.UbxAck(0x06, 0x8A, True), ubx.UbxAck(0x06, 0x01, False)]
    assert UBXReader.parse(ubx.encode_ack(6, 0x8A)).identity == "ACK-ACK"


def test_slip_from_lock_time():
    p = ubx.UbxParser()

    def sats(tow, *m):
        return p.feed(_rawx(tow, *m))[0]

    assert not sats(10.0, _meas(locktime_ms=5000)).sat("G05").slip          # first valid phase
    assert not sats(11.0, _meas(locktime_ms=6000)).sat("G05").slip          # continuous lock
    assert sats(12.0, _meas(locktime_ms=400)).sat("G05").slip               # counter restarted
    assert not sats(13.0, _meas(locktime_ms=1400)).sat("G05").slip
    sats(14.0, _meas(trk_stat=0x01, locktime_ms=0))                     # phase invalid for a while
    assert sats(16.0, _meas(locktime_ms=900)).sat("G05").slip               # lock younger than the gap
    assert not sats(17.0, _meas(locktime_ms=64500)).sat("G05").slip
    assert not sats(18.0, _meas(locktime_ms=64500)).sat("G05").slip         # saturated, 1 s apart
    assert sats(100.0, _meas(locktime_ms=64500)).sat("G05").slip            # saturated, 82 s gap: unknown
    assert sats(101.0, _meas(locktime_ms=64500, trk_stat=0x0F)).sat("G05").slip   # half cycle subtracted
    assert not sats(102.0, _meas(locktime_ms=64500, trk_stat=0x0F)).sat("G05").slip
    assert p.counters["slips"] == 4


def test_resynchronises_after_garbage_and_false_headers():
    good = [ubx.encode_ack(6, k) for k in range(6)]
    rawx_8191 = ubx.SYNC + bytes([0x02, 0x15, 0xFF, 0x1F])            # no RAWX has 8191 bytes
    mon_8191 = ubx.SYNC + bytes([0x0A, 0x04, 0xFF, 0x1F])             # a MON-VER could
    stream = b"\x00\xb5" + good[0] + rawx_8191 + good[1] + b"\xb5\x62\x77\x01\x02\x00" + good[2] \
        + b"$GNTXT,01,01,02,hello*31\r\n" + good[3][:-1] + b"\x00" + good[4] + mon_8191 + good[5]
    p = ubx.UbxParser()
    out = p.feed(stream)
    # good[5] is not held back behind the false 8 KiB MON header: it is whole, so the header
    # was false (issue 14: six bytes stalled a receiver for 18 s)
    assert [f.msg_id for f in out] == [0, 1, 2, 4, 5]
    c = p.counters
    assert c["bad_length"] == 1 and c["bad_class"] == 1 and c["crc_errors"] == 1 and c["false_headers"] == 1
    assert c["nmea"] == 1 and c["resyncs"] >= 3
    assert c["bytes"] == sum(len(good[k]) for k in (0, 1, 2, 4, 5)) + c["skipped_bytes"] + len(b"$GNTXT,01,01,02,hello*31\r\n")


def test_byte_by_byte_equals_whole():
    data = HEAD.read_bytes()
    whole = ubx.UbxParser().feed(data)
    p = ubx.UbxParser()
    split = [f for k in range(len(data)) for f in p.feed(data[k:k + 1])]
    assert split == whole and len(whole) > 10


def test_a_known_message_with_an_impossible_length_is_refused():
    payload = bytes(20)                                   # RAWX header says 0 meas: 16 bytes needed
    p = ubx.UbxParser()
    assert p.feed(ubx.encode_frame(2, 0x15, payload) + ubx.encode_ack(6, 1)) == [ubx.UbxAck(6, 1, True)]
    assert p.counters["bad_length"] == 1


# ---- receiver configuration --------------------------------------------------------------------

def _split_frames(buf: bytearray) -> list[bytes]:
    out = []
    while True:
        i = buf.find(ubx.SYNC)
        if i < 0 or len(buf) < i + 8:
            return out
        n = 8 + (buf[i + 4] | buf[i + 5] << 8)
        if len(buf) < i + n:
            return out
        out.append(bytes(buf[i:i + n]))
        del buf[:i + n]


class FakeUblox:
    """Answers CFG commands like a receiver: ``generation`` 8 refuses CFG-VALSET (NAK);
    the first ``silent`` commands get no answer at all."""

    def __init__(self, generation: int = 9, silent: int = 0):
        self.generation, self.silent = generation, silent
        self.commands: list[bytes] = []
        self._buf = bytearray()

    def reply(self, data: bytes) -> bytes:
        self._buf += data
        out = b""
        for frame in _split_frames(self._buf):
            self.commands.append(frame)
            if self.silent > 0:
                self.silent -= 1
                continue
            if frame[2] == ubx.CLS_CFG:
                refuse = self.generation == 8 and frame[3] == 0x8A
                out += ubx.encode_ack(frame[2], frame[3], not refuse)
        return out


def _direct(fake):
    """write() that feeds the fake receiver and a parser whose replies go to the queue."""
    from drivers.gnss.replies import ReplyQueue
    replies = ReplyQueue()
    p = ubx.UbxParser()
    p.replies = replies
    return (lambda data: p.feed(fake.reply(data))), replies


def test_configuration_u_blox_9_valset_keys():
    from drivers.gnss.ubx.config import run_configuration
    fake = FakeUblox(9)
    write, replies = _direct(fake)
    st = run_configuration(write, replies, timeout_s=0.5)
    assert st["state"] == "ok" and st["generation"] == "9"
    assert st["steps"] == [{"msg": "CFG-VALSET", "result": "ack", "attempts": 1}]
    msg = UBXReader.parse(fake.commands[0], msgmode=1)        # SET: decode the keys independently
    assert msg.identity == "CFG-VALSET" and msg.ram == 1 and msg.bbr == 0 and msg.flash == 0
    assert (msg.CFG_RATE_MEAS, msg.CFG_RATE_NAV, msg.CFG_RATE_TIMEREF) == (1000, 1, 1)
    for key in ("RXM_RAWX", "RXM_SFRBX", "NAV_PVT"):
        for port in ("UART1", "USB"):
            assert getattr(msg, f"CFG_MSGOUT_UBX_{key}_{port}") == 1
    # the key ids of the F9P interface description (UBX-18010854), not only pyubx2's table
    payload = fake.commands[0][6:-2]
    keys = {struct.unpack_from("<I", payload, k)[0] for k in range(4, len(payload) - 3)}
    assert {0x30210001, 0x30210002, 0x209102A5, 0x20910232, 0x20910007} <= keys


def test_configuration_falls_back_to_u_blox_8():
    from drivers.gnss.ubx.config import run_configuration
    fake = FakeUblox(8)
    write, replies = _direct(fake)
    st = run_configuration(write, replies, timeout_s=0.5)
    assert st["state"] == "ok" and st["generation"] == "8"
    assert [s["result"] for s in st["steps"]] == ["nak", "ack", "ack", "ack", "ack"]
    rate = UBXReader.parse(fake.commands[1], msgmode=1)
    assert rate.identity == "CFG-RATE" and (rate.measRate, rate.navRate, rate.timeRef) == (1000, 1, 1)
    # CFG-MSG in its 3-byte form (class, id, rate on the current port; u-blox 8 protocol spec)
    assert {c[2:4] + c[6:-2] for c in fake.commands[2:5]} == {
        b"\x06\x01\x02\x15\x01", b"\x06\x01\x02\x13\x01", b"\x06\x01\x01\x07\x01"}
    assert all(c[4:6] == b"\x03\x00" for c in fake.commands[2:5])
    assert fake.commands[5:] == [ubx.aid_eph_poll()]          # then the ephemeris poll (test_aid_eph.py)


def test_configuration_retries_then_reports_timeouts():
    from drivers.gnss.ubx.config import run_configuration
    fake = FakeUblox(9, silent=1)
    write, replies = _direct(fake)
    st = run_configuration(write, replies, timeout_s=0.05, retries=2)
    assert st["steps"] == [{"msg": "CFG-VALSET", "result": "ack", "attempts": 2}]
    dead = FakeUblox(9, silent=10 ** 6)
    write, replies = _direct(dead)
    st = run_configuration(write, replies, generation="9", timeout_s=0.02, retries=1)
    assert st["state"] == "failed" and st["error"] == "CFG-VALSET: timeout"
    assert len(dead.commands) == 2


def test_configuration_on_a_pty_through_the_serial_reader():
    """The daemon's path: SerialReader on a pty, on-open hook, a fake receiver thread."""
    import os
    import select
    import threading
    import tty
    from drivers.transport import SerialReader

    master, slave = os.openpty()
    tty.setraw(master)
    fake = FakeUblox(8)
    stop = threading.Event()

    def receiver():
        while not stop.is_set():
            if select.select([master], [], [], 0.02)[0]:
                answer = fake.reply(os.read(master, 4096))
                if answer:
                    os.write(master, answer)

    t = threading.Thread(target=receiver, daemon=True)
    t.start()
    frames = []
    p = ubx.parser("a")
    reader = SerialReader("gnss_a", os.ttyname(slave), p, lambda f, t_ns: frames.append(f),
                          on_open=ubx.configure)
    reader.start()
    try:
        for _ in range(250):
            if p.config_status.get("state") in ("ok", "failed"):
                break
            threading.Event().wait(0.02)
        assert p.config_status["state"] == "ok" and p.config_status["generation"] == "8"
        c = p.counters
        assert (c["config_ok"], c["config_acks"], c["config_naks"], c["config_failed"]) == (1, 4, 1, 0)
        assert not any(isinstance(f, ubx.UbxAck) for f in frames)   # replies went to the routine
        os.write(master, ubx.encode_ack(6, 1))                     # not configuring: a frame again
        for _ in range(100):
            if frames:
                break
            threading.Event().wait(0.02)
        assert frames == [ubx.UbxAck(6, 1, True, frames[0].t_rx_ns)]
    finally:
        reader.stop()
        reader.join(2.0)
        stop.set()
        t.join(1.0)
        os.close(master)
        os.close(slave)


@given(st.binary(max_size=3000))
@settings(max_examples=100, deadline=None)
def test_checksum_equals_pyubx2_for_any_length(body):
    from pyubx2.ubxhelpers import calc_checksum
    assert ubx.checksum(body) == calc_checksum(body)


class _HookReader:
    """What the on-open hook needs of a SerialReader: ``parser`` and ``write``."""

    def __init__(self, parser, respond):
        self.parser, self.port_name, self._respond = parser, "gnss_a", respond

    def write(self, data):
        self.parser.feed(self._respond(data))
        return len(data)


def test_configure_hook_passes_generation_and_ports():
    fake = FakeUblox(9)
    reader = _HookReader(ubx.UbxParser(), fake.reply)
    ubx.configure(reader, generation="9", ports=("UART2",), timeout_s=0.5)
    reader.parser.config_thread.join(5)
    assert reader.parser.config_status["state"] == "ok"
    msg = UBXReader.parse(fake.commands[0], msgmode=1)
    assert msg.identity == "CFG-VALSET" and msg.CFG_MSGOUT_UBX_RXM_RAWX_UART2 == 1
    assert not hasattr(msg, "CFG_MSGOUT_UBX_RXM_RAWX_UART1")
    ubx.configure(reader, ports=("UART7",))                  # a bad option: a failed run, reported
    reader.parser.config_thread.join(5)
    st = reader.parser.config_status
    assert st["state"] == "failed" and "UART7" in st["error"] and reader.parser.counters["config_failed"] == 1
