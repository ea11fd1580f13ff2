"""Datasets of two u-blox logs (``master_ubx`` / ``slave_ubx``): `compass ttff` reads them through
the daemon's parser and `compass sim --dataset` plays their bytes unchanged, paced by their RAWX.

There is no real two-receiver u-blox pair in the shared data: the pair here is made from the
Septentrio RINEX pair through the u-blox encoder (``sim.dataset_source.receiver_logs``), with
NMEA sentences and RTCM3 frames mixed in as a receiver's log has them; the offline fixes of the
logs are those of the RINEX files. The parsing path also reads the real single F9P log (a
walking receiver at 4 Hz, 70 signals per epoch, NMEA in between) as both receivers of a dataset.
"""

from __future__ import annotations

import json
from functools import reduce
from operator import xor
from pathlib import Path

import numpy as np
import pytest

from analysis import ttff
from analysis.shared_data import real_data
from service.cli import main as cli
from sim.dataset import load_dataset
from sim.dataset_source import LOG_BAUDRATE, LOG_CHUNK_BYTES, OUTPUT_LATENCY_S, DatasetSource, receiver_logs
from sim.ubx_log import read_log, segments

REPO = Path(__file__).resolve().parent.parent
DATASET = REPO / "datasets" / "septentrio-1m.toml"
SEPT = real_data("septentrio_2rx_1m_static_matrtklib")
F9P = real_data("ubx_f9p_single_walk_rtklibexplorer")
needs_sept = pytest.mark.skipif(not (SEPT / "base.obs").is_file(), reason="the Septentrio pair is not beside the clone")
needs_f9p = pytest.mark.skipif(not (F9P / "gnss_1730.ubx").is_file(), reason="the F9P log is not beside the clone")
T0_NS = 1_000_000_000_000


def _nmea(k: int) -> bytes:
    body = f"GNGGA,0820{k % 60:02d}.00,3508.0839,N,13658.6547,E,1,12,0.8,105.8,M,37.0,M,,".encode()
    return b"$" + body + b"*%02X\r\n" % reduce(xor, body, 0)


def _crc24q(data: bytes) -> int:
    """CRC-24Q of RTCM 10403 (generator 0x1864CFB), bit by bit."""
    crc = 0
    for byte in data:
        crc ^= byte << 16
        for _ in range(8):
            crc <<= 1
            if crc & 0x1000000:
                crc ^= 0x1864CFB
    return crc & 0xFFFFFF


def _rtcm3(k: int) -> bytes:
    """An RTCM3 frame of message 1005 (19-byte payload: the number, then arbitrary fields)."""
    payload = bytes([0x3E, 0xD0]) + bytes((k + i) % 256 for i in range(17))
    frame = bytes([0xD3, 0x00, len(payload)]) + payload
    return frame + _crc24q(frame).to_bytes(3, "big")


DATASET_TOML = """\
name = "{name}"
[data]
dir = "{dir}"
master_ubx = "{a}"
slave_ubx = "{b}"
[truth]
baseline_enu_m = [-0.2232, -0.9647, 0.0096]
[attitude]
yaw_deg = 200.0
pitch_deg = 0.0
[fusion]
baseline_length_m = 0.9902
[gnss_dd]
systems = ["gps"]
"""


@pytest.fixture(scope="module")
def log_pair(tmp_path_factory):
    d = tmp_path_factory.mktemp("logs")
    raw = receiver_logs(DatasetSource(load_dataset(DATASET), d / "run"))
    for r in "ab":
        segs = segments(raw[r])
        assert b"".join(s.data for s in segs) == raw[r] and len(segs) == 301
        (d / f"{r}.ubx").write_bytes(b"".join(s.data + (_nmea(k) if k % 2 else _rtcm3(k)) for k, s in enumerate(segs)))
    path = d / "pair.toml"
    path.write_text(DATASET_TOML.format(name="septentrio-1m-ubx", dir=d, a="a.ubx", b="b.ubx"))
    return path


@needs_sept
def test_ttff_reads_the_logs_through_the_parser(log_pair, capsys):
    frames, counters = read_log(log_pair.parent / "a.ubx", "a")
    assert counters["rawx"] == 301 and counters["nmea"] == 150 and counters["crc_errors"] == 0
    assert counters["ephemerides"] == 12
    logs = ttff.load_dataset(log_pair)
    rinex = ttff.load_dataset(DATASET)
    assert logs.info["data"] == "ubx" and len(logs.epochs) == len(rinex.epochs) == 301
    got = {round(r["gps_tow_s"], 3): r for r in ttff.run_continuous(logs)}
    ref = {round(r["gps_tow_s"], 3): r for r in ttff.run_continuous(rinex)}
    # (a's first subframes follow its first RAWX, but precede b's, where the pair is formed)
    assert len(got) == 301 and set(got) == set(ref)
    assert all(r["state"] == "fixed" and not r["wrong"] for r in got.values())
    dyaw = [abs(got[k]["yaw_deg"] - ref[k]["yaw_deg"]) for k in got]
    assert max(dyaw) < 1e-3
    assert cli(["ttff", str(log_pair), "--continuous", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert len(rows) == 301 and sum(r["state"] == "fixed" for r in rows) == 301


@needs_sept
def test_sim_plays_the_log_bytes_unchanged_at_their_rawx_times(log_pair, tmp_path):
    src = DatasetSource(load_dataset(log_pair), tmp_path, speed=2.0)
    events = list(src.events(T0_NS))
    for r, name in (("a", "a.ubx"), ("b", "b.ubx")):
        data = (log_pair.parent / name).read_bytes()
        evs = [ev for ev in events if ev.port == f"gnss_{r}"]
        assert b"".join(ev.data for ev in evs) == data
        assert max(len(ev.data) for ev in evs) <= LOG_CHUNK_BYTES
        # each stretch's first piece goes out at its RAWX tag (run time = recording time / speed)
        # plus the output latency, once serialised at the log port's baud rate
        segs = segments(data)
        starts, pos = {}, 0
        for ev in evs:
            starts[pos] = ev.t_ns
            pos += len(ev.data)
        offsets = np.cumsum([0] + [len(s.data) for s in segs[:-1]])
        for off, s in zip(offsets, segs):
            want = (s.t_gps_s - src.t0_gps_s + OUTPUT_LATENCY_S) / 2.0
            got = (starts[int(off)] - T0_NS) * 1e-9
            assert 0.0 < got - want <= min(len(s.data), LOG_CHUNK_BYTES) * 10.0 / LOG_BAUDRATE / 2.0 + 1e-6


@needs_f9p
def test_the_real_f9p_log_through_both_paths(tmp_path):
    path = tmp_path / "f9p.toml"
    path.write_text(DATASET_TOML.format(name="f9p", dir=F9P, a="gnss_1730.ubx", b="gnss_1730.ubx"))
    exp = ttff.load_dataset(path)
    assert len(exp.epochs) == 536                        # SOURCE.txt: 536 RAWX at 4 Hz, both sides paired
    assert exp.dt_s == pytest.approx(0.25, abs=1e-3)
    frames, counters = read_log(F9P / "gnss_1730.ubx", "a")
    assert counters["rawx"] == 536 and counters["sfrbx"] == 2328 and counters["nav_pvt"] == 536
    assert counters["crc_errors"] == 0 and counters["nmea"] > 0     # the log has NMEA between its frames
    data = (F9P / "gnss_1730.ubx").read_bytes()
    src = DatasetSource(load_dataset(path), tmp_path / "run", speed=4.0)
    evs = [ev for ev in src.events(T0_NS, 5.0) if ev.port == "gnss_a"]
    played = b"".join(ev.data for ev in evs)
    assert data.startswith(played) and len(segments(played)) == 81          # 5 s at 4x: 20 s of the log
