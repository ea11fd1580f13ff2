"""Every fault kind of sim/faults.py against the daemon: `compass sim` and `compass run` as
processes, one run with one fault of each kind in turn (the run is shared by the tests of this
module, so the default suite pays for one daemon start-up and one fixed heading), judged on what
a zenoh subscriber saw against the truth file (tests/fault_judge.py: no crash or traceback, status
and alarms right within 1 s, the heading back within 3 deg of the truth within 30 s of the end,
the GNSS heading while the IMU is away, no good frame lost between the faults).

Each test names one fault; the findings of all (what the daemon did, recovery times) go to
``faults-results.json`` (and the samples to ``samples.json``) in the run's directory and are
printed with ``-s``. What the daemon does not do yet is a strict xfail naming it (NOT_YET).
The slow soak (tests/test_fault_soak.py) does the same with a random fault every 30 s for 10
minutes.
"""

from __future__ import annotations

import json
import math
import textwrap

import numpy as np
import pytest

from conftest import free_loopback_port, config_file
from fault_judge import RECOVER_S, TOL_DEG, judge
from procs import SIM_GNSS_DD, SimDaemon, counter, faults_toml, first_status, recovery_s, ubx_receivers, write_scenario, yaw_errors_deg
from sim.faults import KINDS

RATE_HZ = 265.0
FIRST_S = 25.0                 # the daemon starts and has a fixed heading before the first fault
SCENARIO = """\
source = "world"
[scenario]
name = "faults"
duration_s = 0.0
seed = 7
"""
# One fault of each kind, each on the target the issue found wanting (or the likeliest to hurt
# the heading), 5-8 s apart (the heading was back within 1.2 s of each of the first seven). The
# two that leave the inertial heading far off (a saturating slew: 68 deg; a gyro glitch in valid
# frames: 50 deg) come last, the slew with 17.5 s to recover, the glitch (the same sign of error)
# with up to RECOVER_S: the run goes on until the heading is back (within TOL_DEG, held HOLD_S)
# or RECOVER_S after its end, whichever comes first.
FAULTS = [
    {"kind": "port_unplugged", "target": "imu", "t_start_s": 25.0, "t_end_s": 28.0},
    {"kind": "port_silent", "target": "gnss_b", "t_start_s": 33.0, "t_end_s": 36.0},
    {"kind": "false_header", "target": "gnss_a", "t_start_s": 41.2, "t_end_s": 42.2},
    {"kind": "garbage_burst", "target": "gnss_b", "t_start_s": 46.0, "t_end_s": 48.0, "rate_bytes_per_s": 3000.0},
    {"kind": "corrupt_frames", "target": "imu", "t_start_s": 53.0, "t_end_s": 55.0, "fraction": 0.3},
    {"kind": "receiver_reset", "target": "gnss_a", "t_start_s": 60.0, "t_end_s": 63.0, "boot_s": 1.0},
    {"kind": "imu_rate_change", "t_start_s": 70.0, "t_end_s": 73.0, "rate_hz": 1000.0},
    {"kind": "saturating_slew", "t_start_s": 78.0, "t_end_s": 78.5, "delta_deg": 180.0},
    {"kind": "gyro_glitch", "t_start_s": 96.0, "t_end_s": 96.5, "rate_offset_dps": -100.0},
]
HOLD_S = 5.0
TAIL_S = 2.0                   # the quiet window after the last fault ends this long before the run

# Daemon behaviour the issue asks for that is not there yet (test id -> reason): strict xfails,
# so that the test fails, and the marker must go, once the daemon does it.
NOT_YET: dict[str, str] = {}


def _ids(f) -> str:
    return f"{f['kind']}-{f.get('target', 'imu')}"


def _wait_recovered(run, t0_ns: int, t_end_s: float, deadline_s: float) -> float:
    """After the last fault: wait until the published heading is back (recovery_s with HOLD_S)
    or scenario time DEADLINE_S; the scenario time at which the run may stop."""
    run.wait_until(t_end_s, timeout_s=t_end_s + 120.0)
    while run.alive():
        now = run.scenario_time_s()
        try:
            truth = run.truth()
        except ValueError:                  # a row half written
            run.wait_until(now + 0.2, timeout_s=10.0)
            continue
        errors = yaw_errors_deg(run.samples("attitude"), truth)
        rec = recovery_s(errors, t0_ns + int(t_end_s * 1e9), t0_ns + int(deadline_s * 1e9), TOL_DEG, HOLD_S)
        if rec is not None and now >= t_end_s + rec + HOLD_S + TAIL_S:
            return now
        if now >= deadline_s + TAIL_S:
            return now
        run.wait_until(now + 1.0, timeout_s=10.0)
    return run.scenario_time_s() or 0.0


@pytest.fixture(scope="module")
def faults_run(tmp_path_factory, compass_module):
    """Run the scenario with FAULTS once; the judged results."""
    d = tmp_path_factory.mktemp("faults")
    scen = write_scenario(d, SCENARIO + faults_toml(FAULTS))
    zport = free_loopback_port()
    cfg = config_file(d, str(d / "imu"), zport, extra=ubx_receivers(d) + SIM_GNSS_DD + textwrap.dedent("""\
        [output]
        attitude_decimation = 5
        """))
    run = SimDaemon(d, compass_module, zport, scen, cfg)
    with run:
        run.wait_until(0.0, timeout_s=60.0)
        t0 = run.t0_ns()
        last = FAULTS[-1]["t_end_s"]
        end_s = _wait_recovered(run, t0, last, last + RECOVER_S)
        finished = end_s >= last
        alive = run.alive()
        status, attitude, fixes = run.samples("status"), run.samples("attitude"), run.samples("fix")
    truth = run.truth()
    fixed = first_status(status, t0, t0 + int(FIRST_S * 1e9), lambda st: counter(st, "fusion.gnss.state") == "fixed")
    rows, windows, by_fault, quiet = judge(truth.faults, truth, status, attitude, fixes, t0 + int(end_s * 1e9),
                                           RATE_HZ, t0 if fixed is None else fixed["t_mono_ns"], run.pacing())
    res = {"dir": str(d), "finished": finished, "alive": alive, "returncodes": run.returncodes,
           "daemon_stderr": run.stderr("daemon"), "sim_stderr": run.stderr("sim"), "truth": truth,
           "end_s": round(end_s, 1), "first_fixed_s": None if fixed is None else round((fixed["t_mono_ns"] - t0) * 1e-9, 2),
           "rows": rows, "windows": windows, "by_fault": by_fault, "quiet": quiet,
           "errors": yaw_errors_deg(attitude, truth)}
    (d / "samples.json").write_text(json.dumps({"status": status, "attitude": attitude, "fix": fixes}))
    (d / "faults-results.json").write_text(json.dumps(
        {k: v for k, v in res.items() if k not in ("truth", "daemon_stderr", "sim_stderr", "errors")}, indent=1, default=str))
    print(f"\nfault run in {d}: first fixed status {res['first_fixed_s']} s, ended at {res['end_s']} s")
    for r in rows:
        print(f"  {r['kind']:16s} {r['target']:6s} [{r['t_start_s']}, {r['t_end_s']}) alarms {r['alarms_seen']} "
              f"sources {r['sources']} recovery {r['recovery_s']} s max err {r['max_error_deg']} deg "
              f"checks {[(c['what'], c.get('after_s')) for c in r['checks']]}")
    return res


def test_no_crash_no_traceback_and_every_fault_in_the_truth(faults_run):
    r = faults_run
    assert r["finished"] and r["alive"], (r["daemon_stderr"][-2000:], r["sim_stderr"][-2000:])
    assert r["returncodes"] == (0, 0)
    assert "Traceback" not in r["daemon_stderr"] and "Traceback" not in r["sim_stderr"]
    assert r["first_fixed_s"] is not None, "no fixed heading before the first fault"
    truth = r["truth"]
    assert [(f.kind, f.t_start_s, f.t_end_s) for f in truth.faults] == [(f["kind"], f["t_start_s"], f["t_end_s"]) for f in FAULTS]
    assert all(f.target == g.get("target", "imu") for f, g in zip(truth.faults, FAULTS))
    assert all(f.end_mono_ns is not None for f in truth.faults)


@pytest.mark.parametrize("index", [
    pytest.param(i, id=_ids(f), marks=[pytest.mark.xfail(strict=True, reason=NOT_YET[_ids(f)])] if _ids(f) in NOT_YET else [])
    for i, f in enumerate(FAULTS)])
def test_fault(faults_run, index):
    """Status, alarms and heading for one fault (fault_judge.judge_fault)."""
    row = faults_run["rows"][index]
    if "unjudged" in row:
        pytest.skip(f"the simulator was {row['sim_late_ms']:.0f} ms late around this fault (machine load): "
                    f"not the daemon's doing; findings {row['unjudged']}")
    fails = faults_run["by_fault"][index]
    assert not fails, "\n".join(fails)


def test_no_good_frame_lost_between_faults(faults_run):
    judged = [w for w in faults_run["windows"] if "unjudged" not in w]
    if faults_run["windows"] and not judged:
        pytest.skip("the simulator was late in every quiet window (machine load)")
    assert judged, "no quiet window judged"
    assert not faults_run["quiet"], "\n".join(faults_run["quiet"])


def test_the_schedule_covers_every_kind():
    assert sorted(f["kind"] for f in FAULTS) == sorted(KINDS)
    assert all(a["t_end_s"] < b["t_start_s"] for a, b in zip(FAULTS, FAULTS[1:])) and FAULTS[0]["t_start_s"] >= FIRST_S


SIGMA_COVER = 5.0              # the bound: never more than 5 sigma off ...
SIGMA_COVER_S = 2.0            # ... for more than 2 s after the event (issue 16)
# The published sigma does not yet cover a gyro glitch in valid frames: nothing flags it, so the
# inertial yaw is 50 deg off with a sub-degree sigma until the attitude priors widen and drop
# (measured: 22.7 s beyond 5 sigma, at most 100 sigma).
SIGMA_NOT_YET = {"gyro_glitch-imu": "no flag marks a glitch in valid frames: the yaw sigma is not "
                                    "inflated until the fixer's priors widen and drop (~20 s)"}


@pytest.mark.parametrize("index", [
    pytest.param(i, id=_ids(f), marks=[pytest.mark.xfail(strict=True, reason=SIGMA_NOT_YET[_ids(f)])]
                 if _ids(f) in SIGMA_NOT_YET else [])
    for i, f in enumerate(FAULTS)])
def test_published_sigma_covers_the_error_after_the_fault(faults_run, index):
    """From the fault's end to the next fault's start (or the run's end), the published yaw is
    more than 5 sigma_yaw_deg from the truth for at most 2 s in all."""
    row = faults_run["rows"][index]
    if "unjudged" in row:
        pytest.skip(f"the simulator was {row['sim_late_ms']:.0f} ms late around this fault (machine load)")
    faults = faults_run["truth"].faults
    f = faults[index]
    t_to = faults[index + 1].start_mono_ns if index + 1 < len(faults) else math.inf
    e = faults_run["errors"]
    sel = e[(e[:, 0] >= f.end_mono_ns) & (e[:, 0] < t_to)]
    assert len(sel) > 0, "no attitude sample after the fault"
    dt_s = np.diff(sel[:, 0], append=sel[-1, 0]) * 1e-9
    beyond = ~(np.abs(sel[:, 1]) <= SIGMA_COVER * sel[:, 2])        # a null sigma counts as beyond
    assert dt_s[beyond].sum() <= SIGMA_COVER_S, (
        f"{dt_s[beyond].sum():.2f} s beyond {SIGMA_COVER} sigma, at most "
        f"{np.nanmax(np.abs(sel[:, 1]) / sel[:, 2]):.1f} sigma")
