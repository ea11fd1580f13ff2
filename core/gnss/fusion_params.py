"""``FusionParams``: the ``[fusion]`` section of the configuration, degrees at this edge.

The GNSS compass's tunables (the length shell and attitude priors of the search, the acceptance
rule, the integrity checks after a fix: read by ``core.gnss.fixer`` and ``core.gnss.search_windows``)
and how its results aid the inertial filter (``gnss_latency_s`` to ``history_s``: read by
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
    # the search (core.gnss.search_windows, core.gnss.fail_prob): the length shell is the only
    # hard window; the inertial pitch and yaw enter as Gaussian priors with their own sigmas
    dlength_m: float = 0.05                  # least half-width of the length shell (paper Table 2);
    #                                          widened to the share of max_fail_prob below
    length_sigma_m: float = 0.005            # how well the configured length is known (prior)
    max_prior_sigma_deg: float = 60.0        # an inertial angle with a larger sigma is no prior
    widen_after_epochs: int = 5              # a run of searches with nothing acceptable doubles the
    drop_after_epochs: int = 20              # priors' sigmas every this many epochs, then drops them
    min_dd: int = 4                          # double differences needed to search (5 satellites)
    max_nodes: int = 200_000                 # node budget per search (exhaustion: no fix)
    # acceptance (core.integrity.accept_fix), one rule for every constraint set
    max_fail_prob: float = 1e-4              # a fix is accepted only with p_fail at most this
    shell_share: float = 0.1                 # of which the length shell may keep the truth out
    alpha_fix: float = 1e-3                  # absolute test: phase residual chi-square of the chosen
    # integrity after a fix
    length_tol: float = 0.10                 # paper: 10 % of the configured length
    gate_sigma: float = 5.0                  # attitude and yaw-increment gates, combined sigmas
    alpha_residual: float = 1e-4             # carrier-phase residual chi-square tests
    residual_window_epochs: int = 30         # sliding window of the residual test (core.gnss.fix_monitor)
    # aiding of the inertial filter and the published source
    gnss_latency_s: float = 0.05             # receiver measurement -> epoch fully read by the
    #                                          host, at least (output latency + serialisation)
    yaw_sigma_floor_deg: float = 0.5         # fused GNSS yaw sigma at least this
    pitch_sigma_floor_deg: float = 1.0
    fuse_pitch: bool = True                  # GNSS pitch aids the filter too
    aided_within_s: float = 2.5              # the inertial estimate counts as GNSS-aided (the hint's
    #                                          gnss_aided) this long after the last fused fixed yaw
    history_s: float = 3.0                   # inertial output history for epoch-time hints

    def __post_init__(self):
        check(0.01 <= self.baseline_length_m <= 100.0, "baseline_length_m", "0.01..100 m")
        check(self.constraints in CONSTRAINT_SETS, "constraints", "one of " + ", ".join(CONSTRAINT_SETS))
        check(0.0 < self.dlength_m < self.baseline_length_m, "dlength_m", "0 < dlength_m < baseline_length_m")
        check(0.0 < self.length_sigma_m < self.baseline_length_m, "length_sigma_m",
              "0 < length_sigma_m < baseline_length_m")
        check(0.0 < self.max_prior_sigma_deg <= 90.0, "max_prior_sigma_deg", "0..90 deg")
        for k in ("widen_after_epochs", "drop_after_epochs"):
            check(isinstance(getattr(self, k), int) and 1 <= getattr(self, k) <= 10_000, k, "an integer in 1..10000")
        check(isinstance(self.min_dd, int) and 3 <= self.min_dd <= 30, "min_dd", "an integer in 3..30")
        check(isinstance(self.max_nodes, int) and 1000 <= self.max_nodes <= 100_000_000, "max_nodes",
              "an integer in 1000..1e8")
        check(1e-12 <= self.max_fail_prob <= 0.5, "max_fail_prob", "a probability in 1e-12..0.5")
        check(0.0 < self.shell_share < 1.0, "shell_share", "a fraction in (0, 1)")
        for k in ("alpha_fix", "alpha_residual"):
            check(1e-12 <= getattr(self, k) <= 0.5, k, "a probability in 1e-12..0.5")
        check(isinstance(self.residual_window_epochs, int) and 1 <= self.residual_window_epochs <= 3600,
              "residual_window_epochs", "an integer in 1..3600")
        check(0.0 < self.length_tol <= 0.5, "length_tol", "a fraction in (0, 0.5]")
        check(1.0 <= self.gate_sigma <= 100.0, "gate_sigma", "1..100")
        check(0.0 <= self.gnss_latency_s < 1.0, "gnss_latency_s", "0..1 s")
        for k in ("yaw_sigma_floor_deg", "pitch_sigma_floor_deg"):
            check(0.0 < getattr(self, k) <= 45.0, k, "0..45 deg")
        check(0.0 < self.aided_within_s <= 600.0, "aided_within_s", "0..600 s")
        check(0.1 <= self.history_s <= 60.0, "history_s", "0.1..60 s")
