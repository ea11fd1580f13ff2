"""The records the GNSS fixer exchanges with the attitude side: :class:`AttitudeHint` in (the
inertial estimate at an epoch's measurement instant: the centre of the search windows and the
reference of the attitude gate), :class:`FixEvent` out (the outcome of one epoch), and
:class:`IntegrityEvent` (one failed check, kept by the engine for the status). SI units and
radians; the service builds the JSON payloads from them (``service.payloads``)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

__all__ = ["AttitudeHint", "FixEvent", "IntegrityEvent"]


@dataclass(frozen=True)
class AttitudeHint:
    """The inertial estimate at a GNSS epoch's measurement instant (NaN: not available)."""

    t_ns: int                      # host monotonic time of the measurement
    yaw_rad: float = math.nan
    sigma_yaw_rad: float = math.nan
    pitch_rad: float = math.nan
    sigma_pitch_rad: float = math.nan
    gnss_aided: bool = False       # the inertial yaw was GNSS-aided recently (it follows the fix)
    gyro_yaw_rad: float = math.nan  # the gyro's yaw, integrated without aiding (unwrapped): its
    #                                changes between epochs check the GNSS yaw's


@dataclass
class FixEvent:
    """The outcome of one GNSS epoch (published as ``compass/<id>/fix``, docs/protocol.md)."""

    t_ns: int                                # measurement time on the host clock (-1: unknown)
    week: int
    t_gps_s: float                           # GPS time of week of the measurement
    state: str = "none"                      # none | float | fixed
    accepted: bool = False                   # the acceptance rule accepted a search this epoch
    n_sats: int = 0                          # satellites in the DDs (references included)
    refs: dict = field(default_factory=dict)             # group ("G", "E", "C", "J", "GEJ") -> reference sv
    satellites_by_system: dict = field(default_factory=dict)   # system letter -> satellites in the DDs
    tracked_by_system: dict = field(default_factory=dict)      # system letter -> tracked by both (GLONASS too)
    constraints: str = ""                    # the windows active in this epoch's search
    windows: dict = field(default_factory=dict)      # their centres and half-widths (m, rad)
    ratio: float = math.nan                  # s_2 / s_1 of the search (reported, not tested)
    p_fail: float = math.nan                 # failure probability of the chosen vector (core.gnss.fail_prob)
    p_window: float = math.nan               # of which: the length shell keeps the truth out
    p_ils: float = math.nan                  # 1 - bootstrapped success rate of the float (strength)
    prior_conflict: str = ""                 # the chosen vector disagrees with an attitude prior
    inertial_fault: str = ""                 # a held, validated fix disagrees with the gyro/inertial
    sqnorm: float = math.nan                 # s_1 (squared norm of the best candidate)
    runner_up: tuple = ()                    # the search's best other integer vector (DD order):
    #                                          what a wrong fix would most likely have been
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
    refixed: tuple = ()                      # satellites fixed again from the known baseline this epoch
    dropped: tuple = ()                      # satellites whose integer was dropped (slip, residual)
    integrity: list = field(default_factory=list)    # (flag, reason) of failed checks
    reason: str = ""                         # why not fixed (when state != fixed)
    search_s: float = math.nan               # since the current search started (0 = first epoch)
    fixed_s: float = math.nan                # since the current fix was accepted
    candidate: tuple = ()                    # the fixed integers, order of svs
    svs: tuple = ()                          # the DD rows' satellites ("E11"), references excluded
    position: tuple | None = None            # (lat_rad, lon_rad, h_m) of the master antenna

    @property
    def fixed(self) -> bool:
        return self.state == "fixed"


@dataclass(frozen=True)
class IntegrityEvent:
    """One failed integrity check of an epoch (``FixEvent.integrity``), with the epoch's time."""

    week: int
    t_gps_s: float
    flag: str                                # length | yaw_gate | pitch_gate | residuals |
    #                                          residual_window | increment | continuity
    reason: str
