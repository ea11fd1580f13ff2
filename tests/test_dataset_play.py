"""`compass sim --dataset`: the real Septentrio pair played as two receivers' byte streams.

What the daemon's parsers read off the played streams is judged against the RINEX files as our
RINEX reader reads them (itself checked against georinex in test_rinex.py): u-blox RXM-RAWX
carries every GPS L1 C/A pseudorange and carrier phase unchanged, the Doppler as float32, C/N0
rounded, and the receiver's loss-of-lock indicators come back as the parser's slips at exactly
the epochs RINEX flags (lock time); RXM-SFRBX rebuilt from the navigation file decodes to its
ephemerides (orbits within millimetres). The Ashtech stream carries the same observations. The
truth file, the daemon configuration written beside the ports, the lock-time mapping on
constructed epochs, and the pace at ``--speed``."""

from __future__ import annotations

import dataclasses
import json
import math
import tomllib
from pathlib import Path

import numpy as np
import pytest

from analysis.shared_data import real_data
from core.frames import GnssEpoch, KeplerEphemeris, SatObservation
from core.gnss.orbit import sat_state
from drivers.gnss import receiver_driver
from drivers.gnss.rinex import read_nav, read_obs
from service.cli import main as cli
from service.config import from_dict
from sim.daemon_config import daemon_config
from sim.dataset import load_dataset
from sim.dataset_play import with_lock_times
from sim.dataset_source import OUTPUT_LATENCY_S, DatasetSource
from sim.source import TRUTH

REPO = Path(__file__).resolve().parent.parent
DATASET = REPO / "datasets" / "septentrio-1m.toml"
SEPT = real_data("septentrio_2rx_1m_static_matrtklib")
pytestmark = pytest.mark.skipif(not (SEPT / "base.obs").is_file(),
                                reason="shared/data/real/septentrio_2rx_1m_static_matrtklib not beside the clone")
T0_NS = 1_000_000_000_000


def _frames(events, port: str, rid: str, kind="ubx"):
    parser = receiver_driver(kind).parser(rid)
    out = []
    for ev in events:
        if ev.port == port:
            out += [(ev.t_ns, f) for f in parser.feed(ev.data, ev.t_ns)]
    return out, parser.counters


@pytest.fixture(scope="module")
def played(tmp_path_factory):
    ds = load_dataset(DATASET)
    src = DatasetSource(ds, tmp_path_factory.mktemp("run"))
    return ds, [ev for ev in src.events(T0_NS)]


@pytest.fixture(scope="module")
def rinex():
    return {"a": read_obs(SEPT / "base.obs", "a").epochs, "b": read_obs(SEPT / "rover.obs", "b").epochs}


def _lli_epochs(epochs):
    return {(k, s.sv) for k, e in enumerate(epochs) for s in e.sats if s.system == "G" and s.slip and s.cp_valid}


@pytest.mark.parametrize("rid", ["a", "b"])
def test_rawx_carries_the_rinex_observations(played, rinex, rid):
    _, events = played
    frames, counters = _frames(events, f"gnss_{rid}", rid)
    epochs = [f for _, f in frames if isinstance(f, GnssEpoch)]
    ref = rinex[rid]
    assert len(epochs) == len(ref) == 301
    slips, n_obs = set(), 0
    for k, (e, r) in enumerate(zip(epochs, ref)):
        assert (e.gps_week, e.tow_s) == (r.gps_week, r.tow_s)
        gps = [s for s in r.sats if s.system == "G"]
        assert [s.sv for s in e.sats] == [s.sv for s in gps]
        for s, q in zip(e.sats, gps):
            n_obs += 1
            assert s.pr_valid == q.pr_valid and s.cp_valid == q.cp_valid
            if q.pr_valid:
                assert s.pseudorange_m == q.pseudorange_m                        # float64, unchanged
            if q.cp_valid:
                assert s.carrier_phase_cyc == q.carrier_phase_cyc
            assert s.doppler_hz == float(np.float32(q.doppler_hz))
            assert s.cn0_dbhz == round(q.cn0_dbhz)
            assert s.half_cycle_resolved == q.half_cycle_resolved
            if s.slip:
                slips.add((k, s.sv))
    # the loss of lock RINEX flags is the one the parser derives from the lock time, no other:
    # base G07 after its phase gap at epochs 19-24 (the gap at 129-132 has no LLI: lock goes on)
    assert slips == _lli_epochs(ref) and slips
    assert counters["slips"] == len(slips) and counters["crc_errors"] == 0 and counters["skipped_bytes"] == 0
    assert n_obs == counters["obs_gps"]


def test_sfrbx_decodes_to_the_navigation_files_ephemerides(played):
    _, events = played
    frames, counters = _frames(events, "gnss_a", "a")
    got = [f for _, f in frames if isinstance(f, KeplerEphemeris)]
    nav = {(e.prn, e.iode): e for e in read_nav(SEPT / "base.nav").ephemerides if e.system == "G"}
    assert len({e.prn for e in got}) == 12 and counters["lnav_parity"] == 0
    for e in got:
        ref = nav[(e.prn, e.iode)]
        assert (e.week, e.toe_s, e.iodc) == (ref.week, ref.toe_s, ref.iodc)
        t = ref.toe_s + 600.0
        d = np.linalg.norm(sat_state(e, e.week, t).pos_m - sat_state(ref, ref.week, t).pos_m)
        assert d < 0.005, (e.prn, d)                 # the LNAV grid: millimetres
        assert abs(sat_state(e, e.week, t).clock_s - sat_state(ref, ref.week, t).clock_s) < 1e-11


def test_truth_file_rows(played):
    ds, events = played
    rows = [json.loads(ev.data) for ev in events if ev.port == TRUTH]
    head = rows[0]
    assert head["type"] == "header" and head["format"] == "compass-sim-truth/2"
    assert head["yaw_deg"] == pytest.approx(193.027, abs=0.001)            # SOURCE.txt: azimuth 193.03
    assert head["baseline_m"] == pytest.approx(0.9902, abs=1e-4)
    assert head["site_llh_deg_m"][:2] == pytest.approx([35.1347, 136.9776], abs=1e-3)
    ep = [r for r in rows if r["type"] == "epoch"]
    assert len(ep) == 301 and all(r["baseline_enu_m"] == list(ds.baseline_enu_m) for r in ep)
    assert all(r["refs"] == {} and r["dd_cycles"] == {} for r in ep)       # real data: no truth integers
    assert [(k, sv) for k, r in enumerate(ep) for sv in r["slips"]["a"]] == [(25, "G07")]
    assert [(k, sv) for k, r in enumerate(ep) for sv in r["slips"]["b"] if sv[0] == "G"] == [(24, "G07"), (144, "G07")]
    clocks = np.abs([r["clock_s"]["a"] - r["clock_s"]["b"] for r in ep])
    assert np.all((5.0e-4 < clocks) & (clocks < 5.5e-4))                  # the pair samples 0.5 ms apart
    att = [r for r in rows if r["type"] == "att"]
    assert att and all(abs(r["yaw_deg"] - head["yaw_deg"]) < 1e-6 for r in att)


def test_ashtech_receivers_carry_the_same_observations(tmp_path, rinex):
    ds = dataclasses.replace(load_dataset(DATASET), receivers={"a": "ashtech", "b": "ashtech"})
    events = list(DatasetSource(ds, tmp_path).events(T0_NS, 20.0))
    frames, counters = _frames(events, "gnss_b", "b", "ashtech")
    epochs = [f for _, f in frames if isinstance(f, GnssEpoch)]
    assert len(epochs) == 21 and counters["ephemerides"] == 12
    for e, r in zip(epochs, rinex["b"]):
        gps = {s.sv: s for s in r.sats if s.system == "G"}
        assert {s.sv for s in e.sats} == set(gps)
        for s in e.sats:
            q = gps[s.sv]
            assert s.pseudorange_m == pytest.approx(q.pseudorange_m, abs=1e-3)
            if q.cp_valid:
                assert s.carrier_phase_cyc == pytest.approx(q.carrier_phase_cyc, abs=1e-6)


def test_lock_time_mapping():
    def ep(t, **sats):
        return GnssEpoch("a", 2320, 1000.0 + t, 0, tuple(
            SatObservation(prn=int(sv[1:]), pseudorange_m=2e7, carrier_phase_cyc=math.nan if flag == "nocp" else 1e8,
                           cp_valid=flag != "nocp", slip=flag == "lli", half_cycle_resolved=flag != "half")
            for sv, flag in sats.items()))
    seq = [ep(0, G01="ok", G02="ok"), ep(1, G01="ok", G02="half"), ep(2, G01="nocp", G02="ok"),
           ep(3, G01="ok"), ep(4, G01="lli", G02="ok"), ep(5, G01="ok", G02="ok")]
    out = with_lock_times(seq)
    lock = [{s.sv: s.lock_time_s for s in e.sats} for e in out]
    assert lock == [{"G01": 0.0, "G02": 0.0}, {"G01": 1.0, "G02": 1.0}, {"G01": 2.0, "G02": 2.0},
                    {"G01": 3.0},                      # phase blank without LLI: lock goes on
                    {"G01": 0.0, "G02": 0.0},          # LLI bit 0: lock restarts; G02 was not tracked
                    {"G01": 1.0, "G02": 1.0}]
    # on the wire and back: the restarts are the parser's slips, LLI bit 1 is halfCyc = 0
    codec = receiver_driver("ubx")
    parser = codec.parser("a")
    got = []
    for e in out:
        got += parser.feed(codec.encode_rawx(codec.rawx_from_epoch(e)), 0)
    # (G02, back after an epoch untracked, restarted its lock too)
    assert [(k, s.sv) for k, e in enumerate(got) for s in e.sats if s.slip] == [(4, "G01"), (4, "G02")]
    assert [(k, s.sv) for k, e in enumerate(got) for s in e.sats if not s.half_cycle_resolved] == [(1, "G02")]


def test_daemon_configuration_matches_the_dataset(tmp_path):
    ds = load_dataset(REPO / "datasets" / "septentrio-1m-mask25.toml")
    text = daemon_config(ds, tmp_path, zenoh_port=23456, speed=10.0, output_latency_s=OUTPUT_LATENCY_S)
    cfg = from_dict(tomllib.loads(text))
    assert {r: (g.type, g.port) for r, g in cfg.gnss.items()} == {
        "a": ("ubx", str(tmp_path / "gnss_a")), "b": ("ubx", str(tmp_path / "gnss_b"))}
    assert cfg.imu.port == str(tmp_path / "imu") and cfg.zenoh.listen == ["tcp/127.0.0.1:23456"]
    assert cfg.section("fusion").baseline_length_m == 0.9902
    assert cfg.section("fusion").gnss_latency_s == pytest.approx(0.005)
    assert cfg.section("gnss_dd").elevation_mask_deg == 25.0 and cfg.section("gnss_dd").systems == ("gps",)
    assert cfg.section("gyro_yaw").initial_yaw_deg == 200.0
    assert cfg.recorder.dir == str(tmp_path / "recordings")


def test_record_writes_the_configuration_and_speed_sets_the_pace(tmp_path, capsys):
    rec = tmp_path / "rec"
    assert cli(["sim", "--dataset", str(DATASET), "--record", str(rec), "--duration", "3", "--speed", "10",
                "--run-dir", str(tmp_path / "run")]) == 0
    assert "config " in capsys.readouterr().out
    cfg = from_dict(tomllib.loads((rec / "compass.toml").read_text()))
    assert cfg.gnss["a"].port == str(tmp_path / "run" / "gnss_a")
    from drivers.recording import RecordingReader
    t_rawx = []
    parser = receiver_driver("ubx").parser("a")
    for r in RecordingReader(rec):
        if r.port == "gnss_a":
            for f in parser.feed(r.data, r.t_ns):
                if isinstance(f, GnssEpoch):
                    t_rawx.append((r.t_ns, f.tow_s))
    # 3 s at 10x: 30 s of the recording, each epoch 0.1 s apart, 5 ms after its tag (0.05 s / 10)
    assert len(t_rawx) == 31
    for t_ns, tow in t_rawx:
        run_s = (t_ns - 1_000_000_000_000) * 1e-9
        assert 0.0 < run_s - ((tow - 116400.0) / 10.0 + OUTPUT_LATENCY_S / 10.0) < 0.004
    truth = [json.loads(x) for x in (rec / "truth.jsonl").read_text().splitlines()]
    assert truth[0]["speed"] == 10.0 and sum(r["type"] == "epoch" for r in truth) == 31
