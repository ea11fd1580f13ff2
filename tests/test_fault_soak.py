"""Soak under faults (slow, `make test-slow`): simulator and daemon as processes for 11 minutes,
a random fault every 30 s (fixed seed), every kind of sim/faults.py at least twice.

For every fault it asserts the targets of the issue "Field faults" (tests/fault_judge.py: no crash
or traceback, status and alarms right within 1 s, the heading back within 3 deg within 30 s of
the end, the GNSS heading while the IMU is away, no good frame lost between the faults).

Every finding goes into ``soak-results.json`` in the test's directory (one row per fault:
what was asserted, what was seen, the recovery time), and the failure message names each
fault and assertion that failed.
"""

from __future__ import annotations

import json
import textwrap
import tomllib

import numpy as np
import pytest

from fault_judge import judge
from procs import SIM_GNSS_DD, SimDaemon, counter, faults_toml, first_status, ubx_receivers, write_scenario
from sim.faults import KINDS
from sim.scenario import load_scenario

SEED = 14
FIRST_S = 60.0                 # the daemon starts and fixes before the first fault
SLOT_S = 30.0
N_FAULTS = 20                  # 20 x 30 s = 10 minutes of faults
TAIL_S = 30.0
END_S = FIRST_S + N_FAULTS * SLOT_S + TAIL_S
RATE_HZ = 265.0
PORTS = ("imu", "gnss_a", "gnss_b")

SCENARIO = """\
source = "world"
[scenario]
name = "fault-soak"
duration_s = 0.0
seed = 5
"""


def schedule(seed: int = SEED) -> list[dict]:
    """The faults: one per 30 s slot, starting 0-5 s into it, lasting at most 8 s."""
    rng = np.random.default_rng(seed)
    kinds = list(KINDS) * 2 + list(rng.choice(list(KINDS), N_FAULTS - 2 * len(KINDS)))
    rng.shuffle(kinds)
    out = []
    for i, kind in enumerate(kinds):
        t0 = round(FIRST_S + i * SLOT_S + float(rng.uniform(0.0, 5.0)), 2)
        dur = round(float(rng.uniform(3.0, 8.0)), 2)
        f = {"kind": str(kind), "t_start_s": t0}
        if kind in ("port_unplugged", "port_silent", "garbage_burst", "false_header", "corrupt_frames"):
            f["target"] = str(rng.choice(PORTS))
        if kind == "receiver_reset":
            f["target"] = str(rng.choice(("gnss_a", "gnss_b")))
        if kind == "garbage_burst":
            f["rate_bytes_per_s"] = float(round(rng.uniform(500.0, 5000.0)))
        elif kind == "false_header":
            dur = 2.0
            if f["target"] == "imu":
                f["period_s"] = 0.5
        elif kind == "corrupt_frames":
            dur = round(float(rng.uniform(2.0, 5.0)), 2)
            f["fraction"] = round(float(rng.uniform(0.2, 0.6)), 2)
        elif kind == "gyro_glitch":
            dur = 0.5
            f["rate_offset_dps"] = float(rng.choice((-100.0, 100.0)))
        elif kind == "saturating_slew":
            dur = 0.5
            f["delta_deg"] = float(rng.choice((-180.0, 180.0)))
        elif kind == "receiver_reset":
            f["boot_s"] = 1.0
        elif kind == "imu_rate_change":
            f["rate_hz"] = float(rng.choice((200.0, 1000.0)))
        f["t_end_s"] = round(t0 + dur, 2)
        out.append(f)
    return out


@pytest.mark.slow
@pytest.mark.timeout(END_S + 300)       # the suite's 600 s is shorter than the run
def test_soak_with_a_random_fault_every_30_s(tmp_path, free_port, write_config, compass):
    faults = schedule()
    assert sorted({f["kind"] for f in faults}) == sorted(KINDS) and len(faults) == N_FAULTS
    soak(tmp_path, free_port, write_config, compass, faults, END_S)


def soak(tmp_path, free_port, write_config, compass, faults: list[dict], end_s: float) -> None:
    """Run FAULTS (dicts of [[faults]] keys) until scenario time END_S and judge them."""
    scen = write_scenario(tmp_path, SCENARIO + faults_toml(faults))
    zport = free_port()
    cfg = write_config(str(tmp_path / "imu"), zport, extra=ubx_receivers(tmp_path) + SIM_GNSS_DD + textwrap.dedent("""\
        [output]
        attitude_decimation = 5
        """))
    run = SimDaemon(tmp_path, compass, zport, scen, cfg)
    with run:
        finished = run.wait_until(end_s, timeout_s=end_s + 120.0)
        alive = run.alive()
        status, attitude, fixes = run.samples("status"), run.samples("attitude"), run.samples("fix")
    codes = run.returncodes
    truth = run.truth()
    t0 = truth.header["t_mono_ns"]
    fixed = first_status(status, t0 + int(20e9), t0 + int(FIRST_S * 1e9), lambda st: counter(st, "fusion.gnss.state") == "fixed")
    t_first = t0 + int((FIRST_S - 20.0) * 1e9) if fixed is None else fixed["t_mono_ns"]
    rows, windows, by_fault, quiet = judge(truth.faults, truth, status, attitude, fixes, t0 + int(end_s * 1e9),
                                           RATE_HZ, t_first, run.pacing())
    failures = [m for f in truth.faults for m in by_fault[f.index]] + quiet
    err = run.stderr("daemon")
    if not finished or not alive:
        failures.insert(0, f"a process ended early (daemon {run.daemon.returncode}, sim {run.sim.returncode})")
    if codes != (0, 0):
        failures.insert(0, f"exit codes on SIGTERM: daemon {codes[0]}, simulator {codes[1]}")
    if "Traceback" in err:
        failures.insert(0, "traceback in the daemon's stderr:\n" + err[err.index("Traceback"):][:2000])
    (tmp_path / "soak-results.json").write_text(json.dumps({"faults": rows, "quiet_windows": windows,
                                                            "failures": failures}, indent=1))
    by_kind = {}
    for r in rows:
        by_kind.setdefault(r["kind"], []).append(r["recovery_s"])
    unjudged = [r for r in rows if "unjudged" in r] + [w for w in windows if "unjudged" in w]
    print(f"\nsoak {end_s:.0f} s, {len(rows)} faults, {len(failures)} failures, {len(unjudged)} faults or quiet "
          f"windows not judged (simulator late: {[r.get('sim_late_ms') for r in unjudged]} ms); recovery (s) per "
          f"kind: {by_kind}; simulator pacing {run.pacing()}")
    if 2 * len(unjudged) > len(rows) + len(windows):
        failures.append(f"the simulator was late for {len(unjudged)} of {len(rows) + len(windows)} faults and quiet "
                        f"windows: the run says nothing (machine too loaded)")
    assert len(truth.faults) == len(faults) and all(f.end_mono_ns is not None for f in truth.faults)
    assert not failures, f"{len(failures)} failed (details in {tmp_path / 'soak-results.json'}):\n" + "\n".join(failures)


def test_the_soak_schedule_is_fixed_and_covers_every_kind():
    a, b = schedule(), schedule()
    assert a == b
    assert {f["kind"] for f in a} == set(KINDS)
    for i, f in enumerate(a):
        assert FIRST_S + i * SLOT_S <= f["t_start_s"] < f["t_end_s"] <= FIRST_S + i * SLOT_S + 13.0
    # the scenario it writes loads (every key valid)
    data = tomllib.loads(SCENARIO + faults_toml(a))
    data.pop("source")
    sc = load_scenario(data, "soak.toml")
    assert len(sc.faults) == N_FAULTS
