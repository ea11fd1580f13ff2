"""The daemon on the simulated tripod publishes fixed GNSS heading within a few seconds: `compass
sim` (world source: two u-blox receivers, IMU bridge, on pseudo-terminals, real time) and `compass
run` as separate processes, a zenoh subscriber here on `compass/test/fix` and `.../attitude`.

Checked by content, not by wall-clock time: the first fix comes within the first epochs of the
search (``search_s``), every fixed epoch's baseline is within a quarter wavelength of the truth,
heading published as ``gnss_fixed`` follows the truth within 3 deg, nothing is labelled
``gnss_fixed`` before the first fixed epoch, and the status carries the fusion's counters. Every
attitude, fix and status message received has exactly the fields docs/protocol.md lists, with its
types, and the GPS time of the attitude samples agrees with the simulator's. The wall-clock time
to the first fixed heading is printed (docs/fusion.md).

The daemon's fixer thread itself (service.fixer.FixerThread, in this thread): a failing frame and
a failing publisher are counted, never kill the loop, and the following events still arrive
(DESIGN.md: bad input never kills a thread)."""

import json
import math
import textwrap
import time

import numpy as np

from procs import Subscription, sigterm, ubx_receivers, wait_ready, write_scenario
from protocol_schema import assert_documented
from core.gnss.fix_records import FixEvent
from service.fixer import FixerThread, RingLink

SCENARIO = """\
source = "world"
[scenario]
name = "daemon-fix"
duration_s = 0.0
seed = 21
start_gpst = "2024-06-24T09:10:00"
[trajectory]
kind = "hand_rotation"
yaw0_deg = 120.0
[trajectory.hand]
t_start_s = 12.0
t_end_s = 3600.0
rate_max_dps = 30.0
[gnss]
baseline_m = 0.20
[gnss.a]
type = "ubx"
[gnss.b]
type = "ubx"
[imu]
setup = "leveled"
"""

FIXED_EPOCHS = 12          # wait for this many fixed epochs
SETTLED_S = 5.0            # the GPS time of the attitude samples is judged this long after the first


def timed_span_s(attitude) -> float:
    """Seconds of attitude samples received with a GPS time (the fix's host-to-GPS mapping).
    The wait needs it as well as the fixed epochs: on a loaded machine the attitude loop can run
    seconds behind the fixer, and the check below wants more than a second of settled samples."""
    timed = [a for a in attitude if a["gps_tow_s"] is not None]
    return (timed[-1]["t_mono_ns"] - timed[0]["t_mono_ns"]) * 1e-9 if timed else 0.0


def test_daemon_publishes_fixed_gnss_heading(tmp_path, free_port, write_config, compass):
    scen = write_scenario(tmp_path, SCENARIO)
    zport = free_port()
    cfg = write_config(str(tmp_path / "imu"), zport, extra=ubx_receivers(tmp_path) + textwrap.dedent("""\
        [gnss_dd]
        sigma_phase_cyc = 0.012
        sigma_code_m = 0.77
        [fusion]
        baseline_length_m = 0.20
        gnss_latency_s = 0.075
        """))
    t_first = {}                 # wall-clock arrival here: first epoch with DDs, first fixed heading

    def mark_first(kind, msg):
        if kind == "fix" and msg["satellites"] >= 5:
            t_first.setdefault("dd", time.monotonic())
        if kind == "attitude" and msg["source"] == "gnss_fixed":
            t_first.setdefault("heading", time.monotonic())

    with Subscription(zport, "compass/test/**", on_message=mark_first) as sub:
        # The daemon first, and the simulator only once this subscriber hears the daemon: a
        # fix published before the subscriber's link is up would be missed here, and the
        # check "nothing gnss_fixed before the first fixed epoch" would judge a later one.
        daemon = compass("run", "--config", cfg)
        assert sub.wait(lambda got: got["status"], 60), "no status from the daemon"
        sim = compass("sim", "--scenario", scen)
        wait_ready(sim)
        t_sim = time.monotonic()
        sub.wait(lambda got: sum(f["state"] == "fixed" for f in got["fix"]) >= FIXED_EPOCHS and got["status"]
                 and timed_span_s(got["attitude"]) > SETTLED_S + 1.5, 90)
    got = sub.samples
    assert daemon.poll() is None, daemon.stderr.read()
    rc_daemon, rc_sim = sigterm(daemon, sim)
    assert rc_daemon == 0
    assert rc_sim == 0

    fixes, att = got["fix"], got["attitude"]
    fixed = [f for f in fixes if f["state"] == "fixed"]
    assert len(fixed) >= FIXED_EPOCHS, [f["reason"] for f in fixes]
    first = fixes.index(fixed[0])
    with_dd = [f for f in fixes if f["satellites"] >= 5]
    assert fixed[0]["search_s"] <= 3.0 and first <= fixes.index(with_dd[0]) + 3
    print(f"\nfirst fixed heading {t_first['heading'] - t_first['dd']:.2f} s after the first epoch with "
          f"double differences, {t_first['heading'] - t_sim:.1f} s after the simulator was ready (the "
          f"daemon's port back-off and the broadcast ephemerides included); epochs before "
          f"the first fix: {first}, search {fixed[0]['search_s']} s")
    truth = [json.loads(line) for line in (tmp_path / "truth.jsonl").read_text().splitlines()]
    epochs = {round(r["tow_s"]): r for r in truth if r["type"] == "epoch"}
    for f in fixed:
        r = epochs[round(f["gps_tow_s"])]
        assert np.linalg.norm(np.array(f["baseline_enu_m"]) - np.array(r["baseline_enu_m"])) < 0.25 * 0.19
        assert f["integrity_ok"] and f["yaw_deg"] is not None and f["sigma_yaw_deg"] < 5.0
        assert f["candidates_visited"] >= 0 and f["satellites"] >= 5
    # heading: never gnss_fixed before the first fixed epoch; then follows the truth
    assert fixed[0]["fixed_s"] == 0.0, "the subscription missed the daemon's first fixed epoch"
    t_fix0 = fixed[0]["t_mono_ns"]
    assert all(a["source"] != "gnss_fixed" for a in att if a["t_mono_ns"] < t_fix0)
    rows = [r for r in truth if r["type"] == "att"]
    tt = np.array([r["t_mono_ns"] for r in rows], float)
    ty = np.unwrap(np.radians([r["yaw_deg"] for r in rows]))
    fa = [a for a in att if a["source"] == "gnss_fixed" and tt[0] <= a["t_mono_ns"] <= tt[-1]]
    assert len(fa) > 265
    err = [(a["yaw_deg"] - math.degrees(np.interp(a["t_mono_ns"], tt, ty)) + 180.0) % 360.0 - 180.0 for a in fa]
    print(f"gnss_fixed heading vs truth over {len(fa)} samples: max |err| {max(map(abs, err)):.2f} deg")
    assert max(abs(e) for e in err) < 3.0
    st = got["status"][-1]["fusion"]
    assert st["gnss"]["fixer"]["accepted"] >= 1 and st["fixer_thread"]["errors"] == 0

    # every message as docs/protocol.md describes it; GPS time beside t_mono_ns once mapped
    counts = {kind: assert_documented(kind, got[kind]) for kind in ("attitude", "fix", "status")}
    print(f"messages matching docs/protocol.md: {counts}")
    assert all(f["gps_week"] == r["week"] and f["utc"] for f in fixed for r in [epochs[round(f["gps_tow_s"])]])
    timed = [a for a in att if a["gps_tow_s"] is not None]
    k_fixed = next(k for k, a in enumerate(att) if a["source"] == "gnss_fixed")
    assert all(a["gps_tow_s"] is not None for a in att[k_fixed:])          # mapped by the first fix
    assert got["status"][-1]["gps_tow_s"] is not None
    # the GPS time of t_mono_ns against the simulator's (its epochs' host and GPS times): the
    # mapping is the lower envelope of the receive delays, so it is never ahead of the truth by
    # more than the latency model's error, and once a few epochs have been seen it is within a
    # few ms (the first epochs read after the port opened can have waited in its buffer)
    ep = sorted((r for r in truth if r["type"] == "epoch"), key=lambda r: r["t_mono_ns"])
    te = np.array([r["t_mono_ns"] for r in ep])
    gps_err = []
    for a in timed:
        r = ep[max(0, int(np.searchsorted(te, a["t_mono_ns"], side="right")) - 1)]
        assert a["gps_week"] == r["week"]
        gps_err.append(a["gps_tow_s"] - (r["tow_s"] + (a["t_mono_ns"] - r["t_mono_ns"]) * 1e-9))
    settled = [e for a, e in zip(timed, gps_err) if a["t_mono_ns"] > timed[0]["t_mono_ns"] + SETTLED_S * 1e9]
    print(f"attitude GPS time - the simulator's over {len(timed)} samples: first {gps_err[0] * 1e3:.1f} ms, "
          f"after 5 s within {min(settled) * 1e3:.2f} .. {max(settled) * 1e3:.2f} ms")
    assert max(gps_err) < 0.005 and len(settled) > 265 and max(map(abs, settled)) < 0.02


# ---- the fixer thread ------------------------------------------------------------------------------

class _Engine:
    stop = None

    def on_frame(self, frame, t_rx_ns, hint):
        if frame == "bad":
            raise ZeroDivisionError("broken frame")
        if frame == 3:
            self.stop()          # the loop ends after this pass
        return [FixEvent(frame, 2300, 100.0 + frame)]


def test_fixer_thread_survives_a_failing_frame_and_publisher():
    engine = _Engine()
    link = RingLink(engine, capacity=16)
    published = []

    def publish(text):
        if json.loads(text)["t_mono_ns"] == 2:
            raise OSError("zenoh gone")
        published.append(json.loads(text))

    for f in (1, "bad", 2, 3):
        link.submit(f, 0, None)
    th = FixerThread(link, publish)
    engine.stop = th.stop
    th.run()                     # in this thread, deterministic: one pass over the queued frames
    assert [e.t_ns for e in link.poll()] == [1, 2, 3]
    assert [(p["t_mono_ns"], p["gps_tow_s"]) for p in published] == [(1, 101.0), (3, 103.0)]
    st = th.status()
    assert st["frames"] == 4 and st["epochs"] == 3 and st["errors"] == 2 and st["lost"] == 0
