"""The heading survives the IMU (issue 14), judged in replay against the simulator's truth.

The simulated tripod's streams (world source: two u-blox receivers and the IMU bridge, turning by
hand) go through the daemon's own pipeline as a recording replays (``service.replay.replay``,
the record read times as the loop's clock), with every IMU record of a 10 s interval removed:
what a silent or unplugged IMU port leaves in a recording. Checked: the output is the same
twice; during the gap one GNSS-only sample per epoch (``gnss_fixed``, the GNSS sigma, no roll,
no rate, within 3 deg of the truth); after it no inertial sample before the filter has been
re-initialised from a GNSS heading measured after the gyro's return, and from then on within
3 deg of the truth with a sigma that covers the error. The decisions themselves
(``core.gyro_outage``) and the pipeline's rule for GNSS frames without the gyro are checked
on their own below."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass

import numpy as np
import pytest

import drivers.gnss
from core.attitude import AttitudeSample
from core.gnss.fix_records import FixEvent
from core.gyro_outage import GyroOutage, GyroOutageParams, gnss_only_sample
from drivers.imu.bridge import BridgeParser
from service.config import from_dict
from service.pipeline import GNSS_HOLDOFF_NS, GYRO_SILENT_NS, Pipeline
from service.replay import replay
from sim.scenario import load_scenario
from sim.source import TRUTH
from sim.world import WorldSource

T0 = 1_000_000_000_000
GAP_S = (20.0, 30.0)
DURATION_S = 45.0
MS = 1_000_000


def _scenario():
    return load_scenario({
        "scenario": {"duration_s": DURATION_S, "seed": 21, "start_gpst": "2024-06-24T09:10:00"},
        "trajectory": {"kind": "hand_rotation", "yaw0_deg": 120.0,
                       "hand": {"t_start_s": 8.0, "t_end_s": 3600.0, "rate_max_dps": 30.0}},
        "gnss": {"baseline_m": 0.2, "a": {"type": "ubx"}, "b": {"type": "ubx"}},
        "imu": {"setup": "leveled"}})


CFG = {"imu": {"port": "x", "setup": "leveled"},
       "gnss": {"a": {"type": "ubx", "port": "a"}, "b": {"type": "ubx", "port": "b"}},
       "gnss_dd": {"sigma_phase_cyc": 0.012, "sigma_code_m": 0.77},
       "fusion": {"baseline_length_m": 0.2, "gnss_latency_s": 0.075}}


@pytest.fixture(scope="module")
def gap_run():
    g0, g1 = T0 + int(GAP_S[0] * 1e9), T0 + int(GAP_S[1] * 1e9)
    truth, records = [], []
    for ev in WorldSource(_scenario()).events(T0):
        if ev.port == TRUTH:
            truth.extend(json.loads(line) for line in ev.data.decode().splitlines())
        elif not (ev.port == "imu" and g0 <= ev.t_ns < g1):
            records.append(ev)
    outs, pipes = [], []
    for _ in range(2):
        p = Pipeline(from_dict(CFG))
        out: list[dict] = []
        replay(p, iter(records), out.append)
        outs.append(out)
        pipes.append(p)
    att = [r for r in truth if r["type"] == "att"]
    tt = np.array([r["t_mono_ns"] for r in att], float)
    ty = np.unwrap(np.radians([r["yaw_deg"] for r in att]))
    return outs, pipes[0], (g0, g1), (tt, ty)


def _err(a, truth):
    tt, ty = truth
    return (a["yaw_deg"] - math.degrees(np.interp(a["t_mono_ns"], tt, ty)) + 180.0) % 360.0 - 180.0


def _inertial(a) -> bool:
    return a["yaw_rate_dps"] is not None            # a GNSS-only sample has no rate


def test_replay_with_an_imu_gap_is_the_same_twice(gap_run):
    outs = gap_run[0]
    assert outs[0] == outs[1] and len(outs[0]) > 265 * (DURATION_S - GAP_S[1] + GAP_S[0] - 5)


def test_gnss_heading_at_the_gnss_rate_through_the_gap(gap_run):
    out, p, (g0, g1), truth = gap_run[0][0], gap_run[1], gap_run[2], gap_run[3]
    inside = [a for a in out if g0 + GYRO_SILENT_NS < a["t_mono_ns"] < g1]
    assert inside and not any(_inertial(a) for a in inside)
    t = np.array([a["t_mono_ns"] for a in inside])
    assert len(inside) >= GAP_S[1] - GAP_S[0] - 2                     # one per 1 s epoch
    assert np.all(np.abs(np.diff(t) - 1e9) < 0.05e9)
    for a in inside:
        assert a["source"] == "gnss_fixed" and a["roll_deg"] is None and a["pitch_deg"] is not None
        assert 0.5 <= a["sigma_yaw_deg"] < 3.0                         # the GNSS sigma, its floor
        assert abs(_err(a, truth)) < 3.0
    seq_before = max(a["seq"] for a in out if a["t_mono_ns"] < g0)
    assert {a["seq"] for a in inside} == {seq_before}                  # no loop step without the gyro
    c = p.estimator.status()["counters"]
    assert c["gyro_outages"] == c["reinits"] == c["reinits_done"] == 1
    assert c["gnss_only_samples"] >= len(inside)
    assert p.counters["gnss_without_gyro"] > 0 and p.counters["late_gyro"] == 0


def test_after_the_gap_inertial_only_from_a_gnss_heading(gap_run):
    out, p, (g0, g1), truth = gap_run[0][0], gap_run[1], gap_run[2], gap_run[3]
    after = [a for a in out if a["t_mono_ns"] >= g1]
    k = next(i for i, a in enumerate(after) if _inertial(a))
    assert all(a["source"] == "gnss_fixed" for a in after[:k])        # only GNSS-only samples before
    assert after[k]["t_mono_ns"] - g1 < 2.5e9                          # the next epochs re-initialise
    errs = [abs(_err(a, truth)) for a in after[k:]]
    print(f"\nafter the 10 s gap: first inertial sample {(after[k]['t_mono_ns'] - g1) * 1e-9:.3f} s after "
          f"the return, error {errs[0]:.2f} deg, max error to the end {max(errs):.2f} deg")
    assert max(errs) < 3.0
    assert all(abs(_err(a, truth)) <= 3.0 * a["sigma_yaw_deg"] for a in after[k:] if a["source"] == "gnss_fixed")
    assert max(a["sigma_yaw_deg"] for a in after[k:]) < 5.0            # not the 229 deg of a gap step


# ---- the decisions on their own --------------------------------------------------------------------

def test_outage_decisions_from_sample_times():
    o = GyroOutage(GyroOutageParams(outage_s=0.1, reinit_s=0.5))
    assert o.silent_at(0)                                              # no gyro sample yet
    assert not o.on_gyro(1000 * MS) and not o.silent_at(1100 * MS) and o.silent_at(1101 * MS)
    assert not o.on_gyro(1300 * MS) and o.counters["gyro_outages"] == 1 and o.awaiting_since is None
    assert o.on_gyro(1801 * MS) and o.awaiting_since == 1801 * MS      # > 0.5 s: start again
    early, late = FixEvent(1700 * MS, 2300, 1.0, state="fixed"), FixEvent(1900 * MS, 2300, 2.0, state="fixed")
    assert o.gnss_only(early) and o.gnss_only(late)
    assert not o.reinitialised(early) and o.reinitialised(late) and o.awaiting_since is None
    assert not o.gnss_only(FixEvent(1850 * MS, 2300, 3.0, state="fixed"))


def test_gnss_only_sample_of_an_epoch():
    ev = FixEvent(5 * MS, 2300, 1.0, state="fixed", yaw_rad=1.0, sigma_yaw_rad=0.001, pitch_rad=0.02,
                  sigma_pitch_rad=0.05)
    s = gnss_only_sample(ev, math.radians(0.5), math.radians(1.0), True, 7)
    assert (s.t_ns, s.yaw_rad, s.sigma_yaw_rad, s.source) == (5 * MS, 1.0, math.radians(0.5), "gnss_fixed")
    assert s.pitch_rad == 0.02 and s.sigma_pitch_rad == 0.05 and math.isnan(s.roll_rad) and s.gps_minus_mono_ns == 7
    assert math.isnan(gnss_only_sample(ev, 0.0, 0.0, False, None).pitch_rad)      # yaw_only set-up
    for bad in (FixEvent(5, 2300, 1.0, state="float", yaw_rad=1.0, sigma_yaw_rad=0.01),
                FixEvent(5, 2300, 1.0, state="fixed", yaw_rad=1.0, sigma_yaw_rad=0.01, integrity=[("length", "x")]),
                FixEvent(-1, 2300, 1.0, state="fixed", yaw_rad=1.0, sigma_yaw_rad=0.01)):
        assert gnss_only_sample(bad, 0.0, 0.0, True, None) is None


class Spy:
    """An estimator that records the order of its inputs and returns one sample per poll."""

    def __init__(self):
        self.calls = []

    def on_gyro(self, rec):
        self.calls.append(("gyro", int(rec["t_ns"])))

    def on_accel(self, rec):
        pass

    def on_mag(self, rec):
        pass

    def on_gnss(self, frame, t_rx_ns):
        self.calls.append((frame, t_rx_ns))

    def poll(self):
        self.calls.append(("poll", 0))
        return []

    def output(self):
        nan = math.nan
        return AttitudeSample(0, 0.0, nan, nan, nan, nan, nan, "spy")


def parser(receiver_id):                                  # the stand-in GNSS driver module
    return BridgeParser()


@dataclass(frozen=True)
class Options:
    pass


def test_gnss_frames_run_without_the_gyro_in_read_time_order(monkeypatch):
    monkeypatch.setitem(drivers.gnss.RECEIVERS, "stand-in", "tests.test_gyro_outage")
    cfg = from_dict({"imu": {"port": "loop://"}, "gnss": {"a": {"type": "stand-in", "port": "loop://a"},
                                                          "b": {"type": "stand-in", "port": "loop://b"}}})
    spy = Spy()
    p = Pipeline(cfg, estimator=spy)
    p.gyro.push((10 * MS, 0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0))
    assert len(p.step(11 * MS)) == 1 and spy.calls == [("gyro", 10 * MS)]
    p.ports["gnss_b"].sink("b1", 150 * MS)
    p.ports["gnss_a"].sink("a1", 150 * MS)
    p.ports["gnss_a"].sink("a2", 300 * MS)
    spy.calls.clear()
    p.step(150 * MS + GNSS_HOLDOFF_NS)                         # silent, but no hold-off passed yet
    assert spy.calls == [("poll", 0)]
    spy.calls.clear()
    p.step(260 * MS)                                           # a1 then b1 (a first on a tie); a2 waits
    assert spy.calls == [("a1", 150 * MS), ("b1", 150 * MS), ("poll", 0)]
    spy.calls.clear()
    p.gyro.push((200 * MS, 1, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0))   # an IMU reader far behind
    p.step(265 * MS)
    assert spy.calls == [("gyro", 200 * MS)] and p.counters["late_gyro"] == 1
    spy.calls.clear()
    p.step(500 * MS)
    assert spy.calls == [("a2", 300 * MS), ("poll", 0)] and p.counters["gnss_without_gyro"] == 3
    # the gyro running: frames wait for it, whatever the clock says
    p.gyro.push((500 * MS, 2, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0))
    p.ports["gnss_a"].sink("a3", 520 * MS)
    spy.calls.clear()
    p.step(590 * MS)
    assert spy.calls == [("gyro", 500 * MS)]
