"""The daemon under the faults an operator meets, simulator and daemon as processes: the IMU port
silent (open, no bytes), the IMU unplugged (the pty vanishes and comes back) and receiver b
unplugged, each for a while, in one run of `compass sim` ([[faults]], sim/faults.py) and
`compass run`, judged from what a zenoh subscriber in this process saw against the simulator's
truth file. Times are the simulator's scenario times (its truth header maps them to the host's
CLOCK_MONOTONIC, on which the daemon stamps every payload); nothing judges a rate of the wall
clock. What must hold (the issue "Field faults"):

* no crash: both processes run to the end, exit 0 on SIGTERM, no traceback in either stderr;
* the IMU away: ``imu_silent`` or ``imu_lost`` raised (its event stamp) within 1 s of the fault's
  start, the port's ``stream`` not ``ok`` with ``last_frame_s`` the time since the IMU's last
  frame, ``ports.imu.state`` not ``open`` while unplugged; the GNSS heading published at the
  GNSS rate meanwhile (source ``gnss_fixed``, a GNSS sigma, within 3 deg of the truth, nothing
  inertial); after the return the alarms cleared, and every sample within 3 deg of the truth
  with a sigma that says so (before: 7-8 deg off, labelled ``gnss_fixed`` with a 229 deg sigma);
* receiver b away: ``gnss_b_silent`` / ``gnss_b_lost`` raised and ``fusion.gnss.state`` not
  ``fixed`` within 1 s of its first missed epoch, the attitude stream going on; after the return
  the alarms cleared, the heading within 3 deg of the truth throughout, the GNSS state fixed
  again within 10 s.

The daemon's [gnss_dd] sigmas are the simulator's error model (config/sim.toml): with the
defaults (phase 0.004 cycles, a third of the simulated noise) the correct integers fail the phase
chi2 at most epochs (chi2 19-50 for 4 dof), so a fix lost is not found again.

The measured times (alarm, GNSS-only heading, first inertial sample, heading back) are written
to ``faults-results.json`` in the run's directory.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from procs import (SimDaemon, Subscription, alarm_events, counter, faults_toml, first_alarm_event,
                   first_status, recovery_s, ubx_receivers, write_scenario, yaw_errors_deg)
from conftest import REPO, free_loopback_port as _free_port

SCENARIO = """\
source = "world"
[scenario]
name = "daemon-faults"
duration_s = 0.0
seed = 5
"""

# the first fault at 55 s: the daemon is up and fixed by then even when numba recompiles its
# kernels at start-up (about 40 s after a change to them, on a loaded machine)
IMU_SILENT = {"kind": "port_silent", "target": "imu", "t_start_s": 55.0, "t_end_s": 65.0}
IMU_UNPLUGGED = {"kind": "port_unplugged", "target": "imu", "t_start_s": 80.0, "t_end_s": 90.0}
GNSS_B_UNPLUGGED = {"kind": "port_unplugged", "target": "gnss_b", "t_start_s": 105.0, "t_end_s": 120.0}
FAULTS = [IMU_SILENT, IMU_UNPLUGGED, GNSS_B_UNPLUGGED]
END_S = 140.0

ALARM_S = 1.0                  # the "status and alarms right within 1 s"
RECONNECT_S = 3.0              # an unplugged port: the reader's back-off (at most 2 s) and a reopen
TOL_DEG = 3.0
GNSS_ONLY_FROM_S = 1.5         # without the IMU: the GNSS heading from the first epoch after this ...
GNSS_ONLY_GAP_S = 1.5          # ... and then at the GNSS rate (1 Hz)
GNSS_SIGMA_MAX_DEG = 2.0       # a 20 cm baseline's fixed heading: tenths of a degree
EPOCH_LATENCY_NS = 60_000_000  # a simulated receiver's output after its measurement instant


def _launcher(procs):
    def start(*args, env=None, **kw):
        full_env = {k: v for k, v in os.environ.items() if k not in ("NOTIFY_SOCKET", "WATCHDOG_USEC")}
        kw.setdefault("stdout", subprocess.PIPE)
        kw.setdefault("stderr", subprocess.PIPE)
        p = subprocess.Popen([sys.executable, "-m", "service.cli", *map(str, args)], cwd=REPO,
                             env=full_env, text=True, **kw)
        procs.append(p)
        return p
    return start


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """One run of the three faults; (SimDaemon after stop, truth, status, attitude, fix, inertial,
    results): ``inertial`` maps each attitude sample's t_mono_ns to whether it is inertial (it has a
    yaw rate; a GNSS-only sample has none)."""
    d = tmp_path_factory.mktemp("faults")
    scen = write_scenario(d, SCENARIO + faults_toml(FAULTS))
    zport = _free_port()
    cfg = d / "compass.toml"
    cfg.write_text(textwrap.dedent(f"""\
        device_id = "test"
        [zenoh]
        listen = ["tcp/127.0.0.1:{zport}"]
        [imu]
        port = "{d / 'imu'}"
        setup = "leveled"
        [recorder]
        dir = "{d / 'rec'}"
        [state]
        dir = "{d / 'state'}"
        [gnss_dd]
        sigma_phase_cyc = 0.012
        sigma_code_m = 0.77
        [fusion]
        baseline_length_m = 0.20
        gnss_latency_s = 0.075
        """) + ubx_receivers(d))
    procs = []
    sd = SimDaemon(d, _launcher(procs), zport, scen, cfg)
    try:
        with sd:
            rates = Subscription(zport, "compass/test/attitude",
                                 keep=lambda kind, m: (m["t_mono_ns"], m["yaw_rate_dps"] is not None))
            with rates:
                finished = sd.wait_until(END_S, timeout_s=END_S + 120.0)
                alive = sd.alive()
                status, attitude, fix = sd.samples("status"), sd.samples("attitude"), sd.samples("fix")
                with rates.lock:
                    inertial = dict(rates.samples["attitude"])
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait()
    truth = sd.truth()
    with open(d / "status.jsonl", "w") as out:          # for the reader of a failure
        out.writelines(json.dumps(st) + "\n" for st in status)
    results = {"finished": finished, "alive": alive, "returncodes": sd.returncodes, "faults": {}}
    yield sd, truth, status, attitude, fix, inertial, results
    (d / "faults-results.json").write_text(json.dumps(results, indent=1))


def _ns(truth, t_s: float) -> int:
    return truth.header["t_mono_ns"] + int(round(t_s * 1e9))


def _fault(truth, spec):
    return next(f for f in truth.faults if f.kind == spec["kind"] and f.target == spec["target"])


def _first_epoch_after(truth, t_ns: int) -> int:
    """Host time the first epoch measured at or after T_NS reaches the daemon."""
    return next(e.t_mono_ns for e in truth.epochs if e.t_mono_ns >= t_ns) + EPOCH_LATENCY_NS


def test_no_crash_no_traceback(run):
    sd, truth, status, attitude, fix, inertial, results = run
    assert results["finished"] and results["alive"], (sd.daemon.returncode, sd.sim.returncode)
    assert tuple(sd.returncodes) == (0, 0)
    for name in ("daemon", "sim"):
        assert "Traceback" not in sd.stderr(name), sd.stderr(name)[-3000:]
    assert len(truth.faults) == len(FAULTS) and all(f.end_mono_ns is not None for f in truth.faults)
    # the daemon had a fixed heading before the first fault (else the checks below say little)
    assert first_status(status, 0, _ns(truth, IMU_SILENT["t_start_s"]),
                        lambda st: counter(st, "fusion.gnss.state") == "fixed") is not None


@pytest.mark.parametrize("spec", [IMU_SILENT, IMU_UNPLUGGED], ids=["silent", "unplugged"])
def test_heading_survives_the_imu(run, spec):
    sd, truth, status, attitude, fix, inertial, results = run
    f = _fault(truth, spec)
    s, e = _ns(truth, f.t_start_s), _ns(truth, f.t_end_s)
    w = int(ALARM_S * 1e9)
    imu_alarm = lambda name: name in ("imu_silent", "imu_lost")
    t_alarm = first_alarm_event(status, imu_alarm, True, s, s + w)
    assert t_alarm is not None, [ev for ev in alarm_events(status) if s - w <= ev[0] < e]
    # the port's state and the time since its last frame, while it is away
    away = [st for st in status if s + w <= st["t_mono_ns"] < e]
    assert away and all(counter(st, "ports.imu.stream") in ("silent", "lost") for st in away)
    for st in away:
        age = counter(st, "ports.imu.last_frame_s")
        assert age is not None and abs(age - (st["t_mono_ns"] - s) * 1e-9) < 1.0, (age, st["t_mono_ns"] - s)
        assert {"imu_silent", "imu_lost"} & set(st["alarms"])
    if spec["kind"] == "port_unplugged":
        assert any(counter(st, "ports.imu.state") != "open" for st in away)

    err = yaw_errors_deg(attitude, truth)
    sources = [a[3] for a in attitude if s + int(0.5e9) <= a[0] < e]
    assert set(sources) == {"gnss_fixed"}, sorted(set(sources))
    assert not any(inertial.get(a[0], True) for a in attitude if s + int(0.5e9) <= a[0] < e)
    gnss_only = err[(err[:, 0] >= s + int(0.5e9)) & (err[:, 0] < e)]
    t_from = s + int(GNSS_ONLY_FROM_S * 1e9)
    during = gnss_only[gnss_only[:, 0] >= t_from, 0]
    gaps = np.diff(np.concatenate(([t_from], during, [e]))) * 1e-9
    assert gaps.max() <= GNSS_ONLY_GAP_S, gaps.max()
    assert np.all(np.abs(gnss_only[:, 1]) < TOL_DEG), np.abs(gnss_only[:, 1]).max()
    assert np.all(gnss_only[:, 2] < GNSS_SIGMA_MAX_DEG), np.nanmax(gnss_only[:, 2])

    # the return: alarms cleared, the stream ok, an inertial heading from the GNSS one
    back = e + (int((RECONNECT_S - ALARM_S) * 1e9) if spec["kind"] == "port_unplugged" else 0)
    t_clear = first_status(status, back, back + w, lambda st: not {"imu_silent", "imu_lost"} & set(st["alarms"])
                           and counter(st, "ports.imu.stream") == "ok")
    assert t_clear is not None
    nxt = min([_ns(truth, g["t_start_s"]) for g in FAULTS if g["t_start_s"] > spec["t_start_s"]] + [_ns(truth, END_S)])
    after = err[(err[:, 0] >= e) & (err[:, 0] < nxt)]
    t_inertial = [a[0] for a in attitude if e <= a[0] < nxt and inertial.get(a[0], False)]
    assert t_inertial, "no inertial sample after the IMU came back"
    assert np.all(np.abs(after[:, 1]) < TOL_DEG), np.abs(after[:, 1]).max()
    assert np.all(after[:, 2] < GNSS_SIGMA_MAX_DEG), np.nanmax(after[:, 2])
    rec = recovery_s(err, e, nxt, TOL_DEG)
    assert rec is not None
    results["faults"][f"imu_{spec['kind']}"] = {
        "alarm_after_s": round((t_alarm - s) * 1e-9, 3),
        "alarm_raised": sorted({n for t, n, up in alarm_events(status) if up and s <= t < e}),
        "first_gnss_only_after_s": round((gnss_only[0, 0] - s) * 1e-9, 3) if len(gnss_only) else None,
        "gnss_only_samples": int(len(gnss_only)), "longest_gap_s": round(float(gaps.max()), 3),
        "gnss_only_max_error_deg": round(float(np.abs(gnss_only[:, 1]).max()), 2),
        "gnss_only_max_sigma_deg": round(float(np.nanmax(gnss_only[:, 2])), 3),
        "alarm_cleared_after_end_s": round((t_clear["t_mono_ns"] - e) * 1e-9, 3),
        "first_inertial_after_end_s": round((t_inertial[0] - e) * 1e-9, 3),
        "max_error_after_deg": round(float(np.abs(after[:, 1]).max()), 2),
        "heading_back_s": rec}


def test_status_follows_a_receiver_loss(run):
    sd, truth, status, attitude, fix, inertial, results = run
    f = _fault(truth, GNSS_B_UNPLUGGED)
    s, e = _ns(truth, f.t_start_s), _ns(truth, f.t_end_s)
    w = int(ALARM_S * 1e9)
    missed = _first_epoch_after(truth, s)
    b_alarm = lambda name: name in ("gnss_b_silent", "gnss_b_lost")
    t_alarm = first_alarm_event(status, b_alarm, True, s, missed + w)
    assert t_alarm is not None, [ev for ev in alarm_events(status) if s - w <= ev[0] < e]
    st_none = first_status(status, s, missed + w, lambda st: counter(st, "fusion.gnss.state") != "fixed")
    assert st_none is not None
    away = [st for st in status if missed + w <= st["t_mono_ns"] < e]
    assert away and all(counter(st, "fusion.gnss.state") != "fixed" and b_alarm_in(st) for st in away)
    assert all(counter(st, "ports.gnss_b.stream") != "ok" for st in away)
    # the inertial heading goes on through the loss (at the IMU's rate: no gap of a second)
    t_att = np.array([a[0] for a in attitude if s <= a[0] < e])
    assert len(t_att) and np.diff(np.concatenate(([s], t_att, [e]))).max() < 1e9
    err = yaw_errors_deg(attitude, truth)
    # the return: the alarms cleared, the heading within 3 deg of the truth
    back = _first_epoch_after(truth, e + int((RECONNECT_S - ALARM_S) * 1e9))
    t_clear = first_alarm_event(status, b_alarm, False, e, back + w)
    assert t_clear is not None
    assert first_status(status, t_clear, back + w, lambda st: not b_alarm_in(st)
                        and counter(st, "ports.gnss_b.stream") == "ok") is not None
    end = _ns(truth, END_S)
    rec = recovery_s(err, e, end, TOL_DEG)
    assert rec is not None
    inside = err[(err[:, 0] >= s) & (err[:, 0] < end)]
    assert np.nanmax(np.abs(inside[:, 1])) < TOL_DEG
    st_fixed = first_status(status, e, end, lambda st: counter(st, "fusion.gnss.state") == "fixed")
    results["faults"]["gnss_b_port_unplugged"] = {
        "alarm_after_start_s": round((t_alarm - s) * 1e-9, 3),
        "gnss_state_not_fixed_after_start_s": round((st_none["t_mono_ns"] - s) * 1e-9, 3),
        "first_missed_epoch_after_start_s": round((missed - s) * 1e-9, 3),
        "alarm_cleared_after_end_s": round((t_clear - e) * 1e-9, 3),
        "fixed_again_after_end_s": None if st_fixed is None else round((st_fixed["t_mono_ns"] - e) * 1e-9, 3),
        "sources_during": sorted({a[3] for a in attitude if s + int(3e9) <= a[0] < e}),
        "max_error_deg": round(float(np.nanmax(np.abs(inside[:, 1]))), 2),
        "heading_back_s": rec}


def test_gnss_fixes_again_after_a_receiver_loss(run):
    sd, truth, status, attitude, fix, inertial, results = run
    e = _ns(truth, _fault(truth, GNSS_B_UNPLUGGED).t_end_s)
    back = _first_epoch_after(truth, e + int((RECONNECT_S - ALARM_S) * 1e9))
    assert first_status(status, e, back + int(10e9), lambda st: counter(st, "fusion.gnss.state") == "fixed") is not None


def b_alarm_in(st) -> bool:
    return bool({"gnss_b_silent", "gnss_b_lost"} & set(st["alarms"]))
