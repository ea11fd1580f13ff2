"""``compass run``: the daemon.

Threads: one :class:`drivers.transport.SerialReader` per configured port (bytes -> recorder,
parser, sink -> rings; a CAN IMU bridge gets a :class:`drivers.imu.can_bridge.CanReader`) and the
attitude loop, woken by each gyro sample and each GNSS frame (it waits on the pipeline's event,
with a 0.05 s timeout so that it keeps up the GNSS heading, status, alarms and watchdog while
no samples come). The loop runs :meth:`service.pipeline.Pipeline.step` with the clock's time,
publishes the attitude payloads, checks every port's stream (``service.health``: ok, silent,
lost, the gyro rate) and publishes the status every ``output.status_period_s`` and at once
when an alarm is raised or cleared; it pings the systemd watchdog.
The main thread only waits for SIGTERM/SIGINT, then stops the loop and the readers, flushes
and closes the recording and the zenoh session, and exits 0.

Start-up fails in one line: every failure before READY (the configuration, a recorder
directory that cannot be created, a zenoh endpoint that cannot be opened, two ports on one
device, anything unforeseen) is a :class:`StartupError` whose message names the file, key or
port and the cause; ``compass run`` prints it as its last line, without a traceback, and exits
2, which ``Restart=on-failure`` does not take for a crash to retry at once (systemd/compass.service).
"""

from __future__ import annotations

import logging
import re
import signal
import sys
import threading
import time

import zenoh

from drivers.imu.can_bridge import CanReader, bus_factory
from drivers.recording import RecordingWriter
from drivers.transport import SerialReader
from service.config import ConfigError, load
from service.fixer import start_fixer
from service.fixer import warm_up as fixer_warm_up
from service.nmea import NmeaWriter
from service.health import DEFAULT_EPOCH_INTERVAL_S, Alarms, StreamHealth
from service.payloads import fusion_status, to_json
from service.pipeline import IMU_PORT, Pipeline, gnss_port_name
from service.sdnotify import Notifier
from service.state_store import StatePersistence, StateStore, sensor_fingerprint
from service.status import LoopStats, build_status, device_alarms
from service.zenoh_io import Publishers, daemon_session

log = logging.getLogger("compass")

WAKE_TIMEOUT_S = 0.05
FLUSH_PERIOD_NS = 1_000_000_000


def add_arguments(p):
    p.add_argument("--config", required=True, help="configuration TOML file")
    p.add_argument("--json", action="store_true",
                   help="also print every published attitude payload as a JSON line on stdout")


class StartupError(Exception):
    """A failure before READY; ``str()`` is the one line shown (file, key or port, and why)."""


def _zenoh_reason(e: Exception) -> str:
    """A zenoh error without its Rust source locations ("... at /root/.cargo/...rs:61.")."""
    return re.sub(r"\s*\bat \S+\.rs:\d+\.?|[][]", "", str(e)).strip(" .")


def _shared_ports(cfg) -> str:
    """"" or which two keys name the same device (two readers would split its bytes)."""
    seen: dict[str, str] = {}
    ports = [("imu.port", cfg.imu.port if cfg.imu is not None and cfg.imu.transport == "serial" else "")]
    ports += [(f"gnss.{k}.port", rx.port) for k, rx in sorted(cfg.gnss.items())]
    ports += [("nmea.port", cfg.nmea.port if cfg.nmea is not None else "")]
    for key, port in ports:
        if not port or port.startswith("loop://"):
            continue
        if port in seen:
            return f"{cfg.source}: {key}: a port of its own ({port!r} is also {seen[port]})"
        seen[port] = key
    return ""


def load_pipeline(path: str):
    """Configuration and pipeline, or ConfigError naming the file and key (a receiver type
    whose driver needs a missing package is one: ``service.config.build``)."""
    cfg = load(path)
    return cfg, Pipeline(cfg)


class Daemon:
    def __init__(self, cfg, pipeline: Pipeline, json_out=None, clock=time.monotonic_ns, env=None):
        self.cfg = cfg
        self.pipeline = pipeline
        self.json_out = json_out
        self.clock = clock
        self.notifier = Notifier(env)
        self.stop_event = threading.Event()
        self.recorder = None
        self.readers: dict[str, SerialReader | CanReader] = {}
        self.loop_errors = 0
        self.nmea: NmeaWriter | None = None
        self.fixer = None                  # service.fixer.FixerThread when GNSS is wired
        self.persist: StatePersistence | None = None
        self._session = None

    def request_stop(self, *_):
        self.stop_event.set()

    def run(self) -> int:
        """Start, report ready, serve until SIGTERM/SIGINT; 0. A failure before READY raises
        :class:`StartupError` after closing what was opened."""
        signal.signal(signal.SIGTERM, self.request_stop)
        signal.signal(signal.SIGINT, self.request_stop)
        start_ns = self.clock()
        try:
            pubs, session = self._start()
        except StartupError:
            self._abort()
            raise
        except Exception as e:               # unforeseen: still one line, never a traceback
            log.debug("start-up failed", exc_info=True)
            self._abort()
            raise StartupError(f"start-up failed: {type(e).__name__}: {e}") from None
        return self._serve(pubs, session, start_ns)

    def _start(self):
        """Everything before READY: recorder, zenoh, fixer and warm-up, readers, state."""
        cfg = self.cfg
        shared = _shared_ports(cfg)
        if shared:
            raise StartupError(shared)
        if cfg.recorder.enabled:
            try:
                self.recorder = RecordingWriter(cfg.recorder.dir, cfg.recorder.max_file_bytes,
                                                cfg.recorder.max_files)
            except OSError as e:
                raise StartupError(f"{cfg.source}: recorder.dir: a directory the daemon can create and "
                                   f"write ({cfg.recorder.dir!r}: {e.strerror or e})") from None
        try:
            self._session = daemon_session(cfg.zenoh)
        except zenoh.ZError as e:
            raise StartupError(f"{cfg.source}: zenoh.listen: endpoints the daemon can open "
                               f"({', '.join(cfg.zenoh.listen + cfg.zenoh.connect)}: {_zenoh_reason(e)})") from None
        session = self._session
        pubs = Publishers(session, cfg.device_id)
        # GNSS compass: numba kernels compiled/loaded before any port opens, fixer thread started
        self.fixer = start_fixer(self.pipeline, session, cfg.device_id)
        if self.fixer is not None:
            log.info("fusion kernels ready in %.1f s", fixer_warm_up())
        for name, spec in self.pipeline.ports.items():
            if spec.transport == "can":
                self.readers[name] = CanReader(
                    name, bus_factory(cfg.imu.can_interface, cfg.imu.can_channel), spec.parser,
                    spec.sink, recorder=self.recorder, clock=self.clock, url=spec.url)
                continue
            self.readers[name] = SerialReader(name, spec.url, spec.parser, spec.sink,
                                              baudrate=spec.baudrate, recorder=self.recorder,
                                              on_open=spec.on_open, clock=self.clock)
        if cfg.nmea is not None:
            self.nmea = NmeaWriter(cfg.nmea)
        # saved calibration / gyro bias: loaded before the loop starts, saved from it (service.state_store)
        self.persist = StatePersistence(StateStore(cfg.state.dir, sensor_fingerprint(cfg),
                                                   period_s=cfg.state.save_period_s),
                                        self.pipeline.estimator, background=True)
        self.persist.start()
        return pubs, session

    def _abort(self) -> None:
        """Close what a failed start opened (no thread runs yet but the fixer and state writer)."""
        for closer in (getattr(self.fixer, "stop", None), getattr(self.recorder, "close", None),
                       getattr(getattr(self, "_session", None), "close", None)):
            if closer is not None:
                try:
                    closer()
                except Exception:            # best effort: the process exits next
                    log.debug("closing after a failed start", exc_info=True)

    def _serve(self, pubs, session, start_ns: int) -> int:
        cfg = self.cfg
        if self.nmea is not None:
            self.nmea.start()
        loop = threading.Thread(target=self._loop, args=(pubs, start_ns), name="attitude-loop")
        for r in self.readers.values():
            r.start()
        loop.start()
        log.info("running: device %s, ports %s, zenoh %s", cfg.device_id,
                 {n: s.url for n, s in self.pipeline.ports.items()}, cfg.zenoh.listen)
        self.notifier.ready()
        while not self.stop_event.wait(0.2):
            pass
        t_stop = self.clock()
        self.notifier.stopping()
        for r in self.readers.values():
            r.stop()
        loop.join(2.0)
        for r in self.readers.values():
            r.join(2.0)
        if loop.is_alive():
            log.warning("attitude loop did not stop: last state save skipped")
        else:
            self.persist.shutdown()
        if self.nmea is not None:
            self.nmea.stop()
            self.nmea.join(2.0)
        if self.fixer is not None:
            self.fixer.stop()
            self.fixer.join(2.0)
            self.fixer.publisher.undeclare()
        if self.recorder is not None:
            self.recorder.close()
        pubs.close()
        session.close()
        self.notifier.close()
        log.info("stopped in %.0f ms", (self.clock() - t_stop) * 1e-6)
        return 0

    def _loop(self, pubs, start_ns: int) -> None:
        p, clock, cfg = self.pipeline, self.clock, self.cfg
        stats = LoopStats(clock())
        intervals = {gnss_port_name(rid): rx.epoch_interval_s for rid, rx in cfg.gnss.items()}
        streams = {name: StreamHealth(name, start_ns, imu=name == IMU_PORT,
                                      nominal_rate_hz=cfg.imu.gyro_rate_hz if cfg.imu is not None else None,
                                      expected_interval_s=intervals.get(name, DEFAULT_EPOCH_INTERVAL_S))
                   for name in p.ports}
        alarms = Alarms()
        period_ns = int(cfg.output.status_period_s * 1e9)
        next_status = clock() + period_ns
        next_flush = clock() + FLUSH_PERIOD_NS
        out, nmea = self.json_out, self.nmea
        while not self.stop_event.is_set():
            p.wakeup.wait(WAKE_TIMEOUT_S)
            p.wakeup.clear()
            try:
                steps0 = p.steps
                for payload in p.step(clock()):
                    text = to_json(payload)
                    pubs.attitude(text)
                    if nmea is not None:
                        nmea.publish(payload)
                    if out is not None:
                        out.write(text + "\n")
                now = clock()
                if p.steps > steps0:
                    stats.record(p.steps - steps0, now - p.batch_first_t_ns)
                self.persist.tick(now * 1e-9)
                changed = alarms.update(self._alarms_wanted(now, streams), now, p.gps_minus_mono_ns)
                periodic = now >= next_status
                if changed or periodic:
                    if periodic:
                        next_status += period_ns * max(1, (now - next_status) // period_ns + 1)
                    pubs.status(self._status(now, start_ns, stats, streams, alarms, periodic))
                    if out is not None:
                        out.flush()
                if self.recorder is not None and now >= next_flush:
                    next_flush = now + FLUSH_PERIOD_NS
                    self.recorder.flush()
            except Exception:
                self.loop_errors += 1
                if self.loop_errors <= 10:
                    log.exception("attitude loop step failed")
            self.notifier.watchdog_due()

    def _alarms_wanted(self, now: int, streams: dict) -> set[str]:
        """Every stream's state at ``now`` (service.health) and the alarms it and the IMU decoder raise."""
        p = self.pipeline
        wanted = device_alarms(p)
        for name, h in streams.items():
            reader = self.readers.get(name)
            act = p.activity[name]
            h.update(now, act.last_frame_ns, reader is not None and reader.state == "open",
                     tuple(act.epoch_gps_s), p.last_t_ns, p.steps)
            wanted |= h.alarms()
        return wanted

    def _status(self, now: int, start_ns: int, stats: LoopStats, streams: dict, alarms: Alarms,
                periodic: bool = True) -> dict:
        status = build_status(now, start_ns, self.cfg.device_id, self.readers, self.pipeline, stats,
                              streams, alarms, self.recorder, periodic)
        status["state"] = self.persist.status()
        if self.fixer is not None:
            est = self.pipeline.estimator
            ev = est.last_fix
            age = None if ev is None or ev.t_ns < 0 else (now - ev.t_ns) * 1e-9
            receivers = [h for n, h in streams.items() if n != IMU_PORT]
            interval = max((h.interval_s for h in receivers), default=1.0)
            # no pair without both receivers: stale as soon as one is silent or lost (service.health),
            # or when no paired epoch came for 2 intervals + 1 s though both deliver
            stale = age is None or age > 2.0 * interval + 1.0 or any(h.state != "ok" for h in receivers)
            status["fusion"] = fusion_status(est, self.fixer.status(), age, stale)
        if self.nmea is not None:
            status["nmea"] = self.nmea.status()
        return status


def main(args) -> int:
    logging.basicConfig(level=logging.INFO, stream=sys.stderr,
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    try:
        try:
            cfg, pipeline = load_pipeline(args.config)
        except ConfigError:
            raise
        except Exception as e:               # a pipeline that cannot be built: one line too
            log.debug("pipeline failed", exc_info=True)
            raise StartupError(f"{args.config}: start-up failed: {type(e).__name__}: {e}") from None
        return Daemon(cfg, pipeline, json_out=sys.stdout if args.json else None).run()
    except (ConfigError, StartupError) as e:
        print(f"compass run: {e}", file=sys.stderr, flush=True)
        return 2
