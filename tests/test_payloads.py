"""service.payloads: the one place that turns the core's records (SI, radians) into the published
JSON. Degrees and rounding against an independent conversion, the yaw wrapped after rounding for
both estimators, absent axes null, the search windows, the status blocks; GPS time and UTC
against dates fixed by the GNSS interface documents and against a real u-blox receiver's own
UTC (NAV-PVT) and leap seconds (RXM-RAWX leapS)."""

import json
import math
from pathlib import Path

import numpy as np
import pytest
from pyubx2 import UBXReader

from core.attitude import AttitudeEstimator, AttitudeSample
from core.frames import GYRO_DTYPE
from core.gnss.fix_records import FixEvent, IntegrityEvent
from core.gnss.timescales import gps_minus_utc_s
from service.payloads import SCHEMAS, attitude_payload, fix_payload, fusion_status, gps_time, to_json

D = math.pi / 180.0
NAN = math.nan
WEEK_NS = 604_800 * 10**9
F9P_LOG = Path(__file__).parent / "data" / "ubx_f9p_walk" / "gnss_1730_head.ubx"


def sample(**kw):
    base = dict(t_ns=5, yaw_rad=0.5, sigma_yaw_rad=0.01, pitch_rad=-0.02, sigma_pitch_rad=0.003,
                roll_rad=NAN, sigma_roll_rad=NAN, source="gnss_fixed")
    return AttitudeSample(**(base | kw))


def test_attitude_payload_degrees_rounding_and_nulls():
    s = sample(yaw_rate_rps=0.1, gyro_bias_rps=(NAN, 1e-4, -2e-4), gps_minus_mono_ns=None)
    p = attitude_payload(1_000, s, 7)
    assert (p["schema"], p["version"]) == SCHEMAS["attitude"] == ("compass.attitude", 1)
    assert p["t_mono_ns"] == 1_000 and p["seq"] == 7 and p["source"] == "gnss_fixed"
    # x * 180 / pi written out (not math.degrees), 4 decimals
    assert p["yaw_deg"] == round(0.5 * 180.0 / math.pi, 4) == 28.6479
    assert p["pitch_deg"] == -1.1459 and p["sigma_pitch_deg"] == 0.1719
    assert p["yaw_rate_dps"] == 5.7296
    assert p["gyro_bias_dps"] == [None, 0.0057, -0.0115]
    assert p["roll_deg"] is None and p["sigma_roll_deg"] is None           # absent axis: null
    assert p["gps_week"] is p["gps_tow_s"] is p["utc"] is None            # no GNSS time yet
    assert json.loads(to_json(p)) == p and " " not in to_json(p)


@pytest.mark.parametrize("yaw_rad, yaw_deg", [(2 * math.pi - 1e-7, 0.0), (-1e-7, 0.0), (-D, 359.0),
                                              (2 * math.pi + D, 1.0), (math.radians(359.99994), 359.9999)])
def test_yaw_wrapped_to_0_360_after_rounding(yaw_rad, yaw_deg):
    assert attitude_payload(0, sample(yaw_rad=yaw_rad), 1)["yaw_deg"] == yaw_deg
    assert fix_payload(FixEvent(0, 2300, 0.0, yaw_rad=yaw_rad))["yaw_deg"] == yaw_deg


def test_inertial_estimator_yaw_a_hair_below_360_is_published_as_0():
    # the inertial-only estimator used to round (yaw % 360), which publishes 360.0 here
    est = AttitudeEstimator(setup="yaw_only", initial_yaw_rad=2 * math.pi - 1e-7)
    rec = np.zeros((), GYRO_DTYPE)
    rec["t_ns"], rec["rate_rps"] = 1_000_000, (NAN, NAN, 0.0)
    est.on_gyro(rec)
    p = attitude_payload(1_000_000, est.output(), 1)
    assert p["yaw_deg"] == 0.0
    assert p["pitch_deg"] is None and p["roll_deg"] is None and p["yaw_rate_dps"] is None
    assert p["gyro_bias_dps"][:2] == [None, None] and p["gyro_bias_dps"][2] == 0.0


def test_fix_payload_windows_and_integrity():
    ev = FixEvent(123, 2320, 116400.25, state="float", n_sats=7, refs={"G": "G13", "C": "C38"},
                  svs=("G05", "C06"), satellites_by_system={"G": 4, "C": 3}, tracked_by_system={"G": 4, "C": 3, "R": 1},
                  constraints="length+pitch+yaw",
                  windows={"length_m": 0.2, "dlength_m": 0.05, "sigma_length_m": 0.005, "yaw_rad": -1e-6,
                           "sigma_yaw_rad": 21.2 * D, "pitch_rad": -2 * D, "sigma_pitch_rad": 0.08 * D},
                  p_fail=1.23456e-7, p_window=5e-6, p_ils=0.987654,
                  baseline_enu_m=(0.1234567, 0.2, NAN), integrity=[("length", "25 % long")])
    p = fix_payload(ev)
    assert (p["schema"], p["version"]) == ("compass.fix", 3)
    assert (p["p_fail"], p["p_window"], p["p_ils"]) == (1.23e-7, 5e-6, 0.988)          # 3 digits
    assert p["satellites_by_system"] == {"gps": 4, "beidou": 3}
    assert p["tracked_by_system"] == {"gps": 4, "beidou": 3, "glonass": 1}
    assert p["refs"] == {"G": "G13", "C": "C38"} and p["svs"] == ["G05", "C06"]
    assert p["windows"] == {"length_m": 0.2, "dlength_m": 0.05, "sigma_length_m": 0.005, "yaw0_deg": 0.0,
                            "sigma_yaw_deg": 21.2, "pitch0_deg": -2.0, "sigma_pitch_deg": 0.08}
    assert p["baseline_enu_m"] == [0.123457, 0.2, None] and p["ratio"] is None
    assert p["integrity_ok"] is False and p["integrity"] == [{"flag": "length", "reason": "25 % long"}]
    assert (p["gps_week"], p["gps_tow_s"]) == (2320, 116400.25)
    assert p["utc"] == "2024-06-24T08:19:42.250Z"          # 08:20:00.25 GPST - 18 s
    assert p["yaw_deg"] is None and p["search_s"] is None
    assert fix_payload(FixEvent(1, 2320, 0.0))["p_fail"] is None                   # no search


# ---- GPS time and UTC -------------------------------------------------------------------------

@pytest.mark.parametrize("week, tow_s, utc", [
    (0, 0.0, "1980-01-06T00:00:00.000Z"),      # the GPS epoch: GPS = UTC (IS-GPS-200 3.3.4)
    (1024, 13.0, "1999-08-22T00:00:00.000Z"),  # first week roll-over; GST started with GPS - UTC = 13 s
    (1356, 14.0, "2006-01-01T00:00:00.000Z"),  # the BDT epoch: GPST = BDT + 14 s (BDS ICD 4.2)
    (2048, 18.0, "2019-04-07T00:00:00.000Z"),  # second week roll-over, GPS - UTC = 18 s
    (1930, 18.0, "2017-01-01T00:00:00.000Z"),  # just after the last leap second ...
    (1930, 17.0, "2016-12-31T23:59:59.000Z"),  # ... the inserted 23:59:60 reads as 23:59:59 ...
    (1930, 16.0, "2016-12-31T23:59:59.000Z"),  # ... as does the second before it
    (1930, 15.9996, "2016-12-31T23:59:59.000Z"),  # ms rounding
])
def test_utc_of_gps_time_at_fixed_dates(week, tow_s, utc):
    t = gps_time(week * WEEK_NS + round(tow_s * 1e9))
    assert t["utc"] == utc and t["gps_week"] == week and t["gps_tow_s"] == round(tow_s, 6)


def test_gps_time_wraps_the_week_and_rounds_to_microseconds():
    t = gps_time(2320 * WEEK_NS - 1)                      # 1 ns before the week ends
    assert (t["gps_week"], t["gps_tow_s"]) == (2320, 0.0)
    t = gps_time(2320 * WEEK_NS + 1_234_567_890)
    assert (t["gps_week"], t["gps_tow_s"]) == (2320, 1.234568)


def test_utc_and_leap_seconds_match_a_real_u_blox_receiver():
    """The F9P's RXM-RAWX leapS (GPS - UTC as the receiver knows it) and its NAV-PVT UTC, read
    by pyubx2, against ours from the same epoch's GPS time (NAV-PVT iTOW, RAWX week)."""
    week, checked = None, 0
    for _, m in UBXReader(F9P_LOG.open("rb"), protfilter=2):
        if m.identity == "RXM-RAWX":
            week = m.week
            assert m.leapS == gps_minus_utc_s(m.week * 604800.0 + m.rcvTow) == 18
        elif m.identity == "NAV-PVT" and week is not None and m.validTime and m.fullyResolved:
            ours = gps_time(week * WEEK_NS + m.iTOW * 1_000_000)["utc"]
            rx_ms = ((m.hour * 60 + m.min) * 60 + m.second) * 1000 + m.nano * 1e-6
            h, mi, sec = ours[11:23].split(":")
            ours_ms = ((int(h) * 60 + int(mi)) * 60 + float(sec)) * 1000
            assert ours[:10] == f"{m.year:04d}-{m.month:02d}-{m.day:02d}"
            assert abs(ours_ms - rx_ms) < 1.0                       # iTOW is whole ms
            checked += 1
    assert checked >= 7


# ---- status -----------------------------------------------------------------------------------

class _Fusion:
    def __init__(self, last_fix, engine):
        self.last_fix = last_fix
        self.link = type("Link", (), {"engine": engine})()

    def status(self):
        return {"counters": {"fix_events": 1}, "gnss": {"state": "fixed"}}


def test_fusion_status_last_fix_and_integrity_events():
    engine = type("Engine", (), {"integrity_events": [IntegrityEvent(2320, 116401.0, "yaw_gate", "11 deg off")]})()
    ev = FixEvent(0, 2320, 116402.0, state="fixed", n_sats=8, reason="")
    st = fusion_status(_Fusion(ev, engine), {"frames": 3}, 0.4321, stale=False)
    assert st["last_fix"] == {"gps_week": 2320, "gps_tow_s": 116402.0, "utc": "2024-06-24T08:19:44.000Z",
                              "state": "fixed", "satellites": 8, "integrity_ok": True, "reason": "",
                              "age_s": 0.432}
    assert st["gnss"]["state"] == "fixed" and st["gnss"]["last_epoch_s"] == 0.432
    assert st["gnss"]["integrity_events"] == [{"gps_week": 2320, "gps_tow_s": 116401.0,
                                               "utc": "2024-06-24T08:19:43.000Z", "flag": "yaw_gate",
                                               "reason": "11 deg off"}]
    assert st["fixer_thread"] == {"frames": 3} and st["counters"] == {"fix_events": 1}
    assert fusion_status(_Fusion(None, None), {})["last_fix"] is None
    # no paired epoch for too long: the state follows the data, not the last event
    stale = fusion_status(_Fusion(ev, engine), {}, 20.0, stale=True)
    assert stale["gnss"]["state"] == "none" and stale["gnss"]["satellites"] == 0
    assert stale["last_fix"]["state"] == "fixed" and stale["last_fix"]["age_s"] == 20.0
