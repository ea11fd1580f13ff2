"""docs/protocol.md as the one description of the payloads: its tables are well formed and
complete (every object field has its table, every table is reached), they agree with what
service.payloads builds (schema names, versions, every field of the attitude and fix payloads),
and the checker that the end-to-end tests run on every received message (tests/protocol_schema.py)
catches each kind of deviation. The messages of a real daemon are checked in
tests/test_daemon_e2e.py (inertial only: attitude, status) and tests/test_daemon_fix.py (GNSS:
attitude, fix, status with the fusion)."""

import copy
import math
import re

import pytest

from core.attitude import AttitudeSample
from core.gnss.fix_records import FixEvent
from protocol_schema import KINDS, PROTOCOL_MD, Checker, assert_documented, load_tables, parse_type
from service.health import Alarms, StreamHealth
from service.payloads import SCHEMAS, attitude_payload, fix_payload, status_payload

NAN = math.nan
TABLES = load_tables()
CHECK = Checker(TABLES)


def _sample(**kw):
    base = dict(t_ns=1, yaw_rad=1.0, sigma_yaw_rad=0.01, pitch_rad=0.02, sigma_pitch_rad=0.003,
                roll_rad=NAN, sigma_roll_rad=NAN, source="inertial_gyro")
    return AttitudeSample(**(base | kw))


def _fix():
    return FixEvent(10, 2320, 116400.0, state="fixed", accepted=True, n_sats=7, refs={"G": "G13", "E": "E04"},
                    svs=("G05", "G07", "E11"), satellites_by_system={"G": 4, "E": 3},
                    tracked_by_system={"G": 4, "E": 3, "R": 2},
                    constraints="length+pitch+yaw",
                    windows={"length_m": 0.2, "dlength_m": 0.05, "sigma_length_m": 0.005, "yaw_rad": 1.0,
                             "sigma_yaw_rad": 0.1, "pitch_rad": 0.0, "sigma_pitch_rad": 0.02},
                    ratio=5.0, sqnorm=1.2, p_fail=3.2e-7, p_window=1e-6, p_ils=0.4, nodes=40, search_status="ok", baseline_enu_m=(0.1, 0.17, 0.0),
                    length_m=0.2, sigma_length_m=0.004, yaw_rad=0.53, sigma_yaw_rad=0.02, pitch_rad=0.0,
                    sigma_pitch_rad=0.03, n_fixed=6, chi2=3.0, integrity=[("length", "x")])


def test_type_grammar():
    assert parse_type("array of (number or null)") == ("array", ("or", ("number",), ("null",)))
    assert parse_type("integer or null") == ("or", ("integer",), ("null",))
    assert parse_type("map of array of string") == ("map", ("array", ("string",)))
    with pytest.raises(ValueError):
        parse_type("float")


def test_every_object_has_its_table_and_every_table_is_reached():
    reached = set(KINDS)

    def walk(path, t):
        if t[0] == "or":
            for alt in t[1:]:
                walk(path, alt)
        elif t[0] == "object":
            assert path in TABLES, f"{path} is an object without a table"
            reached.add(path)
        elif t[0] == "array":
            walk(path + "[]", t[1])
        elif t[0] == "map":
            walk(path + ".*", t[1])

    for path, rows in list(TABLES.items()):
        for name, f in rows.items():
            if name != "*":
                walk(f"{path}.{name}", f.type)
    assert reached == set(TABLES), f"tables nothing refers to: {set(TABLES) - reached}"


def test_schema_names_and_versions_agree_with_the_builders():
    text = PROTOCOL_MD.read_text()
    for kind, (name, version) in SCHEMAS.items():
        rows = TABLES[kind]
        assert list(rows)[:2] == ["schema", "version"] and rows["schema"].required
        row = re.search(rf"^\| `version` \| yes \| integer \| \| (\d+) \|$",
                        text[text.index(f"### `{kind}`"):], re.M)
        assert row and int(row.group(1)) == version, kind
        assert f"| `schema` | yes | string | | `{name}` |" in text


def test_built_payloads_have_exactly_the_documented_fields_in_order():
    att = attitude_payload(5, _sample(gps_minus_mono_ns=10**18), 3)
    assert list(att) == [n for n in TABLES["attitude"]]              # the order of the table
    assert CHECK.check("attitude", att) == []
    assert CHECK.check("attitude", attitude_payload(5, _sample(pitch_rad=NAN, sigma_pitch_rad=NAN), 3)) == []
    fix = fix_payload(_fix())
    assert list(fix) == [n for n in TABLES["fix"]]
    assert list(fix["windows"]) == list(TABLES["fix.windows"])
    assert CHECK.check("fix", fix) == [] and CHECK.check("fix", fix_payload(FixEvent(-1, 2320, 1.0))) == []
    assert assert_documented("attitude", [att]) == 1


def _status():
    """A status as service.payloads builds it, with a stream state and an alarm raised."""
    imu = StreamHealth("imu", 0, imu=True, nominal_rate_hz=265.0)
    imu.update(2_000_000_000, 1_800_000_000, True, gyro_t_ns=1_790_000_000, gyro_steps=500)
    alarms = Alarms()
    alarms.update({"imu_silent", "imu.gyro_z:EA"}, 2_000_000_000, 10**18)
    ports = {"imu": {"state": "open", "url": "/dev/x", "last_error": "", "opens": 1, "open_failures": 0,
                     "disconnects": 0, "reads": 3, "sink_errors": 0, "parser_errors": 0,
                     "recorder_errors": 0, "lost_samples": 0, "frames": 9,
                     "decoder": {"alarm": False, "alarms_active": {"gyro_z": ["EA"]}, "acc_temp_c": None,
                                 "clock_drift_ppm": 1.5, "gyro_records": 3}}}
    loop = {"rate_hz": 265.0, "worst_lag_ms": 1.0, "worst_lag_ms_total": 2.0, "steps": 3,
            "late_gnss": 0, "late_gyro": 0, "gnss_without_gyro": 0, "ring_lost": 0}
    st = status_payload(2_000_000_000, None, 2_000_000_000, "x", ports, {"imu": imu}, alarms, loop)
    st["state"] = {"enabled": True, "path": "/x", "saves": 0, "save_errors": 0, "superseded": 0,
                   "loaded": None, "restore_note": ""}
    assert st["ports"]["imu"]["stream"] == "silent" and st["alarms"] == ["imu.gyro_z:EA", "imu_silent"]
    assert [(e["alarm"], e["event"]) for e in st["alarm_events"]] == [("imu.gyro_z:EA", "raised"),
                                                                       ("imu_silent", "raised")]
    assert st["alarm_events"][0]["gps_week"] is not None
    return st


@pytest.mark.parametrize("kind, edit, expect", [
    ("attitude", lambda p: p.pop("seq"), "attitude.seq: missing"),
    ("attitude", lambda p: p.update(heading=1.0), "attitude.heading: not documented"),
    ("attitude", lambda p: p.update(yaw_deg="12"), "attitude.yaw_deg: '12' is not number"),
    ("attitude", lambda p: p.update(yaw_deg=None), "attitude.yaw_deg: None is not number"),
    ("attitude", lambda p: p.update(seq=True), "attitude.seq: True is not integer"),
    ("attitude", lambda p: p.update(seq=3.0), "attitude.seq: 3.0 is not integer"),
    ("attitude", lambda p: p.update(gyro_bias_dps=[0.1, "x", None]), "attitude.gyro_bias_dps[1]"),
    ("fix", lambda p: p["windows"].update(yaw0=1.0), "fix.windows.yaw0: not documented"),
    ("fix", lambda p: p["integrity"].append({"flag": "length"}), "fix.integrity[1].reason: missing"),
    ("fix", lambda p: p.update(svs=["G05", None]), "fix.svs[1]: None is not string"),
    ("fix", lambda p: p["satellites_by_system"].update(gps="9"), "fix.satellites_by_system.gps: '9' is not integer"),
    ("status", lambda p: p["ports"]["imu"].update(frames="9"), "status.ports.imu.frames: '9' is not integer"),
    ("status", lambda p: p["ports"]["imu"].pop("state"), "status.ports.imu.state: missing"),
    ("status", lambda p: p["ports"]["imu"]["decoder"]["alarms_active"].update(gyro_x=[1]),
     "status.ports.imu.decoder.alarms_active.gyro_x[0]: 1 is not string"),
    ("status", lambda p: p["loop"].update(extra=1), "status.loop.extra: not documented"),
    ("status", lambda p: p.update(fusion={}), "status.fusion.counters: missing"),
    ("status", lambda p: p["ports"]["imu"].pop("stream"), "status.ports.imu.stream: missing"),
    ("status", lambda p: p["alarm_events"][0].update(t_mono_ns=None), "status.alarm_events[0].t_mono_ns: None"),
])
def test_checker_catches_each_kind_of_deviation(kind, edit, expect):
    good = {"attitude": attitude_payload(5, _sample(), 3), "fix": fix_payload(_fix()), "status": _status()}[kind]
    assert CHECK.check(kind, good) == []
    bad = copy.deepcopy(good)
    edit(bad)
    errors = CHECK.check(kind, bad)
    assert any(e.startswith(expect) for e in errors), errors


def test_yaw_outside_0_360_is_refused():
    p = attitude_payload(5, _sample(), 3)
    p["yaw_deg"] = 360.0
    with pytest.raises(AssertionError, match="outside"):
        assert_documented("attitude", [p])
    f = fix_payload(_fix())
    f["windows"]["yaw0_deg"] = -0.5
    with pytest.raises(AssertionError, match="outside"):
        assert_documented("fix", [f])
