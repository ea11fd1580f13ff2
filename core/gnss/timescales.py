"""GNSS time scales and GPS time (DESIGN.md: every frame carries GPS week and seconds of week).

* Galileo System Time: GST started at 00:00 UT on Sunday 22 August 1999 with GST - UTC = 13 s,
  the GPS - UTC of that day, which also began GPS week 1024; so GST seconds of week are GPS
  seconds of week and GPS week = GST week + 1024 (Galileo OS SIS ICD 5.1.2; the GPS-Galileo
  time offset GGTO, a few ns, is ignored as it cancels in the compass's double differences).
* BeiDou Time: BDT started at 00:00:00 UTC on 1 January 2006 (GPS week 1356), without leap
  seconds; GPST = BDT + 14 s (BDS-SIS-ICD-B1I-3.0 4.2).
* UTC: GPS time has no leap seconds; GPS - UTC was 0 at the GPS epoch (1980-01-06 00:00 UTC) and
  grew by one at each leap second since (:data:`LEAP_SECONDS`, IERS Bulletin C; 18 s since
  2017-01-01). A new leap second needs a new row.

Facts and sources: ../shared/reference/multi-gnss.md sections 2 and 3.
"""

from __future__ import annotations

import datetime as _dt
import math

from core.constants import SECONDS_PER_WEEK

__all__ = ["GST_WEEK_OFFSET", "BDT_WEEK_OFFSET", "BDT_TO_GPST_S", "normalize", "gps_from_gst",
           "gps_from_bdt", "bdt_from_gps", "LEAP_SECONDS", "gps_minus_utc_s"]

GST_WEEK_OFFSET = 1024          # GPS week of GST week 0
BDT_WEEK_OFFSET = 1356          # GPS week of BDT week 0
BDT_TO_GPST_S = 14.0            # GPST - BDT, s


def normalize(week: int, sow_s: float) -> tuple[int, float]:
    """(week, seconds) with the seconds brought into [0, 604800) by moving whole weeks."""
    shift = math.floor(sow_s / SECONDS_PER_WEEK)
    return week + int(shift), sow_s - shift * SECONDS_PER_WEEK


def gps_from_gst(gst_week: int, gst_sow_s: float) -> tuple[int, float]:
    """Full GST week (no roll-over) and seconds of week -> GPS week and seconds of week."""
    return gst_week + GST_WEEK_OFFSET, gst_sow_s


def gps_from_bdt(bdt_week: int, bdt_sow_s: float) -> tuple[int, float]:
    """Full BDT week (no roll-over) and seconds of week -> GPS week and seconds of week."""
    return normalize(bdt_week + BDT_WEEK_OFFSET, bdt_sow_s + BDT_TO_GPST_S)


def bdt_from_gps(gps_week: int, gps_sow_s: float) -> tuple[int, float]:
    """GPS week and seconds of week -> BDT week and seconds of week."""
    return normalize(gps_week - BDT_WEEK_OFFSET, gps_sow_s - BDT_TO_GPST_S)


# (UTC day that began with the new offset, GPS - UTC from then on, s): the leap seconds
# inserted at the end of the day before (IERS Bulletin C; TAI - UTC = 19 s + GPS - UTC)
LEAP_SECONDS = (
    (_dt.date(1981, 7, 1), 1), (_dt.date(1982, 7, 1), 2), (_dt.date(1983, 7, 1), 3),
    (_dt.date(1985, 7, 1), 4), (_dt.date(1988, 1, 1), 5), (_dt.date(1990, 1, 1), 6),
    (_dt.date(1991, 1, 1), 7), (_dt.date(1992, 7, 1), 8), (_dt.date(1993, 7, 1), 9),
    (_dt.date(1994, 7, 1), 10), (_dt.date(1996, 1, 1), 11), (_dt.date(1997, 7, 1), 12),
    (_dt.date(1999, 1, 1), 13), (_dt.date(2006, 1, 1), 14), (_dt.date(2009, 1, 1), 15),
    (_dt.date(2012, 7, 1), 16), (_dt.date(2015, 7, 1), 17), (_dt.date(2017, 1, 1), 18),
)
GPS_EPOCH = _dt.datetime(1980, 1, 6)       # 1980-01-06 00:00 (GPS week 0, second 0), naive
_GPS_EPOCH_DAY = GPS_EPOCH.date()
# GPS seconds (since the GPS epoch) from which each offset applies: the inserted second itself
# (23:59:60 UTC) already has the new offset, so it reads as a second 23:59:59
_LEAP_FROM_GPS_S = tuple(((d - _GPS_EPOCH_DAY).days * 86400 + n - 1, n) for d, n in LEAP_SECONDS)


def gps_datetime(week: int, tow_s: float) -> _dt.datetime:
    """GPS time as a (naive) calendar datetime on the GPS time scale (no leap seconds)."""
    return GPS_EPOCH + _dt.timedelta(seconds=week * 604800 + tow_s)


def gps_minus_utc_s(gps_s: float) -> int:
    """GPS - UTC in whole seconds at ``gps_s`` seconds of GPS time since the GPS epoch."""
    offset = 0
    for t, n in _LEAP_FROM_GPS_S:
        if gps_s < t:
            break
        offset = n
    return offset
