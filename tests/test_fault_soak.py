"""Soak under faults (slow, `make test-slow`): simulator and daemon as processes for 11 minutes,
a random fault every 30 s (fixed seed), every kind of sim/faults.py at least twice.

For every fault it asserts the targets of the issue "Field faults":

* no crash: both processes run to the end and exit 0 on SIGTERM; no traceback in the
  daemon's stderr;
* status and alarms right within 1 s (:func:`expectations`): raised within 1 s of the moment
  the fault can be seen (its start; for a receiver that goes silent, its first missed epoch,
  since a 1 Hz receiver cannot be missed sooner) and cleared within 1 s of its end;
* the heading back within 3 deg of the truth within 30 s of the fault's end (and staying
  there 5 s, or until the next fault);
* no good frame lost outside the faulted intervals: between the end of one fault (plus the
  daemon's reconnect allowance after an unplugged port) and the start of the next, no
  sequence gap, lost sample, checksum error or skipped byte on any port, one epoch per receiver
  per epoch sent, and the gyro records at the bridge's rate.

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

from sim.scenario import load_scenario
from procs import (SimDaemon, alarm_events, counter, counter_steps, faults_toml, first_alarm_event, first_status, recovery_s,
                   ubx_receivers, write_scenario, yaw_errors_deg)

SEED = 14
FIRST_S = 60.0                 # the daemon starts and fixes before the first fault
SLOT_S = 30.0
N_FAULTS = 20                  # 20 x 30 s = 10 minutes of faults
TAIL_S = 30.0
END_S = FIRST_S + N_FAULTS * SLOT_S + TAIL_S
RATE_HZ = 265.0
KINDS = ("port_unplugged", "port_silent", "garbage_burst", "false_header", "corrupt_frames", "gyro_glitch",
         "saturating_slew", "receiver_reset", "imu_rate_change")
PORTS = ("imu", "gnss_a", "gnss_b")
ALARM_S = 1.0
RECOVER_S = 30.0
TOL_DEG = 3.0
RECONNECT_S = 3.0              # after an unplugged port: the reader's back-off (at most 2 s) and a reopen
SETTLE_S = 1.0                 # after any other fault
GNSS_ONLY_START_S = 1.5        # without the IMU: the GNSS heading from the first epoch after this
GNSS_ONLY_GAP_S = 1.5          # ... and then at the GNSS rate (1 Hz)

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
    kinds = list(KINDS) * 2 + list(rng.choice(KINDS, N_FAULTS - 2 * len(KINDS)))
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


# ---- what the status must say ------------------------------------------------------------------

def _stream_alarms(port: str) -> tuple[str, str]:
    return f"{port}_silent", f"{port}_lost"


def _first_epoch_after(truth, t_ns: int) -> int:
    """Host time a receiver's first epoch after T_NS would have arrived (its measurement
    instant plus the output latency)."""
    for e in truth.epochs:
        if e.t_mono_ns >= t_ns:
            return e.t_mono_ns + 60_000_000
    return t_ns


def expectations(f, truth, ns, status) -> list[tuple]:
    """(what, from_ns, by_ns, pred(status)[, (alarm_pred, raised)]) for fault F: some status in
    [from, by) satisfies pred, or (with the last item) an alarm event of that kind is in it."""
    s, e = ns(f.t_start_s), ns(f.t_end_s)
    before = [st for st in status if st["t_mono_ns"] < s]
    w = int(ALARM_S * 1e9)
    out = []
    kind, port = f.kind, f.target
    if kind in ("port_unplugged", "port_silent"):
        silent, lost = _stream_alarms(port)
        seen = s if (port == "imu" or kind == "port_unplugged") else _first_epoch_after(truth, s)
        out.append((f"{silent} or {lost} raised, ports.{port}.stream not ok", seen, seen + w,
                    lambda st: ({silent, lost} & set(st["alarms"])) and counter(st, f"ports.{port}.stream") != "ok"))
        back = e if port == "imu" else _first_epoch_after(truth, e)
        if kind == "port_unplugged":
            back += int((RECONNECT_S - ALARM_S) * 1e9)      # the reader reopens within its back-off
        out.append((f"{silent} and {lost} cleared, ports.{port}.stream ok", back, back + w,
                    lambda st: not ({silent, lost} & set(st["alarms"])) and counter(st, f"ports.{port}.stream") == "ok"))
        if port != "imu":
            missed = _first_epoch_after(truth, s)                # the first epoch that cannot pair
            out.append(("fusion.gnss.state not fixed", missed, missed + w,
                        lambda st: counter(st, "fusion.gnss.state") != "fixed"))
    elif kind in ("garbage_burst", "false_header", "corrupt_frames"):
        silent, lost = _stream_alarms(port)
        keys = ("crc_errors", "resyncs", "skipped_bytes", "bad_length", "bad_class", "bad_version", "rejected",
                "bad_records", "layout_mismatch", "lnav_parity", "implausible")

        def rejections(st):
            p = counter(st, f"ports.{port}") or {}
            dec = p.get("decoder", {}) if isinstance(p.get("decoder"), dict) else {}
            n = sum(v for k, v in p.items() if isinstance(v, int) and any(x in k for x in keys))
            n += sum(v for k, v in dec.items() if isinstance(v, int) and k.startswith("rejected"))
            fus = counter(st, "fusion.gnss.dd_rejected") or {}
            return n + sum(v for v in fus.values() if isinstance(v, int))

        n0 = rejections(before[-1]) if before else 0
        out.append(("the bad bytes counted", s, e + w, lambda st: rejections(st) > n0))
        if kind != "corrupt_frames":
            out.append((f"no {silent} / {lost} while the stream flows", s, e + w,
                        lambda st: not ({silent, lost} & set(st["alarms"]))))
    elif kind == "saturating_slew":
        gyro = lambda name: name.startswith("imu.gyro")
        out.append(("a gyro device alarm (over-range) raised", s, s + w,
                    lambda st: any(gyro(a) for a in st["alarms"]), (gyro, True)))
        out.append(("the gyro device alarm cleared", e, e + w,
                    lambda st: not any(gyro(a) for a in st["alarms"]), (gyro, False)))
    elif kind == "receiver_reset":
        silent = s + int(f.params.get("boot_s", 1.0) * 1e9)
        seen = _first_epoch_after(truth, silent)
        out.append(("fusion.gnss.state not fixed while the receiver tracks nothing", seen, seen + w,
                    lambda st: counter(st, "fusion.gnss.state") != "fixed"))
    elif kind == "imu_rate_change":
        out.append(("imu_rate raised", s, s + w, lambda st: "imu_rate" in st["alarms"]))
        out.append(("imu_rate cleared", e, e + w, lambda st: "imu_rate" not in st["alarms"]))
    return out


def _must_not(f, ns) -> list[tuple[str, int, int, callable]]:
    """Status that must *not* appear: (what, from, to, pred) for every status in [from, to)."""
    s, e = ns(f.t_start_s), ns(f.t_end_s)
    if f.kind in ("garbage_burst", "false_header"):
        silent, lost = _stream_alarms(f.target)
        return [(f"{silent} / {lost} raised while the stream flows", s, e + int(ALARM_S * 1e9),
                 lambda st: {silent, lost} & set(st["alarms"]))]
    return []


IMU_FLAT = ("ports.imu.decoder.gaps", "ports.imu.lost_samples", "ports.imu.crc_errors", "ports.imu.resyncs",
            "ports.imu.skipped_bytes", "ports.imu.decoder.rejected", "loop.ring_lost")
GNSS_FLAT = ("crc_errors", "resyncs", "skipped_bytes", "bad_length", "bad_class", "lost_samples")


def _quiet_windows(faults, ns, t_first_ns, t_last_ns):
    """[from, to) host-time windows with no fault active (after each fault's settling time)."""
    out, t = [], t_first_ns
    for f in faults:
        if ns(f.t_start_s) > t:
            out.append((t, ns(f.t_start_s)))
        settle = RECONNECT_S if f.kind in ("port_unplugged", "receiver_reset") else SETTLE_S
        t = max(t, ns(f.t_end_s) + int(settle * 1e9))
    if t_last_ns > t:
        out.append((t, t_last_ns))
    return out


def judge(faults, truth, status, attitude, end_s: float = END_S) -> tuple[list[dict], list[str]]:
    t0 = truth.header["t_mono_ns"]

    def ns(t_s):
        return t0 + int(round(t_s * 1e9))

    errors = yaw_errors_deg(attitude, truth)
    rows, failures = [], []
    for i, f in enumerate(faults):
        row = {"index": f.index, "kind": f.kind, "target": f.target, "t_start_s": f.t_start_s, "t_end_s": f.t_end_s,
               "params": f.params, "effects": f.effects, "checks": []}
        for what, a, b, pred, *event in expectations(f, truth, ns, status):
            st = first_status(status, a, b, pred)
            t_hit = None if st is None else st["t_mono_ns"]
            if event:
                t_ev = first_alarm_event(status, event[0][0], event[0][1], a, b)
                t_hit = t_ev if t_hit is None or (t_ev is not None and t_ev < t_hit) else t_hit
            ok = t_hit is not None
            row["checks"].append({"what": what, "ok": ok, "after_s": None if t_hit is None else round((t_hit - a) * 1e-9, 3)})
            if not ok:
                later = first_status(status, a, a + int(60e9), pred)
                seen = "never within 60 s" if later is None else f"{(later['t_mono_ns'] - a) * 1e-9:.2f} s after"
                failures.append(f"fault {f.index} {f.kind} {f.target} [{f.t_start_s}, {f.t_end_s}) s: "
                                f"'{what}' not within {ALARM_S} s ({seen})")
        for what, a, b, pred in _must_not(f, ns):
            bad = first_status(status, a, b, pred)
            row["checks"].append({"what": "not " + what, "ok": bad is None})
            if bad is not None:
                failures.append(f"fault {f.index} {f.kind} {f.target} [{f.t_start_s}, {f.t_end_s}) s: {what} "
                                f"({(bad['t_mono_ns'] - ns(f.t_start_s)) * 1e-9:.2f} s after the start: {bad['alarms']})")
        # what the daemon did: the alarms it showed and the sources it published, start .. end + 2 s
        a, b = ns(f.t_start_s), ns(f.t_end_s) + int(2e9)
        shown = {name for st in status if a <= st["t_mono_ns"] < b for name in st.get("alarms", ())}
        shown |= {name for t, name, up in alarm_events(status) if up and a <= t < b}
        row["alarms_seen"] = sorted(shown)
        row["sources"] = sorted({x[3] for x in attitude if a <= x[0] < b})
        nxt = ns(faults[i + 1].t_start_s) if i + 1 < len(faults) else ns(end_s)
        deadline = min(ns(f.t_end_s) + int(RECOVER_S * 1e9), nxt)
        rec = recovery_s(errors, ns(f.t_end_s), deadline, TOL_DEG, hold_s=5.0)
        row["recovery_s"] = rec
        inside = errors[(errors[:, 0] >= ns(f.t_start_s)) & (errors[:, 0] < deadline)]
        row["max_error_deg"] = None if inside.size == 0 else round(float(np.nanmax(np.abs(inside[:, 1]))), 2)
        during = errors[(errors[:, 0] >= ns(f.t_start_s)) & (errors[:, 0] < ns(f.t_end_s)), 0]
        gaps = np.diff(np.concatenate(([ns(f.t_start_s)], during, [ns(f.t_end_s)])))
        row["longest_attitude_gap_s"] = round(float(gaps.max()) * 1e-9, 3)
        if f.kind in ("port_unplugged", "port_silent") and f.target == "imu" and f.t_end_s - f.t_start_s > 2.0:
            # the heading survives the IMU: the GNSS heading at the GNSS rate (1 Hz, plus the
            # first epoch's latency after the IMU went)
            late = np.diff(np.concatenate(([ns(f.t_start_s + GNSS_ONLY_START_S)], during[during >= ns(f.t_start_s + GNSS_ONLY_START_S)],
                                           [ns(f.t_end_s)])))
            ok = late.max() <= GNSS_ONLY_GAP_S * 1e9
            row["checks"].append({"what": "GNSS heading published while the IMU is away", "ok": bool(ok),
                                  "longest_gap_s": round(float(late.max()) * 1e-9, 3)})
            if not ok:
                failures.append(f"fault {f.index} {f.kind} imu [{f.t_start_s}, {f.t_end_s}) s: no attitude for "
                                f"{late.max() * 1e-9:.2f} s while the IMU was away")
        if rec is None:
            after = errors[(errors[:, 0] >= ns(f.t_end_s)) & (errors[:, 0] < deadline)]
            last = "no attitude published" if after.size == 0 else f"error {after[-1, 1]:.1f} deg at the deadline"
            failures.append(f"fault {f.index} {f.kind} {f.target} [{f.t_start_s}, {f.t_end_s}) s: heading not back "
                            f"within {TOL_DEG} deg by {(deadline - ns(f.t_end_s)) * 1e-9:.1f} s after the end ({last})")
        rows.append(row)
    # no good frame lost while no fault is active
    first_fixed = first_status(status, ns(20.0), ns(FIRST_S), lambda st: counter(st, "fusion.gnss.state") == "fixed")
    t_first = ns(FIRST_S - 20.0) if first_fixed is None else first_fixed["t_mono_ns"]
    quiet = []
    for a, b in _quiet_windows(faults, ns, t_first, ns(end_s) - int(2e9)):
        steps = counter_steps(status, a, b, IMU_FLAT + tuple(f"ports.{p}.{k}" for p in ("gnss_a", "gnss_b")
                                                                 for k in GNSS_FLAT)
                              + ("ports.imu.decoder.gyro_records", "fusion.gnss.front_end.epochs_a",
                                 "fusion.gnss.front_end.epochs_b"))
        inside = [st for st in status if a <= st["t_mono_ns"] < b]
        if len(inside) < 2:
            continue
        span_s = (inside[-1]["t_mono_ns"] - inside[0]["t_mono_ns"]) * 1e-9
        moved = {k: v for k, v in steps.items() if v and k not in ("ports.imu.decoder.gyro_records",)
                 and not k.startswith("fusion.gnss.front_end")}
        rec = steps.get("ports.imu.decoder.gyro_records")
        window = {"from_s": round((a - t0) * 1e-9, 2), "to_s": round((b - t0) * 1e-9, 2), "moved": moved,
                  "gyro_records": rec, "expected_gyro_records": round(RATE_HZ * span_s)}
        quiet.append(window)
        where = f"quiet window [{window['from_s']}, {window['to_s']}) s"
        if moved:
            failures.append(f"{where}: counters moved {moved}")
        if rec is not None and abs(rec - RATE_HZ * span_s) > max(5.0, 0.005 * RATE_HZ * span_s):
            failures.append(f"{where}: {rec} gyro records in {span_s:.2f} s (expected {RATE_HZ * span_s:.0f})")
        for r in "ab":
            n = steps.get(f"fusion.gnss.front_end.epochs_{r}")
            if n is not None and abs(n - span_s) > 1.5:
                failures.append(f"{where}: receiver {r} gave {n} epochs in {span_s:.1f} s")
    return rows + [{"quiet_windows": quiet}], failures


@pytest.mark.slow
def test_soak_with_a_random_fault_every_30_s(tmp_path, free_port, write_config, compass):
    faults = schedule()
    assert sorted({f["kind"] for f in faults}) == sorted(KINDS) and len(faults) == N_FAULTS
    soak(tmp_path, free_port, write_config, compass, faults, END_S)


def soak(tmp_path, free_port, write_config, compass, faults: list[dict], end_s: float) -> None:
    """Run FAULTS (dicts of [[faults]] keys) until scenario time END_S and judge them."""
    scen = write_scenario(tmp_path, SCENARIO + faults_toml(faults))
    zport = free_port()
    cfg = write_config(str(tmp_path / "imu"), zport, extra=ubx_receivers(tmp_path) + textwrap.dedent("""\
        [output]
        attitude_decimation = 5
        """))
    run = SimDaemon(tmp_path, compass, zport, scen, cfg)
    with run:
        finished = run.wait_until(end_s, timeout_s=end_s + 120.0)
        alive = run.alive()
        status, attitude = run.samples("status"), run.samples("attitude")
    codes = run.returncodes
    truth = run.truth()
    rows, failures = judge(truth.faults, truth, status, attitude, end_s)
    err = run.stderr("daemon")
    if not finished or not alive:
        failures.insert(0, f"a process ended early (daemon {run.daemon.returncode}, sim {run.sim.returncode})")
    if codes != (0, 0):
        failures.insert(0, f"exit codes on SIGTERM: daemon {codes[0]}, simulator {codes[1]}")
    if "Traceback" in err:
        failures.insert(0, "traceback in the daemon's stderr:\n" + err[err.index("Traceback"):][:2000])
    (tmp_path / "soak-results.json").write_text(json.dumps({"faults": rows, "failures": failures}, indent=1))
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
