"""The constraint windows of one Extended LAMBDA search (paper eqs. 3-13): the baseline length
``l +- dl`` and yaw/pitch windows centred on the inertial estimate (``+- dyaw``, ``+- dpitch``,
optionally widened by ``widen_sigma`` times the inertial sigma); a window whose inertial angle
is unknown or whose sigma exceeds ``max_window_sigma_deg`` is left out."""

from __future__ import annotations

import math
from dataclasses import dataclass

from core.gnss.fix_records import AttitudeHint
from core.gnss.fusion_params import FusionParams

__all__ = ["Windows", "search_windows"]

DEG = math.pi / 180.0


@dataclass(frozen=True)
class Windows:
    kwargs: dict                 # keyword arguments of constrained_search (m, rad)
    label: str                   # the active set, e.g. "length+pitch+yaw" or "length"


def search_windows(p: FusionParams, constraints: str, hint: AttitudeHint | None) -> Windows:
    """The constraint windows of one search: the configured set, reduced to what the inertial
    estimate supports (an unknown angle or one whose sigma exceeds ``max_window_sigma_deg``
    leaves its window out)."""
    kw: dict = {}
    names: list[str] = []
    if constraints == "none":
        return Windows(kw, "none")
    kw.update(length_m=p.baseline_length_m, dlength_m=p.dlength_m)                # eqs. (3), (4)
    names.append("length")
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
    return Windows(kw, "+".join(names))
