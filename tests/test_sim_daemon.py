"""The daemon on the simulated hardware: not a single parse error.

Default variant: 60 s of the world source (UBX or Ashtech receivers, serial or CAN bridge) fed
through the daemon's own pipeline (the parsers, decoders and loop of ``compass run``) with
``service.replay.replay``, the way a recording replays, at full speed. Slow variant: `compass
sim` on pseudo-terminals and `compass run` as two processes for 60 s in real time, with the
daemon's status read over zenoh: no error counter moves between its first and last status.
"""

from __future__ import annotations

import time

import pytest

from procs import Subscription, sigterm, ubx_receivers, wait_ready, write_scenario
from service.config import from_dict
from service.pipeline import Pipeline
from service.replay import replay
from sim.scenario import load_scenario
from sim.source import TRUTH
from sim.world import WorldSource

DURATION_S = 60.0
ERROR_KEYS = ("crc_errors", "resyncs", "skipped_bytes", "bad_version", "bad_length", "bad_class", "false_headers",
              "layout_mismatch", "ascii_format", "mca_epochs_incomplete", "mca_no_time", "bad_records",
              "bad_dlc", "unknown_sensor", "foreign", "lnav_parity", "lnav_preamble", "lnav_length",
              "lnav_subframe_id", "lnav_sets_inconsistent", "lnav_values", "slips")


def _run(kind: str, transport: str):
    sc = load_scenario({"scenario": {"duration_s": DURATION_S, "seed": 7},
                        "trajectory": {"kind": "hand_rotation", "hand": {"t_start_s": 5.0, "t_end_s": 55.0}},
                        "gnss": {"a": {"type": kind}, "b": {"type": kind}},
                        "imu": {"transport": transport, "setup": "full"}})
    imu = {"transport": transport, "setup": "full"}
    if transport == "serial":
        imu["port"] = "unused"
    cfg = from_dict({"imu": imu, "gnss": {"a": {"type": kind, "port": "unused"},
                                           "b": {"type": kind, "port": "unused"}}})
    pipe = Pipeline(cfg)
    events = (ev for ev in WorldSource(sc).events(1_000_000_000_000) if ev.port != TRUTH)
    summary = replay(pipe, events, lambda payload: None)
    return pipe, summary


@pytest.mark.parametrize("kind, transport", [("ubx", "serial"), ("ashtech", "serial"), ("ubx", "can")])
def test_daemon_parses_every_simulated_byte(kind, transport):
    pipe, summary = _run(kind, transport)
    assert summary["unknown_ports"] == {}
    for name, spec in pipe.ports.items():
        c = spec.parser.counters
        bad = {k: c[k] for k in ERROR_KEYS if c.get(k)}
        assert not bad, f"{name}: {bad}"
        assert c["frames"] > 0
    n_ep = int(DURATION_S) + 1
    for rid in "ab":
        c = pipe.ports[f"gnss_{rid}"].parser.counters
        assert c["epochs"] == n_ep, (rid, c)
        assert c["ephemerides"] >= 5
    dec = pipe.imu.counters
    assert not {k: v for k, v in dec.items() if v and any(w in k for w in ("gap", "alarm", "overflow", "bad", "repeat"))}, dec
    assert abs(dec["gyro_records"] - DURATION_S * 265.0) < 3
    assert dec["mag_records"] == pytest.approx(DURATION_S * 10.0, abs=2)
    assert pipe.steps > 0.99 * DURATION_S * 265.0


SCENARIO = """\
source = "world"
[scenario]
duration_s = 0.0
seed = 4
[trajectory]
kind = "hand_rotation"
[trajectory.hand]
t_start_s = 5.0
t_end_s = 3600.0
"""


@pytest.mark.slow
def test_daemon_on_simulated_ptys_60_s(tmp_path, free_port, write_config, compass):
    scen = write_scenario(tmp_path, SCENARIO)
    zport = free_port()
    cfg = write_config(str(tmp_path / "imu"), zport, extra=ubx_receivers(tmp_path))
    sim = compass("sim", "--scenario", scen)
    wait_ready(sim)
    daemon = compass("run", "--config", cfg)
    with Subscription(zport, "compass/test/status") as sub:
        time.sleep(DURATION_S)
    status, lock = sub.samples["status"], sub.lock
    assert daemon.poll() is None and sim.poll() is None
    rc_daemon, rc_sim = sigterm(daemon, sim)
    assert rc_daemon == 0
    assert rc_sim == 0
    sim_report = sim.stderr.read()                 # the runner's per-port write counters
    # Before the daemon opens a port the simulator's writes to it are lost when the pty buffer
    # is full, as bytes sent to an unopened UART are (the runner counts them: bytes_dropped),
    # so the backlog it reads first may hold torn frames. From 2 s after every port is open and
    # receiving, not one error may follow.
    names = ("imu", "gnss_a", "gnss_b")
    with lock:
        opened = [st for st in status if all(st["ports"][n].get("state") == "open"
                                             and st["ports"][n].get("frames", 0) > 0 for n in names)]
        first = next(st for st in opened if st["uptime_s"] >= opened[0]["uptime_s"] + 2.0)
        last = status[-1]
    assert last["uptime_s"] - first["uptime_s"] > DURATION_S - 15
    for name in names:
        c0, c1 = first["ports"][name], last["ports"][name]
        bad = {k: c1[k] - c0.get(k, 0) for k in c1 if k in ERROR_KEYS and c1[k] != c0.get(k, 0)}
        assert not bad, f"{name}: {bad}; simulator: {sim_report}"
        assert c1.get("frames", 0) - c0.get("frames", 0) > 0, (name, c0, c1)


def test_can_frames_on_a_python_can_bus():
    # the CAN bridge stream put on an in-process virtual bus arrives as the parser expects
    import can
    from drivers.imu.can_bridge import CanBridgeParser
    from drivers.imu.decoder import ImuDecoder
    from sim.world import send_can_records

    sc = load_scenario({"scenario": {"duration_s": 3.0}, "imu": {"transport": "can"}})
    tx = can.Bus(interface="virtual", channel="sim-test", receive_own_messages=False)
    rx = can.Bus(interface="virtual", channel="sim-test")
    parser, dec = CanBridgeParser(), ImuDecoder("leveled")
    sent = got = 0
    try:
        for ev in WorldSource(sc).events(0):
            if ev.port != "imu":
                continue
            sent += send_can_records(tx, ev.data)
            while (msg := rx.recv(timeout=0)) is not None:
                got += 1
                for f in parser.feed_message(msg, ev.t_ns):
                    dec.feed(f, ev.t_ns)
    finally:
        tx.shutdown()
        rx.shutdown()
    assert got == sent > 3 * 265 * 3
    assert {k: v for k, v in parser.counters.items() if v and k not in ("frames", "bytes")} == {}
    assert dec.counters["gyro_records"] >= 3 * 265 - 1
