"""The pipeline shared by the live daemon and ``compass replay``: sinks, rings and the loop step.

Reader threads (live) or the recording (replay) feed each port's parser; every parsed frame
goes to the port's sink: the IMU sink (:class:`ImuDecoder`) turns bridge frames into
``GYRO_DTYPE`` / ``ACC_DTYPE`` / ``MAG_DTYPE`` records in their rings, a GNSS sink pushes
``(t_rx_ns, frame)`` into that receiver's ring. :meth:`Pipeline.step` then runs the
estimator once per gyro sample, in order, and returns the attitude payloads to publish (built
from the estimator's ``AttitudeSample`` by ``service.payloads``).

Determinism (why replay reproduces the live run): the loop's output depends only on the
records, never on when the loop happened to wake up.

* Accelerometer and magnetometer records come from the same port as the gyro, in stream
  order, with nondecreasing sample times; the loop applies those strictly older than the gyro
  sample it is about to process. All such records were pushed before that gyro record, so they
  are visible whatever the thread timing.
* GNSS frames come from other threads. A frame received at ``t_rx_ns`` is applied before the
  first gyro sample later than ``t_rx_ns + GNSS_HOLDOFF_NS``; live, the reader has pushed it
  long before that. A frame that turns up after its turn is applied at once and counted in
  ``late_gnss`` (replay of that stretch may then differ).
* Without gyro samples the loop still runs (DESIGN.md: the heading survives the IMU). Each
  step is given the time ``now_ns``: the daemon's clock live, the record's read time in replay.
  Once ``now_ns`` is more than ``GYRO_SILENT_NS`` past the newest gyro sample (or no gyro
  sample has come at all), the GNSS frames read more than ``GNSS_HOLDOFF_NS`` before
  ``now_ns`` are applied without waiting for the gyro, in read-time order (receiver a first on
  a tie). That changes when they are applied, never their order against the gyro samples: each
  is still applied before every gyro sample later than its read time plus the hold-off. A gyro
  sample that turns up older than that afterwards (an IMU reader more than a hold-off behind) is
  counted in ``late_gyro``. The estimator's outputs without gyro (``poll``: the fixed GNSS
  headings of a gyro outage, ``core.gyro_outage``) depend only on the epochs, so replay of a
  recording with an IMU gap gives what the live run published.
"""

from __future__ import annotations

import functools
import math
import threading
from collections import deque
from dataclasses import dataclass, field
from typing import Any, Callable, Protocol

from core.attitude import AttitudeEstimator, AttitudeSample
from core.constants import SECONDS_PER_WEEK
from core.frames import ACC_DTYPE, GYRO_DTYPE, MAG_DTYPE, GnssEpoch
from core.ring import Ring
from drivers.gnss import receiver_driver
from drivers.imu.bridge import BridgeParser
from drivers.imu.can_bridge import CanBridgeParser
from drivers.imu.decoder import ImuDecoder
from service.fixer import build_fusion
from service.payloads import attitude_payload

GNSS_HOLDOFF_NS = 100_000_000      # 0.1 s: GNSS frames wait this long for the gyro stream
GYRO_SILENT_NS = 100_000_000       # 0.1 s without a gyro sample: GNSS frames no longer wait

IMU_PORT = "imu"


def gnss_port_name(receiver_id: str) -> str:
    return f"gnss_{receiver_id}"


@dataclass
class PortSpec:
    """One port of the configuration: what the daemon opens and replay feeds."""

    name: str
    url: str
    baudrate: int
    parser: Any                                  # a drivers.parser.FrameParser
    sink: Callable[[Any, int], None]
    on_open: Callable | None = None
    transport: str = "serial"                    # "can": url is can://INTERFACE/CHANNEL


@dataclass
class PortActivity:
    """What arrives on a port, for the status (``service.health``); written by its reader thread:
    the read time of the last frame (IMU: the last read that gave a gyro record; receiver: any
    typed frame), their count, and a receiver's last epoch GPS times (its epoch interval)."""

    last_frame_ns: int | None = None
    frames: int = 0
    epoch_gps_s: deque = field(default_factory=lambda: deque(maxlen=8))


class Estimator(Protocol):
    """What the loop drives, one object, in sample order (:meth:`Pipeline.step`):

    * ``on_gyro(rec)`` once per gyro sample (a ``core.frames.GYRO_DTYPE`` record); this paces the
      loop, and after it the loop may call ``output()``;
    * ``on_accel(rec)`` / ``on_mag(rec)`` for ``ACC_DTYPE`` / ``MAG_DTYPE`` records strictly older
      than the next gyro sample;
    * ``on_gnss(frame, t_rx_ns)`` for each GNSS frame (``GnssEpoch``, ``KeplerEphemeris`` ...), once
      the gyro samples have passed its receive time by ``GNSS_HOLDOFF_NS``;
    * ``output()`` returns the newest estimate as a ``core.attitude.AttitudeSample`` (SI units,
      radians), or None while there is nothing to publish; the loop builds the payload from it
      (``service.payloads.attitude_payload``);
    * optional, an estimator with GNSS: ``gnss_only_samples()`` after each ``on_gyro`` and
      ``poll()`` at the end of a step without gyro samples return the samples it publishes
      without the gyro (``core.fusion.Fusion``: the headings of a gyro outage), each published
      with the sequence number of the last loop step.

    An estimator reads no clock: every time comes from the records. The two in the daemon:
    ``core.attitude.AttitudeEstimator`` (inertial filter alone) and ``core.fusion.Fusion``
    (inertial filter + GNSS compass); ``make_estimator`` picks one.
    """

    def on_gyro(self, rec) -> None: ...
    def on_accel(self, rec) -> None: ...
    def on_mag(self, rec) -> None: ...
    def on_gnss(self, frame: Any, t_rx_ns: int) -> None: ...
    def output(self) -> AttitudeSample | None: ...


def make_estimator(cfg):
    """The estimator the configuration asks for: the inertial attitude filter (core.attitude)
    in the IMU's sensor set-up (z gyro only without an [imu] section), starting from the
    [gyro_yaw] initial heading until an aiding sets the yaw. With an IMU and both GNSS receivers
    (a, b): the fusion of the inertial filter with the GNSS compass (service.fixer.build_fusion)."""
    if cfg.imu is not None and {"a", "b"} <= set(cfg.gnss):
        return build_fusion(cfg)
    setup = cfg.imu.setup if cfg.imu is not None else "yaw_only"
    initial_yaw = math.radians(cfg.section("gyro_yaw").initial_yaw_deg)
    return AttitudeEstimator(cfg.section("attitude"), setup, initial_yaw_rad=initial_yaw)


class Pipeline:
    def __init__(self, cfg, estimator: Estimator | None = None, gyro_capacity: int = 8192):
        self.cfg = cfg
        self.estimator = estimator if estimator is not None else make_estimator(cfg)
        self.wakeup = threading.Event()
        self.gyro = Ring(gyro_capacity, GYRO_DTYPE, "gyro")
        self.acc = Ring(gyro_capacity, ACC_DTYPE, "acc")
        self.mag = Ring(gyro_capacity, MAG_DTYPE, "mag")
        self.gnss: dict[str, Ring] = {}
        self._acc_pending: deque = deque()
        self._mag_pending: deque = deque()
        self._gnss_pending: dict[str, deque] = {}
        self.decimation = cfg.output.attitude_decimation
        self.steps = 0
        self.last_t_ns: int | None = None
        self.batch_first_t_ns: int | None = None
        self.counters = {"steps": 0, "late_gnss": 0, "late_gyro": 0, "gnss_without_gyro": 0}
        self._drain = getattr(self.estimator, "gnss_only_samples", None)
        self._poll = getattr(self.estimator, "poll", None)
        self._t_applied_ns = -1                      # read time + hold-off of the last frame applied without gyro
        self.gps_minus_mono_ns: int | None = None    # the newest sample's GPS time mapping
        self.ports: dict[str, PortSpec] = {}
        self.activity: dict[str, PortActivity] = {}
        self.imu = None
        if cfg.imu is not None:
            imu = cfg.imu
            self.imu = ImuDecoder.from_config(imu, self.gyro, self.acc, self.mag, self.wakeup.set)
            self.activity[IMU_PORT] = PortActivity()
            if imu.transport == "can":
                self.ports[IMU_PORT] = PortSpec(IMU_PORT, f"can://{imu.can_interface}/{imu.can_channel}",
                                                0, CanBridgeParser(imu.can_id_prefix), self._imu_sink,
                                                transport="can")
            else:
                self.ports[IMU_PORT] = PortSpec(IMU_PORT, imu.port, imu.baudrate, BridgeParser(), self._imu_sink)
        for rid, rx in cfg.gnss.items():
            self.ports[gnss_port_name(rid)] = self._gnss_port(rid, rx)

    def _gnss_port(self, rid: str, rx) -> PortSpec:
        """The port of receiver ``rid``: its type's parser (``drivers.gnss.RECEIVERS``), a ring,
        and the type's ``configure`` hook (if it has one) with this table's options."""
        module = receiver_driver(rx.type)
        ring = Ring(256, object, gnss_port_name(rid))
        self.gnss[rid] = ring
        self._gnss_pending[rid] = deque()
        act = self.activity[gnss_port_name(rid)] = PortActivity()
        wake = self.wakeup.set

        def sink(frame, t_rx_ns, ring=ring, act=act):
            ring.push((t_rx_ns, frame))
            act.last_frame_ns = t_rx_ns
            act.frames += 1
            if isinstance(frame, GnssEpoch):
                act.epoch_gps_s.append(frame.gps_week * SECONDS_PER_WEEK + frame.tow_s)
            wake()                               # the loop runs GNSS frames without the gyro too

        configure = getattr(module, "configure", None) if rx.configure else None
        if configure is not None:
            options = rx.configure_options()
            can_enable = getattr(module, "SIGNAL_SYSTEMS", None)      # a type that can enable systems
            if can_enable is not None:
                options["systems"] = tuple(q for q in self.cfg.section("gnss_dd").system_letters if q in can_enable)
            configure = functools.partial(configure, **options)
        return PortSpec(gnss_port_name(rid), rx.port, rx.baudrate, module.parser(rid), sink, configure)

    def _imu_sink(self, frame, t_rx_ns: int) -> None:
        """The IMU decoder, and the port's activity: the last read that gave a gyro record."""
        n = self.gyro.written
        self.imu(frame, t_rx_ns)
        if self.gyro.written != n:
            act = self.activity[IMU_PORT]
            act.last_frame_ns = t_rx_ns
            act.frames += 1

    def step(self, now_ns: int | None = None) -> list[dict]:
        """Process every gyro sample available, then (``now_ns`` given and the gyro silent) the
        GNSS frames whose turn has come without it; the attitude payloads to publish, in order."""
        recs = self.gyro.read()                  # gyro first: older aux records are then visible
        for rid, ring in self.gnss.items():
            if ring.available():
                self._gnss_pending[rid].extend(ring.read())
        out: list[dict] = []
        if len(recs):
            self._gyro_batch(recs, out)
        if now_ns is not None and (self.last_t_ns is None or now_ns - self.last_t_ns > GYRO_SILENT_NS):
            self._gnss_without_gyro(now_ns)
        if self._poll is not None and not len(recs):
            self._emit(self._poll(), out)
        self.counters["steps"] = self.steps
        return out

    def _gyro_batch(self, recs, out: list) -> None:
        self._acc_pending.extend(self.acc.read())
        self._mag_pending.extend(self.mag.read())
        est, drain = self.estimator, self._drain
        self.batch_first_t_ns = int(recs[0]["t_ns"])
        if self.batch_first_t_ns <= self._t_applied_ns:
            self.counters["late_gyro"] += 1
        for rec in recs:
            t_ns = int(rec["t_ns"])
            while self._acc_pending and self._acc_pending[0]["t_ns"] < t_ns:
                est.on_accel(self._acc_pending.popleft())
            while self._mag_pending and self._mag_pending[0]["t_ns"] < t_ns:
                est.on_mag(self._mag_pending.popleft())
            for pending in self._gnss_pending.values():
                while pending and pending[0][0] + GNSS_HOLDOFF_NS < t_ns:
                    t_rx, frame = pending.popleft()
                    if self.last_t_ns is not None and t_rx + GNSS_HOLDOFF_NS < self.last_t_ns:
                        self.counters["late_gnss"] += 1
                    est.on_gnss(frame, t_rx)
            est.on_gyro(rec)
            if drain is not None:                # the epochs it took first: before this step
                self._emit(drain(), out)
            self.steps += 1
            self.last_t_ns = t_ns
            if self.steps % self.decimation == 0:
                sample = est.output()
                if sample is not None:
                    self.gps_minus_mono_ns = sample.gps_minus_mono_ns
                    out.append(attitude_payload(t_ns, sample, self.steps))

    def _gnss_without_gyro(self, now_ns: int) -> None:
        """The GNSS frames whose hold-off has passed by ``now_ns``, in read-time order."""
        due = [(pending[0][0], rid) for rid, pending in self._gnss_pending.items()
               if pending and pending[0][0] + GNSS_HOLDOFF_NS < now_ns]
        while due:
            _, rid = min(due)
            pending = self._gnss_pending[rid]
            t_rx, frame = pending.popleft()
            self.estimator.on_gnss(frame, t_rx)
            self.counters["gnss_without_gyro"] += 1
            self._t_applied_ns = max(self._t_applied_ns, t_rx + GNSS_HOLDOFF_NS)
            due = [(p[0][0], r) for r, p in self._gnss_pending.items() if p and p[0][0] + GNSS_HOLDOFF_NS < now_ns]

    def _emit(self, samples, out: list) -> None:
        for sample in samples:
            self.gps_minus_mono_ns = sample.gps_minus_mono_ns
            out.append(attitude_payload(sample.t_ns, sample, self.steps))

    def lost_samples(self) -> int:
        """Gyro samples lost on the way: bridge sequence gaps plus ring overruns."""
        lost = self.gyro.lost
        if self.imu is not None:
            lost += self.imu.missing_samples
        return lost

