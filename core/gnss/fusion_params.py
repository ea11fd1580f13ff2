"""``FusionParams``: the ``[fusion]`` section of the configuration, degrees at this edge.

The GNSS compass's tunables (the constraint windows of the search, the acceptance rule, the
integrity checks after a fix: read by ``core.gnss.fixer`` and ``core.gnss.search_windows``) and
how its results aid the inertial filter (``gnss_latency_s`` to ``history_s``: read by
``core.fusion.Fusion``). One dataclass for one TOML section; it sits here, below both readers,
because the fixer is built from it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from core.params import check

__all__ = ["CONSTRAINT_SETS", "FusionParams"]

CONSTRAINT_SETS = ("none", "length", "length+pitch", "length+pitch+yaw")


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
