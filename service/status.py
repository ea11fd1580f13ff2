"""The daemon's health report (``compass/<device_id>/status``, every ``output.status_period_s``
and at once when an alarm is raised or cleared): the loop's rate and lag (:class:`LoopStats`),
each port's counters (:func:`port_counters`) and stream state and the alarms
(``service.health``), assembled by ``service.payloads.status_payload``. Every field:
docs/protocol.md; the daemon adds ``state``, ``fusion`` and ``nmea``.
"""

from __future__ import annotations

from service.payloads import status_payload


class LoopStats:
    """Rate and lag of the attitude loop, measured by the daemon (the pipeline has no clock)."""

    def __init__(self, now_ns: int):
        self._t_last = now_ns
        self._steps_last = 0
        self.steps = 0
        self.worst_lag_ns = 0
        self.worst_lag_total_ns = 0

    def record(self, n_steps: int, lag_ns: int) -> None:
        self.steps += n_steps
        if lag_ns > self.worst_lag_ns:
            self.worst_lag_ns = lag_ns
        if lag_ns > self.worst_lag_total_ns:
            self.worst_lag_total_ns = lag_ns

    def snapshot(self, now_ns: int, reset: bool = True) -> dict:
        """Rate and worst lag since the last reset (the periodic status resets; one published
        at once for an alarm does not, so its figures cover the period so far)."""
        dt = (now_ns - self._t_last) * 1e-9
        rate = (self.steps - self._steps_last) / dt if dt > 0 else 0.0
        out = {"rate_hz": round(rate, 2), "worst_lag_ms": round(self.worst_lag_ns * 1e-6, 3),
               "worst_lag_ms_total": round(self.worst_lag_total_ns * 1e-6, 3), "steps": self.steps}
        if reset:
            self._t_last, self._steps_last, self.worst_lag_ns = now_ns, self.steps, 0
        return out


def device_alarms(pipeline) -> set[str]:
    """The IMU decoder's active device alarms, as ``imu.<sensor>:<reason>``."""
    if pipeline.imu is None:
        return set()
    return {f"imu.{k}:{r}" for k, v in pipeline.imu.status()["alarms_active"].items() for r in v}


def port_counters(readers: dict, pipeline) -> dict:
    """Per port: its reader's state and counters, its parser's, the IMU decoder and lost samples."""
    ports = {}
    imu = pipeline.imu.status() if pipeline.imu is not None else None
    for name, reader in readers.items():
        st = reader.status()
        if name == "imu" and imu is not None:
            st["decoder"] = imu
            st["lost_samples"] = pipeline.lost_samples()
        elif name.startswith("gnss_"):
            st["lost_samples"] = pipeline.gnss[name[5:]].lost
        ports[name] = st
    return ports


def build_status(now_ns: int, start_ns: int, device_id: str, readers: dict, pipeline,
                 loop: LoopStats, streams: dict, alarms, recorder=None, periodic: bool = True) -> dict:
    c = pipeline.counters
    return status_payload(now_ns, pipeline.gps_minus_mono_ns, now_ns - start_ns, device_id,
                          port_counters(readers, pipeline), streams, alarms,
                          {**loop.snapshot(now_ns, reset=periodic), "late_gnss": c["late_gnss"], "late_gyro": c["late_gyro"],
                           "gnss_without_gyro": c["gnss_without_gyro"], "ring_lost": pipeline.gyro.lost},
                          dict(recorder.counters) if recorder is not None else None)
