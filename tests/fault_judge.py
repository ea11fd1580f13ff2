"""What a fault test asserts (the issue "Field faults"), from what a zenoh subscriber saw of the
daemon (status, attitude, fix) and the simulator's truth file, all on the simulator's time axis
(the truth's ``t_mono_ns``: the scenario's time, paced live on the host clock):

* status and alarms right within 1 s (:func:`expectations`): raised within 1 s of the moment
  the fault can be seen (its start; for a receiver that goes silent, its first missed epoch,
  since a 1 Hz receiver cannot be missed sooner) and cleared within 1 s of its end. "Right
  within 1 s" is a status received in that second; for what only the periodic status shows
  (counters, a state that changes without an alarm) the daemon's state 1 s after that moment,
  shown by a status received in that second or, failing one, by the first status after it (the
  status comes once a second, so a change made in time may be published up to a period later);
  alarms also count by their own ``alarm_events`` times;
* the heading back within 3 deg of the truth within 30 s of the fault's end (and staying
  there 5 s, or until the next fault);
* without the IMU, the GNSS heading published at the GNSS rate;
* no good frame lost outside the faulted intervals (:func:`judge_quiet`): between the end of
  one fault (plus a settling allowance) and the start of the next, no sequence gap, lost
  sample, checksum error or skipped byte on any port; one loop step per bridge tick of the
  samples' own times (seq against sample time, not a wall-clock rate); a fix for every epoch
  the simulator sent (by GPS time).

The simulator itself can be late on a loaded machine (its pacing figures, ``--pacing-json``:
the maximum lateness of its writes per 10 s of the run). Where it was more than
:data:`SIM_LATE_MS` late, a stalled byte stream is the simulator's doing, not the daemon's: a
fault or quiet window overlapping such a span is reported with ``sim_late_ms`` and its failures
as ``unjudged``, and does not fail the test (:func:`sim_late_ms`).

Used by tests/test_faults.py (one run, one fault of each kind, default suite) and
tests/test_fault_soak.py (slow: a random fault every 30 s for 10 minutes)."""

from __future__ import annotations

import numpy as np

from procs import alarm_events, counter, counter_steps, first_alarm_event, first_status, recovery_s, yaw_errors_deg

ALARM_S = 1.0
RECOVER_S = 30.0
TOL_DEG = 3.0
RECONNECT_S = 3.0              # after an unplugged port: the reader's back-off (at most 2 s) and a reopen
SETTLE_S = 1.0                 # after any other fault
GNSS_ONLY_START_S = 1.5        # without the IMU: the GNSS heading from the first epoch after this
GNSS_ONLY_GAP_S = 1.5          # ... and then at the GNSS rate (1 Hz)
EPOCH_LATENCY_NS = 60_000_000  # a receiver's epoch leaves this long after its measurement instant
SIM_LATE_MS = 100.0            # simulator writes later than this: the span is not judged (module docstring)
SPAN_NS = 10_000_000_000       # the simulator's lateness maxima are per 10 s (sim.pacing.SPAN_NS)

BYTE_KINDS = ("garbage_burst", "false_header", "corrupt_frames")
REJECTION_KEYS = ("crc_errors", "resyncs", "skipped_bytes", "bad_length", "bad_class", "bad_version", "rejected",
                  "bad_records", "layout_mismatch", "lnav_parity", "implausible")
IMU_FLAT = ("ports.imu.decoder.gaps", "ports.imu.lost_samples", "ports.imu.crc_errors", "ports.imu.resyncs",
            "ports.imu.skipped_bytes", "ports.imu.decoder.rejected", "loop.ring_lost")
GNSS_FLAT = ("crc_errors", "resyncs", "skipped_bytes", "bad_length", "bad_class", "lost_samples")
FLAT = IMU_FLAT + tuple(f"ports.{p}.{k}" for p in ("gnss_a", "gnss_b") for k in GNSS_FLAT)


def _stream_alarms(port: str) -> tuple[str, str]:
    return f"{port}_silent", f"{port}_lost"


def _first_epoch_after(truth, t_ns: int) -> int:
    """Host time a receiver's first epoch after T_NS would have arrived (its measurement
    instant plus the output latency)."""
    for e in truth.epochs:
        if e.t_mono_ns >= t_ns:
            return e.t_mono_ns + EPOCH_LATENCY_NS
    return t_ns


def _rejections(st: dict, port: str) -> int:
    """Every counter of a port (and the fusion's DD rejections) that counts bad input."""
    p = counter(st, f"ports.{port}") or {}
    dec = p.get("decoder", {}) if isinstance(p.get("decoder"), dict) else {}
    n = sum(v for k, v in p.items() if isinstance(v, int) and any(x in k for x in REJECTION_KEYS))
    n += sum(v for k, v in dec.items() if isinstance(v, int) and k.startswith("rejected"))
    fus = counter(st, "fusion.gnss.dd_rejected") or {}
    return n + sum(v for v in fus.values() if isinstance(v, int))


def expectations(f, truth, status) -> list[dict]:
    """What fault F must show: dicts with ``what``, ``a``, ``b`` (host ns), ``pred(status)``,
    ``event`` ((alarm_pred, raised) or None: an alarm event of that kind in [a, b) counts too)
    and ``periodic`` (the change shows in the periodic status only: the window runs to the first
    status at or after b, module docstring). A check tied to an alarm is not periodic: the daemon
    publishes a status at once when an alarm changes, and that status must be right."""
    s, e = f.start_mono_ns, f.end_mono_ns
    before = [st for st in status if st["t_mono_ns"] < s]
    w = int(ALARM_S * 1e9)
    out = []

    def want(what, a, b, pred, event=None, periodic=False):
        out.append({"what": what, "a": a, "b": b, "pred": pred, "event": event, "periodic": periodic})

    kind, port = f.kind, f.target
    if kind in ("port_unplugged", "port_silent"):
        silent, lost = _stream_alarms(port)
        seen = s if (port == "imu" or kind == "port_unplugged") else _first_epoch_after(truth, s)
        want(f"{silent} or {lost} raised, ports.{port}.stream not ok", seen, seen + w,
             lambda st: ({silent, lost} & set(st["alarms"])) and counter(st, f"ports.{port}.stream") != "ok")
        back = e if port == "imu" else _first_epoch_after(truth, e)
        if kind == "port_unplugged":
            back += int((RECONNECT_S - ALARM_S) * 1e9)      # the reader reopens within its back-off
        want(f"{silent} and {lost} cleared, ports.{port}.stream ok", back, back + w,
             lambda st: not ({silent, lost} & set(st["alarms"])) and counter(st, f"ports.{port}.stream") == "ok")
        if port != "imu":
            missed = _first_epoch_after(truth, s)                # the first epoch that cannot pair
            want("fusion.gnss.state not fixed", missed, missed + w, lambda st: counter(st, "fusion.gnss.state") != "fixed")
    elif kind in BYTE_KINDS:
        n0 = _rejections(before[-1], port) if before else 0
        want("the bad bytes counted", s, e + w, lambda st: _rejections(st, port) > n0, periodic=True)
    elif kind == "saturating_slew":
        gyro = lambda name: name.startswith("imu.gyro")
        want("a gyro device alarm (over-range) raised", s, s + w, lambda st: any(gyro(a) for a in st["alarms"]),
             (gyro, True))
        want("the gyro device alarm cleared", e, e + w, lambda st: not any(gyro(a) for a in st["alarms"]), (gyro, False))
    elif kind == "receiver_reset":
        silent = s + int(f.params.get("boot_s", 1.0) * 1e9)
        seen = _first_epoch_after(truth, silent)
        want("fusion.gnss.state not fixed while the receiver tracks nothing", seen, seen + w,
             lambda st: counter(st, "fusion.gnss.state") != "fixed", periodic=True)
    elif kind == "imu_rate_change":
        want("imu_rate raised", s, s + w, lambda st: "imu_rate" in st["alarms"])
        want("imu_rate cleared", e, e + w, lambda st: "imu_rate" not in st["alarms"])
    return out


def must_not(f) -> list[tuple[str, int, int, callable]]:
    """Status that must *not* appear: (what, from, to, pred) for every status in [from, to)."""
    if f.kind in ("garbage_burst", "false_header"):
        silent, lost = _stream_alarms(f.target)
        return [(f"{silent} / {lost} raised while the stream flows", f.start_mono_ns,
                 f.end_mono_ns + int(ALARM_S * 1e9), lambda st: {silent, lost} & set(st["alarms"]))]
    return []


def sim_late_ms(pacing: dict | None, a_ns: int, b_ns: int) -> float:
    """The simulator's worst write lateness (ms) in the 10 s spans that overlap [A_NS, B_NS)
    (0 without its figures: judged as on time)."""
    if not pacing or pacing.get("late_spans_from_ns") is None:
        return 0.0
    spans, t0 = pacing.get("late_max_ms_per_10_s", []), pacing["late_spans_from_ns"]
    k0, k1 = max(0, (a_ns - t0) // SPAN_NS), max(0, (b_ns - 1 - t0) // SPAN_NS)
    return max((spans[k] for k in range(int(k0), int(k1) + 1) if k < len(spans)), default=0.0)


def through_next_status(status, t_ns: int) -> int:
    """The end of a window that closes at T_NS, moved just past the first status published at
    or after T_NS (it shows the state of T_NS; see the module docstring)."""
    for st in status:
        if st["t_mono_ns"] >= t_ns:
            return st["t_mono_ns"] + 1
    return t_ns


def judge_fault(i: int, faults, truth, status, attitude, errors, end_ns: int, pacing: dict | None = None
                ) -> tuple[dict, list[str]]:
    """One fault's row (what was asserted and seen, what the daemon did, the recovery time)
    and its failures (none, but ``row["unjudged"]``, where the simulator was late)."""
    f = faults[i]
    name = f"fault {f.index} {f.kind} {f.target} [{f.t_start_s}, {f.t_end_s}) s"
    s, e = f.start_mono_ns, f.end_mono_ns
    row = {"index": f.index, "kind": f.kind, "target": f.target, "t_start_s": f.t_start_s, "t_end_s": f.t_end_s,
           "params": f.params, "effects": f.effects, "checks": []}
    failures = []
    for x in expectations(f, truth, status):
        what, a, b, pred, event = x["what"], x["a"], x["b"], x["pred"], x["event"]
        st = first_status(status, a, through_next_status(status, b) if x["periodic"] else b, pred)
        t_hit = None if st is None else st["t_mono_ns"]
        if event:
            t_ev = first_alarm_event(status, event[0], event[1], a, b)
            t_hit = t_ev if t_hit is None or (t_ev is not None and t_ev < t_hit) else t_hit
        ok = t_hit is not None
        row["checks"].append({"what": what, "ok": ok, "after_s": None if t_hit is None else round((t_hit - a) * 1e-9, 3)})
        if not ok:
            later = first_status(status, a, a + int(60e9), pred)
            seen = "never within 60 s" if later is None else f"{(later['t_mono_ns'] - a) * 1e-9:.2f} s after"
            failures.append(f"{name}: '{what}' not within {ALARM_S} s ({seen})")
    for what, a, b, pred in must_not(f):
        bad = first_status(status, a, b, pred)
        row["checks"].append({"what": "not " + what, "ok": bad is None})
        if bad is not None:
            failures.append(f"{name}: {what} ({(bad['t_mono_ns'] - s) * 1e-9:.2f} s after the start: {bad['alarms']})")
    # what the daemon did: the alarms it showed and the sources it published, start .. end + 2 s
    a, b = s, e + int(2e9)
    shown = {n for st in status if a <= st["t_mono_ns"] < b for n in st.get("alarms", ())}
    shown |= {n for t, n, up in alarm_events(status) if up and a <= t < b}
    row["alarms_seen"] = sorted(shown)
    row["sources"] = sorted({x[3] for x in attitude if a <= x[0] < b})
    nxt = faults[i + 1].start_mono_ns if i + 1 < len(faults) else end_ns
    deadline = min(e + int(RECOVER_S * 1e9), nxt)
    rec = recovery_s(errors, e, deadline, TOL_DEG, hold_s=5.0)
    row["recovery_s"] = None if rec is None else round(rec, 3)
    inside = errors[(errors[:, 0] >= s) & (errors[:, 0] < deadline)]
    row["max_error_deg"] = None if inside.size == 0 else round(float(np.nanmax(np.abs(inside[:, 1]))), 2)
    during = errors[(errors[:, 0] >= s) & (errors[:, 0] < e), 0]
    gaps = np.diff(np.concatenate(([s], during, [e])))
    row["longest_attitude_gap_s"] = round(float(gaps.max()) * 1e-9, 3)
    if f.kind in ("port_unplugged", "port_silent") and f.target == "imu" and f.t_end_s - f.t_start_s > 2.0:
        # the heading survives the IMU: the GNSS heading at the GNSS rate (1 Hz, plus the first
        # epoch's latency after the IMU went)
        t1 = s + int(GNSS_ONLY_START_S * 1e9)
        late = np.diff(np.concatenate(([t1], during[during >= t1], [e])))
        ok = late.max() <= GNSS_ONLY_GAP_S * 1e9
        row["checks"].append({"what": "GNSS heading published while the IMU is away", "ok": bool(ok),
                              "longest_gap_s": round(float(late.max()) * 1e-9, 3)})
        if not ok:
            failures.append(f"{name}: no attitude for {late.max() * 1e-9:.2f} s while the IMU was away")
    if rec is None:
        after = errors[(errors[:, 0] >= e) & (errors[:, 0] < deadline)]
        last = "no attitude published" if after.size == 0 else f"error {after[-1, 1]:.1f} deg at the deadline"
        failures.append(f"{name}: heading not back within {TOL_DEG} deg by {(deadline - e) * 1e-9:.1f} s "
                        f"after the end ({last})")
    late = sim_late_ms(pacing, s - int(2e9), deadline)
    if late > SIM_LATE_MS:
        row["sim_late_ms"], row["unjudged"], failures = late, failures, []
    return row, failures


def quiet_windows(faults, t_first_ns: int, t_last_ns: int, settle_s: float = SETTLE_S) -> list[tuple[int, int]]:
    """[from, to) host-time windows with no fault active (after each fault's settling time)."""
    out, t = [], t_first_ns
    for f in faults:
        if f.start_mono_ns > t:
            out.append((t, f.start_mono_ns))
        settle = RECONNECT_S if f.kind in ("port_unplugged", "receiver_reset") else settle_s
        t = max(t, f.end_mono_ns + int(settle * 1e9))
    if t_last_ns > t:
        out.append((t, t_last_ns))
    return out


def judge_quiet(faults, truth, status, attitude, fixes, t_first_ns: int, t_last_ns: int, rate_hz: float,
                settle_s: float = SETTLE_S, pacing: dict | None = None) -> tuple[list[dict], list[str]]:
    """No good frame lost between faults: per quiet window, the counters of bad input and lost
    samples do not move; the loop steps (attitude ``seq``) between the first and the last sample
    in it match the bridge ticks of the samples' own times; every epoch the simulator sent (its
    truth rows, by GPS time) has a fix."""
    fix_times = {(m["gps_week"], round(m["gps_tow_s"] * 1000)) for m in fixes if m.get("gps_week") is not None}
    windows, failures = [], []
    for a, b in quiet_windows(faults, t_first_ns, t_last_ns, settle_s):
        inside = [st for st in status if a <= st["t_mono_ns"] < b]
        if len(inside) < 2:
            continue
        moved = {k: v for k, v in counter_steps(status, a, b, FLAT).items() if v}
        att = [x for x in attitude if a <= x[0] < b]
        steps = expected = None
        if len(att) >= 2:
            steps = att[-1][4] - att[0][4]
            expected = (att[-1][0] - att[0][0]) * 1e-9 * rate_hz
        epochs = [ep for ep in truth.epochs if a <= ep.t_mono_ns + EPOCH_LATENCY_NS and ep.t_mono_ns + 2e9 < b]
        missing = [round(ep.tow_s, 3) for ep in epochs if (ep.week, round(ep.tow_s * 1000)) not in fix_times]
        t0 = truth.header["t_mono_ns"]
        w = {"from_s": round((a - t0) * 1e-9, 2), "to_s": round((b - t0) * 1e-9, 2), "moved": moved,
             "loop_steps": steps, "bridge_ticks": None if expected is None else round(expected, 1),
             "epochs": len(epochs), "epochs_without_fix": missing}
        windows.append(w)
        where = f"quiet window [{w['from_s']}, {w['to_s']}) s"
        found = []
        if moved:
            found.append(f"{where}: counters moved {moved}")
        if steps is not None and abs(steps - expected) > 1.5:
            found.append(f"{where}: {steps} loop steps over {expected:.1f} bridge ticks of sample time")
        if missing:
            found.append(f"{where}: no fix for the epochs at tow {missing}")
        late = sim_late_ms(pacing, a, b)
        if late > SIM_LATE_MS:
            w["sim_late_ms"], w["unjudged"] = late, found
        else:
            failures += found
    return windows, failures


def judge(faults, truth, status, attitude, fixes, end_ns: int, rate_hz: float, t_first_ns: int,
          pacing: dict | None = None):
    """(rows per fault, quiet windows, {fault index: failures}, quiet-window failures)."""
    errors = yaw_errors_deg(attitude, truth)
    rows, by_fault = [], {}
    for i, f in enumerate(faults):
        row, fails = judge_fault(i, faults, truth, status, attitude, errors, end_ns, pacing)
        rows.append(row)
        by_fault[f.index] = fails
    windows, quiet_failures = judge_quiet(faults, truth, status, attitude, fixes, t_first_ns, end_ns - int(2e9), rate_hz,
                                          pacing=pacing)
    return rows, windows, by_fault, quiet_failures
