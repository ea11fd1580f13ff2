"""The records the GNSS fixer exchanges with the attitude side: :class:`AttitudeHint` in (the
inertial estimate at an epoch's measurement instant: the centre of the search windows and the
reference of the attitude gate), :class:`FixEvent` out (the outcome of one epoch)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

__all__ = ["AttitudeHint", "FixEvent"]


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
