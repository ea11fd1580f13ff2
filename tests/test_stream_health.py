"""Stream states and alarms (service/health.py) on made-up arrival times: the thresholds follow a
receiver's own epoch interval (a 30 s-epoch receiver is not silent between its epochs), an
unplugged port is lost at once, the gyro rate is measured from the samples' own times, and
alarms raise and clear once each, with their times. The daemon's use of them, with the simulator
and its faults: tests/test_faults.py and tests/test_daemon_faults.py."""

from __future__ import annotations

import pytest

from service.health import (IMU_LOST_S, IMU_SILENT_S, Alarms, StreamHealth, epoch_interval_s,
                            gnss_thresholds_s)
from service.status import LoopStats

S = 1_000_000_000


def test_epoch_interval_from_gps_times():
    assert epoch_interval_s([]) == 1.0 and epoch_interval_s([100.0]) == 1.0
    assert epoch_interval_s([100.0, 101.0, 102.0, 104.0, 105.0]) == 1.0       # one epoch lost
    assert epoch_interval_s([0.0, 30.0, 60.0, 90.0]) == 30.0
    assert epoch_interval_s([10.0, 10.2, 10.4, 10.6]) == pytest.approx(0.2)
    assert epoch_interval_s([50.0, 10.0, 11.0]) == 1.0                       # a receiver reset: time went back


@pytest.mark.parametrize("interval", [0.2, 1.0, 30.0])
def test_receiver_states_follow_its_epoch_interval(interval):
    h = StreamHealth("gnss_a", 0, imu=False)
    epochs = [1000.0 + k * interval for k in range(6)]
    silent, lost = gnss_thresholds_s(interval)
    assert interval < silent < lost
    last = 10 * S
    for age, state in ((0.0, "ok"), (interval, "ok"), (silent - 0.01, "ok"), (silent + 0.01, "silent"),
                       (lost + 0.01, "lost")):
        assert h.update(last + int(age * S), last, True, epochs) == state, (age, state)
        assert h.alarms() == (set() if state == "ok" else {f"gnss_a_{state}"})
    assert h.interval_s == pytest.approx(interval) and h.age_s == pytest.approx(lost + 0.01)
    assert h.update(last + 1, last, False, epochs) == "lost"                 # the port vanished


def test_a_sparse_receiver_is_not_silent_before_its_second_epoch():
    # a 30 s receiver after its first epoch: with the default 1 s the status would call it silent
    # after 1.75 s and lost after 4 s (what the real pair decimated to 30 s raised through the
    # daemon); the configured [gnss.x] epoch_interval_s stands in until two epochs have come
    first = [1000.0]
    last = 10 * S
    assert StreamHealth("gnss_a", 0, imu=False).update(last + 20 * S, last, True, first) == "lost"
    h = StreamHealth("gnss_a", 0, imu=False, expected_interval_s=30.0)
    assert h.update(last + 20 * S, last, True, first) == "ok" and h.alarms() == set()
    assert h.update(last + 46 * S, last, True, first) == "silent"
    # once two epochs have come, their own interval decides, whatever was expected
    assert h.update(last + 2 * S, last, True, [1000.0, 1001.0]) == "silent" and h.interval_s == 1.0


def test_a_stream_that_never_started_ages_from_the_start():
    h = StreamHealth("gnss_b", start_ns=5 * S, imu=False)
    assert h.update(5 * S + S, None, True) == "ok" and h.age_s is None
    assert h.update(5 * S + 2 * S, None, True) == "silent"


def test_imu_states_and_rate():
    h = StreamHealth("imu", 0, imu=True, nominal_rate_hz=265.0)
    t, steps = 10 * S, 0
    for _ in range(12):                                  # 0.1 s of samples at 265 Hz per update
        t += S // 10
        steps += 26.5
        assert h.update(t, t - 2_000_000, True, gyro_t_ns=t - 2_000_000, gyro_steps=int(steps)) == "ok"
    assert h.rate_hz == pytest.approx(265.0, rel=0.01) and h.alarms() == set()
    for _ in range(12):                                  # the bridge now samples at 1000 Hz
        t += S // 10
        steps += 100
        h.update(t, t - 1_000_000, True, gyro_t_ns=t - 1_000_000, gyro_steps=int(steps))
    assert h.rate_hz == pytest.approx(1000.0, rel=0.02) and h.alarms() == {"imu_rate"}
    last = t - 1_000_000
    assert h.update(last + int((IMU_SILENT_S + 0.01) * S), last, True, gyro_t_ns=last) == "silent"
    assert h.alarms() == {"imu_silent"} and h.rate_hz is None                # no rate while silent
    assert h.update(last + int((IMU_LOST_S + 0.01) * S), last, True, gyro_t_ns=last) == "lost"
    assert h.alarms() == {"imu_lost"}


def test_alarms_raise_and_clear_once_with_their_times():
    a = Alarms(capacity=4)
    assert a.update({"imu_silent"}, 1 * S, None)
    assert not a.update({"imu_silent"}, 2 * S, 7)                            # nothing new
    assert a.update({"imu_lost"}, 3 * S, 7)
    assert a.update(set(), 4 * S, 7)
    assert [(e.alarm, e.raised, e.t_ns, e.gps_minus_mono_ns) for e in a.events] == [
        ("imu_silent", True, 1 * S, None), ("imu_silent", False, 3 * S, 7), ("imu_lost", True, 3 * S, 7),
        ("imu_lost", False, 4 * S, 7)]
    assert a.active == {}
    a.update({"x"}, 5 * S, None)
    assert len(a.events) == 4 and a.events[-1].alarm == "x"                  # the last N kept


def test_an_alarm_status_does_not_cut_the_loop_period():
    """The status sent at once for an alarm reports the period so far and leaves it running: the
    next periodic status still covers the whole period (rate and worst lag)."""
    loop = LoopStats(0)
    loop.record(100, 3_000_000)
    early = loop.snapshot(S // 2, reset=False)                   # an alarm half-way
    assert early["rate_hz"] == 200.0 and early["worst_lag_ms"] == 3.0
    loop.record(165, 1_000_000)
    full = loop.snapshot(S)                                      # the periodic one
    assert full["rate_hz"] == 265.0 and full["worst_lag_ms"] == 3.0 and full["steps"] == 265
    loop.record(10, 500_000)
    after = loop.snapshot(2 * S)
    assert after["rate_hz"] == 10.0 and after["worst_lag_ms"] == 0.5 and after["worst_lag_ms_total"] == 3.0
