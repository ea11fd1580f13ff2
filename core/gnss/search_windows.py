"""What constrains one Extended LAMBDA search (paper eqs. 3-13) and how sure each constraint is.

* **The length shell** ``l +- dl`` (eqs. 3, 4) is the one hard window: the search collects every
  primary triple inside it. It holds the true primary baseline unless the three primaries' phase
  noise (``cov_rp_m2``, the covariance of ``r_p = H_p^-1 (phi_p - N_p)``, eq. 2) and the error of
  the configured length together exceed ``dl``; ``dl`` is the configured ``dlength_m`` widened
  until that probability, ``p_window``, is at most ``shell_share * max_fail_prob``.
* **The inertial pitch and yaw** are Gaussian priors on the baseline each candidate implies
  (``core.gnss.fail_prob.AttitudePrior``), with the inertial filter's own sigmas: a hard window of
  the paper's +-15 / +-30 deg keeps the truth out whenever the inertial angle is off by more,
  and then the best vector inside it is wrong and may look convincing (issue 16); a prior lets
  the phases outvote a wrong inertial angle, and the acceptance sees the conflict
  (``core.gnss.fixer``). An unknown angle, or one whose sigma exceeds ``max_prior_sigma_deg``,
  gives no prior.
* **Widening**: ``widen`` multiplies the priors' sigmas (a run of epochs with nothing acceptable,
  ``core.gnss.fixer``); ``use_attitude=False`` drops them (length only).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from core.gnss.fail_prob import AttitudePrior, normal_quantile, normal_tail
from core.gnss.fix_records import AttitudeHint
from core.gnss.fusion_params import FusionParams

__all__ = ["Windows", "search_windows"]

DEG = math.pi / 180.0


@dataclass(frozen=True)
class Windows:
    kwargs: dict                 # keyword arguments of constrained_search (the length shell, m)
    label: str                   # what constrains the search, e.g. "length+pitch+yaw" or "length"
    prior: AttitudePrior         # the Gaussian priors of the posterior (core.gnss.fail_prob)
    p_window: float              # probability that the length shell keeps the truth out


def _radial_variance(cov_rp_m2: np.ndarray, hint: AttitudeHint | None) -> float:
    """Variance of |r_p| about the truth: along the inertial direction when yaw and pitch are
    known, else along the worst direction (largest eigenvalue)."""
    if hint is not None and math.isfinite(hint.yaw_rad) and math.isfinite(hint.pitch_rad):
        u = np.array([math.sin(hint.yaw_rad) * math.cos(hint.pitch_rad),
                      math.cos(hint.yaw_rad) * math.cos(hint.pitch_rad), math.sin(hint.pitch_rad)])
        return float(u @ cov_rp_m2 @ u)
    return float(np.max(np.linalg.eigvalsh(cov_rp_m2)))


def search_windows(p: FusionParams, constraints: str, hint: AttitudeHint | None, cov_rp_m2,
                   widen: float = 1.0, use_attitude: bool = True) -> Windows:
    """The length shell, the attitude priors and ``p_window`` of one search (module docstring)."""
    if constraints == "none":
        return Windows({}, "none", AttitudePrior(), 0.0)
    l_m = p.baseline_length_m
    sigma = math.sqrt(_radial_variance(np.asarray(cov_rp_m2, dtype=float), hint) + p.length_sigma_m ** 2)
    z = normal_quantile(p.shell_share * p.max_fail_prob)
    dl = min(max(p.dlength_m, z * sigma), 0.95 * l_m)                          # eqs. (3), (4)
    kwargs = {"length_m": l_m, "dlength_m": dl}
    names = ["length"]
    pr = {"length_m": l_m, "sigma_length_m": p.length_sigma_m}
    max_sig = p.max_prior_sigma_deg * DEG
    for ang in ("pitch", "yaw"):
        if not use_attitude or ang not in constraints or hint is None:
            continue
        x, s = getattr(hint, f"{ang}_rad"), getattr(hint, f"sigma_{ang}_rad") * widen
        if not (math.isfinite(x) and 0.0 < s <= max_sig):
            continue
        pr[f"{ang}_rad"], pr[f"sigma_{ang}_rad"] = x, s
        names.append(ang)
    return Windows(kwargs, "+".join(names), AttitudePrior(**pr), normal_tail(dl / sigma))
