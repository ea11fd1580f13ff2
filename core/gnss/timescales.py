"""GNSS time scales and GPS time (DESIGN.md: every frame carries GPS week and seconds of week).

* Galileo System Time: GST started at 00:00 UT on Sunday 22 August 1999 with GST - UTC = 13 s,
  the GPS - UTC of that day, which also began GPS week 1024; so GST seconds of week are GPS
  seconds of week and GPS week = GST week + 1024 (Galileo OS SIS ICD 5.1.2; the GPS-Galileo
  time offset GGTO, a few ns, is ignored as it cancels in the compass's double differences).
* BeiDou Time: BDT started at 00:00:00 UTC on 1 January 2006 (GPS week 1356), without leap
  seconds; GPST = BDT + 14 s (BDS-SIS-ICD-B1I-3.0 4.2).

Facts and sources: ../shared/reference/multi-gnss.md sections 2 and 3.
"""

from __future__ import annotations

import math

from core.constants import SECONDS_PER_WEEK

__all__ = ["GST_WEEK_OFFSET", "BDT_WEEK_OFFSET", "BDT_TO_GPST_S", "normalize", "gps_from_gst",
           "gps_from_bdt", "bdt_from_gps"]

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
