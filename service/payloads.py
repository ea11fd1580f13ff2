"""The JSON payloads the daemon publishes, built here and nowhere else (docs/protocol.md).

The core hands over typed records in SI units and radians: ``core.attitude.AttitudeSample``
per attitude-loop step, ``core.gnss.fix_records.FixEvent`` per GNSS epoch and
``IntegrityEvent`` per failed check, and plain counters for the status. Here, once:

* angles to degrees, rounded (4 decimals; search windows 3), and a yaw wrapped to [0, 360)
  *after* rounding (a yaw a hair below 360 deg rounds to 360.0, which is then 0.0);
* NaN and other unknown values to ``null``: every documented field is present in every
  payload of its kind (an axis the set-up does not estimate is ``null``);
* a schema name and version first in every payload (:data:`SCHEMAS`);
* the GPS time beside ``t_mono_ns`` where the sample has one: ``gps_week``, ``gps_tow_s``
  (microseconds) and ``utc`` (ISO 8601, milliseconds, ``Z``), null while the fusion has not
  mapped the host clock to GPS time yet (no GNSS epoch) or without GNSS.

:func:`to_json` is the one serialisation (compact separators, key order as built).
"""

from __future__ import annotations

import datetime as _dt
import json
import math

from core.attitude import AttitudeSample
from core.gnss.fix_records import FixEvent, IntegrityEvent
from core.gnss.signals import SYSTEM_NAMES
from core.gnss.timescales import GPS_EPOCH, gps_minus_utc_s

__all__ = ["SCHEMAS", "attitude_payload", "fix_payload", "status_header", "status_payload",
           "fusion_status", "gps_time", "to_json"]

# payload kind (the key's last segment) -> (schema name, version). The version counts
# incompatible changes of that payload (a field removed or renamed, its type, unit or meaning
# changed); a field added keeps it (subscribers ignore fields they do not know).
SCHEMAS = {"attitude": ("compass.attitude", 1), "fix": ("compass.fix", 3),
           "status": ("compass.status", 1)}

WEEK_US = 604_800_000_000
_NO_GPS_TIME = {"gps_week": None, "gps_tow_s": None, "utc": None}


def _schema(kind: str) -> dict:
    name, version = SCHEMAS[kind]
    return {"schema": name, "version": version}


def _num(x, nd: int):
    """A finite number rounded to ``nd`` decimals, else None."""
    return None if x is None or not math.isfinite(x) else round(float(x), nd)


def _deg(x_rad, nd: int = 4):
    return None if x_rad is None or not math.isfinite(x_rad) else round(math.degrees(float(x_rad)), nd)


def _yaw_deg(x_rad, nd: int = 4):
    """Degrees in [0, 360): rounded first, then wrapped (359.99999 -> 0.0, never 360.0)."""
    d = _deg(x_rad, nd)
    return None if d is None else d % 360.0


def _utc_date(day: int, _cache: dict = {}) -> str:
    """"YYYY-MM-DDT" of the ``day``-th UTC day since 1980-01-06 (a few per run: cached)."""
    text = _cache.get(day)
    if text is None:
        if len(_cache) > 64:
            _cache.clear()
        text = _cache[day] = (GPS_EPOCH + _dt.timedelta(days=day)).strftime("%Y-%m-%dT")
    return text


def gps_time(gps_ns: int | None) -> dict:
    """``gps_week``, ``gps_tow_s`` and ``utc`` of a GPS time in ns since the GPS epoch (None:
    all three null). The UTC text is put together from whole milliseconds (the date of each
    day once): this runs for every attitude sample."""
    if gps_ns is None:
        return dict(_NO_GPS_TIME)
    us = (int(gps_ns) + 500) // 1000
    week, tow_us = divmod(us, WEEK_US)
    utc_ms = (us + 500) // 1000 - gps_minus_utc_s(us * 1e-6) * 1000
    day, ms = divmod(utc_ms, 86_400_000)
    s, ms = divmod(ms, 1000)
    h, s = divmod(s, 3600)
    m, s = divmod(s, 60)
    return {"gps_week": week, "gps_tow_s": tow_us / 1e6,
            "utc": f"{_utc_date(day)}{h:02d}:{m:02d}:{s:02d}.{ms:03d}Z"}


def _mapped_gps_time(t_mono_ns: int, gps_minus_mono_ns: int | None) -> dict:
    return gps_time(None if gps_minus_mono_ns is None else t_mono_ns + gps_minus_mono_ns)


def _epoch_gps_time(week: int, tow_s: float) -> dict:
    if not math.isfinite(tow_s):
        return dict(_NO_GPS_TIME)
    return gps_time(int(week) * WEEK_US * 1000 + round(tow_s * 1e9))


# ---- compass/<id>/attitude ----------------------------------------------------------------

def attitude_payload(t_mono_ns: int, s: AttitudeSample, seq: int) -> dict:
    """The attitude payload of loop step ``seq`` at the gyro sample time ``t_mono_ns``."""
    return {**_schema("attitude"), "t_mono_ns": t_mono_ns,
            **_mapped_gps_time(t_mono_ns, s.gps_minus_mono_ns),
            "yaw_deg": _yaw_deg(s.yaw_rad), "pitch_deg": _deg(s.pitch_rad),
            "sigma_yaw_deg": _deg(s.sigma_yaw_rad), "sigma_pitch_deg": _deg(s.sigma_pitch_rad),
            "source": s.source,
            "roll_deg": _deg(s.roll_rad), "sigma_roll_deg": _deg(s.sigma_roll_rad),
            "yaw_rate_dps": _deg(s.yaw_rate_rps),
            "gyro_bias_dps": [_deg(b) for b in s.gyro_bias_rps],
            "seq": seq}


# ---- compass/<id>/fix ---------------------------------------------------------------------

def _windows(w: dict) -> dict:
    """The search's length shell (m) and attitude priors (rad) in metres and degrees."""
    out = {}
    for k, v in w.items():
        if k.endswith("_m"):
            out[k] = v
        elif k == "yaw_rad":
            out["yaw0_deg"] = _yaw_deg(v, 3)
        elif k == "pitch_rad":
            out["pitch0_deg"] = _deg(v, 3)
        else:                                          # sigma_yaw_rad, sigma_pitch_rad
            out[k[:-4] + "_deg"] = _deg(v, 3)
    return out


def _prob(x: float) -> float | None:
    """A probability with 3 significant digits (null: none)."""
    return float(f"{x:.3g}") if math.isfinite(x) else None


def fix_payload(ev: FixEvent) -> dict:
    """The fix payload of one epoch's outcome."""
    return {**_schema("fix"), "t_mono_ns": ev.t_ns, **_epoch_gps_time(ev.week, ev.t_gps_s),
            "state": ev.state, "accepted": ev.accepted, "satellites": ev.n_sats,
            "satellites_by_system": _by_system(ev.satellites_by_system),
            "tracked_by_system": _by_system(ev.tracked_by_system),
            "refs": dict(ev.refs), "svs": list(ev.svs), "constraints": ev.constraints,
            "windows": _windows(ev.windows), "ratio": _num(ev.ratio, 3), "sqnorm": _num(ev.sqnorm, 3),
            "p_fail": _prob(ev.p_fail), "p_window": _prob(ev.p_window), "p_ils": _prob(ev.p_ils),
            "prior_conflict": ev.prior_conflict, "inertial_fault": ev.inertial_fault,
            "candidates_visited": ev.nodes, "search_status": ev.search_status,
            "baseline_enu_m": [_num(x, 6) for x in ev.baseline_enu_m],
            "baseline_length_m": _num(ev.length_m, 6), "sigma_baseline_length_m": _num(ev.sigma_length_m, 6),
            "yaw_deg": _yaw_deg(ev.yaw_rad), "sigma_yaw_deg": _deg(ev.sigma_yaw_rad),
            "pitch_deg": _deg(ev.pitch_rad), "sigma_pitch_deg": _deg(ev.sigma_pitch_rad),
            "fixed_dd": ev.n_fixed, "residual_chi2": _num(ev.chi2, 3),
            "refixed_svs": list(ev.refixed), "dropped_svs": list(ev.dropped),
            "integrity_ok": not ev.integrity,
            "integrity": [{"flag": k, "reason": r} for k, r in ev.integrity],
            "reason": ev.reason, "search_s": _num(ev.search_s, 3), "fixed_s": _num(ev.fixed_s, 3)}


def _by_system(by_letter: dict) -> dict:
    """{"G": 9, "E": 7} -> {"gps": 9, "galileo": 7} (the configuration's system names)."""
    return {SYSTEM_NAMES.get(k, k): v for k, v in by_letter.items()}


# ---- compass/<id>/status ------------------------------------------------------------------

def status_header(now_ns: int, gps_minus_mono_ns: int | None) -> dict:
    """The first fields of a status payload: schema, ``t_mono_ns`` and its GPS time."""
    return {**_schema("status"), "t_mono_ns": now_ns, **_mapped_gps_time(now_ns, gps_minus_mono_ns)}


def _stream(h) -> dict:
    """A port's stream state (``service.health.StreamHealth``), beside its reader's counters."""
    out = {"stream": h.state, "last_frame_s": _num(h.age_s, 3), "interval_s": _num(h.interval_s, 6),
           "silent_after_s": _num(h.silent_after_s, 3), "lost_after_s": _num(h.lost_after_s, 3)}
    if h.imu:
        out["gyro_rate_hz"] = _num(h.rate_hz, 2)
    return out


def _alarm_event(e) -> dict:
    """One raise or clear (``service.health.AlarmEvent``) with its host and GPS time."""
    return {"alarm": e.alarm, "event": "raised" if e.raised else "cleared", "t_mono_ns": e.t_ns,
            **_mapped_gps_time(e.t_ns, e.gps_minus_mono_ns)}


def status_payload(now_ns: int, gps_minus_mono_ns: int | None, uptime_ns: int, device_id: str,
                   ports: dict, streams: dict, alarms, loop: dict, recorder: dict | None = None) -> dict:
    """The status payload's common part: ``ports`` {name: reader and parser counters},
    ``streams`` {name: ``service.health.StreamHealth``}, ``alarms`` a ``service.health.Alarms``,
    ``loop`` the loop's figures; the daemon adds ``state``, ``fusion`` and ``nmea``."""
    out = {**status_header(now_ns, gps_minus_mono_ns), "uptime_s": round(uptime_ns * 1e-9, 3),
           "device_id": device_id,
           "ports": {name: {**st, **(_stream(streams[name]) if name in streams else {})}
                     for name, st in ports.items()},
           "alarms": sorted(alarms.active), "alarm_events": [_alarm_event(e) for e in list(alarms.events)],
           "loop": loop}
    if recorder is not None:
        out["recorder"] = recorder
    return out


def _integrity_event(e: IntegrityEvent) -> dict:
    return {**_epoch_gps_time(e.week, e.t_gps_s), "flag": e.flag, "reason": e.reason}


def _last_fix(ev: FixEvent | None, age_s: float | None) -> dict | None:
    if ev is None:
        return None
    return {**_epoch_gps_time(ev.week, ev.t_gps_s), "state": ev.state, "satellites": ev.n_sats,
            "integrity_ok": not ev.integrity, "reason": ev.reason, "age_s": _num(age_s, 3)}


def fusion_status(fusion, fixer_thread: dict, last_epoch_age_s: float | None = None,
                  stale: bool = False) -> dict:
    """``status.fusion``: the fusion's counters (``core.fusion.Fusion.status``), its last fix
    event and how old it is, the GNSS engine's integrity events and the fixer thread's counters.
    ``stale``: no paired epoch for too long (``service.health``), so the GNSS state is ``none``
    whatever the last epoch said (it follows the data, not the last event)."""
    out = fusion.status()
    out["last_fix"] = _last_fix(fusion.last_fix, last_epoch_age_s)
    engine = getattr(fusion.link, "engine", None)
    if engine is not None:
        gnss = out["gnss"]
        gnss["integrity_events"] = [_integrity_event(e) for e in list(engine.integrity_events)]
        gnss["last_epoch_s"] = _num(last_epoch_age_s, 3)
        if stale:
            gnss["state"], gnss["satellites"] = "none", 0
    else:
        out["gnss"] = None
    out["fixer_thread"] = fixer_thread
    return out


_ENCODER = json.JSONEncoder(separators=(",", ":"))     # json.dumps would build one per call


def to_json(payload: dict) -> str:
    """The one serialisation of every payload (zenoh, ``replay --json``, ``run --json``)."""
    return _ENCODER.encode(payload)
