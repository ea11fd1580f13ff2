"""service.state_store: atomic save survives SIGKILL mid-write; bad files are ignored with a reason."""

from __future__ import annotations

import json
import logging
import os
import random
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from service import config as cfgmod
from service.state_store import FILE_NAME, Loaded, StateStore, fingerprint, sensor_fingerprint

FP = fingerprint({"device_id": "test", "imu": {"setup": "leveled"}})
REPO = Path(__file__).resolve().parents[1]

# The writer: saves a big state over and over. os.fsync is slowed by 20 ms (an SD card rather
# than this machine's page cache) so that a good share of the kills land between the temporary
# file's creation and its rename, the window the atomic protocol exists for.
WRITER = textwrap.dedent("""
    import os, sys, time
    _fsync = os.fsync
    os.fsync = lambda fd: (time.sleep(0.02), _fsync(fd))
    from service.state_store import StateStore
    store = StateStore(sys.argv[1], sys.argv[2])
    big = {"table": [[i * 0.25 + j for j in range(36)] for i in range(300)], "blob": "x" * 2_000_000}
    n = int(sys.argv[3])
    while True:
        n += 1
        if not store.save({"counter": n, "big": big}):
            sys.exit(3)
        print(n, flush=True)
""")


def test_sigkill_mid_write_leaves_old_file_intact_and_loadable(tmp_path):
    store = StateStore(tmp_path, FP)
    assert store.save({"counter": 0})
    rng = random.Random(12345)
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    kills_mid_write = 0
    for k in range(30):
        last = store.load()
        assert last.reason == "ok", last.reason
        start = last.payload["counter"]
        proc = subprocess.Popen([sys.executable, "-c", WRITER, str(tmp_path), FP, str(start)],
                                stdout=subprocess.PIPE, text=True, env=env)
        first = proc.stdout.readline()           # at least one save completed ...
        assert first.strip() == str(start + 1)
        if k % 2:                                # ... then kill it somewhere in a later one
            time.sleep(rng.uniform(0.0, 0.15))
        else:                                    # or as soon as a later one has its temporary
            end = time.monotonic() + 30
            while not list(tmp_path.glob(".state-*.tmp")) and time.monotonic() < end:
                time.sleep(0.001)
        proc.send_signal(signal.SIGKILL)
        out, _ = proc.communicate()
        confirmed = [int(x) for x in (first + out).split()]
        assert proc.returncode == -signal.SIGKILL
        kills_mid_write += bool(list(tmp_path.glob(".state-*.tmp")))   # died with a half-written temporary
        res = store.load()
        assert res.reason == "ok", res.reason
        # the file holds the last confirmed save, or the one in flight if its rename completed
        assert confirmed[-1] <= res.payload["counter"] <= confirmed[-1] + 1
        assert len(res.payload["big"]["blob"]) == 2_000_000 or res.payload["counter"] == 0
        assert not list(tmp_path.glob(".state-*.tmp"))   # load removed the dead writer's temporaries
    # the kills timed by the temporary land mid-write (15 of them, unless a rename slips in
    # between seeing the file and the kill); the random ones did 8-11 of 30 on an idle machine
    # but as few as 2 on a loaded one (the writer then spends its time serialising)
    assert kills_mid_write >= 10


def test_save_fsyncs_file_then_renames_then_fsyncs_directory(tmp_path, monkeypatch):
    events = []
    real_fsync, real_replace = os.fsync, os.replace

    def fsync(fd):
        events.append("fsync-dir" if os.path.isdir(f"/proc/self/fd/{fd}") else "fsync-file")
        real_fsync(fd)

    def replace(a, b):
        assert Path(a).parent == Path(b).parent == tmp_path    # temporary in the same directory
        events.append("rename")
        real_replace(a, b)

    monkeypatch.setattr(os, "fsync", fsync)
    monkeypatch.setattr(os, "replace", replace)
    assert StateStore(tmp_path, FP).save({"x": 1})
    assert events == ["fsync-file", "rename", "fsync-dir"]


def test_round_trip_and_saved_time(tmp_path):
    store = StateStore(tmp_path, FP, wall_clock=lambda: 1_760_000_000.5)
    payload = {"magcal": {"moments": [[1.0, 2.5]]}, "gyro_bias_rps": [1e-4, -2e-4, 3e-5]}
    assert store.save(payload)
    res = StateStore(tmp_path, FP).load()
    assert res == Loaded(payload, "ok", 1_760_000_000.5)


def _write_raw(tmp_path, text: str | bytes):
    p = tmp_path / FILE_NAME
    p.write_bytes(text if isinstance(text, bytes) else text.encode())


def _doc(tmp_path) -> dict:
    return json.loads((tmp_path / FILE_NAME).read_text())


@pytest.mark.parametrize("damage, reason", [
    (lambda p, d: _write_raw(p, "{\"format\": \"gnss-compass-state\", \"vers"), "bad JSON"),
    (lambda p, d: _write_raw(p, b"\xff\xfe\x00garbage"), "bad JSON"),
    (lambda p, d: _write_raw(p, "[1, 2, 3]"), "bad JSON"),
    (lambda p, d: _write_raw(p, json.dumps({**d, "format": "something-else"})), "not a state file"),
    (lambda p, d: _write_raw(p, json.dumps({**d, "version": 2})), "schema version"),
    (lambda p, d: _write_raw(p, json.dumps({**d, "payload": {"x": 2}})), "bad checksum"),
    (lambda p, d: _write_raw(p, json.dumps({k: v for k, v in d.items() if k != "sha256"})), "bad checksum"),
    (lambda p, d: _write_raw(p, ""), "bad JSON"),
])
def test_corrupt_file_ignored_with_logged_reason(tmp_path, caplog, damage, reason):
    StateStore(tmp_path, FP).save({"x": 1})
    damage(tmp_path, _doc(tmp_path))
    with caplog.at_level(logging.WARNING, logger="service.state_store"):
        res = StateStore(tmp_path, FP).load()
    assert res.payload is None and reason in res.reason
    assert any(reason in r.getMessage() for r in caplog.records)


def test_other_sensor_configuration_ignored(tmp_path, caplog):
    StateStore(tmp_path, FP).save({"x": 1})
    other = fingerprint({"device_id": "test", "imu": {"setup": "full"}})
    with caplog.at_level(logging.WARNING, logger="service.state_store"):
        res = StateStore(tmp_path, other).load()
    assert res.payload is None and "another sensor configuration" in res.reason
    assert "another sensor configuration" in caplog.text


def test_missing_file_is_not_a_warning(tmp_path, caplog):
    with caplog.at_level(logging.WARNING, logger="service.state_store"):
        res = StateStore(tmp_path / "new", FP).load()
    assert res == Loaded(None, "no state file") and not caplog.records


def test_save_error_is_counted_not_raised(tmp_path):
    blocker = tmp_path / "not-a-dir"
    blocker.write_text("x")
    store = StateStore(blocker, FP)
    assert store.save({"x": 1}) is False
    assert store.save_errors == 1 and store.last_error


def test_non_json_payload_is_a_programming_error(tmp_path):
    with pytest.raises(ValueError):
        StateStore(tmp_path, FP).save({"x": float("nan")})


def test_periodic_save(tmp_path):
    store = StateStore(tmp_path, FP, period_s=60.0)
    n = [0]

    def snap():
        n[0] += 1
        return {"n": n[0]}

    saved = [t for t in range(0, 400, 5) if store.maybe_save(float(t), snap)]
    assert saved == [60, 120, 180, 240, 300, 360]         # the first call only starts the period
    assert store.load().payload == {"n": 6}


def test_sensor_fingerprint_tracks_setup_not_ports():
    base = {"imu": {"port": "/dev/ttyACM0", "setup": "leveled"},
            "gnss": {"a": {"type": "ubx", "port": "/dev/ttyUSB0"}, "b": {"type": "ubx", "port": "/dev/ttyUSB1"}}}
    fp = sensor_fingerprint(cfgmod.from_dict(base))
    moved = {**base, "imu": {"port": "/dev/ttyACM3", "setup": "leveled"}}
    assert sensor_fingerprint(cfgmod.from_dict(moved)) == fp
    other = {**base, "imu": {"port": "/dev/ttyACM0", "setup": "full"}}
    assert sensor_fingerprint(cfgmod.from_dict(other)) != fp
    renamed = {**base, "device_id": "compass1"}
    assert sensor_fingerprint(cfgmod.from_dict(renamed)) != fp


# ---- the daemon's use: load at start, periodic save, save at shutdown, resume after a restart ----

class CompassLike:
    """What the fusion provides: the aiding switch (with the calibration) and the filter."""

    def __init__(self, cal_params=None):
        from core.aiding_switch import AidingSwitch
        from core.attitude import AttitudeFilter
        from core.magcal import MagCalibration
        self.att = AttitudeFilter(setup="leveled")
        self.switch = AidingSwitch(MagCalibration(cal_params))

    def persistent_state(self):
        return self.switch.persistent_state(self.att)

    def restore_persistent_state(self, state):
        return self.switch.restore_persistent_state(self.att, state)


def _calibrated() -> CompassLike:
    import numpy as np
    c = CompassLike()
    for i, h in enumerate(np.radians(np.arange(0.0, 720.0, 3.0))):
        c.switch.cal.learn(0.1 * i, h, h + 0.3 + 0.1 * np.sin(h), np.array([20 * np.cos(h), -20 * np.sin(h), 44.0]))
    c.att.set_gyro_bias([0.0, 1.5e-3, -2.5e-3])
    return c


def test_restart_resumes_with_the_saved_calibration(tmp_path):
    from service.state_store import StatePersistence
    import numpy as np
    first = _calibrated()
    p1 = StatePersistence(StateStore(tmp_path, FP, period_s=10.0), first)
    assert p1.start().reason == "no state file"
    assert not p1.tick(0.0) and p1.tick(10.0)               # periodic save
    assert p1.shutdown()                                     # and the one at shutdown
    # the daemon restarts: new objects, same state directory and sensor configuration
    second = CompassLike()
    p2 = StatePersistence(StateStore(tmp_path, FP), second)
    assert p2.start().reason == "ok" and p2.restore_note == ""
    for h in np.linspace(0.0, 6.0, 13):
        hl = np.array([20 * np.cos(h), -20 * np.sin(h), 44.0])
        assert second.switch.cal.correct(h, hl) == pytest.approx(first.switch.cal.correct(h, hl), abs=1e-12)
    assert second.switch.cal.coverage() == 1.0
    np.testing.assert_allclose(second.att.gyro_bias_rps[1:], [1.5e-3, -2.5e-3])
    assert p2.status()["loaded"] == "ok"


def test_restart_with_another_table_size_keeps_the_bias_only(tmp_path):
    from core.magcal import MagCalParams
    from service.state_store import StatePersistence
    StatePersistence(StateStore(tmp_path, FP), _calibrated()).shutdown()
    other = CompassLike(MagCalParams(n_sections=12))
    p = StatePersistence(StateStore(tmp_path, FP), other)
    p.start()
    assert "n_sections" in p.restore_note and other.switch.cal.coverage() == 0.0
    assert other.att.gyro_bias_rps[2] == pytest.approx(-2.5e-3)


def test_background_writer_saves_snapshots_taken_in_the_loop_thread(tmp_path):
    from service.state_store import StatePersistence
    c = _calibrated()
    p = StatePersistence(StateStore(tmp_path, FP, period_s=1.0), c, background=True)
    p.start()
    assert not p.tick(0.0) and p.tick(1.0)
    c.att.set_gyro_bias([0.0, 0.0, 4e-3])                    # the estimator goes on ...
    assert p.shutdown()                                      # ... the last save has its newest state
    assert not p._writer.is_alive()
    res = StateStore(tmp_path, FP).load()
    assert res.payload["gyro_bias_rps"][2] == pytest.approx(4e-3)
    assert p.store.saves == 2 and p.store.save_errors == 0


def test_estimator_without_state_is_left_alone(tmp_path):
    from service.state_store import StatePersistence
    p = StatePersistence(StateStore(tmp_path, FP), object())
    assert p.start() is None and not p.tick(1e9) and not p.shutdown()
    assert not (tmp_path / FILE_NAME).exists()
