"""The attitude loop's estimator hook, and the walking skeleton's estimator.

The daemon and ``compass replay`` drive one estimator object through the same calls, in
sample order (see ``service.pipeline``):

* ``on_gyro(rec)`` once per gyro sample (a ``core.frames.GYRO_DTYPE`` record); this paces the
  loop, and after it the loop may call ``output()``;
* ``on_accel(rec)`` / ``on_mag(rec)`` for ``ACC_DTYPE`` / ``MAG_DTYPE`` records strictly older
  than the next gyro sample;
* ``on_gnss(frame, t_rx_ns)`` for each GNSS frame (``GnssEpoch``, ``KeplerEphemeris`` ...), once
  the gyro samples have passed its receive time by the pipeline's hold-off;
* ``output()`` returns the JSON-ready payload fields (units in the names, at least
  ``yaw_deg`` and ``source``), or None while there is nothing to publish.

An estimator reads no clock: every time comes from the records.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Protocol

from core.params import check


class Estimator(Protocol):
    def on_gyro(self, rec) -> None: ...
    def on_accel(self, rec) -> None: ...
    def on_mag(self, rec) -> None: ...
    def on_gnss(self, frame: Any, t_rx_ns: int) -> None: ...
    def output(self) -> dict | None: ...


@dataclass(frozen=True)
class GyroYawParams:
    """The skeleton's z-rate integrator (``[gyro_yaw]`` in the configuration)."""

    initial_yaw_deg: float = 0.0    # heading at start (no GNSS in the skeleton yet)
    max_gap_s: float = 0.5          # a longer gap between gyro samples is not integrated

    def __post_init__(self):
        check(0.0 <= self.initial_yaw_deg < 360.0, "initial_yaw_deg", "a heading in [0, 360) deg")
        check(0.0 < self.max_gap_s <= 10.0, "max_gap_s", "0 < max_gap_s <= 10 s")


class GyroYawIntegrator:
    """Yaw from the body-z rate alone, for a levelled tripod: yaw_dot = omega_z (body z down,
    so a positive z rate turns clockwise seen from above, i.e. increases yaw). Trapezoidal
    integration over the sample times; gaps longer than ``max_gap_s`` are skipped and counted."""

    source = "inertial_gyro"

    def __init__(self, params: GyroYawParams = GyroYawParams()):
        self.params = params
        self.yaw_rad = math.radians(params.initial_yaw_deg)
        self._t_ns: int | None = None
        self._rate_rps = 0.0
        self.gaps = 0

    def on_gyro(self, rec) -> None:
        rate = float(rec["rate_rps"][2])
        t_ns = int(rec["t_ns"])
        if math.isnan(rate):
            return
        if self._t_ns is not None:
            dt_s = (t_ns - self._t_ns) * 1e-9
            if 0.0 <= dt_s <= self.params.max_gap_s:
                self.yaw_rad += 0.5 * (self._rate_rps + rate) * dt_s
            else:
                self.gaps += 1
        self._t_ns = t_ns
        self._rate_rps = rate

    def on_accel(self, rec) -> None:
        pass

    def on_mag(self, rec) -> None:
        pass

    def on_gnss(self, frame, t_rx_ns: int) -> None:
        pass

    def output(self) -> dict | None:
        if self._t_ns is None:
            return None
        return {"yaw_deg": math.degrees(self.yaw_rad) % 360.0, "source": self.source}
