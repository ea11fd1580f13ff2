"""The table of IMU chips (drivers.imu.CHIPS): one chip module and one row make a new chip work
in the daemon's configuration, the decoder, the simulator's encoder and scenario; an unknown
chip, or a chip of another role, is a one-line error naming the key.

This test module is itself the stand-in chip: a three-axis gyroscope on bridge sensor id 0x13
whose words are the rate in units of ``1 / counts_per_dps`` deg/s (signed 16 bits), then a
temperature in 0.5 degC (the names a chip module provides: drivers.imu.chip).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pytest

import drivers.imu
from core.frames import GYRO_DTYPE
from core.params import ParamError, check
from core.ring import Ring
from drivers.imu import CHIPS, chip_driver
from drivers.imu import can_bridge
from drivers.imu.bridge import BridgeParser
from drivers.imu.chip import Reading
from drivers.imu.decoder import GyroSettings, ImuDecoder, ImuEncoder
from service.config import ConfigError, from_dict
from sim.scenario import load_scenario
from sim.world import WorldSource

# ---- the stand-in chip -----------------------------------------------------------------------------

SENSOR_IDS = {0x13: (0, 1, 2)}
WORDS = (3, 4)
CAN_FIELDS = (((0, 16),),) * 4
DEG = math.pi / 180.0


@dataclass(frozen=True)
class Options:
    counts_per_dps: int = 100

    def __post_init__(self):
        check(self.counts_per_dps in (10, 100), "counts_per_dps", "10 or 100")

    @property
    def full_scale(self) -> float:
        return 32767 / self.counts_per_dps


class Reader:
    def __init__(self, options):
        self.k = DEG / options.counts_per_dps

    def read(self, words) -> Reading:
        counts = [w - 0x10000 if w & 0x8000 else w for w in words[:3]]
        temp = words[3] * 0.5 if len(words) > 3 else None
        return Reading(tuple(c * self.k for c in counts), True, any(abs(c) == 32767 for c in counts), False, temp, ())


def encode(values, options, n_words, *, temp_c=25.0, new_data=True, alarm=False, diag=0, saturated=False):
    counts = [max(-32767, min(32767, round(v / DEG * options.counts_per_dps))) for v in values]
    return tuple(c & 0xFFFF for c in counts) + ((round(temp_c * 2),) if n_words > 3 else ())


# ---- tests -------------------------------------------------------------------------------------------

@pytest.fixture
def stand_in(monkeypatch):
    monkeypatch.setitem(drivers.imu.CHIPS, "stand-in", ("gyro", __name__))      # the one row
    return chip_driver("stand-in", "gyro")


def _rings():
    return Ring(1024, GYRO_DTYPE)


def test_a_new_chip_works_in_the_configuration_decoder_and_encoder(stand_in):
    cfg = from_dict({"imu": {"port": "loop://", "setup": "full",
                             "gyro": {"chip": "stand-in", "counts_per_dps": 10,
                                      "calibration": {"axes": ["x", "-y", "-z"]}}}}, "f.toml")
    g = cfg.imu.gyro
    assert g.chip == "stand-in" and g.options == Options(10) and g.calibration.axes == ("x", "-y", "-z")
    ring = _rings()
    dec = ImuDecoder.from_config(cfg.imu, gyro_ring=ring)
    enc = ImuEncoder("full", gyro=g)
    frames = enc.gyro_frames(1000, (0.5, -0.25, 1.0), temp_c=31.0)
    assert [(f.sensor_id, len(f.words)) for f in frames] == [(0x13, 4)]
    assert frames[0].words[:3] == (round(0.5 / DEG * 10), round(0.25 / DEG * 10), (-round(1.0 / DEG * 10)) & 0xFFFF)
    dec.feed_all(frames)
    (rec,) = ring.read()
    assert rec["rate_rps"] == pytest.approx([0.5, -0.25, 1.0], abs=0.1 * DEG)
    assert rec["temp_c"] == pytest.approx([31.0] * 3)
    assert dec.counters["rejected"] == 0
    dec.feed_all(ImuEncoder("full").gyro_frames(2000, (0.0, 0.0, 0.0)))   # ADIS16255 frames: not this bridge's
    assert dec.counters["rejected_unknown_sensor"] == 3
    with pytest.raises(ConfigError) as e:
        from_dict({"imu": {"port": "loop://", "gyro": {"chip": "stand-in", "counts_per_dps": 7}}}, "f.toml")
    assert e.value.key == "imu.gyro.counts_per_dps" and "10 or 100" in str(e.value)


def test_a_new_chip_works_in_the_simulator(stand_in):
    sc = load_scenario({"scenario": {"duration_s": 1.0, "seed": 4}, "imu": {"setup": "full",
                        "gyro": {"chip": "stand-in"}}, "ports": {"imu": "", "gnss_a": "", "gnss_b": ""}}, "s.toml")
    assert sc.imu.gyro.options == Options() and sc.imu.gyro.options.full_scale == pytest.approx(327.67)
    p = BridgeParser()
    frames = [f for ev in WorldSource(sc).events(0) if ev.port == "imu" for f in p.feed(ev.data)]
    gyro = [f for f in frames if f.sensor_id == 0x13]
    assert len(gyro) >= 260 and all(len(f.words) == 4 for f in gyro)
    assert not any(f.sensor_id in (0x10, 0x11, 0x12) for f in frames)
    ring = _rings()
    dec = ImuDecoder("full", GyroSettings(chip="stand-in"), gyro_ring=ring)
    dec.feed_all(frames)
    rates = ring.read()["rate_rps"]
    assert len(rates) == len(gyro) and np.all(np.abs(rates) < 5 * DEG)     # static tripod: bias + noise


def test_the_can_bridge_takes_each_chips_fields_from_its_module():
    for _, module in CHIPS.values():
        chip = chip_driver(*[n for n, (_, m) in CHIPS.items() if m == module])
        for sid in chip.SENSOR_IDS:
            assert can_bridge.FIELDS[sid] is chip.CAN_FIELDS and can_bridge.MIN_WORDS[sid] == chip.WORDS[0]


def test_an_unknown_chip_or_a_chip_of_another_role_is_an_error():
    for gyro, words in (({"chip": "l3g4200d"}, "'adis16255'"), ({"chip": "hmc5843"}, "'adis16255'")):
        with pytest.raises(ConfigError) as e:
            from_dict({"imu": {"port": "loop://", "gyro": gyro}}, "f.toml")
        assert e.value.key == "imu.gyro.chip" and words in str(e.value) and len(str(e.value).splitlines()) == 1
    with pytest.raises(ConfigError) as e:
        load_scenario({"imu": {"mag": {"chip": "sca3000"}}}, "s.toml")
    assert e.value.key == "imu.mag.chip"
    with pytest.raises(ParamError):
        GyroSettings(chip="sca3000")
    with pytest.raises(ValueError, match="unknown gyro chip"):
        chip_driver("hmc5843", "gyro")
    with pytest.raises(ConfigError) as e:                 # a key of another chip: unknown here
        from_dict({"imu": {"port": "loop://", "gyro": {"gain_counts_per_gauss": 970}}}, "f.toml")
    assert e.value.key == "imu.gyro.gain_counts_per_gauss" and "unknown key" in str(e.value)
