"""Pipeline pieces: the gyro-only estimator against the exact integral, the loop's ordering
rules, and replay of a simulated recording (the IMU decoder and its clock fit have their own
tests: tests/test_imu_decoder.py, tests/test_imu_clock.py)."""

import argparse
import math
from dataclasses import dataclass

import numpy as np
import pytest

import drivers.gnss
from core.attitude import AttitudeEstimator, AttitudeSample
from core.frames import GYRO_DTYPE
from drivers.imu.bridge import BridgeParser
from drivers.recording import RecordingReader
from service.config import from_dict
from service.pipeline import GNSS_HOLDOFF_NS, Pipeline
from service.replay import replay
from sim.yaw_profile import YawProfileScenario, YawProfileSource, Segment, YawProfile
from sim.cli import add_arguments as sim_arguments
from sim.cli import main as sim_main


def test_gyro_only_estimator_matches_exact_integral_of_profile():
    """The daemon's estimator on a z-gyro-only stream (no [imu] section: yaw_only) over noiseless
    samples of a piecewise-constant rate, against the exact integral. The strapdown holds each
    sample's rate over the interval that it ends, so a rate step costs one interval of the jump:
    +30 deg/s at 1 s, then -42 deg/s at 3 s."""
    prof = YawProfile(10.0, [Segment(1.0, 0.0), Segment(2.0, 30.0), Segment(1.5, -12.0)], repeat=False)
    est = AttitudeEstimator(setup="yaw_only", initial_yaw_rad=math.radians(10.0))
    rate_hz = 265.0
    errors = []
    for k in range(int(4.5 * rate_hz)):
        t = k / rate_hz
        yaw, r = prof.at(t)
        rec = np.zeros((), GYRO_DTYPE)
        rec["t_ns"] = round(t * 1e9)
        rec["rate_rps"] = (math.nan, math.nan, math.radians(r))
        est.on_gyro(rec)
        errors.append((math.degrees(est.output().yaw_rad) - yaw + 180) % 360 - 180)
    assert prof.at(4.49)[0] == pytest.approx(10 + 60 - 12 * 1.49)
    assert est.output().source == "inertial_gyro"
    step_deg = 1.0 / rate_hz                              # one sample interval of 1 deg/s
    assert max(map(abs, errors)) == pytest.approx(30 * step_deg, abs=2e-4)
    assert errors[-1] == pytest.approx(-12 * step_deg, abs=2e-4)      # (30 - 42) intervals


class Spy:
    def __init__(self):
        self.calls = []

    def on_gyro(self, rec):
        self.calls.append(("gyro", int(rec["t_ns"])))

    def on_accel(self, rec):
        self.calls.append(("acc", int(rec["t_ns"])))

    def on_mag(self, rec):
        self.calls.append(("mag", int(rec["t_ns"])))

    def on_gnss(self, frame, t_rx_ns):
        self.calls.append(("gnss", t_rx_ns))

    def output(self):
        nan = math.nan
        return AttitudeSample(0, 0.0, nan, nan, nan, nan, nan, "spy")


def test_loop_orders_aux_before_later_gyro_and_holds_gnss_back(monkeypatch):
    monkeypatch.setitem(drivers.gnss.RECEIVERS, "stand-in", "tests.test_pipeline")
    cfg = from_dict({"imu": {"port": "loop://"}, "gnss": {"a": {"type": "stand-in", "port": "loop://"}},
                     "output": {"attitude_decimation": 2}})
    spy = Spy()
    p = Pipeline(cfg, estimator=spy)
    ms = 1_000_000
    p.acc.push((5 * ms, 0, (0.0, 0.0, 9.8), 0))
    p.acc.push((10 * ms, 1, (0.0, 0.0, 9.8), 0))          # same time as a gyro: after it
    p.ports["gnss_a"].sink("epoch", 1 * ms)
    for t in (10, 20, 120):
        p.gyro.push((t * ms, t, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0))
    out = p.step()
    assert spy.calls == [("acc", 5 * ms), ("gyro", 10 * ms), ("acc", 10 * ms), ("gyro", 20 * ms),
                         ("gnss", 1 * ms), ("gyro", 120 * ms)]
    assert 1 * ms + GNSS_HOLDOFF_NS < 120 * ms
    assert [o["seq"] for o in out] == [2]                 # decimation 2
    assert out[0]["t_mono_ns"] == 20 * ms and out[0]["source"] == "spy"


def parser(receiver_id):                                  # the stand-in GNSS driver module
    return BridgeParser()


@dataclass(frozen=True)
class Options:                                            # its keys of [gnss.x]: none
    pass


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    d = tmp_path_factory.mktemp("simrec")
    scen = d / "s.toml"
    scen.write_text("""
        source = "yaw_profile"
        [scenario]
        duration_s = 6.0
        seed = 7
        initial_yaw_deg = 30.0
        repeat = false
        [ports]
        imu = ""
        [gyro]
        bias_dps = [0.0, 0.0, 0.0]
        noise_dps = 0.2
        [[profile]]
        duration_s = 1.0
        [[profile]]
        duration_s = 4.0
        yaw_rate_dps = 25.0
    """.replace("\n        ", "\n"))
    parser = argparse.ArgumentParser()
    sim_arguments(parser)
    args = parser.parse_args(["--scenario", str(scen), "--record", str(d / "rec"), "--truth", str(d / "truth.jsonl")])
    assert sim_main(args) == 0
    return d


def run_replay(recdir):
    cfg = from_dict({"imu": {"port": "x"}, "gyro_yaw": {"initial_yaw_deg": 30.0}})
    out = []
    p = Pipeline(cfg)
    replay(p, RecordingReader(recdir / "rec"), out.append)
    return out, p


def test_replay_of_simulated_recording_is_deterministic_and_follows_truth(recording):
    import json
    a, p = run_replay(recording)
    b, _ = run_replay(recording)
    assert a == b and len(a) == 6 * 265
    st = p.imu.status()
    assert st["rejected"] == 0 and st["gaps"] == 0 and p.lost_samples() == 0
    # all three sensors: gyro and accelerometer every tick, magnetometer every 26th (~10 Hz)
    assert st["gyro_records"] == st["acc_records"] == 6 * 265
    assert st["mag_records"] == len(range(0, 6 * 265, 26))
    assert st["ignored"] == 6 * 265                     # leveled: the x gyro chip is not used
    assert p.acc.written == st["acc_records"] and p.mag.written == st["mag_records"]
    truth = [json.loads(l) for l in (recording / "truth.jsonl").read_text().splitlines()]
    t_out = np.array([o["t_mono_ns"] for o in a])
    yaw_out = np.array([o["yaw_deg"] for o in a])
    # the bridge clock has microseconds: the output of a sample is within 1 us of its truth row
    i = np.searchsorted(t_out, [r["t_mono_ns"] - 1000 for r in truth])
    assert np.all(np.abs(t_out[i] - [r["t_mono_ns"] for r in truth]) < 1000)
    errs = [abs((y - r["yaw_deg"] + 180) % 360 - 180) for y, r in zip(yaw_out[i], truth)]
    assert max(errs) < 0.3                              # noise 0.2 deg/s, no bias: random walk only
    assert truth[-1]["yaw_deg"] == pytest.approx(130.0)     # 1 s still, 4 s at 25 deg/s, hold


def test_source_is_seeded():
    sc = YawProfileScenario(profile=[Segment(1.0, 5.0)])
    a = list(YawProfileSource(sc).events(0, 0.5))
    b = list(YawProfileSource(sc).events(0, 0.5))
    assert a == b and [e.t_ns for e in a] == sorted(e.t_ns for e in a)
