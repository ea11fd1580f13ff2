"""Device clock -> host clock fit, counter wrap, restarts, and sequence gaps."""

import itertools

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from core.params import ParamError
from drivers.imu.clock import ImuClock, ImuClockParams, SeqTracker, lower_envelope

RATE_HZ = 265.0
T0_NS = 10**15


def link(n, *, drift_ppm=80.0, t0_us=0, seed=1, jitter_us=2000.0, read_us=5000.0,
         lmin_us=300.0, bits=32):
    """A simulated serial link. Device ticks at ``RATE_HZ`` stamped in integer us; true host
    time runs (1 + drift) faster; each frame arrives after lmin + exponential jitter and is
    stamped by the first host read (every ~read_us) after its arrival, several frames per read.
    Returns (raw device stamps, true host time of the sample + lmin, host read stamps)."""
    rng = np.random.default_rng(seed)
    dev_us = np.round(np.arange(n) * 1e6 / RATE_HZ).astype(np.int64)
    true_ns = T0_NS + dev_us * 1000 * (1 + drift_ppm * 1e-6)
    arrive = true_ns + lmin_us * 1000 + rng.exponential(jitter_us * 1000, n)
    reads = T0_NS + np.cumsum(rng.uniform(0.5, 1.5, 3 * n) * read_us * 1000)
    rx = reads[np.searchsorted(reads, arrive)].astype(np.int64)
    raw = (dev_us + t0_us) % (1 << bits)
    return raw, (true_ns + lmin_us * 1000).astype(np.int64), rx


def run(clock, raw, rx):
    return np.array([clock.update(int(a), int(b)) for a, b in zip(raw, rx)], dtype=np.int64)


# ---- the envelope fit against brute force ------------------------------------------------

def brute_force_envelope(pts, bmax):
    """max a + b*mean(x) over lines through two points (or one point with slope +-bmax)
    that lie below every point: the LP optimum is attained at such a vertex."""
    xs = np.array([p[0] for p in pts])
    ys = np.array([p[1] for p in pts])
    xm = xs.mean()
    best = -np.inf
    cands = []
    for (x1, y1), (x2, y2) in itertools.combinations(pts, 2):
        if x2 != x1:
            cands.append((y2 - y1) / (x2 - x1))
    cands += [bmax, -bmax]
    for b in cands:
        if abs(b) > bmax:
            continue
        a = np.min(ys - b * xs)
        best = max(best, a + b * xm)
    return best


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(st.floats(0, 1e3), st.floats(-1e3, 1e3)), min_size=2, max_size=12,
                unique_by=lambda p: p[0]),
       st.sampled_from([0.1, 1.0, 100.0]))
def test_lower_envelope_is_the_lp_optimum(pts, bmax):
    pts = sorted(pts)
    a, b = lower_envelope(pts, bmax)
    xs = np.array([p[0] for p in pts])
    ys = np.array([p[1] for p in pts])
    assert abs(b) <= bmax
    assert np.all(a + b * xs <= ys + 1e-6)                     # feasible: below every point
    assert a + b * xs.mean() == pytest.approx(brute_force_envelope(pts, bmax), abs=1e-6)


def test_lower_envelope_exact_line():
    # points on y = 3 + 0.5 x plus late ones above: the line itself is the envelope
    pts = [(0, 3), (1, 10), (2, 4), (3, 8), (4, 5)]
    assert lower_envelope(pts, 10) == pytest.approx((3.0, 0.5))


# ---- the online fit -----------------------------------------------------------------------

def test_fit_recovers_offset_and_drift_through_jitter():
    raw, truth, rx = link(int(RATE_HZ * 180))
    c = ImuClock()
    out = run(c, raw, rx)
    err_us = (out - truth) / 1000
    late = err_us[int(RATE_HZ * 60):]
    # read stamps jitter by milliseconds (exponential 2 ms + reads every ~5 ms) ...
    assert np.std((rx - truth)[int(RATE_HZ * 60):]) / 1000 > 1000
    # ... the mapped times stay within a few tens of microseconds of the envelope
    assert np.max(np.abs(late)) < 250
    assert abs(np.mean(late)) < 100
    assert c.drift_ppm == pytest.approx(80.0, abs=5.0)
    assert c.resets == 0
    # regular: between block ends consecutive differences are the device period * (1 + drift)
    # (the drift estimate moves by a few ppm between refits: a few ns per 3.8 ms period)
    d = np.diff(out[int(RATE_HZ * 60):])
    expect = np.diff(raw[int(RATE_HZ * 60):]) * 1000 * (1 + c.drift_ppm * 1e-6)
    assert np.percentile(np.abs(d - expect), 95) < 50          # ns
    assert np.percentile(np.abs(np.diff(rx[int(RATE_HZ * 60):]) - expect), 50) > 1_000_000


def test_never_after_arrival_and_never_backwards():
    raw, truth, rx = link(int(RATE_HZ * 20), seed=3)
    out = run(ImuClock(), raw, rx)
    assert np.all(out <= rx)
    assert np.all(np.diff(out) >= 0)


def test_counter_wraps():
    # start 5 s before the u32 microsecond counter wraps (71.6 min)
    raw, truth, rx = link(int(RATE_HZ * 20), t0_us=2**32 - 5_000_000, seed=4)
    assert raw[0] > raw[-1]
    c = ImuClock()
    out = run(c, raw, rx)
    assert c.resets == 0
    assert np.all(np.diff(out) >= 0) and np.all(np.diff(out[int(RATE_HZ):]) > 0)
    assert np.max(np.abs(out - truth)[int(RATE_HZ * 3):]) < 1_000_000   # < 1 ms throughout


def test_outage_longer_than_a_wrap_period():
    raw, truth, rx = link(int(RATE_HZ * 20), drift_ppm=0.0, seed=5)
    c = ImuClock()
    run(c, raw, rx)
    # 75 minutes of silence (the counter wraps once), then samples again
    gap_us = 75 * 60 * 1_000_000
    t_dev = int(raw[-1]) + gap_us
    t_host = int(truth[-1]) + gap_us * 1000
    got = c.update(t_dev % 2**32, t_host + 2_000_000)        # read 2 ms late
    assert abs(got - t_host) < 20_000_000                      # right wrap count (else 71 min off)


def test_restart_of_the_device_counter():
    raw, truth, rx = link(int(RATE_HZ * 30), drift_ppm=0.0, seed=6)
    k = int(RATE_HZ * 15)
    raw = raw.copy()
    raw[k:] = raw[k:] - raw[k] + 1000                          # counter restarts at 1000 us
    c = ImuClock()
    out = run(c, raw, rx)
    assert c.resets == 1
    assert np.max(np.abs(out - truth)[k + int(RATE_HZ * 3):]) < 1_000_000


def test_counter_jump_forward_restarts():
    raw, truth, rx = link(int(RATE_HZ * 10), drift_ppm=0.0, seed=7)
    k = int(RATE_HZ * 5)
    raw = raw.copy()
    raw[k:] += 3_000_000                                        # +3 s: samples look 3 s early
    c = ImuClock()
    out = run(c, raw, rx)
    assert c.resets == 1
    assert np.max(np.abs(out - truth)[k + int(RATE_HZ * 3):]) < 1_000_000


def test_backlog_at_start():
    # the port opens with 1 s of frames queued: they all arrive in one read
    raw, truth, rx = link(int(RATE_HZ * 30), seed=8)
    rx = rx.copy()
    rx[: int(RATE_HZ)] = rx[int(RATE_HZ)]
    c = ImuClock()
    out = run(c, raw, rx)
    assert np.max(np.abs(out - truth)[int(RATE_HZ * 10):]) < 500_000


def test_sixteen_bit_counter():
    raw, truth, rx = link(int(RATE_HZ * 30), bits=16, seed=9)
    c = ImuClock(counter_bits=16)
    out = run(c, raw, rx)
    assert c.resets == 0
    assert np.max(np.abs(out - truth)[int(RATE_HZ * 10):]) < 500_000


def test_fixed_latency_is_subtracted():
    raw, truth, rx = link(int(RATE_HZ * 20), seed=10)
    out0 = run(ImuClock(), raw, rx)
    out1 = run(ImuClock(ImuClockParams(latency_us=300.0)), raw, rx)
    assert np.all(out0 - out1 == 300_000)


@settings(max_examples=50, deadline=None)
@given(st.lists(st.tuples(st.integers(0, 50_000), st.integers(0, 200_000)), min_size=1, max_size=200))
def test_any_link_is_causal(steps):
    """Any nondecreasing device times, any non-negative latencies, host reads in order (the
    host clock is monotonic): never after arrival, never backwards."""
    c = ImuClock()
    dev, last, rx = 0, None, 0
    for d_us, lat_ns in steps:
        dev += d_us
        rx = max(rx, T0_NS + dev * 1000 + lat_ns)
        t = c.update(dev % 2**32, rx)
        assert t <= rx
        if last is not None and d_us > 0:
            assert t >= last
        last = t


def test_params_validated():
    with pytest.raises(ParamError):
        ImuClockParams(block_s=0.0)
    with pytest.raises(ParamError):
        ImuClockParams(window_blocks=1)


# ---- sequence counter ---------------------------------------------------------------------

def test_seq_tracker():
    s = SeqTracker(16)
    assert [s.update(q) for q in (10, 11, 12)] == [0, 0, 0]
    assert s.update(16) == 3                                   # 13, 14, 15 missing
    assert s.update(16) == -1                                  # repeated
    assert s.update(14) == -1                                  # stale (reordered)
    assert (s.gaps, s.missing, s.stale) == (1, 3, 2)
    s2 = SeqTracker(16)
    assert [s2.update(q) for q in (0xFFFE, 0xFFFF, 0, 1)] == [0, 0, 0, 0]   # wraps
    assert s2.update(0x8000 + 1) == 1 and s2.restarts == 1     # more than half back: restart
    assert s2.update(0x8002) == 0
