"""The attitude loop's estimator with the inertial filter alone.

:class:`AttitudeEstimator` is what ``service.pipeline`` drives (its ``Estimator`` protocol) when
no GNSS compass is wired; ``core.fusion.Fusion`` replaces it when both receivers are. Its output
is a :class:`core.attitude.sample.AttitudeSample` (radians); the service builds the payload.
"""

from __future__ import annotations

from core.attitude.filter import AttitudeFilter
from core.attitude.params import AttitudeParams
from core.attitude.sample import AttitudeSample, sample_from_output


class AttitudeEstimator:
    """The attitude loop's estimator (``service.pipeline.Estimator``) with the inertial filter
    alone: gyro, accelerometer and magnetometer records in, attitude samples out.

    GNSS frames are not handled here (``core.fusion.Fusion`` wraps the same filter with the GNSS
    compass and replaces this object when GNSS is wired). Accelerometer and magnetometer records
    older than a gyro sample are applied with it (the newest of each kind). Until an aiding sets
    the yaw, it starts from ``initial_yaw_rad`` with the filter's initial (large) sigma; the
    magnetometer aids only once a reference field is set (``filter.set_mag_reference``, e.g.
    from ``core.wmm.local_field``). ``source``: ``inertial_mag`` while a magnetometer yaw was
    fused within ``mag_timeout_s``, else ``inertial_gyro``.
    """

    def __init__(self, params: AttitudeParams | None = None, setup: str = "leveled",
                 initial_yaw_rad: float = 0.0, mag_timeout_s: float = 2.0):
        self.filter = AttitudeFilter(params, setup, initial_yaw_rad=initial_yaw_rad)
        self.mag_timeout_ns = int(mag_timeout_s * 1e9)
        self._acc = None
        self._mag = None
        self._out = None

    def on_accel(self, rec) -> None:
        self._acc = rec["accel_mps2"]

    def on_mag(self, rec) -> None:
        self._mag = rec["field_ut"]

    def on_gnss(self, frame, t_rx_ns: int) -> None:
        pass

    def on_gyro(self, rec) -> None:
        out = self.filter.step(int(rec["t_ns"]), rec["rate_rps"], self._acc, self._mag)
        self._acc = self._mag = None
        if out["t_ns"] >= 0 and out["t_ns"] == rec["t_ns"]:
            self._out = out

    def source(self) -> str:
        o = self._out
        if o is not None and o["t_last_mag_ns"] >= 0 and o["t_ns"] - o["t_last_mag_ns"] <= self.mag_timeout_ns:
            return "inertial_mag"
        return "inertial_gyro"

    def output(self) -> AttitudeSample | None:
        """The newest estimate (no yaw rate: this estimator gives none), None before the first."""
        o = self._out
        if o is None:
            return None
        return sample_from_output(o, self.source(), o["sigma_yaw_rad"])

    def status(self) -> dict:
        return {"setup": self.filter.setup, **self.filter.counters()}
