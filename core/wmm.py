"""Local geomagnetic field from the World Magnetic Model (WMM2025, via pygeomag).

The paper's eq. (19): the magnetometer aiding needs the local field vector in the navigation
frame, ``h^n = (h_n, h_e, h_d)``, "calculated on the basis of approximate position and time
using the World Magnetic Model". :func:`local_field` returns it in **microtesla** (the unit of
``core.frames.MAG_DTYPE``), NED components, together with declination and inclination.

* Declination D: angle from true north to the horizontal field, positive east (clockwise).
  ``h_n = H cos D``, ``h_e = H sin D``.
* Inclination (dip) I: angle of the field below the horizontal, positive down.
  ``h_d = F sin I``, ``H = F cos I``.

The model (pygeomag ``GeoMag()``, its default coefficient file WMM-2025, 2025.0 - 2030.0) is
loaded once per process. A date outside the model's five-year life span is still computed
(secular variation extrapolated) but ``within_lifespan`` is False: DESIGN.md treats that as a
degraded state, not a fatal one. Accuracy (WMM2025 error model, 1 sigma): declination
sqrt(0.26^2 + (5417 nT / H)^2) deg, about 0.37 deg in central Europe.
"""

from __future__ import annotations

import datetime as dt
import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from pygeomag import GeoMag


@dataclass(frozen=True)
class LocalField:
    """The geomagnetic field at one place and date (WMM)."""

    field_ned_ut: np.ndarray        # (3,) north, east, down, microtesla
    declination_rad: float          # positive east of true north
    inclination_rad: float          # positive below the horizontal
    total_ut: float                 # F
    horizontal_ut: float            # H
    declination_sigma_rad: float    # WMM error model, 1 sigma
    decimal_year: float
    model: str                      # e.g. "WMM-2025"
    within_lifespan: bool


@lru_cache(maxsize=1)
def _model():
    return GeoMag()


def decimal_year(when: float | dt.date | dt.datetime) -> float:
    """Decimal year of a date or datetime (a float passes through). Naive datetimes are UTC."""
    if isinstance(when, (int, float)):
        return float(when)
    if isinstance(when, dt.datetime):
        if when.tzinfo is not None:
            when = when.astimezone(dt.timezone.utc).replace(tzinfo=None)
        start = dt.datetime(when.year, 1, 1)
        end = dt.datetime(when.year + 1, 1, 1)
        return when.year + (when - start).total_seconds() / (end - start).total_seconds()
    if isinstance(when, dt.date):
        start = dt.date(when.year, 1, 1)
        return when.year + (when - start).days / (dt.date(when.year + 1, 1, 1) - start).days
    raise TypeError(f"expected a decimal year, date or datetime, got {type(when).__name__}")


def local_field(lat_rad: float, lon_rad: float, h_m: float,
                when: float | dt.date | dt.datetime) -> LocalField:
    """WMM field at geodetic latitude/longitude (radians), height above the WGS84 ellipsoid (m)
    and date. Raises ValueError for a latitude outside [-pi/2, pi/2] or a height outside the
    model's -1 .. 850 km."""
    if not (-math.pi / 2 <= lat_rad <= math.pi / 2) or not math.isfinite(lon_rad):
        raise ValueError(f"latitude/longitude out of range: {lat_rad!r}, {lon_rad!r} rad")
    if not (-1000.0 <= h_m <= 850e3):
        raise ValueError(f"height {h_m!r} m outside the WMM range -1 .. 850 km")
    year = decimal_year(when)
    model = _model()
    lo, hi = model.life_span
    lon_deg = (math.degrees(lon_rad) + 180.0) % 360.0 - 180.0
    res = model.calculate(glat=math.degrees(lat_rad), glon=lon_deg, alt=h_m / 1000.0,
                          time=year, allow_date_outside_lifespan=True)
    nt_to_ut = 1e-3
    field = np.array([res.x, res.y, res.z]) * nt_to_ut
    sigma_d_deg = math.sqrt(0.26 ** 2 + (5417.0 / max(res.h, 1.0)) ** 2)   # WMM2025 error model
    return LocalField(
        field_ned_ut=field,
        declination_rad=math.radians(res.d),
        inclination_rad=math.radians(res.i),
        total_ut=res.f * nt_to_ut,
        horizontal_ut=res.h * nt_to_ut,
        declination_sigma_rad=math.radians(sigma_d_deg),
        decimal_year=year,
        model=model.model,
        within_lifespan=lo <= year < hi,
    )
