"""The attitude loop's estimator with the inertial filter alone, and its JSON payload.

:class:`AttitudeEstimator` is what ``service.pipeline`` drives (its ``Estimator`` protocol) when
no GNSS compass is wired; ``core.fusion.Fusion`` replaces it when both receivers are. The
payload (degrees, rounded) is built in :meth:`AttitudeEstimator.output`, the one place in the
attitude package that builds one.
"""

from __future__ import annotations

import math

from core.attitude.filter import AttitudeFilter
from core.attitude.params import AttitudeParams


class AttitudeEstimator:
    """The attitude loop's estimator (``service.pipeline.Estimator``) with the inertial filter
    alone: gyro, accelerometer and magnetometer records in, attitude payloads out.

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

    def output(self) -> dict | None:
        o = self._out
        if o is None:
            return None

        def deg(x):
            return round(math.degrees(float(x)), 4) if math.isfinite(x) else None

        pay = {"yaw_deg": round(math.degrees(float(o["yaw_rad"])) % 360.0, 4),
               "sigma_yaw_deg": deg(o["sigma_yaw_rad"]), "source": self.source()}
        if math.isfinite(o["pitch_rad"]):
            pay["pitch_deg"] = deg(o["pitch_rad"])
            pay["sigma_pitch_deg"] = deg(o["sigma_pitch_rad"])
        if math.isfinite(o["roll_rad"]):
            pay["roll_deg"] = deg(o["roll_rad"])
            pay["sigma_roll_deg"] = deg(o["sigma_roll_rad"])
        return pay

    def status(self) -> dict:
        return {"setup": self.filter.setup, **self.filter.counters()}
