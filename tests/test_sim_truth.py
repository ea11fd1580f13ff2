"""The truth file of a `compass sim --record` run describes that recording: decoding the
recorded receiver streams with the drivers and differencing them with core.gnss.dd gives back the
truth file's integers, outages and slips, on the truth file's time axis."""

from __future__ import annotations

import argparse

import numpy as np

from core.gnss.dd import DdBuilder, DdParams, pair_epochs
from core.frames import GnssEpoch, KeplerEphemeris
from core.gnss.orbit import EphemerisStore
from drivers.recording import RecordingReader
from drivers.gnss.ubx import UbxParser
from procs import write_scenario
from sim import cli
from sim.truth import FORMAT, read_truth

SCENARIO = """\
source = "world"
[scenario]
duration_s = 30.0
seed = 9
[gnss]
slips = [{{t_s = 12.5, receiver = "a", prn = 18, cycles = -3}}]
outages = [{{t_start_s = 20.5, t_end_s = 23.5, receivers = "b"}}]
acquisition_s = 1.0
"""


def test_truth_matches_the_recording(tmp_path):
    scen = write_scenario(tmp_path, SCENARIO, truth="rate_hz = 10.0\n")
    parser = argparse.ArgumentParser()
    cli.add_arguments(parser)
    args = parser.parse_args(["--scenario", str(scen), "--record", str(tmp_path / "rec")])
    assert cli.main(args) == 0
    truth = read_truth(tmp_path / "truth.jsonl")
    assert truth.header["format"] == FORMAT and truth.header["baseline_m"] == 0.20
    assert len(truth.epochs) == 31
    assert 295 <= len(truth.att_t_s) <= 310                       # 10 Hz attitude rows
    np.testing.assert_allclose(truth.att_deg[:, 0], 6.53)
    assert np.all(np.diff(truth.att_t_mono_ns) > 0)

    # decode the recorded receiver bytes with the daemon's parsers
    parsers = {"gnss_a": UbxParser("a"), "gnss_b": UbxParser("b")}
    epochs = {"gnss_a": [], "gnss_b": []}
    store = EphemerisStore()
    first_ns = None
    for rec in RecordingReader(tmp_path / "rec"):
        if rec.port in parsers:
            first_ns = rec.t_ns if first_ns is None else first_ns
            for f in parsers[rec.port].feed(rec.data, rec.t_ns):
                if isinstance(f, GnssEpoch):
                    epochs[rec.port].append(f)
                elif isinstance(f, KeplerEphemeris):
                    store.add(f)
    # the recording's time axis is the truth file's: the first receiver bytes come ~50 ms in
    assert 0 < first_ns - truth.header["t_mono_ns"] < 200_000_000
    builder = DdBuilder(store, DdParams())
    checked = outage = 0
    for ea, eb in pair_epochs(epochs["gnss_a"], epochs["gnss_b"]):
        te = truth.epoch_at(ea.gps_week, ea.tow_s)
        assert te is not None
        if te.outage["b"]:
            assert not eb.sats
            outage += 1
            continue
        dd = builder.build(ea, eb)
        if dd is None or not te.refs:
            continue
        n = np.array([te.n_true(q, m) for q, m in zip(dd.svs, dd.row_ref)])
        r = dd.phase_cyc - dd.h_cyc_per_m @ te.baseline_enu_m
        assert np.array_equal(np.round(r), n), (ea.tow_s, r, n)
        checked += 1
    assert outage == 4 and checked >= 24          # 3 s outage + 1 s to reacquire (acquisition_s)
    slip_epochs = [e for e in truth.epochs if e.slips["a"]]
    assert [e.slips["a"] for e in slip_epochs] == [["G18"]] and 12.0 < slip_epochs[0].t_s < 13.5
