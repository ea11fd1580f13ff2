"""End to end: `compass sim` and `compass run` as separate processes on pseudo-terminals,
zenoh subscriber here. Gyro, accelerometer and magnetometer frames go through the daemon (its
status counts their records). Judged in simulated time, never by the wall clock: the subscriber
sees every loop step (consecutive sequence numbers), one sample per simulated tick over 10 s (the
tick period from the simulator's truth file), and a yaw that follows the truth within 0.5 deg;
both processes exit 0 on SIGTERM, and `compass replay` of the daemon's recording reproduces
every payload the daemon published, twice the same."""

import json
import time

import numpy as np
import pytest

from procs import Subscription, sigterm, wait_ready
from protocol_schema import assert_documented

SCENARIO = """
source = "yaw_profile"
[scenario]
name = "e2e"
duration_s = 0.0
seed = 11
initial_yaw_deg = 30.0
repeat = true
[ports]
imu = "{imu}"
[truth]
path = "{truth}"
rate_hz = 50.0
[gyro]
bias_dps = [0.02, -0.01, 0.005]
noise_dps = 0.2
[[profile]]
duration_s = 1.0
yaw_rate_dps = 0.0
[[profile]]
duration_s = 3.0
yaw_rate_dps = 30.0
[[profile]]
duration_s = 1.0
yaw_rate_dps = 0.0
[[profile]]
duration_s = 3.0
yaw_rate_dps = -20.0
"""

WINDOW_S = 10.0
TRUTH_EVERY = round(265.0 / 50.0)                      # sim.yaw_profile: a truth row every 5th tick
CLOCK_SETTLE_S = 2.0           # the IMU clock fit's first blocks (block_s = 1 s, drivers/imu/clock.py)


def test_sim_daemon_zenoh_truth_and_replay(tmp_path, free_port, write_config, compass):
    imu, truth_path = tmp_path / "imu", tmp_path / "truth.jsonl"
    scen = tmp_path / "scenario.toml"
    scen.write_text(SCENARIO.format(imu=imu, truth=truth_path))
    zport = free_port()
    cfg = write_config(str(imu), zport)

    sim = compass("sim", "--scenario", scen)
    lines = wait_ready(sim)
    assert lines[0].startswith("port imu /dev/pts/") and str(imu) in lines[0]
    daemon = compass("run", "--config", cfg)

    def window_covered(got):
        att = got["attitude"]
        return (att and (json.loads(att[-1])["t_mono_ns"] - json.loads(att[0])["t_mono_ns"] > WINDOW_S * 1e9)
                and len(got["status"]) >= 3)

    with Subscription(zport, "compass/test/**", raw=True) as sub:
        sub.wait(window_covered, 60, 0.05)
    attitude, status = sub.samples["attitude"], sub.samples["status"]
    assert daemon.poll() is None and sim.poll() is None

    t0 = time.monotonic()
    [rc_daemon] = sigterm(daemon)
    t_daemon = time.monotonic() - t0
    t0 = time.monotonic()
    [rc_sim] = sigterm(sim)
    t_sim = time.monotonic() - t0
    print(f"\nexit after SIGTERM: daemon {rc_daemon} in {t_daemon * 1e3:.0f} ms, "
          f"sim {rc_sim} in {t_sim * 1e3:.0f} ms")
    assert rc_daemon == 0, daemon.stderr.read()
    assert rc_sim == 0
    assert not imu.exists()                            # the sim removed its link

    # ---- what the subscriber saw, in simulated time -------------------------------------------
    att = [json.loads(a) for a in attitude]
    assert all(a["source"] == "inertial_gyro" for a in att)
    seqs = [a["seq"] for a in att]
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs)))   # every loop step published and seen
    t = np.array([a["t_mono_ns"] for a in att], dtype=np.int64)
    # nondecreasing, not increasing: until the clock fit has its first block, samples that arrive
    # together are mapped to at most their read time (drivers/imu/clock.py), so a few can share it
    assert np.all(np.diff(t) >= 0)
    sel = t <= t[0] + int(WINDOW_S * 1e9)
    t, yaw = t[sel], np.unwrap(np.array([a["yaw_deg"] for a in att])[sel], period=360.0)
    rows = [json.loads(l) for l in truth_path.read_text().splitlines()]
    tt = np.array([r["t_mono_ns"] for r in rows], dtype=np.int64)
    ty = np.unwrap(np.array([r["yaw_deg"] for r in rows]), period=360.0)
    assert tt[0] < t[0] and tt[-1] > t[-1]
    # the simulator's tick period from its truth file (a row every TRUTH_EVERY ticks, t_s exact)
    tick_ns = (rows[-1]["t_s"] - rows[0]["t_s"]) * 1e9 / (TRUTH_EVERY * (len(rows) - 1))
    assert tick_ns == pytest.approx(1e9 / 265.0, rel=1e-9)
    # one sample per simulated tick over the window: once the clock fit has settled (its first
    # blocks), the samples' times (the bridge clock mapped to the host clock) span as many ticks
    # as samples were published; 2 ticks for the fit's steps at block ends
    ts = t[t >= t[0] + int(CLOCK_SETTLE_S * 1e9)]
    span_ticks = (ts[-1] - ts[0]) / tick_ns
    print(f"\n{len(ts)} samples over {span_ticks:.2f} simulated ticks ({WINDOW_S - CLOCK_SETTLE_S} s)")
    assert abs(span_ticks - (len(ts) - 1)) <= 2
    assert len(t) - 1 >= WINDOW_S * 1e9 / tick_ns - 2
    truth_at = np.interp(t - tt[0], tt - tt[0], ty)
    err = yaw - truth_at
    err -= err[0]                                      # the daemon's start heading is its own
    print(f"yaw vs truth over {WINDOW_S} s, {len(t)} samples: max |err| {np.max(np.abs(err)):.3f} deg, "
          f"truth span {np.ptp(truth_at):.1f} deg")
    assert np.ptp(truth_at) > 50                       # the scenario really turned
    assert np.max(np.abs(err)) < 0.5

    # ---- status -----------------------------------------------------------------------------
    st = json.loads(status[-1])
    imu_st = st["ports"]["imu"]
    assert imu_st["state"] == "open" and imu_st["frames"] > 0 and imu_st["crc_errors"] == 0
    for k in ("bytes", "resyncs", "lost_samples"):
        assert k in imu_st
    assert imu_st["lost_samples"] == 0
    loop = st["loop"]
    assert loop["rate_hz"] >= 0 and loop["worst_lag_ms"] >= 0      # wall-clock figures: see `compass bench`
    # all three sensors through the daemon: gyro and accelerometer records every tick, the
    # magnetometer every 26th tick; every gyro record stepped; nothing rejected, no alarm
    dec = imu_st["decoder"]
    assert 0 < loop["steps"] <= dec["gyro_records"]
    assert abs(dec["acc_records"] - dec["gyro_records"]) <= 1
    assert abs(dec["mag_records"] - dec["gyro_records"] / 26) <= 2
    assert dec["rejected"] == 0 and dec["gaps"] == 0 and dec["missing"] == 0 and not dec["alarm"]
    assert st["alarms"] == [] and dec["clock_resets"] == 0
    print(f"status: loop {st['loop']}")

    # ---- replay reproduces the live output ----------------------------------------------------
    rec_dir = tmp_path / "rec"
    outs = []
    for _ in range(2):
        r = compass("replay", rec_dir, "--config", cfg, "--json")
        out, err_txt = r.communicate(timeout=120)
        assert r.returncode == 0, err_txt
        outs.append(out.splitlines())
    assert outs[0] == outs[1]
    by_seq = {json.loads(l)["seq"]: l for l in outs[0]}
    assert all(by_seq[json.loads(a)["seq"]] == a for a in attitude)

    # ---- every message as docs/protocol.md describes it (no GNSS: no GPS time) -----------------
    sts = [json.loads(s) for s in status]
    assert assert_documented("attitude", att) == len(att) and assert_documented("status", sts) == len(sts)
    assert all(a["gps_week"] is None and a["roll_deg"] is None and a["yaw_rate_dps"] is None for a in att)
