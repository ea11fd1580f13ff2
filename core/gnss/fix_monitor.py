"""Wrong-fix detection while the integers are held (paper: "Integrity Monitoring"; issue 16).

Every epoch of a held fix (``core.gnss.fixer.GnssFixer._track``) goes through
:meth:`FixMonitor.epoch` besides the per-epoch checks of ``core.integrity`` (residual
chi-square with one satellite dropped as a slip, baseline length):

* **residuals over a sliding window** -- the chi-square of the fixed solution's carrier-phase
  residuals summed over the last ``residual_window_epochs`` epochs. Multipath makes the epochs'
  residuals correlated over ``correlation_s`` (the float filter's phase correlation time), so
  the window counts as ``W (1 - rho) / (1 + rho)`` independent epochs (at least one),
  ``rho = exp(-dt / correlation_s)``: the sum, scaled to that many epochs, is tested against
  ``chi2_{1-alpha}`` of their degrees of freedom. A wrong integer vector fits the phases worse
  as the satellites move (the paper: "only after several minutes");
* **yaw increments** -- the change of the GNSS yaw since the previous fixed epoch against the
  change of the integrated gyro yaw (``AttitudeHint.gyro_yaw_rad``) over the same interval,
  gate ``gate_sigma`` times their combined sigma (GNSS yaw sigmas, a gyro rate uncertainty of
  ``GYRO_RATE_SIGMA_RPS`` and a scale-factor uncertainty ``GYRO_SCALE_SIGMA``). Held integers
  move with the baseline, so a mismatch while they are unchanged is the gyro's (a glitch, an
  over-range turn): the fix stays and the attitude side is told (``inertial_fault``, it resets
  its yaw to the GNSS one); in an epoch whose integers changed (satellites fixed again) it is
  the fix's, and the fix is dropped;
* **absolute attitude gate** -- only against an inertial estimate that is *not* GNSS-aided
  (an aided one follows the fix it would check): GNSS yaw/pitch against it beyond
  ``gate_sigma`` combined sigmas. A fix accepted without attitude priors was validated
  independently of the inertial estimate, so a disagreement is the inertial's
  (``inertial_fault``); otherwise the fix is dropped.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

from core.gnss.fix_records import AttitudeHint
from core.gnss.fixed_baseline import FixedBaseline
from core.gnss.fusion_params import FusionParams
from core.integrity import check_attitude, chi2_quantile
from core.rotation import wrap_pi

__all__ = ["FixMonitor", "Verdict"]

GYRO_RATE_SIGMA_RPS = math.radians(0.05)   # uncertainty of the bias-corrected gyro yaw rate
GYRO_SCALE_SIGMA = 0.02                     # of the gyro scale factor (MEMS, uncalibrated)


@dataclass
class Verdict:
    failures: list = field(default_factory=list)     # (flag, reason): the fix is not to be used
    inertial_fault: str = ""                         # a validated fix disagrees with the gyro


class FixMonitor:
    """The after-acceptance checks of one held fix (module docstring)."""

    def __init__(self, params: FusionParams, correlation_s: float):
        self.p = params
        self.correlation_s = correlation_s
        self.window: deque = deque()
        self.prev: tuple | None = None         # (t, GNSS yaw, its sigma, gyro yaw)
        self.independent = False

    def start(self, t: float, fx: FixedBaseline, hint: AttitudeHint | None, independent: bool) -> None:
        """A fix was accepted at ``t``; ``independent``: without attitude priors."""
        self.window = deque([(t, fx.chi2, fx.dof)])
        self.independent = independent
        self._remember(t, fx, hint)

    def _remember(self, t: float, fx: FixedBaseline, hint: AttitudeHint | None) -> None:
        g = hint.gyro_yaw_rad if hint is not None else math.nan
        self.prev = (t, fx.yaw_rad, fx.sigma_yaw_rad, g)

    def _residual_window(self, t: float, fx: FixedBaseline) -> str:
        p = self.p
        self.window.append((t, fx.chi2, fx.dof))
        while len(self.window) > p.residual_window_epochs:
            self.window.popleft()
        n = len(self.window)
        dof = sum(d for _, _, d in self.window)
        if n < 2 or dof < 1:
            return ""
        dt = (self.window[-1][0] - self.window[0][0]) / (n - 1)
        rho = math.exp(-dt / self.correlation_s) if self.correlation_s > 0.0 else 0.0
        n_eff = max(1.0, n * (1.0 - rho) / (1.0 + rho))
        scale = n_eff / n
        stat = scale * sum(c for _, c, _ in self.window)
        dof_eff = max(1, round(scale * dof))
        limit = chi2_quantile(1.0 - p.alpha_residual, dof_eff)
        if stat > limit:
            return (f"carrier-phase residuals over the last {n} epochs inconsistent ({stat:.1f} > {limit:.1f}, "
                    f"{n_eff:.1f} independent epochs): wrong fix")
        return ""

    def _increment(self, t: float, fx: FixedBaseline, hint: AttitudeHint | None) -> str:
        if self.prev is None or hint is None:
            return ""
        t0, yaw0, s0, g0 = self.prev
        g1 = hint.gyro_yaw_rad
        if not (math.isfinite(g0) and math.isfinite(g1)):
            return ""
        d_gyro = g1 - g0
        d_gnss = wrap_pi(fx.yaw_rad - yaw0)
        mismatch = wrap_pi(d_gnss - d_gyro)
        sigma = math.sqrt(fx.sigma_yaw_rad ** 2 + s0 ** 2 + (GYRO_RATE_SIGMA_RPS * (t - t0)) ** 2
                          + (GYRO_SCALE_SIGMA * d_gyro) ** 2)
        gate = self.p.gate_sigma * sigma
        if abs(mismatch) > gate:
            return (f"GNSS yaw changed by {math.degrees(d_gnss):+.1f} deg, the gyro by "
                    f"{math.degrees(d_gyro):+.1f} deg in {t - t0:.1f} s (gate {math.degrees(gate):.1f} deg)")
        return ""

    def _absolute(self, fx: FixedBaseline, hint: AttitudeHint | None) -> list:
        if hint is None or hint.gnss_aided:
            return []
        out = []
        max_sig = math.radians(self.p.max_prior_sigma_deg)
        for name in ("yaw", "pitch"):
            s = getattr(hint, f"sigma_{name}_rad")
            if not (s <= max_sig):
                continue
            why = check_attitude(name, getattr(fx, f"{name}_rad"), getattr(fx, f"sigma_{name}_rad"),
                                 getattr(hint, f"{name}_rad"), s, 0.0, self.p.gate_sigma)
            if why:
                out.append((f"{name}_gate", why))
        return out

    def epoch(self, t: float, fx: FixedBaseline, hint: AttitudeHint | None, changed: bool) -> Verdict:
        """One held epoch; ``changed``: integers were added (fixed again) in this epoch."""
        v = Verdict()
        why = self._residual_window(t, fx)
        if why:
            v.failures.append(("residual_window", why))
        why = self._increment(t, fx, hint)
        if why:
            if changed:
                v.failures.append(("increment", why))
            else:
                v.inertial_fault = why
        for flag, why in self._absolute(fx, hint):
            if self.independent:
                v.inertial_fault = v.inertial_fault or why
            else:
                v.failures.append((flag, why))
        self._remember(t, fx, hint)
        return v
