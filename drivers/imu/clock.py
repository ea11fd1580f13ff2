"""Microcontroller clock -> host monotonic clock, and sequence-gap detection.

The IMU bridge stamps every sample with its own microsecond counter (``t_us``, 32 bits on the
serial bridge, 16 bits on CAN before reconstruction). The host stamps every read with
``time.monotonic_ns()``. The read time is the sample time plus a transport latency that is
never negative and jitters by milliseconds (USB polling, tty buffering, scheduling, reads that
carry several frames). So the host read times lie on or *above* the line

    t_host = t_dev + offset + drift * t_dev

and the samples that arrived fastest mark it. :class:`ImuClock` keeps, per block of device
time (``block_s``), the sample with the smallest ``t_rx - t_dev`` (a min-filter), and fits the
lower envelope of the last ``window_blocks`` block minima: the line below all of them that is
highest at their mean device time. That is the linear programme of clock-skew estimation
(minimise the summed one-sided residuals subject to every residual >= 0); its solution is the
edge of the lower convex hull that spans the mean, found here with a monotone-chain hull.
The drift is clamped to +-``max_drift_ppm``. Between block ends the line is fixed, so the
mapped sample times are as regular as the sensor's own clock; the fit moves at block ends by
about the envelope noise (microseconds on a quiet link).

Before the first block ends the fit is offset-only: the smallest ``t_rx - t_dev`` so far.

Counter wrap-around: the device counter is extended to an unbounded integer by choosing, for
each new raw value, the number of wraps that best agrees with the host time elapsed since the
previous sample (so even an outage longer than a wrap period is bridged). A step back of the
device time by more than ``max_backstep_ms`` or a sample earlier than the fit by more than
``early_reset_ms`` (impossible on a healthy link: samples are never early) means the
microcontroller restarted or its counter jumped: the fit restarts and ``resets`` counts it.

A mapped time is never later than the read that delivered the sample (minus the configured
fixed latency), and never earlier than the previous mapped time of a later device time.

:class:`SeqTracker` extends the 16-bit per-sensor sequence counter and reports gaps.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

from core.params import check


@dataclass(frozen=True)
class ImuClockParams:
    block_s: float = 1.0            # one envelope point (fastest arrival) per block of device time
    window_blocks: int = 60         # the fit spans the last N blocks (60 s by default)
    max_drift_ppm: float = 2000.0   # crystal: tens of ppm; an RC oscillator: up to ~1 %
    early_reset_ms: float = 5.0     # a sample this much earlier than the fit restarts the fit
    max_backstep_ms: float = 20.0   # device time stepping back more than this restarts the fit
    latency_us: float = 0.0         # fixed minimum transport latency (not observable; subtracted)

    def __post_init__(self):
        check(0.01 <= self.block_s <= 60.0, "block_s", "0.01..60 s")
        check(2 <= self.window_blocks <= 10000, "window_blocks", "an integer in 2..10000")
        check(0.0 <= self.max_drift_ppm <= 1e5, "max_drift_ppm", "0..100000 ppm")
        check(0.0 < self.early_reset_ms <= 1e4, "early_reset_ms", "0..10000 ms")
        check(0.0 < self.max_backstep_ms <= 1e6, "max_backstep_ms", "0..1e6 ms")
        check(0.0 <= self.latency_us <= 1e6, "latency_us", "0..1e6 us")


class ImuClock:
    """Online map of a wrapping microsecond device counter to host monotonic nanoseconds."""

    def __init__(self, params: ImuClockParams = ImuClockParams(), counter_bits: int = 32):
        self.params = params
        self._mod = 1 << counter_bits
        self._block_ns = int(params.block_s * 1e9)
        self._bmax = params.max_drift_ppm * 1e-6
        self._early_ns = params.early_reset_ms * 1e6
        self._backstep_us = params.max_backstep_ms * 1e3
        self._latency_ns = int(params.latency_us * 1e3)
        self.resets = 0
        self.samples = 0
        self._started = False

    # ---- state ----------------------------------------------------------------------------
    def _restart(self, raw: int, t_rx_ns: int) -> None:
        self._ext_us = raw                      # extended device time of the newest sample
        self._raw = raw
        self._rx_ns = t_rx_ns
        self._base_us = raw                     # fit coordinates: x = (ext - base) us in ns,
        self._base_res_ns = t_rx_ns - raw * 1000  # y = (t_rx - ext*1000) - base_res, ns
        self._blocks: deque[tuple[float, float]] = deque(maxlen=self.params.window_blocks)
        self._block_idx = 0
        self._block_min: tuple[float, float] | None = None
        self._a = 0.0                           # fit y = a + b * x
        self._b = 0.0
        self._last_out_ns = None
        self._last_out_ext = None
        self._started = True

    @property
    def drift_ppm(self) -> float:
        """(host clock rate / device clock rate - 1) * 1e6, as fitted."""
        return self._b * 1e6 if self._started else 0.0

    @property
    def offset_ns(self) -> int:
        """Host time minus device time at the device counter's extended origin (status)."""
        if not self._started:
            return 0
        return int(self._base_res_ns + self._a - self._b * self._base_us * 1000)

    def status(self) -> dict:
        return {"clock_resets": self.resets, "clock_drift_ppm": round(self.drift_ppm, 3),
                "clock_blocks": len(self._blocks) if self._started else 0}

    # ---- update ---------------------------------------------------------------------------
    def _extend(self, raw: int, t_rx_ns: int) -> int | None:
        """Extended device time of ``raw``, or None if it means a restart."""
        mod = self._mod
        d = (raw - self._raw) % mod
        if d >= mod // 2:
            d -= mod                            # a step back (reordering, or a restart)
        host_d_us = (t_rx_ns - self._rx_ns) / 1000.0 / (1.0 + self._b)
        if d < 0:
            if -d > self._backstep_us and host_d_us < mod / 2:
                return None
            return self._ext_us + d
        k = max(0, round((host_d_us - d) / mod))
        return self._ext_us + d + k * mod

    def update(self, t_us: int, t_rx_ns: int) -> int:
        """Host monotonic time in ns of the sample stamped ``t_us`` and read at ``t_rx_ns``."""
        raw = t_us % self._mod
        self.samples += 1
        if not self._started:
            self._restart(raw, t_rx_ns)
        ext = self._extend(raw, t_rx_ns)
        if ext is None:
            self.resets += 1
            self._restart(raw, t_rx_ns)
            ext = raw
        x = (ext - self._base_us) * 1000.0
        y = float(t_rx_ns - ext * 1000 - self._base_res_ns)
        if self._blocks and y < self._a + self._b * x - self._early_ns:
            self.resets += 1                    # earlier than possible: the counter jumped
            self._restart(raw, t_rx_ns)
            ext, x, y = raw, 0.0, 0.0
        if ext >= self._ext_us:
            self._ext_us, self._raw, self._rx_ns = ext, raw, t_rx_ns
        self._envelope(x, y)
        t = int(round(ext * 1000 + self._base_res_ns + self._a + self._b * x)) - self._latency_ns
        t = min(t, t_rx_ns - self._latency_ns)           # never after its own arrival
        last = self._last_out_ns
        if last is not None and ext >= self._last_out_ext and t < last:
            t = last                                      # never behind an earlier sample
        if last is None or ext >= self._last_out_ext:
            self._last_out_ns, self._last_out_ext = t, ext
        return t

    def _envelope(self, x: float, y: float) -> None:
        idx = int(x // self._block_ns)
        if self._block_min is None:
            self._block_idx, self._block_min = idx, (x, y)
        elif idx > self._block_idx:
            self._blocks.append(self._block_min)
            self._fit()
            self._block_idx, self._block_min = idx, (x, y)
        elif y < self._block_min[1]:
            self._block_min = (x, y)
        if not self._blocks and y < self._a:
            self._a = y                         # offset-only until the first block ends

    def _fit(self) -> None:
        self._a, self._b = lower_envelope(self._blocks, self._bmax)


def lower_envelope(points, max_slope: float) -> tuple[float, float]:
    """The line ``y = a + b x`` below all ``points`` (sorted by x) that is highest at their mean
    x, with ``|b| <= max_slope``: the solution of ``max sum(a + b x_i)`` subject to
    ``a + b x_i <= y_i``. Unclamped, it is the lower-convex-hull edge spanning the mean x; the
    objective is concave in ``b``, so a slope beyond the bound is clamped to it, and ``a`` is
    then the largest intercept still below every point."""
    points = sorted(points)
    x0, y0 = points[0]
    hull: list[tuple[float, float]] = []
    for px, py in points:
        px -= x0
        py -= y0
        while len(hull) >= 2:
            (ox, oy), (ax, ay) = hull[-2], hull[-1]
            if (ax - ox) * (py - oy) - (ay - oy) * (px - ox) > 0:
                break
            hull.pop()
        hull.append((px, py))
    xm = sum(p[0] for p in points) / len(points) - x0
    b = 0.0
    for (ax, ay), (bx, by) in zip(hull, hull[1:]):
        if ax <= xm <= bx and bx > ax:
            b = (by - ay) / (bx - ax)
            break
    b = max(-max_slope, min(max_slope, b))
    return min(py - b * px for px, py in points), b


class SeqTracker:
    """One stream's wrapping sequence counter -> gaps, duplicates and restarts.

    A forward step of ``d`` (modulo the counter width) below half the range means ``d - 1``
    samples are missing. A step back of less than ``stale_window`` (or no step) is a repeated
    or reordered frame: :meth:`update` returns -1 and the caller drops the frame. Any other
    step back means the bridge restarted its counter: counted in ``restarts``, flagged like a
    gap, with an unknown number of missing samples (not added to ``missing``).
    """

    __slots__ = ("_mod", "_window", "_last", "gaps", "missing", "stale", "restarts")

    def __init__(self, bits: int = 16, stale_window: int = 16):
        self._mod = 1 << bits
        self._window = stale_window
        self._last = None
        self.gaps = 0
        self.missing = 0
        self.stale = 0
        self.restarts = 0

    def update(self, seq: int) -> int:
        """Missing samples just before ``seq``: 0 if contiguous, > 0 after a gap (1 after a
        restart), -1 if the frame is stale (a repeat) and must not be used."""
        last = self._last
        if last is None:
            self._last = seq
            return 0
        d = (seq - last) % self._mod
        if d == 0 or d > self._mod - self._window:
            self.stale += 1
            return -1
        self._last = seq
        if d == 1:
            return 0
        if d < self._mod // 2:
            self.gaps += 1
            self.missing += d - 1
            return d - 1
        self.restarts += 1
        return 1
