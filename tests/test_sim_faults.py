"""The simulator's faults (sim/faults.py, sim/fault_bytes.py) do what they claim, in bytes.

Each kind is judged against the same scenario without the fault: the bytes outside what the
fault touches are identical, and inside they are what the kind says (read back with the
drivers' own parsers and decoders, the daemon's view of a port). Faults are deterministic
and leave a start and an end row in the truth file.
"""

from __future__ import annotations

import functools
import hashlib
import json
import math

import numpy as np
import pytest

from drivers.gnss.ubx.codec import decode_nav_pvt, decode_rawx
from drivers.gnss.ubx.framing import UbxFramer
from drivers.gnss.ubx.messages import CLS_NAV, CLS_RXM, ID_NAV_PVT, ID_RXM_RAWX
from drivers.imu.adis16255 import EA_BIT, GYRO_DPS_PER_LSB_320, Diag, gyro_counts
from drivers.imu.bridge import BridgeParser
from drivers.recording import RecordingReader
from service.config import ConfigError
from sim import truth as truth_rows
from sim.scenario import load_scenario
from sim.source import TRUTH
from sim.world import WorldSource

T0_NS = 1_000_000_000_000
DURATION_S = 14.0
GYRO_Z = 0x12


def _scenario(faults=(), seed=3, duration_s=DURATION_S, **extra):
    return load_scenario({"scenario": {"duration_s": duration_s, "seed": seed},
                          "faults": [dict(f) for f in faults], **extra}, "s.toml")


@functools.lru_cache(maxsize=None)
def _events(faults_json: str = "[]", seed: int = 3, duration_s: float = DURATION_S, extra_json: str = "{}"):
    sc = _scenario(json.loads(faults_json), seed, duration_s, **json.loads(extra_json))
    return tuple(WorldSource(sc).events(T0_NS))


def events(*faults, seed=3, duration_s=DURATION_S, **extra):
    return _events(json.dumps(faults), seed, duration_s, json.dumps(extra))


def ns(t_s: float) -> int:
    return T0_NS + int(round(t_s * 1e9))


def port_events(evs, port):
    return [ev for ev in evs if ev.port == port]


def fault_rows(evs):
    return [json.loads(ev.data) for ev in evs if ev.port == TRUTH and b'"type":"fault"' in ev.data]


def ubx_frames(evs):
    """(t_ns, cls, id, payload) of every UBX frame, and the framer's counters."""
    f = UbxFramer()
    out = [(ev.t_ns, cls, mid, p) for ev in evs for cls, mid, p in f.feed(ev.data)]
    return out, f.counters


def bridge_frames(evs):
    p = BridgeParser()
    out = [(ev.t_ns, fr) for ev in evs for fr in p.feed(ev.data)]
    return out, p.counters


def outside(evs, port, t0_s, t1_s):
    return [ev for ev in port_events(evs, port) if not ns(t0_s) <= ev.t_ns < ns(t1_s)]


# ---- schema ------------------------------------------------------------------------------------

@pytest.mark.parametrize("fault, key, words", [
    ({"kind": "port_silent", "t_start_s": 1.0}, "faults[0].t_end_s", "required key missing"),
    ({"kind": "meteor", "t_start_s": 1.0, "t_end_s": 2.0}, "faults[0].kind", "one of"),
    ({"kind": "port_silent", "target": "gps", "t_start_s": 1.0, "t_end_s": 2.0}, "faults[0].target", "'gnss_a'"),
    ({"kind": "gyro_glitch", "target": "gnss_a", "t_start_s": 1.0, "t_end_s": 2.0}, "faults[0].target", "'imu'"),
    ({"kind": "port_silent", "t_start_s": 3.0, "t_end_s": 2.0}, "faults[0].t_end_s", "after t_start_s"),
    ({"kind": "port_silent", "t_start_s": 1.0, "t_end_s": 2.0, "rate_bytes_per_s": 5.0},
     "faults[0].rate_bytes_per_s", "unknown key"),
    ({"kind": "garbage_burst", "t_start_s": 1.0, "t_end_s": 2.0, "rate_bytes_per_s": -5.0},
     "faults[0].rate_bytes_per_s", "(0, 1e6]"),
    ({"kind": "false_header", "t_start_s": 1.0, "t_end_s": 2.0, "words": 16}, "faults[0].words", "17..255"),
    ({"kind": "corrupt_frames", "t_start_s": 1.0, "t_end_s": 2.0, "fraction": 0.0}, "faults[0].fraction", "(0, 1]"),
    ({"kind": "gyro_glitch", "t_start_s": 1.0, "t_end_s": 2.0, "axes": ["w"]}, "faults[0].axes", "body axes"),
    ({"kind": "gyro_glitch", "t_start_s": 1.0, "t_end_s": 2.0, "rate_offset_dps": "fast"},
     "faults[0].rate_offset_dps", "a number"),
    ({"kind": "saturating_slew", "t_start_s": 1.0, "t_end_s": 3.0, "delta_deg": 180.0},
     "faults[0].delta_deg", "above the gyro range"),
    ({"kind": "receiver_reset", "target": "gnss_b", "t_start_s": 1.0, "t_end_s": 1.5}, "faults[0].boot_s",
     "within the interval"),
    ({"kind": "imu_rate_change", "t_start_s": 1.0, "t_end_s": 2.0, "rate_hz": 5000.0}, "faults[0].rate_hz", "10..2000"),
])
def test_every_fault_key_is_validated_in_one_line(fault, key, words):
    with pytest.raises(ConfigError) as e:
        _scenario([fault])
    msg = str(e.value)
    assert e.value.key == key and words in msg and len(msg.splitlines()) == 1, msg
    assert msg.startswith("s.toml: ")


def test_faults_that_need_bytes_or_a_u_blox_port_say_so():
    with pytest.raises(ConfigError) as e:
        _scenario([{"kind": "garbage_burst", "t_start_s": 1.0, "t_end_s": 2.0}], imu={"transport": "can"})
    assert e.value.key == "faults[0].kind" and "serial" in str(e.value)
    with pytest.raises(ConfigError) as e:
        _scenario([{"kind": "false_header", "target": "gnss_b", "t_start_s": 1.0, "t_end_s": 2.0}],
                  gnss={"b": {"type": "ashtech"}})
    assert e.value.key == "faults[0].kind" and "'ashtech'" in str(e.value)
    # the bytes of a CAN bridge can still be cut off
    _scenario([{"kind": "port_silent", "t_start_s": 1.0, "t_end_s": 2.0}], imu={"transport": "can"})


def test_an_empty_target_is_the_kinds_first():
    sc = _scenario([{"kind": "gyro_glitch", "t_start_s": 1.0, "t_end_s": 2.0},
                    {"kind": "receiver_reset", "t_start_s": 1.0, "t_end_s": 3.0},
                    {"kind": "port_silent", "t_start_s": 1.0, "t_end_s": 3.0}])
    assert [f.target for f in sc.faults] == ["imu", "gnss_a", "imu"]


# ---- truth rows and determinism ----------------------------------------------------------------

SILENT_A = {"kind": "port_silent", "target": "gnss_a", "t_start_s": 3.0, "t_end_s": 6.0}
GARBAGE_B = {"kind": "garbage_burst", "target": "gnss_b", "t_start_s": 2.0, "t_end_s": 4.5, "rate_bytes_per_s": 3000.0}
CORRUPT_IMU = {"kind": "corrupt_frames", "target": "imu", "t_start_s": 5.0, "t_end_s": 6.0, "fraction": 0.5}


def test_every_fault_has_a_start_and_an_end_row_with_its_parameters(tmp_path):
    evs = events(SILENT_A, GARBAGE_B, CORRUPT_IMU)
    rows = fault_rows(evs)
    assert [(r["index"], r["event"]) for r in rows] == [
        (1, "start"), (0, "start"), (1, "end"), (2, "start"), (0, "end"), (2, "end")]
    for r in rows:
        f = (SILENT_A, GARBAGE_B, CORRUPT_IMU)[r["index"]]
        assert r["kind"] == f["kind"] and r["target"] == f["target"]
        assert r["t_s"] == (f["t_start_s"] if r["event"] == "start" else f["t_end_s"])
        assert r["t_mono_ns"] == ns(r["t_s"]) and 0.0 <= r["yaw_deg"] < 360.0
    by = {(r["index"], r["event"]): r for r in rows}
    assert by[(1, "start")]["params"] == {"rate_bytes_per_s": 3000.0}
    assert by[(2, "start")]["params"] == {"fraction": 0.5}
    assert by[(1, "end")]["effects"] == {"bytes_injected": 7500}
    # the rows come in time order with the rest of the truth, and the reader knows them
    times = [ev.t_ns for ev in evs if ev.port == TRUTH]
    assert times == sorted(times)
    path = tmp_path / "truth.jsonl"
    path.write_bytes(b"".join(ev.data for ev in evs if ev.port == TRUTH))
    truth = truth_rows.read_truth(path)
    assert [(f.index, f.kind, f.t_start_s, f.t_end_s) for f in truth.faults] == [
        (1, "garbage_burst", 2.0, 4.5), (0, "port_silent", 3.0, 6.0), (2, "corrupt_frames", 5.0, 6.0)]
    silent = truth.faults[1]
    assert silent.start_mono_ns == ns(3.0) and silent.end_mono_ns == ns(6.0)
    assert silent.active(ns(5.9)) and not silent.active(ns(6.0))
    assert silent.effects["events_dropped"] == 6                   # 3 epochs x (RAWX, NAV-PVT)
    assert truth.faults[2].effects["frames_corrupted"] > 0.3 * 265 * 3


def _digest(evs) -> str:
    h = hashlib.sha256()
    for ev in evs:
        h.update(ev.t_ns.to_bytes(8, "little") + ev.port.encode() + b"\0" + ev.data)
    return h.hexdigest()


def test_faults_are_deterministic_under_the_seed():
    faults = (GARBAGE_B, CORRUPT_IMU, {"kind": "corrupt_frames", "target": "gnss_a", "t_start_s": 2.0, "t_end_s": 5.0})
    sc = _scenario(faults)
    a, b = (_digest(WorldSource(sc).events(T0_NS)) for _ in range(2))
    assert a == b
    other = _digest(WorldSource(_scenario(faults, seed=4)).events(T0_NS))
    assert other != a
    # another seed: other garbage, not just other device bytes
    garbage = [[ev.data for ev in port_events(events(GARBAGE_B, seed=s), "gnss_b") if ns(2.0) <= ev.t_ns < ns(4.5)
                and not ev.data.startswith(b"\xb5\x62")] for s in (3, 4)]
    assert garbage[0] and garbage[0] != garbage[1]


# ---- port faults ---------------------------------------------------------------------------------

@pytest.mark.parametrize("kind", ["port_silent", "port_unplugged"])
def test_a_silent_or_unplugged_port_sends_nothing_in_its_interval_and_the_same_bytes_outside(kind):
    clean = events()
    evs = events({"kind": kind, "target": "imu", "t_start_s": 4.0, "t_end_s": 7.5})
    inside = [ev for ev in port_events(evs, "imu") if ns(4.0) <= ev.t_ns < ns(7.5)]
    assert inside == []
    assert outside(evs, "imu", 4.0, 7.5) == outside(clean, "imu", 4.0, 7.5)
    n_clean = len(port_events(clean, "imu")) - len(outside(clean, "imu", 4.0, 7.5))
    assert n_clean > 3.4 * 265                                      # what was cut off
    for port in ("gnss_a", "gnss_b"):
        assert port_events(evs, port) == port_events(clean, port)


def test_a_garbage_burst_adds_random_bytes_at_its_rate_between_untouched_messages():
    clean = events()
    evs = events(GARBAGE_B)
    mine = port_events(evs, "gnss_b")
    device = [ev for ev in mine if ev in set(port_events(clean, "gnss_b"))]
    assert device == port_events(clean, "gnss_b")                   # every message, unchanged, in order
    junk = [ev for ev in mine if ev not in set(device)]
    assert sum(len(ev.data) for ev in junk) == 3000 * 2.5
    assert all(ns(2.0) <= ev.t_ns < ns(4.5) for ev in junk)
    gaps = np.diff([ev.t_ns for ev in junk])
    assert gaps.min() >= 10_000_000 - 1 and gaps.max() <= 10_000_000 + 1   # a chunk every 10 ms
    data = np.frombuffer(b"".join(ev.data for ev in junk), np.uint8)
    counts = np.bincount(data, minlength=256)
    assert counts.min() > 0 and counts.max() < 3 * len(data) / 256     # uniform bytes
    frames, _ = ubx_frames(device)
    assert len(frames) == len(ubx_frames(port_events(clean, "gnss_b"))[0])


def test_a_false_ubx_header_is_the_six_bytes_of_an_undecoded_class_with_length_8192():
    evs = events({"kind": "false_header", "target": "gnss_a", "t_start_s": 4.0, "t_end_s": 6.0})
    heads = [ev for ev in port_events(evs, "gnss_a") if ev.data == b"\xb5\x62\x0a\x04\x00\x20"]
    assert [ev.t_ns for ev in heads] == [ns(4.0)]
    assert [ev for ev in port_events(evs, "gnss_a") if ev not in heads] == port_events(events(), "gnss_a")
    assert fault_rows(evs)[1]["effects"] == {"headers_injected": 1}


def test_a_false_bridge_header_declares_more_words_than_a_frame_can_have():
    evs = events({"kind": "false_header", "target": "imu", "t_start_s": 4.0, "t_end_s": 5.0, "period_s": 0.25,
                  "words": 200, "sensor_id": 0x10})
    head = b"\xa5\x5a\x01\x10\x00\x00\x00\x00\x00\x00\xc8"
    heads = [ev for ev in port_events(evs, "imu") if ev.data == head]
    assert [ev.t_ns for ev in heads] == [ns(4.0), ns(4.25), ns(4.5), ns(4.75)]
    # the bridge parser rejects each for its length and loses no frame
    frames, c = bridge_frames(port_events(evs, "imu"))
    assert c["bad_length"] == 4 and c["crc_errors"] == 0
    assert len(frames) == len(bridge_frames(port_events(events(), "imu"))[0])


def test_corrupted_bridge_frames_pass_the_crc_and_carry_nonsense():
    clean, evs = events(), events(CORRUPT_IMU)
    assert outside(evs, "imu", 5.0, 6.0) == outside(clean, "imu", 5.0, 6.0)
    inside = lambda e: [ev for ev in port_events(e, "imu") if ns(5.0) <= ev.t_ns < ns(6.0)]
    got, c = bridge_frames(inside(evs))
    ref, _ = bridge_frames(inside(clean))
    assert c["crc_errors"] == 0 and c["skipped_bytes"] == 0 and len(got) == len(ref)
    changed = [(a, b) for (_, a), (_, b) in zip(got, ref) if a != b]
    n_corrupted = fault_rows(evs)[1]["effects"]["frames_corrupted"]
    assert len(changed) == n_corrupted and 0.35 * len(ref) < n_corrupted < 0.65 * len(ref)
    kinds = {"sensor id": 0, "words": 0, "word count": 0}
    for a, b in changed:
        assert (a.seq, a.t_us) == (b.seq, b.t_us)
        if a.sensor_id != b.sensor_id:
            assert a.sensor_id >= 0x40
            kinds["sensor id"] += 1
        elif len(a.words) != len(b.words):
            kinds["word count"] += 1
        else:
            kinds["words"] += 1
    assert min(kinds.values()) > 0.2 * len(changed), kinds


def test_corrupted_ubx_frames_pass_the_checksum_and_carry_nonsense():
    fault = {"kind": "corrupt_frames", "target": "gnss_a", "t_start_s": 2.0, "t_end_s": 12.0}
    clean, evs = events(), events(fault)
    assert outside(evs, "gnss_a", 2.0, 12.0) == outside(clean, "gnss_a", 2.0, 12.0)
    got, c = ubx_frames([ev for ev in port_events(evs, "gnss_a") if ns(2.0) <= ev.t_ns < ns(12.0)])
    ref, _ = ubx_frames([ev for ev in port_events(clean, "gnss_a") if ns(2.0) <= ev.t_ns < ns(12.0)])
    assert c["crc_errors"] == 0 and c["skipped_bytes"] == 0
    assert [(g[0], g[1], g[2]) for g in got] == [(r[0], r[1], r[2]) for r in ref]
    rawx = [(decode_rawx(g[3]), decode_rawx(r[3])) for g, r in zip(got, ref) if (g[1], g[2]) == (CLS_RXM, ID_RXM_RAWX)]
    assert len(rawx) == 10
    seen = set()
    for bad, good in rawx:
        assert bad != good
        if bad.week == 0xFFFF:
            assert bad.rcv_tow_s >= 604800.0
            seen.add("time")
        elif any(m.pr_m != g.pr_m for m, g in zip(bad.meas, good.meas)):
            assert all(not math.isfinite(m.pr_m) or not 1.9e7 < m.pr_m < 2.6e7 or m.pr_m != g.pr_m
                       for m, g in zip(bad.meas, good.meas))
            seen.add("pseudorange")
        elif any(m.sv_id != g.sv_id for m, g in zip(bad.meas, good.meas)):
            assert all(m.gnss_id >= 7 for m in bad.meas)
            seen.add("ids")
        else:
            assert all(m.cno_dbhz == 255 for m in bad.meas)
            seen.add("phase")
    assert len(seen) >= 3, seen
    pvt = [decode_nav_pvt(g[3]) for g in got if (g[1], g[2]) == (CLS_NAV, ID_NAV_PVT)]
    assert pvt and all(abs(p.lat_1e7deg) > 900_000_000 and abs(p.lon_1e7deg) > 1_800_000_000 for p in pvt)


# ---- model faults ----------------------------------------------------------------------------------

def _gyro_z(evs):
    """(t_us, GYRO_OUT, TEMP_OUT, DIAG_STAT) of the z chip's frames."""
    frames, c = bridge_frames(port_events(evs, "imu"))
    assert c["crc_errors"] == 0
    return [(fr.t_us, *fr.words) for _, fr in frames if fr.sensor_id == GYRO_Z]


def test_a_gyro_glitch_offsets_the_rate_in_valid_frames_and_nothing_else():
    clean = _gyro_z(events())
    glitch = {"kind": "gyro_glitch", "t_start_s": 5.0, "t_end_s": 5.5, "rate_offset_dps": 100.0}
    evs = events(glitch)
    got = _gyro_z(evs)
    assert len(got) == len(clean)
    diff = [(gyro_counts(g[1]) - gyro_counts(c[1])) * GYRO_DPS_PER_LSB_320 for g, c in zip(got, clean)]
    moved = [i for i, d in enumerate(diff) if d != 0.0]
    assert abs(len(moved) - 0.5 * 265) <= 1                         # the ticks of the interval
    assert moved == list(range(moved[0], moved[-1] + 1))
    assert all(abs(diff[i] - 100.0) <= GYRO_DPS_PER_LSB_320 for i in moved)
    assert all(not g[1] & EA_BIT and g[3] == 0 for g in got)          # no alarm, no over-range
    for port in ("gnss_a", "gnss_b"):
        assert port_events(evs, port) == port_events(events(), port)


def test_a_saturating_slew_turns_the_tripod_and_the_gyro_reports_over_range_as_the_adis16255_does():
    slew = {"kind": "saturating_slew", "t_start_s": 5.0, "t_end_s": 5.5, "delta_deg": 180.0}
    evs = events(slew)
    rows = fault_rows(evs)
    assert rows[1]["yaw_deg"] == pytest.approx((rows[0]["yaw_deg"] + 180.0) % 360.0, abs=1e-6)
    z = _gyro_z(evs)
    limit = round(320.0 / GYRO_DPS_PER_LSB_320)
    flagged = [w for w in z if w[1] & EA_BIT]
    # the raised-cosine rate (delta / T)(1 - cos(2 pi tau / T)) peaks at 720 deg/s and is above
    # 320 deg/s for the fraction 1 - acos(1 - 320 / 360) / pi of the 0.5 s
    expected = 265 * 0.5 * (1.0 - math.acos(1.0 - 320.0 / 360.0) / math.pi)
    assert abs(len(flagged) - expected) <= 3
    for _, gyro, temp, diag in flagged:
        assert gyro_counts(gyro) == limit                   # clipped at the range (a yaw turn to the right: +z)
        assert temp & EA_BIT and diag & Diag.OVERRANGE      # EA in every output register, DIAG_STAT bit 4
    clean = [w for w in z if not w[1] & EA_BIT]
    assert all(w[3] == 0 and not w[2] & EA_BIT and abs(gyro_counts(w[1])) < limit for w in clean)
    # the frames of the slew come one after the other: the over-range ticks are one run
    idx = [i for i, w in enumerate(z) if w[1] & EA_BIT]
    assert idx == list(range(idx[0], idx[-1] + 1))


def _rawx_b(evs):
    frames, c = ubx_frames(port_events(evs, "gnss_b"))
    assert c["crc_errors"] == 0
    return [(t, decode_rawx(p)) for t, cls, mid, p in frames if (cls, mid) == (CLS_RXM, ID_RXM_RAWX)]


def test_a_receiver_reset_boots_then_reports_nothing_then_every_satellite_with_new_locks():
    reset = {"kind": "receiver_reset", "target": "gnss_b", "t_start_s": 3.5, "t_end_s": 6.5, "boot_s": 2.0,
             "half_cycle_unresolved_s": 3.0}
    evs = events(reset)
    assert [ev for ev in port_events(evs, "gnss_b") if ns(3.5) <= ev.t_ns < ns(5.5)] == []
    assert port_events(evs, "gnss_a") == port_events(events(), "gnss_a")
    clean = {round(r.rcv_tow_s): r for _, r in _rawx_b(events())}
    got = {round(r.rcv_tow_s): r for _, r in _rawx_b(evs)}
    tow0 = min(clean)
    k = {tow - tow0: r for tow, r in got.items()}
    assert set(clean) - set(got) == {tow0 + 4, tow0 + 5}            # booting: no epoch sent
    assert len(k[6].meas) == 0                                      # up, tracking nothing
    for s in range(7, 14):                                          # every satellite again at once
        assert sorted(m.sv_id for m in k[s].meas) == sorted(m.sv_id for m in clean[tow0 + s].meas)
    assert all(m.locktime_ms == 0 for m in k[7].meas)               # lock times restart ...
    assert all(m.locktime_ms == 1000 for m in k[8].meas)
    assert all(m.locktime_ms > 60_000 for m in k[3].meas)           # ... where before they were long
    assert all(not m.trk_stat & 4 for s in (7, 8, 9) for m in k[s].meas)    # half cycle unresolved ...
    assert all(m.trk_stat & 4 for s in (10, 11) for m in k[s].meas)         # ... for 3 s
    # new integer ambiguities: the carrier phase jumps by whole cycles against the clean run
    jumps = [m.cp_cyc - c.cp_cyc for m, c in zip(k[9].meas, clean[tow0 + 9].meas)]
    assert any(abs(j) > 0.5 for j in jumps)
    rows = [json.loads(ev.data) for ev in evs if ev.port == TRUTH and b'"type":"epoch"' in ev.data]
    assert [r["outage"]["b"] for r in rows[3:8]] == [False, True, True, True, False]


def test_an_imu_rate_change_samples_at_the_other_rate_then_returns_to_the_tick_grid():
    change = {"kind": "imu_rate_change", "t_start_s": 4.0, "t_end_s": 6.0, "rate_hz": 1000.0}
    evs = events(change)
    z = [w[0] for w in _gyro_z(evs)]
    ref = [w[0] for w in _gyro_z(events())]
    dt = np.diff(z)
    fast = dt[(dt > 900) & (dt < 1100)]
    assert abs(len(fast) - 2000) <= 2 and np.all(np.abs(fast - 1000) <= 1)
    slow = dt[dt > 1100]
    grid = np.abs(slow - 1e6 / 265) < 2                             # the usual ticks (1 us stamps)
    assert np.sum(~grid) <= 2 and np.all(slow[~grid] < 1e6 / 265)   # the two joins: shorter
    before, after = [t for t in ref if t < z[0] + 3_900_000], [t for t in ref if t > z[-1] - 7_900_000]
    assert set(before) <= set(z) and set(after) <= set(z)           # the same grid before and after
    frames, c = bridge_frames(port_events(evs, "imu"))
    seqs = [fr.seq for _, fr in frames if fr.sensor_id == GYRO_Z]
    assert np.all(np.diff(seqs) == 1)                               # no sequence gap


# ---- recording --------------------------------------------------------------------------------------

def test_an_unplugged_port_has_no_bytes_in_a_recording(tmp_path, compass):
    scen = tmp_path / "s.toml"
    scen.write_text('source = "world"\n[scenario]\nduration_s = 8.0\n[[faults]]\nkind = "port_unplugged"\n'
                    'target = "gnss_b"\nt_start_s = 2.0\nt_end_s = 5.0\n')
    p = compass("sim", "--scenario", scen, "--record", tmp_path / "rec", "--truth", tmp_path / "t.jsonl")
    out, err = p.communicate(timeout=120)
    assert p.returncode == 0, err
    t0 = 1_000_000_000_000                                          # sim.cli.RECORD_T0_NS
    times = [r.t_ns for r in RecordingReader(tmp_path / "rec") if r.port == "gnss_b"]
    assert times and not [t for t in times if t0 + 2e9 <= t < t0 + 5e9]
    assert [t for t in times if t >= t0 + 5e9] and [t for t in times if t < t0 + 2e9]
    faults = truth_rows.read_truth(tmp_path / "t.jsonl").faults
    assert [(f.kind, f.target, f.effects["events_dropped"]) for f in faults] == [("port_unplugged", "gnss_b", 6)]
