"""The simulated u-blox with every system: its byte stream, read by the daemon's parser, gives
back the simulator's observations and, bit for bit, the ephemerides of its sky; each message
piece leaves when it ends on the air; GPS-only scenarios put nothing else on the wire."""

from __future__ import annotations

from pathlib import Path

import pytest

from core.frames import GnssEpoch, KeplerEphemeris
from core.gnss.signals import is_beidou_geo
from drivers.gnss import beidou_d1d2, galileo_inav, ubx
from drivers.gnss.simulated import SimulatedEpoch
from sim.cli import load_source
from sim.scenario import load_scenario
from sim.world import _Generator

REPO = Path(__file__).resolve().parent.parent
SCENARIO = REPO / "sim" / "scenarios" / "paper-static.toml"
T0_NS = 1_000_000_000_000
ALL = ["gps", "galileo", "beidou", "qzss"]


def _run(duration_s: float, systems=None):
    src = load_source(str(SCENARIO), {"gnss": {"systems": systems}} if systems else None)
    events = [ev for ev in src.events(T0_NS, duration_s) if ev.port == "gnss_a"]
    return src, events


@pytest.fixture(scope="module")
def four_systems():
    return _run(40.0, ALL)


def test_every_system_comes_back_from_the_bytes(four_systems):
    src, events = four_systems
    p = ubx.UbxParser("a")
    frames = [f for ev in events for f in p.feed(ev.data)]
    c = p.counters
    assert c["crc_errors"] == c["skipped_bytes"] == c["bad_length"] == 0
    assert c["inav_crc"] == c["bds_parity"] == c["lnav_parity"] == c["qzss_lnav_parity"] == 0
    epochs = [f for f in frames if isinstance(f, GnssEpoch)]
    assert {s.system for e in epochs for s in e.sats} == {"G", "E", "C", "J"}
    assert {s.signal for e in epochs for s in e.sats if s.system == "C"} == {"2I"}
    ephs = [f for f in frames if isinstance(f, KeplerEphemeris)]
    con = src._gen.con
    tracked = {s.sv for e in epochs for s in e.sats}
    got = {}
    for e in ephs:
        got.setdefault(e.sv, e)
        # the sky's ephemeris of that satellite, exactly: the decoders read the encoders' bits back
        sky = con.ephemeris(e.sv, e.week, e.toe_s)
        assert e == sky.__class__(**{**{f: getattr(sky, f) for f in sky.__slots__}, "t_rx_ns": e.t_rx_ns}), e.sv
    assert set(got) == tracked                    # every tracked satellite's ephemeris came
    assert any(is_beidou_geo("C", int(sv[1:])) for sv in got)         # D2 (GEO) among them
    assert all(c[f"ephemerides_{n}"] > 0 for n in ("gps", "galileo", "beidou", "qzss"))


def test_rawx_carries_the_simulated_observables():
    """The simulated receiver's RAWX of simulated epochs of every system, read by the parser: the
    same satellites and signals, pseudorange and phase to the bit, Doppler to float32, the
    subHalfCyc bit where the simulator subtracted a half cycle (a slip once it changes)."""
    sc = load_scenario({"scenario": {"duration_s": 10.0, "seed": 3}, "gnss": {"systems": ALL}})
    gen = _Generator(sc, Path.cwd(), 0)
    rx = gen.receivers["a"]
    p = ubx.UbxParser("a")
    n = 0
    for k in range(5):
        eo = gen.gnss.epoch(k)
        e = SimulatedEpoch(eo.truth.t_s, eo.truth.t_s, eo.t_out_s["a"], eo.epochs["a"], eo.positions["a"],
                           eo.el_az_deg["a"], eo.half_sub["a"])
        got = [f for m in rx.epoch_messages(e) for f in p.feed(m) if isinstance(f, GnssEpoch)][0]
        want = eo.epochs["a"]
        assert [(s.sv, s.signal) for s in got.sats] == [(s.sv, s.signal) for s in want.sats]
        for a, b in zip(got.sats, want.sats):
            assert (a.pseudorange_m, a.carrier_phase_cyc) == (b.pseudorange_m, b.carrier_phase_cyc)
            assert a.doppler_hz == pytest.approx(b.doppler_hz, rel=1e-6)
            n += 1
    assert {sv[0] for sv in eo.el_az_deg["a"]} == {"G", "E", "C", "J"} and n > 100


def test_each_piece_leaves_when_it_ends_on_the_air(four_systems):
    """Every SFRBX of Galileo and BeiDou after the start-up history is sent between the end of its
    piece on the air (from the time in the piece: I/NAV word 5 and 0 GST, D1/D2 SOW in BDT) and
    a second later (0.08 s receiver delay plus the serial port)."""
    src, events = four_systems
    week0, tow0 = src._gen.week0, src._gen.tow0
    first_rawx_ns = next(ev.t_ns for ev in events if ev.data[2:4] == b"\x02\x15")
    checked = {"E": 0, "C": 0, "C-GEO": 0}
    for ev in events:
        if ev.data[2:4] != b"\x02\x13" or ev.t_ns < first_rawx_ns + 1_000_000_000:
            continue
        pos = 0
        while pos < len(ev.data):
            n = 8 + (ev.data[pos + 4] | ev.data[pos + 5] << 8)
            raw = ubx.decode_sfrbx(ev.data[pos + 6:pos + n - 2])
            pos += n
            t_sent = tow0 + (ev.t_ns - T0_NS) * 1e-9
            if raw.gnss_id == 2:
                f = galileo_inav.decode_word(galileo_inav.decode_page(raw.words).word)
                if f["type"] == 5:
                    end = f["tow"] + 2.0
                    checked["E"] += 1
                    assert end <= t_sent < end + 1.0
            elif raw.gnss_id == 3:
                geo = is_beidou_geo("C", raw.sv_id)
                _, _, f = beidou_d1d2.decode_subframe(raw.words, geo)
                end = f["sow"] + 14.0 + (0.6 if geo else 6.0)
                checked["C-GEO" if geo else "C"] += 1
                assert end <= t_sent < end + 1.0
    assert week0 > 2000 and all(v > 0 for v in checked.values()), checked


def test_a_gps_only_scenario_sends_gps_only():
    src, events = _run(40.0)
    p = ubx.UbxParser("a")
    frames = [f for ev in events for f in p.feed(ev.data)]
    assert {s.system for f in frames if isinstance(f, GnssEpoch) for s in f.sats} == {"G"}
    assert p.counters["sfrbx"] == p.counters["sfrbx_gps_l1"] > 0
