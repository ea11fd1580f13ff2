"""The multi-sensor compass: the paper's Figure 1 as one object (no threads, injected time).

Two halves that exchange plain messages, so that the daemon can run them in two threads (the
265 Hz attitude loop and the 1 Hz fixer, ``service/fixer.py``) and replay, tests and
``compass ttff`` can run them in one:

* :class:`GnssEngine` (the fixer side): broadcast ephemerides, pairing of the master (a) and
  slave (b) epochs, double differences (``core.gnss.dd``), and one :class:`GnssFixer`. Input:
  ``on_frame(frame, t_rx_ns, hint)``; output: one :class:`FixEvent` per paired epoch.
* :class:`Fusion` (the attitude side, the pipeline's estimator, ``core.estimator``): the inertial
  filter (``core.attitude``), a short history of its outputs so that a GNSS epoch gets the
  inertial yaw/pitch *at its own measurement instant* (:class:`AttitudeHint`, the centre of the
  search windows and the reference of the attitude gate), the mapping from GPS time to the host
  clock, and the yaw aiding: ``core.aiding_switch.AidingSwitch`` decides per GNSS result and per
  magnetometer sample between GNSS yaw, the online-calibrated magnetometer yaw and gyro only,
  learns the magnetometer calibration while the GNSS heading is fixed, and gives the published
  ``source`` and yaw sigma (docs/magcal.md).

:class:`GnssFixer`, per epoch (paper Figure 1, "As long as the integer ambiguities are not fixed
the LAMBDA method is invoked"):

* **searching**: the float filter (eqs. 23, 24 + code) is updated; with at least ``min_dd``
  double differences the Extended LAMBDA (``core.gnss.ambiguity.constrained_search``) runs with the
  configured constraint set: the baseline length ``l +- dl`` and yaw/pitch windows centred on the
  inertial estimate (``+- dyaw``, ``+- dpitch``, optionally widened by ``widen_sigma`` times the
  inertial sigma; a window whose inertial angle is unknown or whose sigma exceeds
  ``max_window_sigma_deg`` is left out). The acceptance rule (``core.integrity.accept_fix``)
  decides; an accepted fix is checked at once (length, attitude gate) and, if it passes, the
  float ambiguities are removed from the filter;
* **fixed**: the integers are carried across reference changes (``N_iK = N_iM - N_KM``), dropped
  for slipped or lost satellites, and the baseline comes from carrier-phase pseudoranges of the
  fixed DDs (eqs. 25, 26, ``core.gnss.fixed_baseline.solve_fixed``). Integrity every epoch: the
  residual chi-square (one satellite with the largest standardised residual may be dropped as a
  slip), the baseline length, and the yaw/pitch gate against the inertial estimate; a failure
  drops the fix and the search restarts in the same epoch from a new float filter. Satellites
  without an integer (risen, slipped) are fixed again **from the known baseline, the fixed
  ambiguities held**: ``a_hat_m = phi_m - H_m r_fixed`` with its exact covariance, LAMBDA on
  those alone, the same acceptance rule.

Times: ``t_ns`` values are the host monotonic clock of the samples (DESIGN.md); GNSS epochs are
mapped to it by the lower envelope of ``t_rx_ns - t_gps`` over recent epochs minus the
configured receiver output latency ``gnss_latency_s``.
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
import math
from collections import deque
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from core.gnss.ambiguity import (AmbiguityInputError, SearchBudgetExhausted, SearchStatus,
                            constrained_search, lambda_search)
from core.constants import SECONDS_PER_WEEK
from core.gnss.dd import DdBuilder, DdEpoch, DdParams
from core.gnss.fixed_baseline import FixedBaseline, baseline_angles, select_primary, solve_fixed
from core.gnss.float_filter import FloatFilter, FloatFilterParams
from core.frames import GnssEpoch, GpsEphemeris, KlobucharIono
from core.geodesy import ecef_to_geodetic
from core.integrity import accept_fix, check_attitude, check_length, check_residuals
from core.gnss.orbit import EphemerisStore, fit_half_window_s
from core.params import check

__all__ = ["CONSTRAINT_SETS", "FusionParams", "AttitudeHint", "FixEvent", "Windows", "search_windows",
           "GnssFixer", "GnssFrontEnd", "GnssEngine", "SyncLink", "Fusion"]

CONSTRAINT_SETS = ("none", "length", "length+pitch", "length+pitch+yaw")
_GPS_EPOCH = _dt.datetime(1980, 1, 6)
DEG = math.pi / 180.0


@dataclass(frozen=True)
class FusionParams:
    """Tunables of the fusion (TOML section ``[fusion]``); degrees at this edge."""

    baseline_length_m: float = 0.20          # the known antenna separation l (also sizes the
    #                                          float filter: it overrides [gnss_float]'s value)
    constraints: Literal["none", "length", "length+pitch", "length+pitch+yaw"] = "length+pitch+yaw"
    dlength_m: float = 0.05                  # paper Table 2
    dpitch_deg: float = 15.0
    dyaw_deg: float = 30.0
    widen_sigma: float = 0.0                 # window half-width += widen_sigma * inertial sigma
    max_window_sigma_deg: float = 30.0       # inertial sigma beyond which its window is left out
    min_dd: int = 4                          # double differences needed to search (5 satellites)
    max_nodes: int = 200_000                 # node budget per search (exhaustion: no fix)
    # acceptance rule (core.integrity.accept_fix), one rule for every constraint set
    ratio_min: float = 3.0
    alpha_fix: float = 1e-3                  # absolute test: phase residual chi-square of the best
    # integrity after a fix
    length_tol: float = 0.10                 # paper: 10 % of the configured length
    yaw_gate_deg: float = 10.0               # gate floor against a GNSS-aided inertial yaw
    pitch_gate_deg: float = 20.0
    gate_sigma: float = 5.0                  # gate = max(floor, gate_sigma * combined sigma)
    alpha_residual: float = 1e-4             # carrier-phase residual chi-square test
    # aiding of the inertial filter and the published source
    gnss_latency_s: float = 0.05             # receiver measurement -> epoch fully read by the
    #                                          host, at least (output latency + serialisation)
    yaw_sigma_floor_deg: float = 0.5         # fused GNSS yaw sigma at least this
    pitch_sigma_floor_deg: float = 1.0
    fuse_pitch: bool = True                  # GNSS pitch aids the filter too
    gnss_timeout_s: float = 2.5              # no fixed GNSS yaw for this long: source inertial
    mag_timeout_s: float = 2.5
    history_s: float = 3.0                   # inertial output history for epoch-time hints

    def __post_init__(self):
        check(0.01 <= self.baseline_length_m <= 100.0, "baseline_length_m", "0.01..100 m")
        check(self.constraints in CONSTRAINT_SETS, "constraints", "one of " + ", ".join(CONSTRAINT_SETS))
        check(0.0 < self.dlength_m < self.baseline_length_m, "dlength_m", "0 < dlength_m < baseline_length_m")
        check(0.0 < self.dpitch_deg <= 90.0, "dpitch_deg", "0 < dpitch_deg <= 90 deg")
        check(0.0 < self.dyaw_deg <= 90.0, "dyaw_deg", "0 < dyaw_deg <= 90 deg")
        check(0.0 <= self.widen_sigma <= 10.0, "widen_sigma", "0..10")
        check(0.0 < self.max_window_sigma_deg <= 180.0, "max_window_sigma_deg", "0..180 deg")
        check(isinstance(self.min_dd, int) and 3 <= self.min_dd <= 30, "min_dd", "an integer in 3..30")
        check(isinstance(self.max_nodes, int) and 1000 <= self.max_nodes <= 100_000_000, "max_nodes",
              "an integer in 1000..1e8")
        check(1.0 <= self.ratio_min <= 1000.0, "ratio_min", "a ratio in 1..1000")
        for k in ("alpha_fix", "alpha_residual"):
            check(1e-12 <= getattr(self, k) <= 0.5, k, "a probability in 1e-12..0.5")
        check(0.0 < self.length_tol <= 0.5, "length_tol", "a fraction in (0, 0.5]")
        check(0.0 < self.yaw_gate_deg <= 180.0, "yaw_gate_deg", "0..180 deg")
        check(0.0 < self.pitch_gate_deg <= 90.0, "pitch_gate_deg", "0..90 deg")
        check(1.0 <= self.gate_sigma <= 100.0, "gate_sigma", "1..100")
        check(0.0 <= self.gnss_latency_s < 1.0, "gnss_latency_s", "0..1 s")
        for k in ("yaw_sigma_floor_deg", "pitch_sigma_floor_deg"):
            check(0.0 < getattr(self, k) <= 45.0, k, "0..45 deg")
        for k in ("gnss_timeout_s", "mag_timeout_s"):
            check(0.0 < getattr(self, k) <= 600.0, k, "0..600 s")
        check(0.1 <= self.history_s <= 60.0, "history_s", "0.1..60 s")


@dataclass(frozen=True)
class AttitudeHint:
    """The inertial estimate at a GNSS epoch's measurement instant (NaN: not available)."""

    t_ns: int                      # host monotonic time of the measurement
    yaw_rad: float = math.nan
    sigma_yaw_rad: float = math.nan
    pitch_rad: float = math.nan
    sigma_pitch_rad: float = math.nan
    gnss_aided: bool = False       # the inertial yaw was GNSS-aided recently: tight attitude gate


@dataclass
class FixEvent:
    """The outcome of one GNSS epoch (the ``compass/<id>/fix`` payload, :meth:`payload`)."""

    t_ns: int                                # measurement time on the host clock (-1: unknown)
    week: int
    t_gps_s: float                           # GPS time of week of the measurement
    state: str = "none"                      # none | float | fixed
    accepted: bool = False                   # the acceptance rule accepted a search this epoch
    n_sats: int = 0
    ref_prn: int | None = None
    constraints: str = ""                    # the windows active in this epoch's search
    windows: dict = field(default_factory=dict)
    ratio: float = math.nan                  # s_2 / s_1 of the search
    sqnorm: float = math.nan                 # s_1 (squared norm of the best candidate)
    nodes: int = 0                           # candidates visited (search tree nodes)
    search_status: str = ""                  # ok | budget | none | error
    baseline_enu_m: tuple = (math.nan, math.nan, math.nan)
    length_m: float = math.nan
    sigma_length_m: float = math.nan
    yaw_rad: float = math.nan
    sigma_yaw_rad: float = math.nan
    pitch_rad: float = math.nan
    sigma_pitch_rad: float = math.nan
    n_fixed: int = 0                         # DDs with an integer in the fixed solution
    chi2: float = math.nan                   # residual chi-square of the fixed solution
    refixed: tuple = ()                      # PRNs fixed again from the known baseline this epoch
    dropped: tuple = ()                      # PRNs whose integer was dropped (slip, residual)
    integrity: list = field(default_factory=list)    # (flag, reason) of failed checks
    reason: str = ""                         # why not fixed (when state != fixed)
    search_s: float = math.nan               # since the current search started (0 = first epoch)
    fixed_s: float = math.nan                # since the current fix was accepted
    candidate: tuple = ()                    # the fixed integers, order of prns
    prns: tuple = ()
    position: tuple | None = None            # (lat_rad, lon_rad, h_m) of the master antenna

    @property
    def fixed(self) -> bool:
        return self.state == "fixed"

    def payload(self) -> dict:
        """JSON-ready dict, units in the names, angles in degrees, None for unknown values."""
        def f(x, nd=6):
            return None if x is None or not math.isfinite(x) else round(float(x), nd)

        yaw = f(math.degrees(self.yaw_rad) if math.isfinite(self.yaw_rad) else math.nan, 4)
        yaw = None if yaw is None else yaw % 360.0          # after rounding: 359.99999 -> 0.0, not 360.0
        return {
            "t_mono_ns": self.t_ns, "week": self.week, "t_gps_s": f(self.t_gps_s, 4),
            "state": self.state, "accepted": self.accepted, "satellites": self.n_sats,
            "ref_prn": self.ref_prn, "prns": list(self.prns), "constraints": self.constraints,
            "windows": self.windows, "ratio": f(self.ratio, 3), "sqnorm": f(self.sqnorm, 3),
            "candidates_visited": self.nodes, "search_status": self.search_status,
            "baseline_enu_m": [f(x) for x in self.baseline_enu_m], "baseline_length_m": f(self.length_m),
            "sigma_baseline_length_m": f(self.sigma_length_m),
            "yaw_deg": yaw, "sigma_yaw_deg": f(math.degrees(self.sigma_yaw_rad), 4),
            "pitch_deg": f(math.degrees(self.pitch_rad), 4), "sigma_pitch_deg": f(math.degrees(self.sigma_pitch_rad), 4),
            "fixed_dd": self.n_fixed, "residual_chi2": f(self.chi2, 3),
            "refixed_prns": list(self.refixed), "dropped_prns": list(self.dropped),
            "integrity_ok": not self.integrity,
            "integrity": [{"flag": k, "reason": r} for k, r in self.integrity],
            "reason": self.reason, "search_s": f(self.search_s, 3), "fixed_s": f(self.fixed_s, 3),
        }


# ---- search windows ----------------------------------------------------------------------------

@dataclass(frozen=True)
class Windows:
    kwargs: dict                 # keyword arguments of constrained_search
    label: str                   # the active set, e.g. "length+pitch+yaw" or "length"
    info: dict                   # JSON-ready description (degrees)


def search_windows(p: FusionParams, constraints: str, hint: AttitudeHint | None) -> Windows:
    """The constraint windows of one search: the configured set, reduced to what the inertial
    estimate supports (an unknown angle or one whose sigma exceeds ``max_window_sigma_deg``
    leaves its window out)."""
    kw: dict = {}
    names: list[str] = []
    info: dict = {}
    if constraints == "none":
        return Windows(kw, "none", info)
    kw.update(length_m=p.baseline_length_m, dlength_m=p.dlength_m)                # eqs. (3), (4)
    names.append("length")
    info.update(length_m=p.baseline_length_m, dlength_m=p.dlength_m)
    max_sig = p.max_window_sigma_deg * DEG
    for ang, tol_deg, cap in (("pitch", p.dpitch_deg, math.pi / 2), ("yaw", p.dyaw_deg, math.pi / 2)):
        if ang not in constraints or hint is None:
            continue
        x, s = getattr(hint, f"{ang}_rad"), getattr(hint, f"sigma_{ang}_rad")
        if not math.isfinite(x) or not (s <= max_sig):
            continue
        tol = min(tol_deg * DEG + p.widen_sigma * (s if math.isfinite(s) else 0.0), cap)
        kw[f"{ang}_rad"], kw[f"d{ang}_rad"] = x, tol                                 # eqs. (5)-(13)
        names.append(ang)
        info[f"{ang}0_deg"] = round(math.degrees(x) % 360.0 if ang == "yaw" else math.degrees(x), 3)
        info[f"d{ang}_deg"] = round(math.degrees(tol), 3)
    return Windows(kw, "+".join(names), info)


# ---- the GNSS fixer (one float filter and its integers) ------------------------------------------

def _subset(dd: DdEpoch, idx) -> DdEpoch:
    """The DdEpoch restricted to rows ``idx`` (for the fixed solution of part of the DDs)."""
    idx = list(idx)
    return dataclasses.replace(
        dd, prns=tuple(dd.prns[i] for i in idx), phase_cyc=dd.phase_cyc[idx], code_m=dd.code_m[idx],
        h_cyc_per_m=dd.h_cyc_per_m[idx], cov_phase_cyc2=dd.cov_phase_cyc2[np.ix_(idx, idx)],
        cov_code_m2=dd.cov_code_m2[np.ix_(idx, idx)], slip=dd.slip[idx], el_rad=dd.el_rad[idx],
        az_rad=dd.az_rad[idx], los_enu=dd.los_enu[idx])


DIFFUSE_PRIOR_LENGTHS = 100.0


def _float_params(fp: FloatFilterParams, length_m: float, constraints: str) -> FloatFilterParams:
    """The float filter of a constraint set. Its baseline prior ``0 +- l`` per axis is itself
    knowledge of the length, so without constraints (the paper's original LAMBDA) the prior is
    diffuse (``DIFFUSE_PRIOR_LENGTHS`` l per axis) while the motion noise stays ``2 l`` per
    second (eq. 23: the platform only rotates)."""
    if constraints != "none":
        return dataclasses.replace(fp, baseline_length_m=length_m)
    k = min(DIFFUSE_PRIOR_LENGTHS, 100.0 / length_m)          # FloatFilterParams allows l <= 100 m
    return dataclasses.replace(fp, baseline_length_m=k * length_m, motion_lengths_per_s=fp.motion_lengths_per_s / k)


class GnssFixer:
    """Float filter + Extended LAMBDA + fixed-ambiguity tracking with integrity (module docstring).

    ``update(dd, hint) -> FixEvent`` once per DD epoch, in time order. ``constraints`` overrides
    ``params.constraints`` (``compass ttff`` runs one fixer per set)."""

    def __init__(self, params: FusionParams = FusionParams(),
                 float_params: FloatFilterParams = FloatFilterParams(), constraints: str | None = None):
        self.p = params
        self.constraints = constraints or params.constraints
        if self.constraints not in CONSTRAINT_SETS:
            raise ValueError(f"constraints: expected one of {', '.join(CONSTRAINT_SETS)}, got {constraints!r}")
        self.ff = FloatFilter(_float_params(float_params, params.baseline_length_m, self.constraints))
        self.ints: dict[int, int] = {}          # prn -> N (cycles) relative to self.ref
        self.ref: int | None = None
        self.is_fixed = False
        self.t_search0: float | None = None     # GPS seconds (week * 604800 + t_gps)
        self.t_fixed0: float | None = None
        self.counts: dict[str, int] = {}

    def _count(self, key: str) -> None:
        self.counts[key] = self.counts.get(key, 0) + 1

    # -- per epoch
    def update(self, dd: DdEpoch, hint: AttitudeHint | None = None) -> FixEvent:
        t = dd.week * SECONDS_PER_WEEK + dd.t_gps_s
        ev = FixEvent(hint.t_ns if hint is not None else -1, dd.week, dd.t_gps_s, n_sats=dd.n + 1,
                      ref_prn=dd.ref_prn, prns=dd.prns)
        if self.is_fixed:
            if self._track(dd, hint, t, ev):
                return ev
            self._lose(t)
        return self._search(dd, hint, t, ev)

    def _lose(self, t: float) -> None:
        self.is_fixed = False
        self.ints = {}
        self.ref = None
        self.ff.reset()
        self.t_search0 = t
        self.t_fixed0 = None
        self._count("fix_lost")

    def _float_solution(self, ev: FixEvent) -> None:
        r, c = self.ff.baseline_enu_m, self.ff.cov_rr
        if np.linalg.norm(r) > 0.0:
            ev.baseline_enu_m = tuple(float(x) for x in r)
            ev.length_m, ev.sigma_length_m, ev.yaw_rad, ev.sigma_yaw_rad, ev.pitch_rad, ev.sigma_pitch_rad = \
                baseline_angles(r, c)

    def _fixed_solution(self, ev: FixEvent, fx: FixedBaseline, n_fixed: int, t: float) -> None:
        ev.state = "fixed"
        ev.baseline_enu_m = tuple(float(x) for x in fx.r_enu_m)
        ev.length_m, ev.sigma_length_m = fx.length_m, fx.sigma_length_m
        ev.yaw_rad, ev.sigma_yaw_rad = fx.yaw_rad, fx.sigma_yaw_rad
        ev.pitch_rad, ev.sigma_pitch_rad = fx.pitch_rad, fx.sigma_pitch_rad
        ev.chi2, ev.n_fixed = fx.chi2, n_fixed
        ev.fixed_s = t - self.t_fixed0
        ev.search_s = self.t_fixed0 - self.t_search0

    def _checks(self, fx: FixedBaseline, hint: AttitudeHint | None) -> list[tuple[str, str]]:
        """Length and attitude-gate integrity of a fixed solution (paper: "Integrity Monitoring")."""
        p = self.p
        out = []
        why = check_length(fx.length_m, p.baseline_length_m, p.length_tol)
        if why:
            out.append(("length", why))
        if hint is not None:
            # Against a GNSS-aided inertial estimate the gate is tight; otherwise (first fix,
            # magnetometer or gyro yaw) it is the search window itself.
            yaw_floor = (p.yaw_gate_deg if hint.gnss_aided else
                         max(p.yaw_gate_deg, p.dyaw_deg + p.widen_sigma * math.degrees(hint.sigma_yaw_rad))) * DEG
            pitch_floor = (p.pitch_gate_deg if hint.gnss_aided else max(p.pitch_gate_deg, p.dpitch_deg)) * DEG
            sig_ok = p.max_window_sigma_deg * DEG
            if hint.sigma_yaw_rad <= sig_ok:
                why = check_attitude("yaw", fx.yaw_rad, fx.sigma_yaw_rad, hint.yaw_rad, hint.sigma_yaw_rad,
                                     yaw_floor, p.gate_sigma)
                if why:
                    out.append(("yaw_gate", why))
            if hint.sigma_pitch_rad <= sig_ok:
                why = check_attitude("pitch", fx.pitch_rad, fx.sigma_pitch_rad, hint.pitch_rad,
                                     hint.sigma_pitch_rad, pitch_floor, p.gate_sigma)
                if why:
                    out.append(("pitch_gate", why))
        return out

    def _search(self, dd: DdEpoch, hint: AttitudeHint | None, t: float, ev: FixEvent) -> FixEvent:
        p = self.p
        if self.t_search0 is None:
            self.t_search0 = t
        ev.search_s = t - self.t_search0
        try:
            self.ff.update(dd)                                                        # eqs. (23), (24)
        except np.linalg.LinAlgError:
            self.ff.reset()
            self._count("float_filter_reset")
            ev.reason = "float filter reset (numerical)"
            return ev
        ev.state = "float"
        self._float_solution(ev)
        if dd.n < p.min_dd:
            ev.reason = f"{dd.n + 1} satellites (need {p.min_dd + 1})"
            return ev
        win = search_windows(p, self.constraints, hint)
        ev.constraints, ev.windows = win.label, win.info
        try:
            sel = select_primary(dd.h_cyc_per_m, dd.cov_phase_cyc2)                  # eq. (2)
            res = constrained_search(self.ff.ambiguities_cyc, self.ff.cov_aa, dd.h_cyc_per_m, dd.phase_cyc,
                                     np.array(sel.indices), m=2, max_nodes=p.max_nodes,
                                     dd_phase_cov_cyc2=dd.cov_phase_cyc2, **win.kwargs)
        except (AmbiguityInputError, ValueError, np.linalg.LinAlgError) as e:
            self._count("search_error")
            ev.search_status, ev.reason = "error", f"search: {e}"
            return ev
        ev.nodes = res.nodes
        ev.search_status = {SearchStatus.OK: "ok", SearchStatus.BUDGET: "budget",
                            SearchStatus.NONE: "none"}[res.status]
        ev.sqnorm = float(res.sqnorm[0]) if len(res.sqnorm) else math.nan
        fx = solve_fixed(dd, res.candidates[0]) if len(res.sqnorm) else None           # eqs. (25), (26)
        acc = accept_fix(res.sqnorm, res.status != SearchStatus.BUDGET, fx.chi2 if fx else math.nan,
                         dd.n - 3, p.ratio_min, p.alpha_fix)
        ev.ratio, ev.chi2 = acc.ratio, acc.chi2
        if not acc.accepted:
            ev.reason = acc.reason
            return ev
        cand = res.candidates[0]
        ev.accepted = True
        ev.candidate = tuple(int(x) for x in cand)
        self._count("accepted")
        bad = self._checks(fx, hint)
        if bad:
            ev.integrity.extend(bad)
            ev.reason = "fix rejected: " + "; ".join(r for _, r in bad)
            for k, _ in bad:
                self._count(f"rejected_{k}")
            # the fix is refused; keep the baseline it would have given for inspection
            ev.baseline_enu_m = tuple(float(x) for x in fx.r_enu_m)
            ev.length_m, ev.yaw_rad, ev.pitch_rad = fx.length_m, fx.yaw_rad, fx.pitch_rad
            return ev
        self.is_fixed = True
        self.ints = {q: int(n) for q, n in zip(dd.prns, cand)}
        self.ref = dd.ref_prn
        self.ff.reset_ambiguities()           # "the vector of floating ambiguities is eliminated"
        self.t_fixed0 = t
        self._fixed_solution(ev, fx, dd.n, t)
        return ev

    def _carry(self, dd: DdEpoch, ev: FixEvent) -> str:
        """Bring the integers to this epoch's reference and satellites; a reason if impossible."""
        if dd.ref_prn != self.ref:
            if dd.ref_prn not in self.ints:
                return f"new reference satellite {dd.ref_prn} has no fixed ambiguity"
            n_km = self.ints.pop(dd.ref_prn)
            ints = {q: n - n_km for q, n in self.ints.items()}                          # N_iK = N_iM - N_KM
            ints[self.ref] = -n_km
            self.ints, self.ref = ints, dd.ref_prn
        elif dd.ref_slip:
            return f"reference satellite {dd.ref_prn} slipped"
        present = set(dd.prns)
        slipped = {q for q, s in zip(dd.prns, dd.slip) if s}
        gone = [q for q in self.ints if q not in present or q in slipped]
        for q in gone:
            del self.ints[q]
            self._count("slip_or_lost")
        ev.dropped = tuple(sorted(q for q in gone if q in slipped))
        return ""

    def _solve(self, dd: DdEpoch):
        idx = [i for i, q in enumerate(dd.prns) if q in self.ints]
        sub = _subset(dd, idx)
        return idx, sub, solve_fixed(sub, np.array([self.ints[q] for q in sub.prns], dtype=float))

    def _track(self, dd: DdEpoch, hint: AttitudeHint | None, t: float, ev: FixEvent) -> bool:
        """One epoch with fixed integers; False (reasons in ev) when the fix is lost."""
        p = self.p
        why = self._carry(dd, ev)
        if not why and len(self.ints) < p.min_dd:
            why = f"only {len(self.ints)} fixed ambiguities left (need {p.min_dd})"
        if why:
            ev.integrity.append(("continuity", why))
            return False
        idx, sub, fx = self._solve(dd)
        ok, worst = check_residuals(fx.residuals_cyc, sub.cov_phase_cyc2, sub.h_cyc_per_m, fx.chi2, fx.dof,
                                    p.alpha_residual)
        if not ok:                                  # one suspect: treat as a slip, test again
            q = sub.prns[worst]
            del self.ints[q]
            ev.dropped = tuple(sorted(set(ev.dropped) | {q}))
            self._count("residual_drop")
            if len(self.ints) >= p.min_dd:
                idx, sub, fx = self._solve(dd)
                ok, _ = check_residuals(fx.residuals_cyc, sub.cov_phase_cyc2, sub.h_cyc_per_m, fx.chi2,
                                        fx.dof, p.alpha_residual)
            if not ok:
                ev.integrity.append(("residuals", f"carrier-phase residuals inconsistent (chi2 {fx.chi2:.1f}, "
                                                  f"{fx.dof} dof): slip or wrong fix"))
                self._count("rejected_residuals")
                return False
        bad = self._checks(fx, hint)
        if bad:
            ev.integrity.extend(bad)
            for k, _ in bad:
                self._count(f"rejected_{k}")
            return False
        missing = [i for i, q in enumerate(dd.prns) if q not in self.ints]
        if missing:
            got = self._refix(dd, idx, missing)
            if got:
                ev.refixed = tuple(sorted(got))
                idx, sub, fx = self._solve(dd)
        ev.candidate = tuple(self.ints.get(q, 0) for q in dd.prns)
        self._fixed_solution(ev, fx, len(idx), t)
        return True

    def _refix(self, dd: DdEpoch, known: list[int], missing: list[int]) -> list[int]:
        """Integers of ``missing`` DDs from the baseline of the ``known`` (held) ones; the PRNs fixed."""
        h, c = dd.h_cyc_per_m, dd.cov_phase_cyc2
        ck, hk = c[np.ix_(known, known)], h[known]
        w = np.linalg.solve(ck, hk)                                # C_k^-1 H_k
        k_mat = np.linalg.solve(hk.T @ w, w.T)                     # r = K (phi_k - N_k), eq. (26)
        n_k = np.array([self.ints[dd.prns[i]] for i in known], dtype=float)
        r = k_mat @ (dd.phase_cyc[known] - n_k)
        a_hat = dd.phase_cyc[missing] - h[missing] @ r             # eq. (25) solved for N_m
        a_mat = np.zeros((len(missing), dd.n))
        a_mat[:, missing] = np.eye(len(missing))
        a_mat[:, known] = -h[missing] @ k_mat
        q = a_mat @ c @ a_mat.T
        q = 0.5 * (q + q.T)
        try:
            cands, s = lambda_search(a_hat, q, m=2, max_nodes=self.p.max_nodes)
        except (AmbiguityInputError, SearchBudgetExhausted):
            self._count("refix_error")
            return []
        acc = accept_fix(s, True, float(s[0]), len(missing), self.p.ratio_min, self.p.alpha_fix)
        if not acc.accepted:
            self._count("refix_refused")
            return []
        got = []
        for i, n in zip(missing, cands[0]):
            self.ints[dd.prns[i]] = int(n)
            got.append(dd.prns[i])
        self._count("refixed")
        return got


# ---- GNSS front end: ephemerides, epoch pairing, double differences -----------------------------

class GnssFrontEnd:
    """Ephemerides and both receivers' epochs in; (epoch_a, dd or None, hint) per matched pair out.

    Epochs of a (master) and b (slave) are matched by time tag within ``max_tag_offset_s``
    (whichever arrives first waits, at most ``max_wait_s`` of GPS time); a DdEpoch of None comes
    with the builder's reason in ``builder.last_reason``."""

    def __init__(self, dd_params: DdParams = DdParams(), max_wait_s: float = 3.0):
        self.store = EphemerisStore()
        self.builder = DdBuilder(self.store, dd_params)
        self.max_wait_s = max_wait_s
        self._pending: dict[str, list] = {"a": [], "b": []}
        self.counters = {"epochs_a": 0, "epochs_b": 0, "paired": 0, "unpaired": 0, "ephemerides": 0,
                         "foreign": 0, "other_frames": 0}

    @staticmethod
    def _t(e: GnssEpoch) -> float:
        return e.gps_week * SECONDS_PER_WEEK + e.tow_s

    def on_frame(self, frame, hint: AttitudeHint | None = None) -> list:
        c = self.counters
        if isinstance(frame, GpsEphemeris):
            c["ephemerides"] += self.store.add(frame)
            return []
        if isinstance(frame, KlobucharIono):
            self.store.iono = frame
            return []
        if not isinstance(frame, GnssEpoch):
            c["other_frames"] += 1
            return []
        rid = frame.receiver_id
        if rid not in ("a", "b"):
            c["foreign"] += 1
            return []
        c[f"epochs_{rid}"] += 1
        other = "b" if rid == "a" else "a"
        t = self._t(frame)
        tol = self.builder.params.max_tag_offset_s
        for j, (e2, h2) in enumerate(self._pending[other]):
            if abs(self._t(e2) - t) <= tol:
                del self._pending[other][j]
                ea, eb, h = (frame, e2, hint) if rid == "a" else (e2, frame, h2)
                self._purge(t)
                c["paired"] += 1
                return [(ea, self.builder.build(ea, eb), h)]
        self._pending[rid].append((frame, hint))
        self._purge(t)
        return []

    def _purge(self, t_now: float) -> None:
        for rid, lst in self._pending.items():
            keep = [(e, h) for e, h in lst if t_now - self._t(e) <= self.max_wait_s]
            self.counters["unpaired"] += len(lst) - len(keep)
            self._pending[rid] = keep


class GnssEngine:
    """The fixer side: front end + one :class:`GnssFixer`; ``on_frame`` -> list of FixEvent."""

    def __init__(self, params: FusionParams = FusionParams(), dd_params: DdParams = DdParams(),
                 float_params: FloatFilterParams = FloatFilterParams()):
        self.params = params
        self.front = GnssFrontEnd(dd_params)
        self.fixer = GnssFixer(params, float_params)
        self.last_event: FixEvent | None = None
        self.integrity_events: deque = deque(maxlen=8)      # (t_gps_s, flag, reason)
        self.counters = {"epochs": 0, "fixed_epochs": 0, "float_epochs": 0, "no_solution": 0}

    def on_frame(self, frame, t_rx_ns: int = 0, hint: AttitudeHint | None = None) -> list[FixEvent]:
        out = []
        for ea, dd, h in self.front.on_frame(frame, hint):
            self.counters["epochs"] += 1
            if dd is None:
                ev = FixEvent(h.t_ns if h is not None else -1, ea.gps_week, ea.tow_s,
                              reason=f"no double differences: {self.front.builder.last_reason}")
                self.counters["no_solution"] += 1
            else:
                ev = self.fixer.update(dd, h)
                ev.position = (dd.lat_rad, dd.lon_rad, float(ecef_to_geodetic(dd.master_ecef_m)[2]))
                self.counters["fixed_epochs" if ev.fixed else "float_epochs"] += 1
                for flag, why in ev.integrity:
                    self.integrity_events.append((round(ev.t_gps_s, 3), flag, why))
            self.last_event = ev
            out.append(ev)
        return out

    def status(self) -> dict:
        ev = self.last_event
        return {"state": ev.state if ev is not None else "none",
                "satellites": ev.n_sats if ev is not None else 0,
                "epochs": dict(self.counters), "front_end": dict(self.front.counters),
                "dd_rejected": dict(self.front.builder.rejected),
                "fixer": dict(self.fixer.counts),
                "integrity_events": [{"t_gps_s": t, "flag": f, "reason": r} for t, f, r in list(self.integrity_events)]}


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


_EPH_FIELDS = tuple(f.name for f in dataclasses.fields(GpsEphemeris) if f.name != "t_rx_ns")
_EPH_INT_FIELDS = frozenset(f.name for f in dataclasses.fields(GpsEphemeris) if f.type in (int, "int"))


def _eph_dict_ok(d) -> bool:
    """A saved ephemeris: exactly the GpsEphemeris fields (no t_rx_ns), finite numbers, ints where int."""
    if not isinstance(d, dict) or set(d) != set(_EPH_FIELDS):
        return False
    for k, v in d.items():
        if isinstance(v, bool) or not isinstance(v, int if k in _EPH_INT_FIELDS else (int, float)):
            return False
        if not math.isfinite(v):
            return False
    return True


def gps_datetime(week: int, tow_s: float) -> _dt.datetime:
    return _GPS_EPOCH + _dt.timedelta(seconds=week * SECONDS_PER_WEEK + tow_s)


class Fusion:
    """Estimator (``core.estimator`` protocol): inertial filter + GNSS compass (module docstring).

    ``attitude`` is a ``core.attitude.AttitudeFilter``; ``link`` has ``submit(frame, t_rx_ns,
    hint)`` and ``poll() -> [FixEvent]`` (:class:`SyncLink` around a :class:`GnssEngine`, the
    daemon's ring link, or a collector); None: inertial only. ``on_fix`` is called with every
    FixEvent the attitude side receives (``compass ttff``, tests)."""

    def __init__(self, params: FusionParams, attitude, link=None, on_fix=None, switch=None):
        from core.aiding_switch import AidingSwitch   # here: importing the filter compiles its kernels
        from core.attitude import FUSE_YAW
        from core.magcal import MagCalibration
        self.p = params
        self.switch = switch if switch is not None else AidingSwitch(MagCalibration())
        self.wmm = None                              # core.wmm.LocalField once a position is known
        self.att = attitude
        self.link = link
        self.on_fix = on_fix
        self._fuse_yaw_bit = FUSE_YAW
        n = max(16, int(params.history_s * 400))
        self._h_t = np.full(n, -1, dtype=np.int64)
        self._h = np.full((n, 4), np.nan)           # yaw, sigma_yaw, pitch, sigma_pitch
        self._h_n = 0
        self._acc = None
        self._offsets: deque = deque(maxlen=64)     # t_rx_ns - t_gps_ns of receiver a's epochs
        self.t_last_fixed_ns: int | None = None     # measurement time of the last fused fixed yaw
        self.last_fix: FixEvent | None = None
        self.mag_reference_set = False
        self.counters = {"gnss_fused": 0, "gnss_refused": 0, "fix_events": 0, "hints": 0,
                         "ephemerides_restored": 0, "ephemerides_restored_stale": 0}
        # the broadcast ephemerides seen (this thread's copy of what the engine gets), for the
        # state file; the ones restored from it wait for the first epoch (fit interval check)
        self._ephemerides = EphemerisStore(keep_per_prn=2)
        self._restored_ephemerides: list[GpsEphemeris] = []
        self._out = None
        self._rate_rps = np.full(3, np.nan)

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
        out = self.att.step(t_ns, rec["rate_rps"], self._acc)      # magnetometer: via the switch
        self._acc = None
        if out["t_ns"] < 0:
            return
        i = self._h_n % len(self._h_t)
        self._h_t[i] = out["t_ns"]
        self._h[i] = (out["yaw_rad"], out["sigma_yaw_rad"], out["pitch_rad"], out["sigma_pitch_rad"])
        self._h_n += 1
        self._out = out
        self._rate_rps = rec["rate_rps"] - out["gyro_bias_rps"]     # bias-corrected body rate

    def on_gnss(self, frame, t_rx_ns: int) -> None:
        if self.link is None:
            return
        if isinstance(frame, GpsEphemeris):
            self._ephemerides.add(frame)
        elif self._restored_ephemerides and isinstance(frame, GnssEpoch):
            self._submit_restored(frame, t_rx_ns)
        hint = None
        if isinstance(frame, GnssEpoch) and frame.receiver_id == "a":
            hint = self.hint_at(self.measurement_time_ns(frame, t_rx_ns))
            self.counters["hints"] += 1
        self.link.submit(frame, t_rx_ns, hint)

    def output(self) -> dict | None:
        o = self._out
        if o is None:
            return None
        t = int(o["t_ns"])

        def deg(x, nd=4):
            return round(math.degrees(float(x)), nd) if math.isfinite(x) else None

        pay = {"yaw_deg": round(math.degrees(float(o["yaw_rad"])), 4) % 360.0, "pitch_deg": deg(o["pitch_rad"]),
               "sigma_yaw_deg": deg(self.switch.published_sigma(float(o["sigma_yaw_rad"]))),
               "sigma_pitch_deg": deg(o["sigma_pitch_rad"]),
               "source": self.source(t)}
        if math.isfinite(o["roll_rad"]):
            pay["roll_deg"] = deg(o["roll_rad"])
            pay["sigma_roll_deg"] = deg(o["sigma_roll_rad"])
        # Euler kinematics: yaw rate = (q sin(roll) + r cos(roll)) / cos(pitch); needs no x gyro.
        # An absent y gyro (yaw_only set-up, roll and pitch ~ 0) contributes nothing.
        q, r = (0.0 if not math.isfinite(v) else float(v) for v in self._rate_rps[1:3])
        roll = float(o["roll_rad"]) if math.isfinite(o["roll_rad"]) else 0.0
        pitch = float(o["pitch_rad"]) if math.isfinite(o["pitch_rad"]) else 0.0
        if math.isfinite(self._rate_rps[2]) and abs(pitch) < math.radians(85.0):
            pay["yaw_rate_dps"] = round(math.degrees((q * math.sin(roll) + r * math.cos(roll)) / math.cos(pitch)), 4)
        pay["gyro_bias_dps"] = [deg(b) for b in o["gyro_bias_rps"]]
        return pay

    # -- time and hints
    def measurement_time_ns(self, epoch: GnssEpoch, t_rx_ns: int) -> int:
        """Host time of an epoch's measurement: lower envelope of read time minus tag, minus
        the configured output latency."""
        t_gps_ns = round((epoch.gps_week * SECONDS_PER_WEEK + epoch.tow_s) * 1e9)
        self._offsets.append(t_rx_ns - t_gps_ns)
        return t_gps_ns + min(self._offsets) - round(self.p.gnss_latency_s * 1e9)

    def hint_at(self, t_ns: int) -> AttitudeHint:
        """The inertial estimate at the last output at or before ``t_ns`` (from the history)."""
        n = min(self._h_n, len(self._h_t))
        if n == 0:
            return AttitudeHint(t_ns)
        order = (np.arange(self._h_n - n, self._h_n)) % len(self._h_t)
        ts = self._h_t[order]
        j = int(np.searchsorted(ts, t_ns, side="right")) - 1
        if j < 0:
            return AttitudeHint(t_ns)
        y, sy, pt, sp = self._h[order[j]]
        aided = self.t_last_fixed_ns is not None and t_ns - self.t_last_fixed_ns <= self.p.gnss_timeout_s * 1e9
        return AttitudeHint(t_ns, float(y), float(sy), float(pt), float(sp), aided)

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
        if self.switch.fuse_status & self._fuse_yaw_bit:
            self.counters["gnss_fused"] += 1
            self.t_last_fixed_ns = ev.t_ns if self.t_last_fixed_ns is None else max(self.t_last_fixed_ns, ev.t_ns)
        else:
            self.counters["gnss_refused"] += 1

    def _on_fix_event(self, ev: FixEvent) -> None:
        self.counters["fix_events"] += 1
        self.last_fix = ev
        if not self.mag_reference_set and ev.position is not None:
            self._set_mag_reference(ev)
        self._gnss_yaw_aiding(ev)
        if self.on_fix is not None:
            self.on_fix(ev)

    def _set_mag_reference(self, ev: FixEvent) -> None:
        from core.wmm import local_field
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
        most two per PRN), GpsEphemeris fields without ``t_rx_ns``, so that a restart within
        their fit interval has orbits at its first epoch instead of after 18-30 s of subframes."""
        store = self._ephemerides
        ephs = [e for prn in store.prns() for e in store.all(prn)] + self._restored_ephemerides
        state = self.switch.persistent_state(self.att)
        state["ephemerides"] = [{k: getattr(e, k) for k in _EPH_FIELDS} for e in ephs]
        return state

    def restore_persistent_state(self, state: dict) -> str:
        """Restore the switch's state; the saved ephemerides are kept until the first GNSS
        epoch and handed to the engine only if their fit interval covers its time."""
        why = [self.switch.restore_persistent_state(self.att, state)]
        saved = state.get("ephemerides", []) if isinstance(state, dict) else []
        saved = saved if isinstance(saved, list) else [None]
        self._restored_ephemerides = [GpsEphemeris(**d) for d in saved if _eph_dict_ok(d)]
        bad = len(saved) - len(self._restored_ephemerides)
        if bad:
            why.append(f"{bad} saved ephemerides ignored (bad fields)")
        return "; ".join(w for w in why if w)

    def _submit_restored(self, epoch: GnssEpoch, t_rx_ns: int) -> None:
        for e in self._restored_ephemerides:
            dt = abs((epoch.gps_week - e.week) * SECONDS_PER_WEEK + epoch.tow_s - e.toe_s)
            if dt <= fit_half_window_s(e):
                self._ephemerides.add(e)
                self.link.submit(e, t_rx_ns, None)
                self.counters["ephemerides_restored"] += 1
            else:
                self.counters["ephemerides_restored_stale"] += 1
        self._restored_ephemerides = []

    def status(self) -> dict:
        out = {"counters": dict(self.counters), "mag_reference": self.mag_reference_set,
               "aiding": self.switch.status(), "attitude": self.att.counters()}
        ev = self.last_fix
        if ev is not None:
            out["last_fix"] = {"state": ev.state, "t_gps_s": round(ev.t_gps_s, 3), "satellites": ev.n_sats,
                               "integrity_ok": not ev.integrity, "reason": ev.reason}
        engine = getattr(self.link, "engine", None)
        if engine is not None:
            out["gnss"] = engine.status()
        return out
