"""Ashtech $PASHR,MCA / PBN / SNV: documented layouts, round trips, epochs, layout reports."""

from __future__ import annotations

import dataclasses
import math
import struct
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from core.constants import C_MPS
from core.frames import GnssEpoch, KeplerEphemeris, ReceiverPosition, SatObservation
from drivers.gnss import ashtech as A
from drivers.gnss import lnav, nmea_scan
from drivers.parser import REQUIRED_COUNTERS, FrameParser
from drivers.gnss.ubx import decode_sfrbx

WEEK = 2381
SFRBX = Path(__file__).parent / "data" / "ubx_f9p_walk" / "gnss_1730_gps_l1_sfrbx.ubx"


def real_ephemeris(prn: int = 32) -> KeplerEphemeris:
    raw = SFRBX.read_bytes()
    asm = lnav.LnavAssembler()
    for k in range(0, len(raw), 56):
        sf = decode_sfrbx(raw[k + 6:k + 54])
        eph = asm.push(sf.sv_id, sf.words, WEEK)
        if eph is not None and eph.prn == prn:
            return eph
    raise AssertionError("no ephemeris")


def sat(prn, **kw) -> SatObservation:
    base = dict(pseudorange_m=20_000_000.0 + 1000.0 * prn, carrier_phase_cyc=105_000_000.5 + prn,
                doppler_hz=-1500.25 + prn, cn0_dbhz=42.0)
    base.update(kw)
    return SatObservation(prn=prn, **base)


def anchored_stream(epochs: list[GnssEpoch]) -> bytes:
    """A PBN (the time anchor) then the MCA records of each epoch."""
    first = epochs[0]
    out = [A.encode_pbn(A.pbn_from_position(ReceiverPosition("a", first.tow_s, (1.0e6, -4.7e6, 4.1e6))))]
    for ep in epochs:
        out += [A.encode_mca(r) for r in A.mca_records_from_epoch(ep)]
    return b"".join(out)


def test_parser_follows_the_shared_interface():
    p = A.AshtechParser("a")
    assert isinstance(p, FrameParser)
    assert all(k in p.counters for k in REQUIRED_COUNTERS)


def test_wire_lengths_are_the_documented_ones():
    # device-formats.md 2.0: MCA 50, PBN 69, SNV 145 (GNSSTk, Ashtech-Logger and the manuals)
    assert (A.MCA_LEN, A.PBN_LEN, A.SNV_LEN) == (50, 69, 145)
    rec = A.mca_records_from_epoch(GnssEpoch("a", WEEK, 100.0, 0, (sat(5),)))[0]
    assert len(A.encode_mca(rec)) == 50
    assert len(A.encode_snv(A.snv_from_ephemeris(real_ephemeris(), 408600.0))) == 145


def test_field_offsets_follow_the_documented_tables():
    """Offsets from device-formats.md 2.1/2.3/2.4, read back with plain struct at those offsets."""
    rec = A.McaRecord(seq=1234, left=3, prn=17, el_deg=33, az_2deg=77, chn=9, warning=0x44, goodbad=24,
                      polarity_known=5, ireg=45, qa_phase=96, full_phase_cyc=-1.25e8, raw_range_s=0.0712,
                      doppler_1e4hz=-12345678, smoothing=0x0A00_1234)
    body = A.encode_mca(rec)[11:-2]
    assert struct.unpack_from(">H", body, 0)[0] == 1234 and body[2] == 3 and body[3] == 17
    assert (body[7], body[8], body[9], body[10]) == (0x44, 24, 5, 45)
    assert struct.unpack_from(">d", body, 12)[0] == -1.25e8
    assert struct.unpack_from(">d", body, 20)[0] == 0.0712
    assert struct.unpack_from(">i", body, 28)[0] == -12345678
    assert struct.unpack_from(">I", body, 32)[0] == 0x0A00_1234
    x = 0
    for b in body[:36]:
        x ^= b
    assert body[36] == x

    snv = A.snv_from_ephemeris(real_ephemeris(), 408600.0)
    body = A.encode_snv(snv)[11:-2]
    off = {"wn": (">h", 0), "tow_s": (">i", 2), "iodc": (">i", 10), "toc_s": (">i", 14),
           "iode": (">i", 30), "m0_sc": (">d", 38), "e": (">d", 46), "sqrt_a": (">d", 54),
           "toe_s": (">i", 62), "omega0_sc": (">d", 90), "omega_sc": (">d", 98), "i0_sc": (">d", 106),
           "ura": (">h", 122), "health": (">h", 124), "fit": (">h", 126), "prn_minus_1": (">B", 128)}
    for name, (fmt, o) in off.items():
        assert struct.unpack_from(fmt, body, o)[0] == getattr(snv, name), name
    assert struct.unpack_from(">f", body, 34)[0] == pytest.approx(snv.delta_n_scps, rel=1e-7)
    assert struct.unpack_from(">H", body, 130)[0] == int(np.frombuffer(body[:130], ">u2").sum()) & 0xFFFF

    pbn = A.pbn_from_position(ReceiverPosition("a", 1234.5, (1.5e6, -4.5e6, 4.0e6), 33.0))
    body = A.encode_pbn(pbn)[11:-2]
    assert struct.unpack_from(">i", body, 0)[0] == 1234500 and body[4:8] == b"CMPS"
    assert struct.unpack_from(">ddd", body, 8) == (1.5e6, -4.5e6, 4.0e6)
    assert struct.unpack_from(">f", body, 32)[0] == 33.0
    assert struct.unpack_from(">H", body, 52)[0] == 150
    assert struct.unpack_from(">H", body, 54)[0] == int(np.frombuffer(body[:54], ">u2").sum()) & 0xFFFF


mca_records = st.builds(
    A.McaRecord, seq=st.integers(0, 35999), left=st.integers(0, 255), prn=st.integers(0, 255),
    el_deg=st.integers(0, 255), az_2deg=st.integers(0, 255), chn=st.integers(0, 255),
    warning=st.integers(0, 255), goodbad=st.integers(0, 255), polarity_known=st.integers(0, 255),
    ireg=st.integers(0, 255), qa_phase=st.integers(0, 255), full_phase_cyc=st.floats(allow_nan=False),
    raw_range_s=st.floats(allow_nan=False), doppler_1e4hz=st.integers(-2 ** 31, 2 ** 31 - 1),
    smoothing=st.integers(0, 2 ** 32 - 1))


@given(mca_records)
@settings(max_examples=100, deadline=None)
def test_mca_raw_round_trip(rec):
    msg = A.encode_mca(rec)
    assert A.decode(msg) == rec and A.encode_mca(A.decode(msg)) == msg


def test_snv_and_pbn_byte_round_trip():
    snv = A.encode_snv(A.snv_from_ephemeris(real_ephemeris(10), 408600.0))
    assert A.encode_snv(A.decode(snv)) == snv
    pbn = A.encode_pbn(A.pbn_from_position(ReceiverPosition("a", 5.0, (1.0, 2.0, 3.0), 4.0)))
    assert A.encode_pbn(A.decode(pbn)) == pbn
    with pytest.raises(ValueError):
        A.decode(snv[:-3] + bytes([snv[-3] ^ 1]) + b"\r\n")


def test_snv_ephemeris_gives_the_same_orbit_as_the_lnav_one():
    """A real LNAV ephemeris through SNV (float32 fields) and back: same satellite within 1 mm."""
    from core.gnss.orbit import sat_state

    for prn in (10, 23, 27, 32):
        eph = real_ephemeris(prn)
        p = A.AshtechParser("a")
        got = p.feed(A.encode_snv(A.snv_from_ephemeris(eph, 408600.0)))
        assert len(got) == 1
        back = got[0]
        # the broadcast LSBs of all float32 fields are exactly representable: equal
        for f in ("tgd_s", "af0_s", "af1_sps", "af2_sps2", "delta_n_rps", "idot_rps", "omega_dot_rps",
                  "cuc_rad", "cus_rad", "crc_m", "crs_m", "cic_rad", "cis_rad", "e", "sqrt_a_sqrtm"):
            assert getattr(back, f) == pytest.approx(getattr(eph, f), rel=1e-15, abs=0), f
        assert dataclasses.replace(back, **{f: getattr(eph, f) for f in (
            "m0_rad", "omega0_rad", "omega_rad", "i0_rad", "delta_n_rps", "idot_rps", "omega_dot_rps",
            "t_rx_ns")}) == eph
        for tow in (408600.0, 412000.0):
            a, b = sat_state(eph, WEEK, tow), sat_state(back, WEEK, tow)
            assert np.linalg.norm(a.pos_m - b.pos_m) < 1e-3 and abs(a.clock_s - b.clock_s) < 1e-15
        assert p.feed(A.encode_snv(A.snv_from_ephemeris(eph, 408630.0))) == []
        assert p.counters["eph_repeats"] == 1


def test_snv_ten_bit_week_and_toe_across_the_week():
    eph = dataclasses.replace(real_ephemeris(), week=WEEK + 1, toe_s=7200.0, toc_s=7200.0)
    raw = A.snv_from_ephemeris(eph, 604000.0)
    assert raw.wn == WEEK
    assert A.ephemeris_from_snv(raw).week == WEEK + 1
    assert A.ephemeris_from_snv(dataclasses.replace(raw, wn=WEEK % 1024), week_hint=WEEK).week == WEEK + 1


def test_epoch_round_trip_with_pbn_anchor():
    sats = (sat(3), sat(7, cp_valid=False, carrier_phase_cyc=math.nan), sat(12, slip=True),
            sat(19, half_cycle_resolved=False), sat(25, pr_valid=False, pseudorange_m=math.nan))
    ep = GnssEpoch("b", WEEK, 408640.0, 0, sats)
    p = A.AshtechParser("b", week_hint=WEEK)
    out = p.feed(anchored_stream([ep]), t_rx_ns=55)
    pos, got = out
    assert isinstance(pos, ReceiverPosition) and pos.tow_s == 408640.0
    assert (got.receiver_id, got.gps_week, got.tow_s, got.t_rx_ns) == ("b", WEEK, 408640.0, 55)
    for a, b in zip(got.sats, sats):
        assert a.prn == b.prn and (a.pr_valid, a.cp_valid, a.slip, a.half_cycle_resolved) == (
            b.pr_valid, b.cp_valid, b.slip, b.half_cycle_resolved)
        assert a.pseudorange_m == pytest.approx(b.pseudorange_m, abs=1e-6, nan_ok=True)
        assert a.carrier_phase_cyc == pytest.approx(b.carrier_phase_cyc, nan_ok=True)
        assert a.doppler_hz == pytest.approx(b.doppler_hz, abs=1e-9) and a.cn0_dbhz == b.cn0_dbhz
        assert math.isnan(a.lock_time_s) and math.isnan(a.pr_std_m)


def test_epochs_are_delimited_by_left_and_sequence_tag():
    eps = [GnssEpoch("a", WEEK, 408640.0 + k, 0, (sat(3), sat(8), sat(20))) for k in range(4)]
    stream = anchored_stream(eps)
    # drop the last record (left == 0) of the second epoch
    recs = [A.encode_mca(r) for ep in eps for r in A.mca_records_from_epoch(ep)]
    lossy = stream[:69] + b"".join(recs[:5] + recs[6:])
    p = A.AshtechParser("a", week_hint=WEEK)
    got = [f for f in p.feed(lossy) if isinstance(f, GnssEpoch)]
    assert [e.tow_s for e in got] == [408640.0, 408641.0, 408642.0, 408643.0]
    assert [len(e.sats) for e in got] == [3, 2, 3, 3]
    assert p.counters["mca_epochs_incomplete"] == 1


def test_no_epoch_before_a_time_anchor_and_sequence_wrap():
    eps = [GnssEpoch("a", WEEK, 408640.0 + k, 0, (sat(4),)) for k in range(6)]
    mca = [b"".join(A.encode_mca(r) for r in A.mca_records_from_epoch(ep)) for ep in eps]
    p = A.AshtechParser("a")                             # no week known, no PBN yet
    assert p.feed(mca[0]) == []
    pbn = A.encode_pbn(A.pbn_from_position(ReceiverPosition("a", eps[1].tow_s, (1e6, 1e6, 1e6))))
    assert [type(f) for f in p.feed(pbn + mca[1])] == [ReceiverPosition]      # still no week
    snv = A.encode_snv(A.snv_from_ephemeris(real_ephemeris(), 408630.0))
    out = p.feed(snv)                                    # the week: both held epochs come out
    assert [type(f) for f in out] == [KeplerEphemeris, GnssEpoch, GnssEpoch]
    assert [(e.gps_week, e.tow_s) for e in out[1:]] == [(WEEK, 408640.0), (WEEK, 408641.0)]
    assert p.counters["mca_no_time"] == 0
    p = A.AshtechParser("a")
    assert p.feed(b"".join(mca)) == [] and p.counters["mca_no_time"] == 2     # holds at most 4
    # anchored just before the half-hour wrap of the tag, then across it and across the week end
    for t0, week in ((1799.0, WEEK), (604799.0, WEEK)):
        eps = [GnssEpoch("a", week, t0, 0, (sat(4),)), GnssEpoch("a", week, t0 + 1.0, 0, (sat(4),))]
        if t0 + 1.0 >= 604800.0:
            eps[1] = GnssEpoch("a", week + 1, t0 + 1.0 - 604800.0, 0, (sat(4),))
        p = A.AshtechParser("a", week_hint=week)
        got = [(e.gps_week, e.tow_s) for e in p.feed(anchored_stream(eps)) if isinstance(e, GnssEpoch)]
        assert got == [(e.gps_week, e.tow_s) for e in eps]


def test_doppler_sign_is_checked_against_the_phase_rate():
    def run(sign):
        eps = []
        for k in range(5):
            phase = 1.0e8 + sign * 1500.0 * k            # RINEX: phase rate = -doppler
            eps.append(GnssEpoch("a", WEEK, 408640.0 + k, 0, (sat(6, doppler_hz=-1500.0, carrier_phase_cyc=phase),)))
        p = A.AshtechParser("a", week_hint=WEEK)
        p.feed(anchored_stream(eps))
        return p.counters["doppler_sign_suspect"]
    assert run(+1) == 0
    assert run(-1) == 4


def test_a_52_byte_mca_is_reported_not_misparsed_and_the_next_frame_is_found():
    ep = GnssEpoch("a", WEEK, 408640.0, 0, (sat(3),))
    good = anchored_stream([ep])
    mca = A.encode_mca(A.mca_records_from_epoch(ep)[0])
    long_mca = mca[:-3] + b"\x00\x00" + mca[-3:]         # two extra body bytes, 52 on the wire
    p = A.AshtechParser("a", week_hint=WEEK)
    out = p.feed(long_mca * 3 + good)
    assert [type(f) for f in out] == [ReceiverPosition, GnssEpoch]
    assert p.counters["layout_mismatch"] == 3 and p.counters["layout_MCA_52"] == 3
    assert p.counters["mca"] == 1
    assert "52 bytes" in p.last_rejection and "50" in p.last_rejection


def test_ascii_form_is_reported():
    ascii_pbn = b"$PASHR,PBN,408640.00,CMPS,-1288000.12,-4720000.45,4080000.78,12.3,0.0,0.0,0.0,0.0,1.5*4A\r\n"
    p = A.AshtechParser("a")
    out = p.feed(ascii_pbn + A.reply_bytes(True))
    assert out == [A.AshtechReply(True)]
    assert p.counters["ascii_format"] == 1 and "ASCII" in p.last_rejection


def test_checksum_errors_are_counted_and_skipped():
    ep = GnssEpoch("a", WEEK, 408640.0, 0, (sat(3),))
    good = anchored_stream([ep])
    bad = bytearray(good)
    bad[69 + 30] ^= 0x10                                 # inside the MCA body
    p = A.AshtechParser("a", week_hint=WEEK)
    out = p.feed(bytes(bad) + good)
    assert [type(f) for f in out] == [ReceiverPosition, ReceiverPosition, GnssEpoch]
    assert p.counters["crc_errors"] == 1


def test_text_sentences_commands_and_replies():
    assert A.command("PASHS,RAW,MCA,A,ON") == b"$PASHS,RAW,MCA,A,ON*12\r\n"
    x = 0
    for b in b"PASHS,RCI,1":
        x ^= b
    assert A.enable_commands()[0] == b"$PASHS,RCI,1*%02X\r\n" % x
    assert [c.split(b",")[2] for c in A.enable_commands()[1:]] == [b"MCA", b"PBN", b"SNV"]
    p = A.AshtechParser("a")
    out = p.feed(b"$GPGGA,,,,,,0,00,,,M,,M,,*66\r\n" + A.reply_bytes(False) + b"$PASHR,XYZ\x00\x01\x02")
    assert out == [A.AshtechReply(False)]
    assert p.counters["nmea"] == 1 and p.counters["naks"] == 1 and p.counters["unknown_message"] == 1


def test_byte_by_byte_equals_whole():
    eps = [GnssEpoch("a", WEEK, 408640.0 + k, 0, (sat(3), sat(8))) for k in range(3)]
    data = anchored_stream(eps) + A.encode_snv(A.snv_from_ephemeris(real_ephemeris(), 408600.0))
    whole = A.AshtechParser("a", WEEK).feed(data)
    p = A.AshtechParser("a", WEEK)
    assert [f for k in range(len(data)) for f in p.feed(data[k:k + 1])] == whole
    assert len(whole) == 5


def test_pseudorange_is_raw_range_times_c():
    rec = dataclasses.replace(A.mca_records_from_epoch(GnssEpoch("a", WEEK, 10.0, 0, (sat(3),)))[0],
                              raw_range_s=0.07, doppler_1e4hz=15_000_000)
    p = A.AshtechParser("a", WEEK)
    out = p.feed(A.encode_pbn(A.pbn_from_position(ReceiverPosition("a", 10.0, (1e6, 1e6, 1e6)))) + A.encode_mca(rec))
    s = out[1].sats[0]
    assert s.pseudorange_m == 0.07 * C_MPS and s.doppler_hz == -1500.0


class FakeAshtech:
    """Answers each $PASHS line with $PASHR,ACK (or NAK for commands containing ``refuse``)."""

    def __init__(self, refuse: str | None = None):
        self.refuse = refuse
        self.lines: list[bytes] = []
        self.parser = A.AshtechParser("a")

    def write(self, data: bytes) -> None:
        for line in data.splitlines():
            self.lines.append(line)
            ok = self.refuse is None or self.refuse.encode() not in line
            # the reply comes back through the parser, as it would from the port
            self.parser.feed(A.reply_bytes(ok))


def test_configuration_sends_the_commands_and_waits_for_each_ack():
    from drivers.gnss.replies import ReplyQueue
    fake = FakeAshtech()
    fake.parser.replies = ReplyQueue()
    st = A.run_configuration(fake.write, fake.parser.replies, timeout_s=0.5)
    assert st["state"] == "ok" and [s["result"] for s in st["steps"]] == ["ack"] * 4
    assert fake.lines == [c.rstrip(b"\r\n") for c in A.enable_commands("A", 1)]
    for line in fake.lines:                                   # every command carries a valid *hh
        body, _, cs = line[1:].partition(b"*")
        x = 0
        for b in body:
            x ^= b
        assert int(cs, 16) == x


def test_configuration_reports_a_refused_command():
    from drivers.gnss.replies import ReplyQueue
    fake = FakeAshtech(refuse="SNV")
    fake.parser.replies = ReplyQueue()
    st = A.run_configuration(fake.write, fake.parser.replies, timeout_s=0.5)
    assert st["state"] == "failed" and st["error"] == "$PASHS,RAW,SNV,A,ON: nak"
    assert [s["result"] for s in st["steps"]] == ["ack", "ack", "ack", "nak"]


def test_configure_hook_passes_the_port_letter():
    fake = FakeAshtech()

    class Reader:
        parser, port_name = fake.parser, "gnss_b"

        def write(self, data):
            fake.write(data)
            return len(data)

    A.configure(Reader(), port="B", timeout_s=0.5)
    fake.parser.config_thread.join(5)
    assert fake.parser.config_status["state"] == "ok"
    assert fake.lines == [c.rstrip(b"\r\n") for c in A.enable_commands("B", 1)]
    assert fake.lines[1] == b"$PASHS,RAW,MCA,B,ON*" + b"%02X" % nmea_scan.checksum(b"PASHS,RAW,MCA,B,ON")
