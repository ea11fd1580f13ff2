"""Hard- and soft-iron correction of the levelled horizontal magnetic field: a 2-D ellipse fit.

Used by :class:`core.magcal.MagCalibration` (``MagCalParams.iron``): the levelled horizontal
field traced while the platform turns lies on an ellipse (hard iron shifts its centre, soft iron
stretches it); :func:`fit_ellipse` finds it from accumulated second moments, and
:class:`IronModel` maps a sample back onto the circle.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from core.rotation import wrap_pi

# Columns of the scatter matrix the fit reads, psi = [x^2, xy, y^2, x, y, 1].
N_CONIC = 6


@dataclass(frozen=True)
class IronModel:
    """2-D hard/soft-iron correction of the levelled horizontal field: h_c = radius * W (h - centre).

    ``W`` is the symmetric square root of the ellipse matrix M ((h - c)^T M (h - c) = 1), so W maps
    the ellipse onto the unit circle without adding a rotation; ``radius`` (geometric mean of the
    semi-axes) keeps the magnitude. The rotation left over is a constant heading offset, removed
    by the residual table.
    """

    centre_ut: tuple[float, float]
    w: tuple[tuple[float, float], tuple[float, float]]
    radius_ut: float
    axis_ratio: float
    cond: float
    resid: float

    def apply(self, hx: float, hy: float) -> tuple[float, float]:
        u, v = hx - self.centre_ut[0], hy - self.centre_ut[1]
        (a, b), (c, d) = self.w
        return self.radius_ut * (a * u + b * v), self.radius_ut * (c * u + d * v)

    def heading_change(self, hx: float, hy: float) -> float:
        """Change of atan2(-y, x) (and so of the yaw) caused by the correction, radians."""
        cx, cy = self.apply(hx, hy)
        return wrap_pi(math.atan2(-cy, cx) - math.atan2(-hy, hx))


def fit_ellipse(scatter: np.ndarray) -> tuple[IronModel | None, str]:
    """Algebraic ellipse fit from the 6x6 scatter sum(psi psi^T), psi = [x^2, xy, y^2, x, y, 1].

    The data are centred on their mean and scaled to unit spread by a linear change of the
    monomials (S' = T S T^T), then A u^2 + B uv + C v^2 + D u + E v = 1 is solved in least
    squares. The normalisation "= 1" is valid because the mean of points on a closed convex curve
    lies inside it, so the conic does not pass through the new origin. Returns (model, "") or
    (None, reason) when the fit is not an ellipse.
    """
    w = scatter[5, 5]
    if w < 6.0:
        return None, "too few samples"
    mx, my = scatter[3, 5] / w, scatter[4, 5] / w
    vx = scatter[0, 5] / w - mx * mx
    vy = scatter[2, 5] / w - my * my
    s = math.sqrt(max(0.5 * (vx + vy), 0.0))
    if not s > 0.0:
        return None, "no spread"
    t = np.zeros((6, 6))
    t[0] = np.array([1.0, 0.0, 0.0, -2.0 * mx, 0.0, mx * mx]) / (s * s)
    t[1] = np.array([0.0, 1.0, 0.0, -my, -mx, mx * my]) / (s * s)
    t[2] = np.array([0.0, 0.0, 1.0, 0.0, -2.0 * my, my * my]) / (s * s)
    t[3] = np.array([0.0, 0.0, 0.0, 1.0, 0.0, -mx]) / s
    t[4] = np.array([0.0, 0.0, 0.0, 0.0, 1.0, -my]) / s
    t[5, 5] = 1.0
    sn = t @ scatter @ t.T
    nm, r = sn[:5, :5], sn[:5, 5]
    cond = float(np.linalg.cond(nm))
    if not np.isfinite(cond) or cond > 1e12:
        return None, "singular normal matrix"
    a = np.linalg.solve(nm, r)
    resid = math.sqrt(max(a @ nm @ a - 2.0 * a @ r + sn[5, 5], 0.0) / w)
    q = np.array([[a[0], 0.5 * a[1]], [0.5 * a[1], a[2]]])
    if np.linalg.det(q) <= 0.0 or q[0, 0] <= 0.0:
        return None, "conic is not an ellipse"
    c_uv = -0.5 * np.linalg.solve(q, a[3:5])
    k = 1.0 + c_uv @ q @ c_uv
    m = q / (k * s * s)                     # back to field units
    centre = np.array([mx, my]) + s * c_uv
    ev, vec = np.linalg.eigh(m)
    semi = 1.0 / np.sqrt(ev)
    wmat = vec @ np.diag(np.sqrt(ev)) @ vec.T
    model = IronModel(centre_ut=(float(centre[0]), float(centre[1])),
                      w=((float(wmat[0, 0]), float(wmat[0, 1])), (float(wmat[1, 0]), float(wmat[1, 1]))),
                      radius_ut=float(math.sqrt(semi[0] * semi[1])),
                      axis_ratio=float(semi.max() / semi.min()), cond=cond, resid=resid)
    return model, ""
