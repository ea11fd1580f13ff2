"""Is each port's data arriving, at the rate it should? Stream states and alarms, with their times.

Per port (:class:`StreamHealth`): ``ok``, ``silent`` or ``lost`` from the time since its last
frame (``service.pipeline.PortActivity``: a gyro record for the IMU, any typed frame for a
receiver) and the state of its reader; a port whose reader is not open (unplugged, not yet
opened) is ``lost`` at once. Thresholds:

* IMU: silent after :data:`IMU_SILENT_S`, lost after :data:`IMU_LOST_S` (the heading survives:
  ``core.gyro_outage``); the gyro rate is measured from the samples' own times over the last
  :data:`RATE_WINDOW_S` and is an alarm beyond :data:`RATE_TOLERANCE` of ``imu.gyro_rate_hz``.
* GNSS receiver: from its observed epoch interval (the median of the GPS-time steps between
  its last epochs; until two have come, the configured ``[gnss.x] epoch_interval_s``, default
  1 s), so a 30 s-epoch receiver raises nothing between epochs, its first two included: silent
  after 1.5 intervals + 0.25 s, lost after 3 intervals + 1 s.

:class:`Alarms` keeps the active alarms and the last raise/clear transitions with their host
time and the fusion's GPS mapping of it (the payload is built in ``service.payloads``); the
daemon publishes a status at once when the set changes. The clock is the caller's.
"""

from __future__ import annotations

import statistics
from collections import deque
from dataclasses import dataclass

IMU_SILENT_S = 0.15
IMU_LOST_S = 0.4
RATE_WINDOW_S = 0.5
RATE_TOLERANCE = 0.10
DEFAULT_EPOCH_INTERVAL_S = 1.0
ALARM_EVENTS = 32


def epoch_interval_s(epoch_gps_s, default_s: float = DEFAULT_EPOCH_INTERVAL_S) -> float:
    """The median positive step between consecutive epoch GPS times (s), or ``default_s``."""
    t = list(epoch_gps_s)
    steps = [b - a for a, b in zip(t, t[1:]) if b > a]
    return statistics.median(steps) if steps else default_s


def gnss_thresholds_s(interval_s: float) -> tuple[float, float]:
    """(silent after, lost after) for a receiver with this epoch interval."""
    return 1.5 * interval_s + 0.25, 3.0 * interval_s + 1.0


class StreamHealth:
    """One port's stream state (module docstring)."""

    def __init__(self, port: str, start_ns: int, imu: bool, nominal_rate_hz: float | None = None,
                 expected_interval_s: float = DEFAULT_EPOCH_INTERVAL_S):
        self.port = port
        self.imu = imu
        self.start_ns = start_ns
        self.nominal_rate_hz = nominal_rate_hz
        self.expected_interval_s = expected_interval_s      # receiver: until two epochs have come
        self.state = "lost"
        self.age_s: float | None = None
        self.interval_s = 1.0 / nominal_rate_hz if imu and nominal_rate_hz else expected_interval_s
        self.silent_after_s, self.lost_after_s = ((IMU_SILENT_S, IMU_LOST_S) if imu
                                                  else gnss_thresholds_s(self.interval_s))
        self.rate_hz: float | None = None
        self._rate_marks: deque = deque()        # (newest gyro sample time, gyro steps) per update
        self._ok_since_ns: int | None = None

    def update(self, now_ns: int, last_frame_ns: int | None, reader_open: bool,
               epoch_gps_s=(), gyro_t_ns: int | None = None, gyro_steps: int = 0) -> str:
        if not self.imu:
            self.interval_s = epoch_interval_s(epoch_gps_s, self.expected_interval_s)
            self.silent_after_s, self.lost_after_s = gnss_thresholds_s(self.interval_s)
        self.age_s = None if last_frame_ns is None else max(0.0, (now_ns - last_frame_ns) * 1e-9)
        age = self.age_s if self.age_s is not None else (now_ns - self.start_ns) * 1e-9
        if not reader_open or age > self.lost_after_s:
            self.state = "lost"
        elif age > self.silent_after_s:
            self.state = "silent"
        else:
            self.state = "ok"
        if self.imu:
            self._update_rate(now_ns, gyro_t_ns, gyro_steps)
        return self.state

    def _update_rate(self, now_ns: int, t_ns: int | None, steps: int) -> None:
        """Gyro samples per second of their own time over the last RATE_WINDOW_S; None unless
        the stream has been ok for two windows (the backlog a stalled port delivers at once,
        with the bridge clock's mapping catching up, is not a rate)."""
        marks = self._rate_marks
        if self.state != "ok" or t_ns is None:
            marks.clear()
            self.rate_hz = None
            self._ok_since_ns = None
            return
        if self._ok_since_ns is None:
            self._ok_since_ns = now_ns
        if not marks or t_ns > marks[-1][0]:
            marks.append((t_ns, steps))
        window_ns = RATE_WINDOW_S * 1e9
        while len(marks) > 2 and t_ns - marks[1][0] >= window_ns:
            marks.popleft()
        t0, n0 = marks[0]
        settled = now_ns - self._ok_since_ns >= 2 * window_ns
        self.rate_hz = (steps - n0) / ((t_ns - t0) * 1e-9) if settled and t_ns - t0 >= window_ns else None

    def alarms(self) -> set[str]:
        out = set()
        if self.state != "ok":
            out.add(f"{self.port}_{self.state}")
        if (self.imu and self.rate_hz is not None and self.nominal_rate_hz
                and abs(self.rate_hz / self.nominal_rate_hz - 1.0) > RATE_TOLERANCE):
            out.add(f"{self.port}_rate")
        return out


@dataclass(frozen=True, slots=True)
class AlarmEvent:
    alarm: str
    raised: bool                       # False: cleared
    t_ns: int                          # host monotonic time of the transition
    gps_minus_mono_ns: int | None      # the fusion's GPS mapping then (None: not mapped)


class Alarms:
    """Active alarms and their last :data:`ALARM_EVENTS` transitions."""

    def __init__(self, capacity: int = ALARM_EVENTS):
        self.active: dict[str, AlarmEvent] = {}
        self.events: deque[AlarmEvent] = deque(maxlen=capacity)

    def update(self, wanted: set[str], now_ns: int, gps_minus_mono_ns: int | None) -> bool:
        """Raise the alarms of ``wanted`` not yet active, clear the others; True if any changed."""
        changed = False
        for name in sorted(set(self.active) - wanted):
            self.events.append(AlarmEvent(name, False, now_ns, gps_minus_mono_ns))
            del self.active[name]
            changed = True
        for name in sorted(wanted - set(self.active)):
            ev = AlarmEvent(name, True, now_ns, gps_minus_mono_ns)
            self.active[name] = ev
            self.events.append(ev)
            changed = True
        return changed
