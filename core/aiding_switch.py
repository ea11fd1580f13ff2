"""Which measurement aids the inertial yaw: GNSS, calibrated magnetometer, or none (gyro only).

The paper ("Model Refinements"): the GNSS yaw replaces the magnetometer aiding whenever it is
available; the magnetometer, calibrated online against the GNSS heading, is needed only during
GNSS outages. Here, per magnetometer sample and per GNSS heading result:

* ``gnss_fixed``: the last GNSS yaw came from an accepted fix that passed integrity and is not
  older than ``gnss_timeout_s``. The magnetometer is not fused; it *learns* (the reference is
  the GNSS-aided filter yaw at the magnetometer sample time, used only while its sigma is below
  ``learn_max_ref_sigma_deg``).
* ``inertial_mag``: GNSS heading lost (outage = timeout, float / too few satellites, integrity
  rejection: the caller's ``fixed`` / ``integrity_ok`` flags and reason); the magnetometer is
  not disturbed (field magnitude and dip within tolerance of the reference, and undisturbed for
  ``mag_recover_s``); and its calibrated sigma at this heading is at most ``mag_max_sigma_deg``
  or at least not worse than the filter's own yaw sigma (an uncalibrated magnetometer still
  gives the first yaw at a cold start, with its honest large sigma, but never drags a good
  filter towards its bias). The calibrated yaw is returned as a measurement at most every
  ``mag_update_interval_s``; the filter's own NIS gate may still refuse it (``mag_rejected``).
* ``inertial_gyro``: neither; the filter coasts on the gyro and its yaw sigma grows with its
  process noise (gyro noise and bias instability).

Honest sigma: the error of a calibrated magnetometer yaw at one heading is a bias, not white
noise, and so is most of a static GNSS heading error (multipath); fusing many such samples does
not shrink it although the filter's covariance says so. Every decision carries
``sigma_floor_rad`` (the measurement sigma of the aiding source); :meth:`AidingSwitch.published_sigma`
is max(filter sigma, floor) while aided. When the aiding stops, the variance the filter is
missing at that moment, floor**2 - filter variance, is kept and added to the filter's variance
while coasting on the gyro: the published sigma starts from an honest value and grows with the
filter's process noise. (The filter's own covariance is left alone: ``core.attitude`` re-runs
its history from stored snapshots, so an outside edit of it would not survive a late fusion.)

The ``*_to_filter`` methods wire the decision into ``core.attitude.AttitudeFilter``
(``fuse_gnss``, ``fuse_mag_yaw``, ``covariance``); the fusion object calls those two per GNSS
heading result and per magnetometer sample and publishes ``source`` and ``published_sigma``.

Disturbance reference: the field magnitude and dip this installation showed at the current
raw heading while GNSS was fixed (``MagCalibration.expected_field``), else the WMM total
intensity and inclination given by the caller.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from core.attitude import FUSE_REJECTED, FUSE_TOO_OLD, FUSE_YAW
from core.magcal import MagCalibration, field_dip, level_field, mag_yaw
from core.params import check
from core.rotation import wrap_2pi, wrap_pi

GNSS_FIXED = "gnss_fixed"
INERTIAL_MAG = "inertial_mag"
INERTIAL_GYRO = "inertial_gyro"


@dataclass(frozen=True)
class AidingParams:
    """Tunables of the yaw aiding decision (TOML section ``[aiding]``)."""

    gnss_timeout_s: float = 2.5          # no accepted GNSS yaw for this long: heading lost
    mag_max_sigma_deg: float = 10.0      # worse than this: fused only if the filter is worse still
    mag_recover_s: float = 2.0           # undisturbed this long before the magnetometer is trusted
    mag_timeout_s: float = 2.5           # no magnetometer yaw fused for this long: gyro only
    mag_update_interval_s: float = 0.0   # at most one magnetometer yaw update per interval (0: every
    #                                      sample; the filter then follows the magnetometer closely
    #                                      enough to undo gyro scale-factor errors of fast turns)
    magnitude_tol: float = 0.10          # relative field magnitude deviation = disturbed
    dip_tol_deg: float = 5.0             # dip deviation = disturbed
    wmm_magnitude_tol: float = 0.25      # wider tolerances against the WMM alone (sensor scale
    wmm_dip_tol_deg: float = 12.0        # and iron errors are not calibrated out there)
    learn_max_ref_sigma_deg: float = 3.0
    mag_reset_after: int = 20            # calibrated magnetometer yaws refused in a row: the filter's
    #                                      yaw sigma grows to cover the disagreement (2 s at 10 Hz)

    def __post_init__(self):
        check(self.gnss_timeout_s > 0.0, "gnss_timeout_s", "a positive number of seconds")
        check(self.mag_max_sigma_deg > 0.0, "mag_max_sigma_deg", "a positive angle")
        check(self.mag_recover_s >= 0.0, "mag_recover_s", "a non-negative number of seconds")
        check(self.mag_timeout_s > 0.0, "mag_timeout_s", "a positive number of seconds")
        check(self.mag_update_interval_s >= 0.0, "mag_update_interval_s", "a non-negative number of seconds")
        for key in ("magnitude_tol", "wmm_magnitude_tol"):
            check(0.0 < getattr(self, key) < 1.0, key, "a fraction in (0, 1)")
        for key in ("dip_tol_deg", "wmm_dip_tol_deg"):
            check(0.0 < getattr(self, key) < 90.0, key, "an angle in (0, 90) deg")
        check(self.learn_max_ref_sigma_deg > 0.0, "learn_max_ref_sigma_deg", "a positive angle")
        check(isinstance(self.mag_reset_after, int) and self.mag_reset_after >= 1, "mag_reset_after",
              "an integer >= 1")


@dataclass(frozen=True, slots=True)
class YawAiding:
    """One aiding decision. ``yaw_rad`` is a measurement to fuse now, or None (nothing to fuse)."""

    source: str                 # gnss_fixed | inertial_mag | inertial_gyro
    yaw_rad: float | None
    sigma_rad: float            # measurement sigma of yaw_rad (nan when None)
    sigma_floor_rad: float      # the published yaw sigma must not be below this (0: no floor)
    reason: str                 # why this source (for status)


def field_disturbance(h_level_ut, magnitude_ref_ut: float, dip_ref_rad: float,
                      magnitude_tol: float, dip_tol_rad: float) -> str:
    """"" if the levelled field matches the reference magnitude and dip, else the reason."""
    mag = math.sqrt(sum(float(v) * float(v) for v in h_level_ut[:3]))
    rel = mag / magnitude_ref_ut - 1.0
    if not abs(rel) <= magnitude_tol:
        return f"field magnitude {100.0 * rel:+.0f} %"
    ddip = field_dip(h_level_ut) - dip_ref_rad
    if not abs(ddip) <= dip_tol_rad:
        return f"dip {math.degrees(ddip):+.1f} deg"
    return ""


class AidingSwitch:
    """The yaw aiding decision and the magnetometer's online learning; see the module docstring."""

    def __init__(self, calibration: MagCalibration, params: AidingParams | None = None):
        self.cal = calibration
        self.p = params or AidingParams()
        self._t_gnss_ok = -math.inf         # time of the last accepted GNSS yaw
        self._gnss_reason = "no GNSS heading yet"
        self._t_undisturbed = -math.inf     # start of the current undisturbed stretch (nan: disturbed)
        self._t_mag_fused = -math.inf
        self._floor = 0.0                   # sigma floor of the current aiding source
        self._coast_var = 0.0               # variance added while coasting (missing at hand-over)
        self.source = INERTIAL_GYRO
        self.fuse_status = 0                # FUSE_* bits of the filter's last fusion via *_to_filter
        self.counts = {"gnss_accepted": 0, "gnss_lost": 0, "mag_disturbed": 0, "mag_rejected": 0,
                       "mag_fused": 0, "mag_learned": 0, "mag_invalid": 0, "yaw_resets": 0,
                       "mag_inflations": 0}
        self._mag_reject_run = 0            # calibrated magnetometer yaws the filter refused in a row

    def gnss_ok(self, t_s: float) -> bool:
        return t_s - self._t_gnss_ok <= self.p.gnss_timeout_s

    def source_at(self, t_s: float) -> str:
        """The source label for an output at ``t_s``: the last decision, aged by the timeouts
        (an output between magnetometer samples, or after the GNSS or magnetometer went quiet)."""
        if self.source == GNSS_FIXED and not self.gnss_ok(t_s):
            return INERTIAL_GYRO
        if self.source == INERTIAL_MAG and t_s - self._t_mag_fused > self.p.mag_timeout_s:
            return INERTIAL_GYRO
        return self.source

    def _set_source(self, source: str, filter_sigma_rad: float) -> None:
        """Change of aiding source. Into gyro coasting: keep the variance the filter is missing
        with respect to the floor of the source that stopped (see the module docstring)."""
        if source == self.source:
            return
        if source == INERTIAL_GYRO:
            fs = filter_sigma_rad if math.isfinite(filter_sigma_rad) else 0.0
            self._coast_var = max(self._floor * self._floor - fs * fs, 0.0)
        else:
            self._coast_var = 0.0
        self.source = source

    # ---- GNSS heading -----------------------------------------------------------------------
    def on_gnss_yaw(self, t_s: float, yaw_rad: float, sigma_rad: float, fixed: bool,
                    integrity_ok: bool, reason: str = "", filter_sigma_rad: float = 0.0) -> YawAiding:
        """A GNSS heading result at its measurement time. Not fixed / failed integrity: lost now.

        ``reason`` says why a result is unusable ("too few satellites", "baseline length" ...);
        ``filter_sigma_rad`` is the filter's yaw sigma now (for the hand-over; 0 = unknown).
        """
        usable = fixed and integrity_ok and math.isfinite(yaw_rad) and math.isfinite(sigma_rad) and sigma_rad > 0
        if usable:
            self._t_gnss_ok = t_s
            self._gnss_reason = ""                  # the heading is fixed: no reason to show
            self.counts["gnss_accepted"] += 1
            self._set_source(GNSS_FIXED, filter_sigma_rad)
            self._floor = sigma_rad
            return YawAiding(GNSS_FIXED, wrap_2pi(yaw_rad), sigma_rad, sigma_rad, "gnss fixed")
        if self.gnss_ok(t_s) or self.source == GNSS_FIXED:
            self.counts["gnss_lost"] += 1
        self._t_gnss_ok = -math.inf
        why = reason or ("integrity rejection" if fixed else "not fixed")
        self._gnss_reason = f"gnss lost: {why}"
        if self.source == GNSS_FIXED:
            self._set_source(INERTIAL_GYRO, filter_sigma_rad)   # until a magnetometer sample says otherwise
        return YawAiding(self.source, None, math.nan, self._floor if self.source == INERTIAL_MAG else 0.0,
                         self._gnss_reason)

    # ---- magnetometer -----------------------------------------------------------------------
    def on_mag(self, t_s: float, field_b_ut, roll_rad: float, pitch_rad: float, wmm,
               filter_yaw_rad: float, filter_sigma_rad: float) -> YawAiding:
        """One magnetometer sample (body field, uT) with the filter's attitude at its time.

        ``wmm`` has ``declination_rad``, ``total_ut`` and ``inclination_rad`` at the current
        position and date (``core.wmm.LocalField``). ``filter_sigma_rad`` is inf while the filter
        has no yaw yet. While GNSS is fixed the calibration learns; otherwise the calibrated yaw
        may be returned as a measurement.
        """
        gnss = self.gnss_ok(t_s)
        if not gnss and self.source == GNSS_FIXED:
            self.counts["gnss_lost"] += 1
            self._gnss_reason = f"gnss lost: outage (no fixed heading for {t_s - self._t_gnss_ok:.1f} s)"
        fs = filter_sigma_rad
        hl = level_field(field_b_ut, roll_rad, pitch_rad)
        if not all(math.isfinite(v) for v in hl):
            self.counts["mag_invalid"] += 1
            return self._decide(gnss, "magnetometer sample invalid", fs)
        raw = mag_yaw(hl, wmm.declination_rad)
        ref = self.cal.expected_field(raw)
        if ref is not None:
            why = field_disturbance(hl, ref[0], ref[1], self.p.magnitude_tol, math.radians(self.p.dip_tol_deg))
        else:
            why = field_disturbance(hl, wmm.total_ut, wmm.inclination_rad, self.p.wmm_magnitude_tol,
                                    math.radians(self.p.wmm_dip_tol_deg))
        if why:
            self.counts["mag_disturbed"] += 1
            self._t_undisturbed = math.nan
            return self._decide(gnss, f"magnetometer disturbed: {why}", fs)
        if math.isnan(self._t_undisturbed):
            self._t_undisturbed = t_s
        if gnss:
            if fs <= math.radians(self.p.learn_max_ref_sigma_deg):
                self.counts["mag_learned"] += self.cal.learn(t_s, raw, filter_yaw_rad, hl)
            return self._decide(True, "gnss fixed", fs)
        if t_s - self._t_undisturbed < self.p.mag_recover_s:
            return self._decide(False, "magnetometer recovering from disturbance", fs)
        yaw, sigma = self.cal.correct(raw, hl)
        if sigma > math.radians(self.p.mag_max_sigma_deg) and not fs >= sigma:
            return self._decide(False, f"magnetometer not calibrated here (sigma "
                                       f"{math.degrees(sigma):.0f} deg)", fs)
        self._set_source(INERTIAL_MAG, fs)
        self._floor = sigma
        if t_s - self._t_mag_fused < self.p.mag_update_interval_s:
            return YawAiding(INERTIAL_MAG, None, math.nan, sigma, self._gnss_reason)
        self._t_mag_fused = t_s
        self.counts["mag_fused"] += 1
        return YawAiding(INERTIAL_MAG, yaw, sigma, sigma, self._gnss_reason)

    def mag_rejected(self, filter_sigma_rad: float = 0.0, why: str = "filter innovation gate") -> YawAiding:
        """The filter refused the magnetometer yaw just returned (its NIS gate): no aiding."""
        self.counts["mag_fused"] -= 1
        self.counts["mag_rejected"] += 1
        self._t_mag_fused = -math.inf
        return self._decide(False, f"magnetometer yaw rejected ({why})", filter_sigma_rad)

    def _decide(self, gnss: bool, why: str, filter_sigma_rad: float) -> YawAiding:
        if gnss:
            self._set_source(GNSS_FIXED, filter_sigma_rad)
            return YawAiding(GNSS_FIXED, None, math.nan, self._floor, why)
        self._set_source(INERTIAL_GYRO, filter_sigma_rad)
        return YawAiding(INERTIAL_GYRO, None, math.nan, 0.0, f"{self._gnss_reason}; {why}")

    def published_sigma(self, filter_sigma_rad: float) -> float:
        """The yaw sigma to publish: aided, the filter's but not below the source's floor;
        coasting, the filter's plus the variance it was missing when the aiding stopped."""
        if self.source == INERTIAL_GYRO:
            return math.sqrt(filter_sigma_rad * filter_sigma_rad + self._coast_var)
        return max(filter_sigma_rad, self._floor)

    # ---- wiring into core.attitude.AttitudeFilter --------------------------------------------
    def gnss_to_filter(self, att, t_ns: int, yaw_rad: float, sigma_rad: float, fixed: bool,
                       integrity_ok: bool, reason: str = "", pitch_rad: float = math.nan,
                       pitch_sigma_rad: float = math.nan) -> YawAiding:
        """A GNSS heading result measured at ``t_ns``: fused into ``att`` if usable."""
        fs = float(att.output()["sigma_yaw_rad"]) if att.yaw_aligned else math.inf
        d = self.on_gnss_yaw(t_ns * 1e-9, yaw_rad, sigma_rad, fixed, integrity_ok, reason, fs)
        self.fuse_status = 0
        if d.yaw_rad is not None:
            self.fuse_status = att.fuse_gnss(t_ns, d.yaw_rad, d.sigma_rad ** 2, pitch_rad,
                                             pitch_sigma_rad ** 2 if math.isfinite(pitch_sigma_rad) else math.nan)
            if not self.fuse_status & FUSE_YAW:
                # the filter did not take it (NIS gate, too old, ...): its yaw is not GNSS yaw
                self._gnss_refused(fs, self.fuse_status)
        return d

    def _gnss_refused(self, filter_sigma_rad: float, status: int) -> None:
        """The filter refused the GNSS yaw just accepted here: GNSS heading lost, as for an
        unusable result (the caller counts the refusal; the returned decision is kept)."""
        self.counts["gnss_accepted"] -= 1
        self.counts["gnss_lost"] += 1
        self._t_gnss_ok = -math.inf
        why = "too old for the filter history" if status & FUSE_TOO_OLD else \
            "filter innovation gate" if status & FUSE_REJECTED else f"filter status {status}"
        self._gnss_reason = f"gnss lost: fixed yaw refused by the inertial filter ({why})"
        self._set_source(INERTIAL_GYRO, filter_sigma_rad)

    def mag_to_filter(self, att, t_ns: int, field_b_ut, wmm) -> YawAiding:
        """A magnetometer sample at ``t_ns``: learn (GNSS fixed) or fuse the calibrated yaw."""
        o = att.output()
        roll = 0.0 if math.isnan(o["roll_rad"]) else float(o["roll_rad"])
        pitch = 0.0 if math.isnan(o["pitch_rad"]) else float(o["pitch_rad"])
        fs = float(o["sigma_yaw_rad"]) if att.yaw_aligned else math.inf
        d = self.on_mag(t_ns * 1e-9, field_b_ut, roll, pitch, wmm, float(o["yaw_rad"]), fs)
        self.fuse_status = 0
        if d.yaw_rad is not None:
            self.fuse_status = att.fuse_mag_yaw(t_ns, d.yaw_rad, d.sigma_rad ** 2)
            if self.fuse_status & FUSE_REJECTED or not self.fuse_status & FUSE_YAW:
                self._mag_cross_check(att, t_ns, d, float(o["yaw_rad"]))
                d = self.mag_rejected(fs)
            else:
                self._mag_reject_run = 0
        return d

    def _mag_cross_check(self, att, t_ns: int, d: YawAiding, filter_yaw_rad: float) -> None:
        """The calibrated magnetometer, undisturbed, has disagreed with the inertial yaw for
        ``mag_reset_after`` samples in a row: one of them is wrong and nothing says which, so
        the filter's yaw variance grows by the square of the disagreement (the published sigma
        then covers either) and the magnetometer is fused again from the next sample on."""
        self._mag_reject_run += 1
        if self._mag_reject_run < self.p.mag_reset_after:
            return
        self._mag_reject_run = 0
        nu = wrap_pi(d.yaw_rad - filter_yaw_rad)
        att.inflate(t_ns, nu * nu)
        self.counts["mag_inflations"] += 1

    def status(self) -> dict:
        return {"source": self.source, "gnss_reason": self._gnss_reason,
                "mag_coverage": self.cal.coverage(), "iron": self.cal.iron_status, **self.counts}

    # ---- what survives a restart ---------------------------------------------------------------
    def persistent_state(self, att) -> dict:
        """The magnetometer calibration and the filter's gyro bias, JSON-ready."""
        b = att.gyro_bias_rps
        p = att.covariance
        return {"magcal": self.cal.to_dict(),
                "gyro_bias_rps": [float(x) if math.isfinite(x) else None for x in b],
                "gyro_bias_sigma_rps": [math.sqrt(p[3 + i, 3 + i]) if math.isfinite(b[i]) else None
                                        for i in range(3)]}

    def restore_persistent_state(self, att, state: dict) -> str:
        """Load what :meth:`persistent_state` saved: "" or why (part of) it was ignored.

        The gyro bias restarts from the saved value with the filter's own initial uncertainty
        (the turn-on repeatability of the bias is not known here, so no confidence is carried
        over); the calibration comes back as it was, so a cold start without GNSS already has a
        calibrated magnetometer yaw.
        """
        why = []
        try:
            self.cal = MagCalibration.from_dict(state["magcal"], self.cal.p)
        except (KeyError, TypeError, ValueError) as e:
            why.append(f"magnetometer calibration ignored: {e}")
        try:
            b = [math.nan if v is None else float(v) for v in state["gyro_bias_rps"]]
            if len(b) != 3 or not all(math.isnan(v) or abs(v) < 1.0 for v in b):
                raise ValueError(f"gyro_bias_rps {state['gyro_bias_rps']!r}")
            att.set_gyro_bias([0.0 if math.isnan(v) else v for v in b])
        except (KeyError, TypeError, ValueError) as e:
            why.append(f"gyro bias ignored: {e}")
        return "; ".join(why)
