"""The daemon's GNSS fixer: the fusion object built from the configuration, and the 1 Hz fixer
thread beside the 265 Hz attitude loop.

* :func:`build_fusion(cfg)` -- ``core.fusion.Fusion`` (inertial filter in the IMU's set-up +
  GNSS compass) with a ``core.fusion.SyncLink``: everything runs in the caller's thread
  (``compass replay``, tests). ``service.pipeline.make_estimator`` uses it when both receivers
  are configured.
* :func:`start_fixer(pipeline, session, device_id)` -- the live daemon: moves the fusion's GNSS
  engine into a :class:`FixerThread` and links the two threads by two SPSC rings
  (:class:`RingLink`): GNSS frames with the inertial hint of their epoch go from the attitude
  loop to the fixer, ``core.gnss.fix_records.FixEvent`` results come back and are fused at their
  measurement time (the attitude filter re-runs its short history). The fixer publishes
  every epoch's outcome on ``compass/<device_id>/fix`` (``service.payloads.fix_payload``,
  docs/protocol.md).
  The search kernels are numba ``nogil``, so a search does not hold up the attitude loop.
* :func:`warm_up` -- compile (or load from numba's cache) the ambiguity and attitude kernels and
  run the fixer once, before the service reports ready.
"""

from __future__ import annotations

import logging
import math
import threading
import time

import numpy as np
import zenoh

from core.aiding_switch import AidingSwitch
from core.attitude import AttitudeFilter
from core.constants import LAMBDA_L1_M
from core.fusion import Fusion, SyncLink
from core.gnss.ambiguity import warm_up as ambiguity_warm_up
from core.gnss.dd import DdEpoch, dd_covariance
from core.gnss.engine import GnssEngine
from core.gnss.fix_records import AttitudeHint
from core.gnss.fixer import GnssFixer
from core.gnss.fusion_params import FusionParams
from core.magcal import MagCalibration
from core.ring import Ring
from service.payloads import fix_payload, to_json
from service.zenoh_io import key

log = logging.getLogger("compass.fixer")

WAIT_S = 0.2


def build_fusion(cfg, link=None) -> Fusion:
    """The fusion of a configuration; ``link`` replaces the default SyncLink around a GnssEngine
    of the configuration (``compass ttff`` passes its collector)."""
    setup = cfg.imu.setup if cfg.imu is not None else "yaw_only"
    if link is None:
        link = SyncLink(GnssEngine(cfg.section("fusion"), cfg.section("gnss_dd"), cfg.section("gnss_float")))
    initial_yaw = math.radians(cfg.section("gyro_yaw").initial_yaw_deg)
    att = AttitudeFilter(cfg.section("attitude"), setup, initial_yaw_rad=initial_yaw)
    switch = AidingSwitch(MagCalibration(cfg.section("magcal")), cfg.section("aiding"))
    return Fusion(cfg.section("fusion"), att, link, switch=switch)


class RingLink:
    """The attitude loop's side of the fixer thread: ``submit`` and ``poll`` as in SyncLink."""

    def __init__(self, engine: GnssEngine, capacity: int = 1024):
        self.engine = engine
        self.to_fixer = Ring(capacity, object, "to_fixer")       # producer: attitude loop
        self.from_fixer = Ring(capacity, object, "from_fixer")   # producer: fixer thread
        self.wakeup = threading.Event()

    def submit(self, frame, t_rx_ns: int, hint) -> None:
        self.to_fixer.push((frame, t_rx_ns, hint))
        self.wakeup.set()

    def poll(self) -> list:
        if not self.from_fixer.available():
            return []
        return list(self.from_fixer.read())


class FixerThread(threading.Thread):
    """Runs the GNSS engine on the frames of a :class:`RingLink` and publishes each FixEvent
    (``publish(text)`` with its JSON fix payload)."""

    def __init__(self, link: RingLink, publish=None, notify=None):
        super().__init__(name="gnss-fixer", daemon=True)
        self.link = link
        self.publish = publish
        self.notify = notify                # called after results were queued (wakes the loop)
        self.stop_event = threading.Event()
        self.counters = {"frames": 0, "epochs": 0, "errors": 0, "busy_s": 0.0}

    def stop(self) -> None:
        self.stop_event.set()
        self.link.wakeup.set()

    def run(self) -> None:
        link, c = self.link, self.counters
        while not self.stop_event.is_set():
            link.wakeup.wait(WAIT_S)
            link.wakeup.clear()
            for frame, t_rx_ns, hint in link.to_fixer.read():
                c["frames"] += 1
                t0 = time.perf_counter()
                try:
                    events = link.engine.on_frame(frame, t_rx_ns, hint)
                except Exception:
                    c["errors"] += 1
                    if c["errors"] <= 10:
                        log.exception("fixer: frame %s failed", type(frame).__name__)
                    continue
                c["busy_s"] += time.perf_counter() - t0
                for ev in events:
                    c["epochs"] += 1
                    link.from_fixer.push(ev)
                    if self.notify is not None:
                        self.notify()
                    if self.publish is not None:
                        try:
                            self.publish(to_json(fix_payload(ev)))
                        except Exception:
                            c["errors"] += 1
                            log.exception("fixer: publishing failed")

    def status(self) -> dict:
        c = dict(self.counters)
        c["busy_s"] = round(c["busy_s"], 3)
        c["lost"] = self.link.to_fixer.lost + self.link.from_fixer.lost
        return c


def start_fixer(pipeline, session, device_id: str) -> FixerThread | None:
    """Move the fusion's GNSS engine into its own thread; None if the estimator has none."""
    est = pipeline.estimator
    if not isinstance(est, Fusion) or not isinstance(est.link, SyncLink):
        return None
    link = RingLink(est.link.engine)
    pub = session.declare_publisher(key(device_id, "fix"), encoding=zenoh.Encoding.APPLICATION_JSON)
    thread = FixerThread(link, pub.put, notify=pipeline.wakeup.set)
    thread.publisher = pub
    est.link = link                      # before any frame: the loop has not started yet
    thread.start()
    return thread


def warm_up() -> float:
    """Compile or load every numba kernel the fusion uses and run one fix; returns seconds."""
    t0 = time.perf_counter()
    ambiguity_warm_up()
    att = AttitudeFilter(setup="leveled")
    att.step(1_000_000, np.array([np.nan, 0.0, 0.0]), np.array([0.0, np.nan, -9.8]), None)
    att.output()
    # one single-epoch fix of a 0.2 m baseline seen by 6 satellites, exact phases
    los = np.array([[0.3, 0.5, 0.81], [-0.6, 0.2, 0.77], [0.1, -0.7, 0.7], [0.8, -0.1, 0.59],
                    [-0.2, -0.4, 0.89], [0.0, 0.0, 1.0]])
    los /= np.linalg.norm(los, axis=1)[:, None]
    r = np.array([0.1, 0.17, 0.0])
    h = (los[:5] - los[5]) / LAMBDA_L1_M
    var = np.full(5, 2e-5)
    svs = ("G01", "G02", "G03", "G04", "G05")
    dd = DdEpoch(week=2320, tow_s=0.0, t_gps_s=0.0, refs={"G": "G06"}, prev_refs={}, ref_slips=frozenset(),
                 svs=svs, row_ref=("G06",) * 5, wavelength_m=np.full(5, LAMBDA_L1_M),
                 phase_cyc=h @ r + 3.0, code_m=LAMBDA_L1_M * h @ r, h_cyc_per_m=h,
                 cov_phase_cyc2=dd_covariance(var, 2e-5), cov_code_m2=dd_covariance(var * 1e4, 0.2),
                 slip=np.ones(5, bool), el_rad=np.full(5, 0.8), az_rad=np.zeros(5),
                 los_enu=los[:5], ref_el_rad={"G06": 1.5}, ref_los_enu={"G06": los[5]}, master_ecef_m=np.zeros(3),
                 lat_rad=0.6, lon_rad=2.4, clock_a_s=0.0, clock_b_s=0.0, align_s=0.0)
    GnssFixer(FusionParams()).update(dd, AttitudeHint(0, float(np.arctan2(r[0], r[1])), 0.05, 0.0, 0.05))
    return time.perf_counter() - t0
