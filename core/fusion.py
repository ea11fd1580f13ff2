"""The multi-sensor compass: the paper's Figure 1 as one object (no threads, injected time).

Two halves that exchange plain messages, so that the daemon can run them in two threads (the
265 Hz attitude loop and the 1 Hz fixer, ``service/fixer.py``) and replay, tests and
``compass ttff`` can run them in one (:class:`SyncLink`):

* ``core.gnss.engine.GnssEngine`` (the fixer side): broadcast ephemerides, pairing of the master
  (a) and slave (b) epochs, double differences and one ``core.gnss.fixer.GnssFixer`` (float
  filter, Extended LAMBDA in the windows of ``core.gnss.search_windows``, fixed baseline,
  integrity). Input: ``on_frame(frame, t_rx_ns, hint)``; output: one ``FixEvent`` per paired
  epoch (``core.gnss.fix_records``).
* :class:`Fusion` (the attitude side, the estimator of ``service.pipeline``): the inertial
  filter (``core.attitude``), a short history of its outputs so that a GNSS epoch gets the
  inertial yaw/pitch *at its own measurement instant* (``AttitudeHint``, the centre of the
  search windows and the reference of the attitude gate), the mapping from GPS time to the host
  clock, and the yaw aiding: ``core.aiding_switch.AidingSwitch`` decides per GNSS result and per
  magnetometer sample between GNSS yaw, the online-calibrated magnetometer yaw and gyro only,
  learns the magnetometer calibration while the GNSS heading is fixed, and gives the published
  ``source`` and yaw sigma (docs/magcal.md). The broadcast ephemerides it has seen go into the
  saved state (``core.gnss.ephemeris_state``).

Times: ``t_ns`` values are the host monotonic clock of the samples (DESIGN.md); GNSS epochs are
mapped to it by the lower envelope of ``t_rx_ns - t_gps`` over recent epochs minus the
configured receiver output latency ``gnss_latency_s``, and the same mapping, inverted, gives the
GPS time of an attitude sample (``AttitudeSample.gps_minus_mono_ns``, None before the first epoch).

Gyro outages (``core.gyro_outage``): while the gyro is silent an epoch's fixed heading is
published on its own (:meth:`Fusion.poll`, at the GNSS rate); after a long gap the inertial
filter starts again and publishes nothing until a fixed GNSS heading has set its yaw.

Output: :meth:`Fusion.output` returns a ``core.attitude.AttitudeSample`` (radians), ``status()``
plain counters; the payloads are built in the service (``service.payloads``).
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np

from core.aiding_switch import AidingSwitch
from core.attitude import FUSE_YAW, AttitudeFilter, AttitudeSample, sample_from_output
from core.constants import SECONDS_PER_WEEK
from core.frames import FLAG_SATURATED, GnssEpoch, KeplerEphemeris
from core.gnss.engine import GnssEngine
from core.gnss.ephemeris_state import SavedEphemerides
from core.gnss.fix_records import AttitudeHint, FixEvent
from core.gnss.fusion_params import FusionParams
from core.gnss.timescales import gps_datetime
from core.gyro_outage import GyroOutage, gnss_only_sample
from core.magcal import MagCalibration
from core.wmm import local_field

__all__ = ["SyncLink", "Fusion"]

DEG = math.pi / 180.0
MAX_YAW_VAR = math.pi ** 2          # beyond a 180 deg sigma the yaw is simply unknown


class SyncLink:
    """Runs the engine in the caller's thread (replay, tests): submit, then poll the events."""

    def __init__(self, engine: GnssEngine):
        self.engine = engine
        self._events: list[FixEvent] = []

    def submit(self, frame, t_rx_ns: int, hint: AttitudeHint | None) -> None:
        self._events.extend(self.engine.on_frame(frame, t_rx_ns, hint))

    def poll(self) -> list[FixEvent]:
        out, self._events = self._events, []
        return out


# ---- the attitude side (the pipeline's estimator) ------------------------------------------------

def _lost_reason(ev: FixEvent) -> str:
    """Why an epoch gives no usable GNSS heading (for the aiding switch's status)."""
    return ev.reason or "; ".join(f"{flag}: {why}" for flag, why in ev.integrity) or f"state {ev.state}"


def _yaw_rate(rate, pitch_rad: float, roll_rad: float) -> float:
    """d yaw / dt of ZYX Euler angles from the body rate (x, y, z; NaN = axis absent, 0 then)."""
    wy = float(rate[1]) if math.isfinite(rate[1]) else 0.0
    wz = float(rate[2]) if math.isfinite(rate[2]) else 0.0
    phi = roll_rad if math.isfinite(roll_rad) else 0.0
    th = pitch_rad if math.isfinite(pitch_rad) else 0.0
    return (wy * math.sin(phi) + wz * math.cos(phi)) / max(math.cos(th), 1e-3)


class Fusion:
    """The attitude loop's estimator (``service.pipeline.Estimator`` protocol): inertial filter +
    GNSS compass (module docstring).

    ``attitude`` is a ``core.attitude.AttitudeFilter``; ``link`` has ``submit(frame, t_rx_ns,
    hint)`` and ``poll() -> [FixEvent]`` (:class:`SyncLink` around a ``core.gnss.engine.GnssEngine``,
    the daemon's ring link, or a collector); None: inertial only. ``on_fix`` is called with every
    FixEvent the attitude side receives (``compass ttff``, tests)."""

    def __init__(self, params: FusionParams, attitude, link=None, on_fix=None, switch=None):
        self.p = params
        self.switch = switch if switch is not None else AidingSwitch(MagCalibration())
        self.wmm = None                              # core.wmm.LocalField once a position is known
        self.att = attitude
        self.link = link
        self.on_fix = on_fix
        n = max(16, int(params.history_s * 400))
        self._h_t = np.full(n, -1, dtype=np.int64)
        self._h = np.full((n, 5), np.nan)           # yaw, sigma_yaw, pitch, sigma_pitch, gyro yaw
        self._gyro_yaw = 0.0                        # the bias-corrected gyro rate integrated (rad)
        self._h_n = 0
        self._acc = None
        self._offsets: deque = deque(maxlen=64)     # t_rx_ns - t_gps_ns of receiver a's epochs
        self.gps_minus_mono_ns: int | None = None   # GPS time - host time (None: no epoch yet)
        self.t_last_fixed_ns: int | None = None     # measurement time of the last fused fixed yaw
        self.last_fix: FixEvent | None = None
        self.mag_reference_set = False
        self.counters = {"gnss_fused": 0, "gnss_refused": 0, "fix_events": 0, "hints": 0,
                         "ephemerides_restored": 0, "ephemerides_restored_stale": 0,
                         "gyro_saturated": 0}
        # the broadcast ephemerides seen (this thread's copy of what the engine gets), for the
        # state file; the ones restored from it wait for the first epoch (fit interval check)
        self._ephemerides = SavedEphemerides()
        self._out = None
        self._rate_rps = np.full(3, np.nan)
        self.outage = GyroOutage()
        self._gnss_only: list[AttitudeSample] = []  # headings of epochs without gyro, to publish
        self._att_counts_before: dict[str, int] = {}  # counters of filters replaced after outages

    # -- estimator protocol
    def on_accel(self, rec) -> None:
        self._acc = rec["accel_mps2"]

    def on_mag(self, rec) -> None:
        """Learn (GNSS fixed) or fuse the calibrated magnetometer yaw; needs the WMM declination."""
        if self.wmm is not None:
            self.switch.mag_to_filter(self.att, int(rec["t_ns"]), rec["field_ut"], self.wmm)

    def on_gyro(self, rec) -> None:
        if self.link is not None:
            for ev in self.link.poll():
                self._on_fix_event(ev)
        t_ns = int(rec["t_ns"])
        if self.outage.on_gyro(t_ns):
            self._restart_inertial()
        t_prev = self.att.t_ns if self._out is not None else -1
        out = self.att.step(t_ns, rec["rate_rps"], self._acc)      # magnetometer: via the switch
        self._acc = None
        if out["t_ns"] < 0 or out["t_ns"] != t_ns:
            return
        rate = rec["rate_rps"] - out["gyro_bias_rps"]               # bias-corrected body rate
        dt = (t_ns - t_prev) * 1e-9 if t_prev >= 0 else 0.0
        if int(rec["flags"]) & FLAG_SATURATED and dt > 0.0:
            out = self._saturated(t_ns, rate, dt, out)
        self._gyro_yaw += _yaw_rate(rate, float(out["pitch_rad"]), float(out["roll_rad"])) * dt
        i = self._h_n % len(self._h_t)
        self._h_t[i] = out["t_ns"]
        self._h[i] = (out["yaw_rad"], out["sigma_yaw_rad"], out["pitch_rad"], out["sigma_pitch_rad"],
                      self._gyro_yaw)
        self._h_n += 1
        self._out = out
        self._rate_rps = rate

    def _saturated(self, t_ns: int, rate, dt: float, out):
        """A gyro sample at or beyond the device range (``FLAG_SATURATED``): the true rate is
        unknown beyond the reading, so each axis's attitude sigma grows at once by up to the
        reading's own magnitude times the interval (the true rate taken as up to twice the
        reading). The yaw sigma covers the over-range turn's error from the first such sample."""
        self.counters["gyro_saturated"] += 1
        ry = abs(float(rate[1])) if math.isfinite(rate[1]) else 0.0
        rz = abs(float(rate[2])) if math.isfinite(rate[2]) else 0.0
        sy, sp = float(out["sigma_yaw_rad"]), float(out["sigma_pitch_rad"])
        sy = sy if math.isfinite(sy) else 0.0
        sp = sp if math.isfinite(sp) else 0.0
        add_y = (sy + rz * dt) ** 2 - sy * sy
        add_t = (sp + ry * dt) ** 2 - sp * sp
        self.att.inflate(t_ns, min(add_y, MAX_YAW_VAR), min(add_t, MAX_YAW_VAR))
        return self.att.output()

    def on_gnss(self, frame, t_rx_ns: int) -> None:
        if self.link is None:
            return
        if isinstance(frame, KeplerEphemeris):
            self._ephemerides.add(frame)
        elif self._ephemerides.restored and isinstance(frame, GnssEpoch):
            self._submit_restored(frame, t_rx_ns)
        hint = None
        if isinstance(frame, GnssEpoch) and frame.receiver_id == "a":
            hint = self.hint_at(self.measurement_time_ns(frame, t_rx_ns))
            self.counters["hints"] += 1
        self.link.submit(frame, t_rx_ns, hint)

    def poll(self) -> list[AttitudeSample]:
        """Take the fixer's results now (they are otherwise taken at the next gyro sample) and
        return :meth:`gnss_only_samples`: the loop's call when no gyro sample came."""
        if self.link is not None:
            for ev in self.link.poll():
                self._on_fix_event(ev)
        return self.gnss_only_samples()

    def gnss_only_samples(self) -> list[AttitudeSample]:
        """The GNSS-only samples (``core.gyro_outage``) of the epochs taken since the last call,
        in epoch order; each is older than any inertial output that follows it."""
        out, self._gnss_only = self._gnss_only, []
        return out

    def output(self) -> AttitudeSample | None:
        """The newest estimate: the published yaw sigma and source from the aiding switch, the
        yaw rate from the bias-corrected body rate; None before the first accepted gyro sample
        and while a filter started after a gyro outage waits for its GNSS yaw."""
        o = self._out
        if o is None or self.outage.awaiting_since is not None:
            return None
        return sample_from_output(o, self.source(int(o["t_ns"])),
                                  self.switch.published_sigma(float(o["sigma_yaw_rad"])),
                                  self._rate_rps, self.gps_minus_mono_ns)

    # -- time and hints
    def measurement_time_ns(self, epoch: GnssEpoch, t_rx_ns: int) -> int:
        """Host time of an epoch's measurement: lower envelope of read time minus tag, minus
        the configured output latency. Updates :attr:`gps_minus_mono_ns` (the same mapping)."""
        t_gps_ns = round((epoch.gps_week * SECONDS_PER_WEEK + epoch.tow_s) * 1e9)
        self._offsets.append(t_rx_ns - t_gps_ns)
        self.gps_minus_mono_ns = round(self.p.gnss_latency_s * 1e9) - min(self._offsets)
        return t_gps_ns - self.gps_minus_mono_ns

    def hint_at(self, t_ns: int) -> AttitudeHint:
        """The inertial estimate at the last output at or before ``t_ns`` (from the history)."""
        n = min(self._h_n, len(self._h_t))
        if n == 0 or self.outage.silent_at(t_ns):         # no gyro: the inertial estimate is stale
            return AttitudeHint(t_ns)
        order = (np.arange(self._h_n - n, self._h_n)) % len(self._h_t)
        ts = self._h_t[order]
        j = int(np.searchsorted(ts, t_ns, side="right")) - 1
        if j < 0:
            return AttitudeHint(t_ns)
        y, sy, pt, sp, g = self._h[order[j]]
        aided = self.t_last_fixed_ns is not None and t_ns - self.t_last_fixed_ns <= self.p.aided_within_s * 1e9
        return AttitudeHint(t_ns, float(y), float(sy), float(pt), float(sp), aided, float(g))

    # -- aiding decisions (core.aiding_switch)
    def _gnss_yaw_aiding(self, ev: FixEvent) -> None:
        """Hand an epoch's outcome to the aiding switch: the GNSS yaw (and pitch) is fused into
        the inertial filter at its own time only from a fixed solution that passed integrity
        (never a float one); any other outcome ends the GNSS aiding at once, with its reason."""
        if ev.t_ns < 0:
            return
        p = self.p
        sig_y = max(ev.sigma_yaw_rad, p.yaw_sigma_floor_deg * DEG)
        pitch, sig_p = math.nan, math.nan
        if p.fuse_pitch:
            pitch, sig_p = ev.pitch_rad, max(ev.sigma_pitch_rad, p.pitch_sigma_floor_deg * DEG)
        d = self.switch.gnss_to_filter(self.att, ev.t_ns, ev.yaw_rad, sig_y, ev.fixed, not ev.integrity,
                                       _lost_reason(ev), pitch, sig_p)
        if d.yaw_rad is None:
            return
        if self.switch.fuse_status & FUSE_YAW:
            self.counters["gnss_fused"] += 1
            self.t_last_fixed_ns = ev.t_ns if self.t_last_fixed_ns is None else max(self.t_last_fixed_ns, ev.t_ns)
        else:
            self.counters["gnss_refused"] += 1

    def _on_fix_event(self, ev: FixEvent) -> None:
        self.counters["fix_events"] += 1
        self.last_fix = ev
        if not self.mag_reference_set and ev.position is not None:
            self._set_mag_reference(ev)
        if self.outage.gnss_only(ev):
            self._gnss_only_output(ev)
        else:
            self._gnss_yaw_aiding(ev)
        if self.on_fix is not None:
            self.on_fix(ev)

    def _gnss_only_output(self, ev: FixEvent) -> None:
        """An epoch of a gyro outage: its heading published on its own; the aiding switch told
        (source and reason in the status); fused only into a filter started after the outage
        (its first GNSS yaw sets the yaw), never into one that has not seen the epoch's time."""
        p = self.p
        s = gnss_only_sample(ev, p.yaw_sigma_floor_deg * DEG, p.pitch_sigma_floor_deg * DEG,
                             self.att.setup != "yaw_only", self.gps_minus_mono_ns)
        if s is not None:
            self._gnss_only.append(s)
            self.outage.counters["gnss_only_samples"] += 1
        if self.outage.awaiting_since is not None and ev.t_ns >= self.outage.awaiting_since:
            self._gnss_yaw_aiding(ev)
            if self.switch.fuse_status & FUSE_YAW:
                self.outage.reinitialised(ev)
            return
        self.switch.on_gnss_yaw(ev.t_ns * 1e-9, ev.yaw_rad, max(ev.sigma_yaw_rad, p.yaw_sigma_floor_deg * DEG),
                                ev.fixed, not ev.integrity, _lost_reason(ev), math.inf)

    def _restart_inertial(self) -> None:
        """A new inertial filter after a long gyro gap (``core.gyro_outage``): same parameters
        and set-up, the gyro bias and the magnetometer reference kept, no yaw until the GNSS."""
        old = self.att
        for k, v in old.counters().items():
            self._att_counts_before[k] = self._att_counts_before.get(k, 0) + v
        att = AttitudeFilter(old.params, old.setup)
        bias = old.gyro_bias_rps
        # the bias and its confidence carry over, grown by its random walk over the gap
        gap_s = (self.outage.t_gyro_ns - old.t_ns) * 1e-9 if old.t_ns >= 0 else 0.0
        var = max(float(np.nanmax(np.diag(old.covariance)[3:])), 0.0) + old.params.gyro_bias_rw_rps_rts ** 2 * gap_s
        att.set_gyro_bias(np.where(np.isfinite(bias), bias, 0.0),
                          min(math.sqrt(var), old.params.gyro_bias_init_sigma_rps))
        if self.wmm is not None:
            att.set_mag_reference(self.wmm.field_ned_ut)
        self.att = att
        self._h_n = 0
        self._out = None

    def _set_mag_reference(self, ev: FixEvent) -> None:
        lat, lon, h = ev.position
        try:
            f = local_field(lat, lon, h, gps_datetime(ev.week, ev.t_gps_s))
        except ValueError:
            return
        self.att.set_mag_reference(f.field_ned_ut)
        self.wmm = f
        self.mag_reference_set = True

    def source(self, t_ns: int) -> str:
        """What the published yaw comes from at sample time ``t_ns`` (the aiding switch)."""
        return self.switch.source_at(t_ns * 1e-9)

    # -- what survives a restart (service.state_store)
    def persistent_state(self) -> dict:
        """The aiding switch's state plus ``ephemerides``: the broadcast ephemerides seen (at
        most two per PRN), KeplerEphemeris fields without ``t_rx_ns``, so that a restart within
        their fit interval has orbits at its first epoch instead of after 18-30 s of subframes."""
        state = self.switch.persistent_state(self.att)
        state["ephemerides"] = self._ephemerides.saved()
        return state

    def restore_persistent_state(self, state: dict) -> str:
        """Restore the switch's state; the saved ephemerides are kept until the first GNSS
        epoch and handed to the engine only if their fit interval covers its time."""
        why = [self.switch.restore_persistent_state(self.att, state)]
        bad = self._ephemerides.restore(state.get("ephemerides", []) if isinstance(state, dict) else [])
        if bad:
            why.append(f"{bad} saved ephemerides ignored (bad fields)")
        return "; ".join(w for w in why if w)

    def _submit_restored(self, epoch: GnssEpoch, t_rx_ns: int) -> None:
        due, stale = self._ephemerides.take_due(epoch)
        for e in due:
            self.link.submit(e, t_rx_ns, None)
        self.counters["ephemerides_restored"] += len(due)
        self.counters["ephemerides_restored_stale"] += stale

    def status(self) -> dict:
        """Counters and states (plain values); the last fix event is :attr:`last_fix` and the
        engine's integrity events ``link.engine.integrity_events`` (typed, for the service)."""
        att = {k: v + self._att_counts_before.get(k, 0) for k, v in self.att.counters().items()}
        out = {"counters": {**self.counters, **self.outage.counters}, "mag_reference": self.mag_reference_set,
               "aiding": self.switch.status(), "attitude": att}
        engine = getattr(self.link, "engine", None)
        if engine is not None:
            out["gnss"] = engine.status()
        return out
