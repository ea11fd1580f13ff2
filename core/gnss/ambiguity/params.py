"""Tunables of the ambiguity search (a configuration section; degrees at this edge)."""

from __future__ import annotations

from dataclasses import dataclass

from core.params import check


@dataclass(frozen=True)
class AmbiguityParams:
    max_nodes: int = 1_000_000                # node budget per search (about 20 ms worst case)
    candidates: int = 2                       # m best vectors returned (>= 2 for a ratio test)
    # Acceptance: ratio s2/s1 at least this. Plain ILS on the RTKLIB scale; the constrained
    # norms are of the best *feasible* vectors, a different scale: 5 measured at <= 0.07 %
    # wrong fixes with 6 satellites (docs/ambiguity.md, analysis/montecarlo_lambda.py).
    ratio_threshold: float = 3.0
    constrained_ratio_threshold: float = 5.0
    dlength_m: float = 0.05                   # paper's tolerances (Table 2)
    dpitch_deg: float = 15.0
    dyaw_deg: float = 30.0

    def __post_init__(self):
        check(isinstance(self.max_nodes, int) and 1000 <= self.max_nodes <= 100_000_000,
              "max_nodes", "an integer in 1000..1e8")
        check(isinstance(self.candidates, int) and 2 <= self.candidates <= 100, "candidates",
              "an integer in 2..100")
        check(1.0 <= self.ratio_threshold <= 1000.0, "ratio_threshold", "a ratio in 1..1000")
        check(1.0 <= self.constrained_ratio_threshold <= 1000.0, "constrained_ratio_threshold",
              "a ratio in 1..1000")
        check(0.0 < self.dlength_m <= 1.0, "dlength_m", "0 < dlength_m <= 1 m")
        check(0.0 < self.dpitch_deg <= 90.0, "dpitch_deg", "0 < dpitch_deg <= 90 deg")
        check(0.0 < self.dyaw_deg <= 180.0, "dyaw_deg", "0 < dyaw_deg <= 180 deg")
