"""Magnetometer heading and its online calibration against GNSS heading.

The paper's "Model Refinements" ("Online Calibration of the Magnetic Field Sensor"): while the
GNSS compass has a fixed, integrity-checked heading, the difference between the yaw derived from
the magnetometer and the GNSS yaw is accumulated per section of the heading range; the average of
a section is that section's correction (Figure 7; eight sections suffice). During a GNSS outage the
corrected magnetometer yaw aids the inertial filter (Figure 8).

Pipeline (angles in radians, field in microtesla, yaw clockwise from true north)::

    body field --level_field(roll, pitch)--> levelled field --mag_yaw(+ declination)--> raw mag yaw
      [--optional 2-D hard/soft-iron correction of the levelled horizontal field-->]
      --deviation table (step | interp | fourier)--> corrected yaw, sigma

One class, :class:`MagCalibration`, implements all variants behind one interface so that they can
be compared on the same data (``analysis/magcal_compare.py``):

* ``learn(t_s, mag_yaw_rad, ref_yaw_rad, h_level_ut=None) -> bool``: one pair of raw
  magnetometer yaw and reference yaw. The caller calls it only while the GNSS heading is fixed
  and has passed integrity (the reference is the GNSS yaw, or the GNSS-aided filter yaw at the
  magnetometer sample time) and while the magnetometer is not disturbed.
* ``correct(mag_yaw_rad, h_level_ut=None) -> (yaw_rad, sigma_rad)``.
* ``coverage()``, ``section_weights()``, ``to_dict()`` / ``from_dict()``.

Variants (``MagCalParams.mode``, ``MagCalParams.iron``):

* ``step`` -- the paper: piecewise-constant table over ``n_sections`` equal sections of the raw
  magnetometer yaw; a section that was never visited is not corrected.
* ``interp`` -- the same accumulated data, linear interpolation between the sections' nodes,
  circularly (periodic over 0/360 deg). A node sits at the circular mean of the raw yaws that
  entered its section, not at the section centre. Unvisited sections are bridged from the
  nearest visited ones with a sigma that grows with the distance.
* ``fourier`` -- the classic five-coefficient deviation curve
  delta(h) = A + B sin h + C cos h + D sin 2h + E cos 2h (A constant, B/C semicircular = hard
  iron, D/E quadrantal = soft iron; NGA Pub. 226 ch. V), least squares over the same
  per-section moments; fewer terms (A; A, B, C) while the heading coverage is too small.
* ``iron=True`` -- in addition, a 2-D hard/soft-iron ellipse is fitted to the levelled
  horizontal field where the rotation allows (quality gate: heading coverage, condition number,
  axis ratio, residual); the field is mapped back onto a circle and a residual table (in
  ``mode``) keyed on the iron-corrected yaw removes what the ellipse cannot: the rotation between
  sensor and body, declination error, and the remaining deviation. Until the fit passes its gate
  the raw table is used.

No over-weighting of a long static dwell (the issue: "the platform is not static in one section
for long"), two rules applied to every sample before it enters any accumulator:

1. Decimation: a sample is accepted only if the reference yaw changed by at least
   ``min_step_deg`` since the last accepted sample, or ``static_interval_s`` passed. A platform
   at rest contributes one sample per ``static_interval_s`` instead of one per magnetometer
   sample (a static GNSS heading error -- multipath -- is correlated over minutes, so these
   samples are not independent anyway).
2. Per-section cap with fading memory: a section's effective weight never exceeds
   ``section_cap``; once full, older contributions are scaled down by (cap - 1) / cap before a new
   one is added (an exponential forgetting with time constant ``section_cap`` accepted samples).
   A section watched for an hour weighs no more in the five-coefficient and ellipse fits than a
   section swept through a few times, and its own mean follows slow changes.

A robust gate rejects a sample that is more than ``outlier_sigma`` sigmas (and more than
``outlier_min_deg``) away from a well-learned section's mean; ``relearn_after`` consecutive
rejections in one section restart that section (the installation changed).

Everything is deterministic; time comes from the caller.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

from core.mag_iron import N_CONIC, IronModel, fit_ellipse
from core.params import check
from core.rotation import TWO_PI, wrap_2pi, wrap_pi

SCHEMA_VERSION = 1

# Columns of the per-section moment matrix Z = sum z z^T of the deviation table,
# z = [1, sin h, cos h, sin 2h, cos 2h, d]: Z[0,0] is the weight, Z[0,1:3] the sums giving the
# node position, Z[0,5] / Z[5,5] the first / second moments of the deviation d, Z[:5,:5] and
# Z[:5,5] the normal equations of the five-coefficient fit.
_N_BASIS = 5
_D = 5


def level_field(field_b_ut, roll_rad: float, pitch_rad: float) -> np.ndarray:
    """Body-frame field rotated into the levelled frame (yaw not applied), microtesla.

    Inverts eq. (20) for roll and pitch only: with C_b^n = R_z(yaw) R_y(pitch) R_x(roll) (ZYX),
    h_level = R_y(pitch) R_x(roll) h^b = R_z(yaw)^T h^n, i.e. the navigation-frame field seen from
    a platform that is level but still yawed.
    """
    bx, by, bz = (float(v) for v in field_b_ut)
    sr, cr = math.sin(roll_rad), math.cos(roll_rad)
    sp, cp = math.sin(pitch_rad), math.cos(pitch_rad)
    y1 = cr * by - sr * bz                     # R_x(roll)
    z1 = sr * by + cr * bz
    return np.array([cp * bx + sp * z1, y1, -sp * bx + cp * z1])   # R_y(pitch)


def field_dip(h_level_ut) -> float:
    """Dip (inclination) of a levelled field, positive downwards (NED z down), radians."""
    return math.atan2(float(h_level_ut[2]), math.hypot(float(h_level_ut[0]), float(h_level_ut[1])))


def mag_yaw(h_level_ut, declination_rad: float) -> float:
    """Yaw from the levelled field, true north, [0, 2 pi).

    With h^n = H (cos D, sin D, .) (D the declination, east positive) the levelled field is
    R_z(yaw)^T h^n = H (cos(yaw - D), -sin(yaw - D), .), hence yaw = atan2(-y, x) + D.
    """
    return wrap_2pi(math.atan2(-float(h_level_ut[1]), float(h_level_ut[0])) + declination_rad)


@dataclass(frozen=True)
class MagCalParams:
    """Tunables of the magnetometer calibration (TOML section ``[magcal]``)."""

    n_sections: int = 8                 # paper: eight sections suffice
    mode: Literal["step", "interp", "fourier"] = "fourier"
    iron: bool = True                   # also fit a 2-D hard/soft-iron ellipse (where rotation allows)
    min_step_deg: float = 1.0           # decimation: reference yaw change between accepted samples
    static_interval_s: float = 5.0      # decimation: at rest, one sample per this interval
    section_cap: int = 100              # effective samples per section (fading memory beyond)
    min_section_samples: int = 3        # a section counts as covered from this weight on
    sample_sigma_deg: float = 1.5       # prior white noise of (reference - mag yaw), per sample
    uncal_sigma_deg: float = 30.0       # sigma of an uncorrected / unvisited heading
    fourier_max_cond: float = 1.0e4     # condition number limit of the curve fit's normal matrix
    outlier_sigma: float = 5.0          # robust gate on a learned section
    outlier_min_deg: float = 5.0
    relearn_after: int = 20             # consecutive rejections that restart a section
    iron_min_sections: int = 7          # ellipse fit: reference-yaw sections covered (of n_sections)
    iron_max_cond: float = 100.0        # ellipse normal matrix, normalised (circle ~5, 270 deg arc ~17)
    iron_max_axis_ratio: float = 2.0    # major / minor semi-axis
    iron_max_resid: float = 0.05        # RMS algebraic residual (about twice the relative radial error)
    iron_refit_samples: int = 50        # accepted samples between refits
    iron_refit_tol_deg: float = 0.5     # a refit replaces the model if its heading changes more

    def __post_init__(self):
        check(2 <= self.n_sections <= 72, "n_sections", "an integer in 2..72")
        check(self.mode in ("step", "interp", "fourier"), "mode", "one of 'step', 'interp', 'fourier'")
        check(0.0 <= self.min_step_deg <= 45.0, "min_step_deg", "0..45 deg")
        check(self.static_interval_s > 0.0, "static_interval_s", "a positive number of seconds")
        check(self.section_cap >= 2, "section_cap", "an integer >= 2")
        check(1 <= self.min_section_samples <= self.section_cap, "min_section_samples",
              "an integer in 1..section_cap")
        check(self.sample_sigma_deg > 0.0, "sample_sigma_deg", "a positive angle")
        check(self.uncal_sigma_deg > 0.0, "uncal_sigma_deg", "a positive angle")
        check(self.fourier_max_cond > 1.0, "fourier_max_cond", "a number > 1")
        check(self.outlier_sigma > 0.0, "outlier_sigma", "a positive number")
        check(self.outlier_min_deg >= 0.0, "outlier_min_deg", "a non-negative angle")
        check(self.relearn_after >= 1, "relearn_after", "an integer >= 1")
        check(3 <= self.iron_min_sections <= self.n_sections, "iron_min_sections",
              "an integer in 3..n_sections")
        check(self.iron_max_cond > 1.0, "iron_max_cond", "a number > 1")
        check(self.iron_max_axis_ratio >= 1.0, "iron_max_axis_ratio", "a number >= 1")
        check(self.iron_max_resid > 0.0, "iron_max_resid", "a positive number")
        check(self.iron_refit_samples >= 1, "iron_refit_samples", "an integer >= 1")
        check(self.iron_refit_tol_deg >= 0.0, "iron_refit_tol_deg", "a non-negative angle")


def _bracket(pos_rad: np.ndarray, h: float) -> tuple[int, int, float, float, float]:
    """Circular linear interpolation weights between nodes at ``pos_rad`` (any order).

    Returns (i, j, t, f, gap): the node at or before h and the next one going clockwise, the
    weight t of node j, the distance f from node i to h and the gap from i to j (2 pi for a
    single node). Periodic: continuous across 0/360 deg by construction.
    """
    hh = wrap_2pi(h)
    back = (hh - pos_rad) % TWO_PI                  # how far each node lies before h
    i = int(np.argmin(back))
    if pos_rad.size == 1:
        return i, i, 0.0, float(back[i]), TWO_PI
    ahead = (pos_rad - pos_rad[i]) % TWO_PI
    ahead[i] = TWO_PI
    j = int(np.argmin(ahead))
    f, gap = float(back[i]), float(ahead[j])
    return i, j, f / gap, f, gap


def _basis(h: float) -> np.ndarray:
    s1, c1 = math.sin(h), math.cos(h)
    return np.array([1.0, s1, c1, 2.0 * s1 * c1, c1 * c1 - s1 * s1])


class DeviationTable:
    """Per-section moments of the deviation d(h) = reference yaw - input yaw over input yaw h.

    The three evaluation modes read the same moments. ``d`` is stored relative to ``d0`` (the
    first learned deviation) so that averaging never crosses the +-pi cut.
    """

    def __init__(self, p: MagCalParams):
        self.p = p
        self.width = TWO_PI / p.n_sections
        self.z = np.zeros((p.n_sections, _N_BASIS + 1, _N_BASIS + 1))
        self.d0 = math.nan
        self.reject_run = np.zeros(p.n_sections, dtype=np.int64)
        self.rejected = 0
        self.restarted = 0
        self._prior_var = math.radians(p.sample_sigma_deg) ** 2
        self._fit = None                    # cached coefficients(); cleared when the moments change

    # ---- accumulation ---------------------------------------------------------------------
    def section(self, h: float) -> int:
        return min(int(wrap_2pi(h) / self.width), self.p.n_sections - 1)

    def weights(self) -> np.ndarray:
        return self.z[:, 0, 0].copy()

    def add(self, h: float, delta: float) -> bool:
        """Add one deviation sample at input yaw ``h``; False if the robust gate rejected it."""
        if math.isnan(self.d0):
            self.d0 = wrap_pi(delta)
        k = self.section(h)
        d = wrap_pi(delta - self.d0)
        zk = self.z[k]
        w = zk[0, 0]
        if w >= self.p.min_section_samples:
            mean, var = self._moments(k)
            gate = max(self.p.outlier_sigma * math.sqrt(var), math.radians(self.p.outlier_min_deg))
            if abs(d - mean) > gate:
                self.rejected += 1
                self.reject_run[k] += 1
                if self.reject_run[k] < self.p.relearn_after:
                    return False
                zk[:] = 0.0                 # the installation changed: learn this section anew
                self._fit = None
                self.restarted += 1
                w = 0.0
        self.reject_run[k] = 0
        if w >= self.p.section_cap:         # fading memory: effective weight stays at the cap
            zk *= (self.p.section_cap - 1.0) / w
        z = np.empty(_N_BASIS + 1)
        z[:_N_BASIS] = _basis(h)
        z[_D] = d
        zk += np.outer(z, z)
        self._fit = None
        return True

    def _moments(self, k: int) -> tuple[float, float]:
        """Mean deviation of section k (relative to d0) and its per-sample variance.

        The variance is shrunk towards the prior ``sample_sigma_deg`` with two pseudo-samples, so
        that a section seen once does not claim zero spread.
        """
        zk = self.z[k]
        w = zk[0, 0]
        mean = zk[0, _D] / w
        ss = max(zk[_D, _D] - w * mean * mean, 0.0)
        return mean, (ss + 2.0 * self._prior_var) / (w + 2.0)

    # ---- evaluation -----------------------------------------------------------------------
    def evaluate(self, h: float) -> tuple[float, float] | None:
        """(deviation, sigma) at input yaw h, or None where the mode has nothing to say."""
        if math.isnan(self.d0):
            return None
        mode = self.p.mode
        if mode == "step":
            r = self._step(h)
        elif mode == "interp":
            r = self._interp(h)
        else:
            r = self._fourier(h)
        if r is None:
            return None
        return self.d0 + r[0], r[1]

    def _step(self, h: float):
        k = self.section(h)
        if self.z[k, 0, 0] <= 0.0:
            return None                     # the paper's table: an unvisited section is not corrected
        mean, var = self._moments(k)
        return mean, math.sqrt(var * (1.0 + 1.0 / self.z[k, 0, 0]))

    def _interp(self, h: float):
        learned = np.flatnonzero(self.z[:, 0, 0] > 0.0)
        if learned.size == 0:
            return None
        pos = np.arctan2(self.z[learned, 0, 1], self.z[learned, 0, 2])   # circular mean of h
        i, j, t, f, gap = _bracket(pos, h)
        (mi, vi), (mj, vj) = self._moments(learned[i]), self._moments(learned[j])
        wi, wj = self.z[learned[i], 0, 0], self.z[learned[j], 0, 0]
        mean = (1.0 - t) * mi + t * mj
        var = (1.0 - t) * vi + t * vj
        evar = (1.0 - t) ** 2 * vi / wi + t * t * vj / wj
        extra = self._unvisited_sigma(h, min(f, gap - f), bridging=gap > 1.5 * self.width)
        return mean, math.sqrt(var + evar + extra * extra)

    def _unvisited_sigma(self, h: float, d_near: float, bridging: bool = False) -> float:
        """Extra sigma where the correction is bridged across unvisited sections (interp) or
        extrapolated into an unvisited section (fourier) from the nearest learned node at
        distance ``d_near``; it grows to its full value one section width away from that node.

        The full value is what the deviation could do there: twice the largest departure of a
        learned section's mean from the mean over the learned sections, once at least three
        sections are learned (so a table keyed on iron-corrected yaw, whose residual deviation
        is nearly constant, extrapolates with a small sigma), else ``uncal_sigma_deg``; never
        more than ``uncal_sigma_deg``."""
        if not bridging and self.z[self.section(h), 0, 0] > 0.0:
            return 0.0
        full = math.radians(self.p.uncal_sigma_deg)
        w = self.z[:, 0, 0]
        learned = w > 0.0
        if np.count_nonzero(learned) >= 3:
            means = self.z[learned, 0, _D] / w[learned]
            full = min(full, max(2.0 * float(np.max(np.abs(means - means.mean()))),
                                 math.sqrt(self._prior_var)))
        return full * min(1.0, d_near / self.width)

    def n_terms(self) -> int:
        """Terms of the deviation curve the current coverage supports (1, 3 or 5)."""
        covered = int(np.count_nonzero(self.z[:, 0, 0] >= self.p.min_section_samples))
        n = 5 if covered >= 5 else 3 if covered >= 3 else 1
        zs = self.z.sum(axis=0)
        while n > 1:
            nm = zs[:n, :n]
            dg = np.sqrt(np.diag(nm))
            if np.all(dg > 0.0) and np.linalg.cond(nm / np.outer(dg, dg)) < self.p.fourier_max_cond:
                break
            n -= 2
        return n

    def coefficients(self) -> tuple[np.ndarray, np.ndarray, float] | None:
        """Least-squares deviation curve: (coefficients [A, B, C, D, E] with d0 in A and the
        unsupported ones 0, their covariance (5x5), per-sample residual variance)."""
        if self._fit is None:
            self._fit = self._solve()
        return self._fit

    def _solve(self):
        zs = self.z.sum(axis=0)
        w = zs[0, 0]
        if w <= 0.0:
            return None
        n = self.n_terms()
        nm, r = zs[:n, :n], zs[:n, _D]
        c = np.linalg.solve(nm, r)
        sse = max(zs[_D, _D] - c @ r, 0.0)
        var = (sse + 2.0 * self._prior_var) / max(w - n + 2.0, 1.0)
        coef = np.zeros(_N_BASIS)
        cov = np.zeros((_N_BASIS, _N_BASIS))
        coef[:n] = c
        coef[0] += self.d0
        cov[:n, :n] = var * np.linalg.inv(nm)
        return coef, cov, var

    def _fourier(self, h: float):
        fit = self.coefficients()
        if fit is None:
            return None
        coef, cov, var = fit
        phi = _basis(h)
        learned = self.z[:, 0, 0] > 0.0
        pos = np.arctan2(self.z[learned, 0, 1], self.z[learned, 0, 2])
        d_near = float(np.min(np.abs((wrap_2pi(h) - pos + math.pi) % TWO_PI - math.pi)))
        extra = self._unvisited_sigma(h, d_near)
        return float(phi @ coef) - self.d0, math.sqrt(var + float(phi @ cov @ phi) + extra * extra)

    # ---- persistence ----------------------------------------------------------------------
    def to_dict(self) -> dict:
        return {"d0_rad": None if math.isnan(self.d0) else self.d0, "moments": self.z.tolist()}

    def load(self, d: dict) -> None:
        z = np.asarray(d["moments"], dtype=float)
        if z.shape != self.z.shape or not np.all(np.isfinite(z)) or np.any(z[:, 0, 0] < 0.0):
            raise ValueError(f"deviation table moments: expected finite shape {self.z.shape}, "
                             f"got {z.shape}")
        d0 = d["d0_rad"]
        if (d0 is None) != (not np.any(z[:, 0, 0] > 0.0)):
            raise ValueError("deviation table: d0_rad and moments disagree")
        self.z[:] = z
        self.d0 = math.nan if d0 is None else float(d0)
        self._fit = None


class MagCalibration:
    """Online calibration of magnetometer yaw against a reference yaw; see the module docstring."""

    def __init__(self, params: MagCalParams | None = None):
        self.p = params or MagCalParams()
        self.raw = DeviationTable(self.p)           # keyed on the raw magnetometer yaw
        self.res = DeviationTable(self.p)           # keyed on the iron-corrected yaw
        self.iron_scatter = np.zeros((self.p.n_sections, N_CONIC, N_CONIC))
        self.iron: IronModel | None = None
        self.iron_status = "not fitted"
        # per raw-yaw section: weight, sum sin h, sum cos h, sum |h|, sum dip (disturbance reference)
        self.field_ref = np.zeros((self.p.n_sections, 5))
        self._since_fit = 0
        self._t_last = math.nan
        self._ref_last = math.nan
        self.accepted = 0
        self.skipped = 0                            # decimated (no heading change, too soon)
        self.invalid = 0                            # non-finite input

    # ---- learning -------------------------------------------------------------------------
    def learn(self, t_s: float, mag_yaw_rad: float, ref_yaw_rad: float, h_level_ut=None) -> bool:
        """Offer one (raw magnetometer yaw, reference yaw) pair; True if it entered the tables.

        ``h_level_ut`` (levelled field, at least x and y) is needed for the ellipse fit and the
        residual table of ``iron=True``; without it only the raw table learns.
        """
        if not (math.isfinite(t_s) and math.isfinite(mag_yaw_rad) and math.isfinite(ref_yaw_rad)):
            self.invalid += 1
            return False
        hl = None if h_level_ut is None else np.asarray(h_level_ut, dtype=float)
        if hl is not None and not np.all(np.isfinite(hl)):
            self.invalid += 1
            return False
        if not math.isnan(self._t_last) and t_s >= self._t_last:
            moved = abs(wrap_pi(ref_yaw_rad - self._ref_last)) >= math.radians(self.p.min_step_deg)
            if not moved and t_s - self._t_last < self.p.static_interval_s:
                self.skipped += 1
                return False
        self._t_last, self._ref_last = t_s, ref_yaw_rad
        ok = self.raw.add(mag_yaw_rad, ref_yaw_rad - mag_yaw_rad)
        if ok and hl is not None:
            if hl.size >= 3:
                self._learn_field(mag_yaw_rad, hl)
            if self.p.iron:
                self._learn_iron(mag_yaw_rad, ref_yaw_rad, (float(hl[0]), float(hl[1])))
        self.accepted += ok
        return ok

    def _learn_field(self, mag_yaw_rad: float, hl: np.ndarray) -> None:
        k = self.raw.section(mag_yaw_rad)
        fk = self.field_ref[k]
        if fk[0] >= self.p.section_cap:
            fk *= (self.p.section_cap - 1.0) / fk[0]
        fk += (1.0, math.sin(mag_yaw_rad), math.cos(mag_yaw_rad), float(np.linalg.norm(hl[:3])),
               field_dip(hl))

    def expected_field(self, mag_yaw_rad: float) -> tuple[float, float] | None:
        """Field magnitude (uT) and dip (rad) this installation showed at this raw yaw while the
        GNSS heading was fixed, interpolated between sections; None where this heading's section
        has not enough samples (the caller falls back to the WMM values).

        With hard/soft iron both vary with heading, so this is a tighter reference for
        disturbance detection than the WMM values alone.
        """
        if self.field_ref[self.raw.section(mag_yaw_rad), 0] < self.p.min_section_samples:
            return None                     # not seen at this heading: no installation reference
        fr = self.field_ref[self.field_ref[:, 0] >= self.p.min_section_samples]
        i, j, t, f, gap = _bracket(np.arctan2(fr[:, 1], fr[:, 2]), mag_yaw_rad)
        if gap > 1.5 * TWO_PI / self.p.n_sections:      # next to unvisited sections: nearest node
            t = 0.0 if f < gap - f else 1.0
        mag = (1.0 - t) * fr[i, 3] / fr[i, 0] + t * fr[j, 3] / fr[j, 0]
        dip = (1.0 - t) * fr[i, 4] / fr[i, 0] + t * fr[j, 4] / fr[j, 0]
        return mag, dip

    def _learn_iron(self, mag_yaw_rad: float, ref_yaw_rad: float, hxy: tuple[float, float]) -> None:
        k = self.raw.section(ref_yaw_rad)           # coverage of the real rotation, not of raw yaw
        x, y = hxy
        psi = np.array([x * x, x * y, y * y, x, y, 1.0])
        sk = self.iron_scatter[k]
        if sk[5, 5] >= self.p.section_cap:
            sk *= (self.p.section_cap - 1.0) / sk[5, 5]
        sk += np.outer(psi, psi)
        if self.iron is not None:
            yaw_i = mag_yaw_rad + self.iron.heading_change(x, y)
            self.res.add(yaw_i, ref_yaw_rad - yaw_i)
        self._since_fit += 1
        if self._since_fit >= self.p.iron_refit_samples or self.iron is None:
            self._since_fit = 0
            self._refit_iron()

    def _refit_iron(self) -> None:
        covered = int(np.count_nonzero(self.iron_scatter[:, 5, 5] >= self.p.min_section_samples))
        if covered < self.p.iron_min_sections:
            self.iron_status = f"heading coverage {covered}/{self.p.n_sections} sections"
            return
        model, why = fit_ellipse(self.iron_scatter.sum(axis=0))
        if model is None:
            self.iron_status = why
            return
        if model.cond > self.p.iron_max_cond:
            self.iron_status = f"condition number {model.cond:.3g}"
            return
        if model.axis_ratio > self.p.iron_max_axis_ratio:
            self.iron_status = f"axis ratio {model.axis_ratio:.3g}"
            return
        if model.resid > self.p.iron_max_resid:
            self.iron_status = f"residual {model.resid:.3g}"
            return
        self.iron_status = "ok"
        if self.iron is not None:
            old = self.iron
            # largest heading difference between the two models around the old ellipse
            change = 0.0
            w_inv = np.linalg.inv(np.array(old.w))
            for ang in np.linspace(0.0, TWO_PI, 36, endpoint=False):
                u = w_inv @ np.array([math.cos(ang), math.sin(ang)])
                hx, hy = old.centre_ut[0] + u[0], old.centre_ut[1] + u[1]
                change = max(change, abs(wrap_pi(model.heading_change(hx, hy) - old.heading_change(hx, hy))))
            if change < math.radians(self.p.iron_refit_tol_deg):
                return
        self.iron = model
        self.res = DeviationTable(self.p)           # keyed on the new corrected yaw: relearn

    # ---- correction -----------------------------------------------------------------------
    def correct(self, mag_yaw_rad: float, h_level_ut=None) -> tuple[float, float]:
        """Corrected yaw [0, 2 pi) and its sigma (radians) for a raw magnetometer yaw."""
        if self.iron is not None and h_level_ut is not None:
            yaw_i = mag_yaw_rad + self.iron.heading_change(float(h_level_ut[0]), float(h_level_ut[1]))
            r = self.res.evaluate(yaw_i)
            if r is not None:
                return wrap_2pi(yaw_i + r[0]), r[1]
        r = self.raw.evaluate(mag_yaw_rad)
        if r is None:
            return wrap_2pi(mag_yaw_rad), math.radians(self.p.uncal_sigma_deg)
        return wrap_2pi(mag_yaw_rad + r[0]), r[1]

    # ---- state ----------------------------------------------------------------------------
    def section_weights(self) -> np.ndarray:
        """Effective number of samples per section of the raw table."""
        return self.raw.weights()

    def coverage(self) -> float:
        """Fraction of the sections with at least ``min_section_samples`` samples."""
        return float(np.mean(self.raw.weights() >= self.p.min_section_samples))

    def to_dict(self) -> dict:
        """JSON-ready state (no time base: the caller's store records when it was saved)."""
        it = self.iron
        return {
            "schema_version": SCHEMA_VERSION,
            "n_sections": self.p.n_sections,
            "raw": self.raw.to_dict(),
            "res": self.res.to_dict(),
            "iron_scatter": self.iron_scatter.tolist(),
            "iron": None if it is None else {
                "centre_ut": list(it.centre_ut), "w": [list(r) for r in it.w],
                "radius_ut": it.radius_ut, "axis_ratio": it.axis_ratio, "cond": it.cond, "resid": it.resid},
            "field_ref": self.field_ref.tolist(),
            "samples_per_section": self.section_weights().tolist(),
            "accepted": self.accepted,
        }

    @classmethod
    def from_dict(cls, d: dict, params: MagCalParams | None = None) -> MagCalibration:
        """Rebuild from :meth:`to_dict`; ValueError naming what is wrong if it does not fit."""
        cal = cls(params)
        try:
            if d.get("schema_version") != SCHEMA_VERSION:
                raise ValueError(f"schema_version {d.get('schema_version')!r}, expected {SCHEMA_VERSION}")
            if d.get("n_sections") != cal.p.n_sections:
                raise ValueError(f"n_sections {d.get('n_sections')!r}, configured {cal.p.n_sections}")
            cal.raw.load(d["raw"])
            cal.res.load(d["res"])
            sc = np.asarray(d["iron_scatter"], dtype=float)
            if sc.shape != cal.iron_scatter.shape or not np.all(np.isfinite(sc)):
                raise ValueError(f"iron_scatter: expected finite shape {cal.iron_scatter.shape}")
            cal.iron_scatter[:] = sc
            fr = np.asarray(d["field_ref"], dtype=float)
            if fr.shape != cal.field_ref.shape or not np.all(np.isfinite(fr)):
                raise ValueError(f"field_ref: expected finite shape {cal.field_ref.shape}")
            cal.field_ref[:] = fr
            it = d["iron"]
            if it is not None:
                vals = [*it["centre_ut"], *it["w"][0], *it["w"][1], it["radius_ut"]]
                if len(vals) != 7 or not all(math.isfinite(float(v)) for v in vals) or it["radius_ut"] <= 0:
                    raise ValueError("iron model: non-finite or malformed")
                cal.iron = IronModel(centre_ut=(float(it["centre_ut"][0]), float(it["centre_ut"][1])),
                                     w=((float(it["w"][0][0]), float(it["w"][0][1])),
                                        (float(it["w"][1][0]), float(it["w"][1][1]))),
                                     radius_ut=float(it["radius_ut"]), axis_ratio=float(it["axis_ratio"]),
                                     cond=float(it["cond"]), resid=float(it["resid"]))
                cal.iron_status = "ok (loaded)"
            cal.accepted = int(d.get("accepted", 0))
        except (KeyError, TypeError, IndexError) as e:
            raise ValueError(f"malformed magnetometer calibration ({type(e).__name__}: {e})") from None
        return cal
