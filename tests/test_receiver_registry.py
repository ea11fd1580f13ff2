"""The table of receiver types (drivers.gnss.RECEIVERS): one driver module and one row make a
new type work in the daemon's configuration, its pipeline and the simulator; an unknown type,
or a key of another type, is a one-line error naming the key.

This test module is itself the stand-in driver of a receiver type "stand-in" (the names a
driver module provides, docs/gnss-drivers.md "Adding a receiver type").
"""

from __future__ import annotations

from dataclasses import dataclass

import pytest

import drivers.gnss
from core.params import ParamError, check
from drivers.gnss import RECEIVERS, receiver_driver
from drivers.parser import SkipCounter
from service.config import ConfigError, GnssReceiverConfig, from_dict
from service.pipeline import Pipeline
from sim.scenario import load_scenario
from sim.world import WorldSource

# ---- the stand-in driver ---------------------------------------------------------------------


@dataclass(frozen=True)
class Options:
    standin_level: int = 3

    def __post_init__(self):
        check(0 <= self.standin_level <= 9, "standin_level", "an integer 0..9")

    def configure_options(self) -> dict:
        return {"level": self.standin_level}


class StandInParser(SkipCounter):
    def __init__(self, receiver_id):
        self.receiver_id = receiver_id
        self.counters = {"bytes": 0, "frames": 0, "crc_errors": 0, "resyncs": 0}

    def feed(self, data, t_rx_ns=0):
        self.counters["bytes"] += len(data)
        return []


def parser(receiver_id):
    return StandInParser(receiver_id)


def configure(reader, **options):
    reader.write(b"HELLO %d\n" % options["level"])


@dataclass(frozen=True)
class SimulatedOptions:
    standin_marker: str = "S"


class SimulatedReceiver:
    def __init__(self, options, sky, ephemeris_at_start):
        self.marker, self.sky = options.standin_marker, sky

    def answer(self, data, now_s):
        return [b"ACK " + data.strip() + b"\n"] if data.startswith(b"HELLO") else []

    def epoch_messages(self, e):
        week, tow = self.sky.gps_time(e.t_tag_s)
        return [f"{self.marker},{e.epoch.gps_week},{e.epoch.tow_s:.0f},{len(e.epoch.sats)},{week},{tow:.0f}\n".encode()]

    def navigation_messages(self, t0_s, t1_s):
        return [(t0_s, f"{self.marker}NAV,{t0_s:.0f}\n".encode())]


# ---- tests -------------------------------------------------------------------------------------------

@pytest.fixture
def stand_in(monkeypatch):
    monkeypatch.setitem(drivers.gnss.RECEIVERS, "stand-in", __name__)     # the one row
    return receiver_driver("stand-in")


def test_a_new_type_works_in_the_daemon_configuration_and_pipeline(stand_in):
    cfg = from_dict({"gnss": {"a": {"type": "stand-in", "port": "loop://", "standin_level": 5,
                                    "config_retries": 1},
                              "b": {"type": "ubx", "port": "loop://"}}}, "f.toml")
    assert cfg.gnss["a"].options == Options(5)
    assert cfg.gnss["a"].configure_options() == {"level": 5, "timeout_s": 1.0, "retries": 1}
    spec = Pipeline(cfg).ports["gnss_a"]
    assert isinstance(spec.parser, StandInParser) and spec.parser.receiver_id == "a"
    assert spec.on_open.func is configure and spec.on_open.keywords == cfg.gnss["a"].configure_options()
    with pytest.raises(ConfigError) as e:
        from_dict({"gnss": {"a": {"type": "stand-in", "port": "loop://", "standin_level": 10}}}, "f.toml")
    assert e.value.key == "gnss.a.standin_level" and "0..9" in str(e.value)


def test_a_new_type_works_in_the_simulator(stand_in):
    sc = load_scenario({"scenario": {"duration_s": 4.0, "seed": 2},
                        "gnss": {"a": {"type": "stand-in", "standin_marker": "Q"}, "b": {"type": "stand-in"}},
                        "ports": {"imu": "", "gnss_a": "", "gnss_b": ""}}, "s.toml")
    src = WorldSource(sc)
    events = []
    for ev in src.events(0):
        events.append(ev)
        if len(events) == 50:
            src.on_input("gnss_a", b"HELLO 5\n")
    a = [ev.data for ev in events if ev.port == "gnss_a"]
    b = [ev.data for ev in events if ev.port == "gnss_b"]
    week, tow = sc.scenario.start_week_tow()
    epochs = [d for d in a if d.startswith(b"Q,")]
    assert len(epochs) == 5 and [int(d.split(b",")[2]) for d in epochs] == [int(tow) + k for k in range(5)]
    assert all(int(d.split(b",")[1]) == week and int(d.split(b",")[3]) > 4 for d in epochs)
    assert b"QNAV,0\n" in a and b"ACK HELLO 5\n" in a
    assert len([d for d in b if d.startswith(b"S,")]) == 5 and b"ACK HELLO 5\n" not in b


def test_an_unknown_type_is_an_error_everywhere():
    with pytest.raises(ConfigError) as e:
        from_dict({"gnss": {"a": {"type": "sirf", "port": "loop://"}}}, "f.toml")
    msg = str(e.value)
    assert e.value.key == "gnss.a.type" and "'ubx', 'ashtech'" in msg and "'sirf'" in msg
    assert len(msg.splitlines()) == 1
    with pytest.raises(ConfigError) as e:
        load_scenario({"gnss": {"b": {"type": "sirf"}}}, "s.toml")
    assert e.value.key == "gnss.b.type"
    with pytest.raises(ParamError):
        GnssReceiverConfig(type="sirf", port="loop://")
    with pytest.raises(ValueError, match="sirf"):
        receiver_driver("sirf")
    assert set(RECEIVERS) == {"ubx", "ashtech"}


@pytest.mark.parametrize("rx, key", [
    ({"type": "ubx", "ashtech_port": "B"}, "gnss.a.ashtech_port"),
    ({"type": "ashtech", "ubx_ports": ["UART2"]}, "gnss.a.ubx_ports"),
    ({"type": "ubx", "ubx_generaton": "8"}, "gnss.a.ubx_generaton"),
])
def test_a_key_of_another_type_is_an_unknown_key(rx, key):
    with pytest.raises(ConfigError) as e:
        from_dict({"gnss": {"a": {"port": "loop://", **rx}}}, "f.toml")
    assert e.value.key == key and "unknown key" in str(e.value)
    assert len(str(e.value).splitlines()) == 1
