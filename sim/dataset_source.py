"""Real recordings on the virtual serial ports: ``compass sim --dataset datasets/NAME.toml``.

A :class:`DatasetSource` is a source for the ``compass sim`` runner (``sim/source.py``), like the
world source, but the GNSS observations are a real receiver pair's (``sim.dataset``):

* **RINEX datasets**: each receiver's epochs go to the simulated device of its type (dataset
  ``[receivers]``, default u-blox: ``drivers.gnss.ubx.simulated``; ``ashtech`` gives MCA/PBN/SNV)
  with their real pseudorange, carrier phase, Doppler, C/N0 and the lock time and half-cycle
  state mapped from the RINEX loss-of-lock indicators (``sim.dataset_play``). The device sends
  them at each epoch's time tag plus :data:`OUTPUT_LATENCY_S`, and the navigation messages
  (u-blox RXM-SFRBX subframes, Ashtech SNV) rebuilt from the navigation file's ephemerides, as
  it does for the world source (``sim.world.BroadcastSky``). It answers the daemon's
  configuration commands.
* **u-blox log datasets**: each receiver's log is played byte for byte, each stretch from one
  RXM-RAWX to the next (``sim.ubx_log``) at that RAWX's time tag plus :data:`OUTPUT_LATENCY_S`,
  serialised at :data:`LOG_BAUDRATE`. A log answers nothing.

Time: run time 0 is the first epoch of either receiver, and run time ``t`` is ``t x speed``
seconds of the recording (``--speed N``: N times faster; the receivers' output latency and
serialisation shrink with it, the IMU does not). The IMU bridge and the magnetometer are the
simulator's (``sim.world.ImuGenerator``, the scenario defaults of ``[imu]``, seed ``--seed``),
on a static tripod at the truth's yaw and pitch (``[truth] baseline_enu_m``) at the master's
position, in run time.

Truth (``sim/truth.py``, format 2): the header, attitude rows of the IMU, and one epoch row per
time tag of either receiver with the truth baseline and attitude, the satellite counts, the
receivers' clock offsets (from their position solutions) and the satellites with LLI bit 0 in
``slips``; ``refs`` and ``dd_cycles`` are empty (real data has no truth integers), so a check
judges a fix by its baseline against ``baseline_enu_m``.
"""

from __future__ import annotations

import dataclasses
import datetime as dt
import math
import threading
from pathlib import Path
from typing import Iterator

import numpy as np

from core.frames import GnssEpoch, ReceiverPosition
from core.geodesy import ecef_to_geodetic
from drivers.gnss import receiver_driver
from drivers.gnss.simulated import SimulatedEpoch
from sim import truth as truth_rows
from sim.constellation import Constellation
from sim.dataset import Dataset, gps_seconds, read_rinex
from sim.dataset_play import PlayedEpoch, played_epochs
from sim.gnss import EpochTruth
from sim.scenario import GPS_EPOCH, load_scenario
from sim.sensors import warm_up as sensors_warm_up
from sim.source import TRUTH, SimEvent
from sim.ubx_log import read_log, segments
from sim.world import REPLY_DELAY_NS, BroadcastSky, ImuGenerator, _Port, broadcast_ephemerides, merged_blocks, \
    build_trajectory

OUTPUT_LATENCY_S = 0.05        # epoch time tag -> first byte on the port (the world source's default)
RX_BAUDRATE = 115200           # the simulated devices' ports (RINEX data)
LOG_BAUDRATE = 921600          # the ports a u-blox log is played on (a USB port)
LOG_CHUNK_BYTES = 512          # a log stretch is written in pieces of at most this many bytes
TAIL_S = 1.0                   # recording time after the last epoch (its bytes go out)
PORT_NAMES = ("imu", "gnss_a", "gnss_b")


def _gpst_text(t_gps_s: float) -> str:
    return (GPS_EPOCH + dt.timedelta(seconds=math.floor(t_gps_s))).strftime("%Y-%m-%dT%H:%M:%S")


class DatasetSource:
    """The ``compass sim --dataset`` source (module docstring; the interface of ``sim/source.py``).
    ``run_dir`` holds the ports' links (``imu``, ``gnss_a``, ``gnss_b``) and the truth file
    ``truth.jsonl``."""

    def __init__(self, ds: Dataset, run_dir: str | Path = "run/sim", speed: float = 1.0, seed: int = 1):
        self._gen: _DatasetGenerator | None = None
        self._prepared = False
        self._running = False                     # events() has begun
        self._t0_ns = 0
        self._now_s = 0.0                         # run time of the latest event yielded
        self._replies: list[tuple[str, bytes]] = []
        self._lock = threading.Lock()             # the runner answers while the generator advances
        if not 0.01 <= speed <= 1000.0:
            raise ValueError(f"speed {speed}: expected 0.01..1000")
        self.ds, self.speed = ds, speed
        self.run_dir = Path(run_dir)
        self.ports = {name: str(self.run_dir / name) for name in PORT_NAMES}
        self.truth_path = str(self.run_dir / "truth.jsonl")
        self.letters = ds.dd.system_letters
        if ds.kind == "rinex":
            obs_a, obs_b, nav = read_rinex(ds)
            epochs = {"a": obs_a.epochs, "b": obs_b.epochs}
            if not epochs["a"] or not epochs["b"]:
                raise ValueError(f"{ds.file}: a receiver without epochs")
            self.t0_gps_s = min(gps_seconds(e.gps_week, e.tow_s) for r in "ab" for e in epochs[r][:1])
            week0, tow0 = divmod(self.t0_gps_s, 604800.0)
            raw = Constellation(nav.ephemerides, nav.iono, systems=("G", "E", "C", "J"))
            self.con = Constellation(broadcast_ephemerides(raw.ephemerides, int(week0), tow0), nav.iono,
                                     systems=("G", "E", "C", "J"))
            approx = {"a": obs_a.approx_ecef_m, "b": obs_b.approx_ecef_m}
            self.played = {r: played_epochs(epochs[r], self.con.store, approx[r]) for r in "ab"}
            self.sky = BroadcastSky(self.con, int(week0), tow0)
            self.idle_receivers = {r: receiver_driver(ds.receivers[r]).SimulatedReceiver(
                receiver_driver(ds.receivers[r]).SimulatedOptions(), BroadcastSky(None, int(week0), tow0), True)
                for r in "ab"}
            tags = [p.t_gps_s for r in "ab" for p in self.played[r]]
            self.master_ecef = next((p.position.ecef_m for p in self.played["a"] if math.isfinite(p.clock_s)),
                                    approx["a"])
        else:
            self.logs = {r: segments(ds.files[k].read_bytes()) for r, k in (("a", "master_ubx"), ("b", "slave_ubx"))}
            if not self.logs["a"] or not self.logs["b"]:
                raise ValueError(f"{ds.file}: a u-blox log without RXM-RAWX")
            self.t0_gps_s = min(self.logs[r][0].t_gps_s for r in "ab")
            self.idle_receivers = {}
            self.played = {r: self._log_epochs(ds.files[k], r) for r, k in (("a", "master_ubx"), ("b", "slave_ubx"))}
            tags = [s.t_gps_s for r in "ab" for s in self.logs[r]]
            self.master_ecef = next((p.position.ecef_m for p in self.played["a"] if p.position is not None), None)
        if self.master_ecef is None:
            raise ValueError(f"{ds.file}: no position of the master receiver")
        self.duration_s = (max(tags) - self.t0_gps_s) / speed + TAIL_S
        # the recording's epoch interval (the median step of the master's time tags)
        steps = np.diff([p.t_gps_s for p in self.played["a"]])
        self.epoch_interval_s = float(np.median(steps[steps > 0])) if np.any(steps > 0) else 1.0
        self.seed = seed

    @staticmethod
    def _log_epochs(path: Path, rid: str) -> list[PlayedEpoch]:
        """The epochs of a log as the daemon's parser reads them (for the truth rows and the site)."""
        frames, _ = read_log(path, rid)
        out, position = [], None
        for t, f in frames:
            if isinstance(f, ReceiverPosition):
                position = f
            elif isinstance(f, GnssEpoch):
                out.append(PlayedEpoch(t, f, position, {}, math.nan,
                                       tuple(s.sv for s in f.sats if s.slip)))
        return out

    # ---- the IMU's scenario ----
    def imu_scenario(self, duration_s: float):
        """The scenario of the simulated IMU: static at the truth's yaw and pitch, at the master."""
        lat, lon, h = ecef_to_geodetic(np.asarray(self.master_ecef, float))
        yaw, pitch = self.ds.truth_yaw_pitch_deg()
        return load_scenario({
            "scenario": {"name": self.ds.name, "duration_s": max(0.0, duration_s), "seed": self.seed,
                         "start_gpst": _gpst_text(self.t0_gps_s)},
            "site": {"lat_deg": math.degrees(lat), "lon_deg": math.degrees(lon), "height_m": float(h)},
            "trajectory": {"kind": "static", "yaw0_deg": yaw, "pitch0_deg": pitch},
            "gnss": {"a": {"type": self.ds.receivers["a"]}, "b": {"type": self.ds.receivers["b"]}},
            "ports": self.ports, "truth": {"path": self.truth_path}}, self.ds.file)

    # ---- runner interface (sim/source.py) ----
    def on_input(self, port: str, data: bytes, t_ns: int | None = None) -> list[SimEvent]:
        """What the daemon wrote to a receiver port, to its simulated device (a log answers
        nothing); the replies as in ``sim.world.WorldSource.on_input``."""
        rx = {"gnss_a": "a", "gnss_b": "b"}.get(port)
        with self._lock:
            now_s = self._now_s if t_ns is None else (t_ns - self._t0_ns) * 1e-9
            if self._running and now_s >= 0.0:
                receivers, device_now = self._gen.receivers, self._gen.device_time(now_s)
            else:                                 # before the run (compass sim --wait-start)
                receivers, device_now = self.idle_receivers, 0.0
            if rx not in receivers:
                return []
            replies = receivers[rx].answer(data, device_now)
        if t_ns is None:
            self._replies += [(port, reply) for reply in replies]
            return []
        return [SimEvent(t_ns + REPLY_DELAY_NS, port, reply) for reply in replies]

    def prepare(self) -> None:
        """Build the run's models and load the noise kernel now (the live runner calls it before
        its time origin, so the first bytes are not late)."""
        with self._lock:
            self._gen = _DatasetGenerator(self)
            self._prepared = True
        sensors_warm_up()

    def events(self, t0_ns: int, duration_s: float | None = None) -> Iterator[SimEvent]:
        duration = self.duration_s if duration_s is None else duration_s
        with self._lock:
            if not self._prepared:
                self._gen = _DatasetGenerator(self)
            self._prepared = False
            gen = self._gen
            gen.start(t0_ns)
            self._t0_ns, self._running = t0_ns, True
        yield from merged_blocks(self, gen, t0_ns, duration)


class _DatasetGenerator:
    """The run's models, block by block: the IMU in run time, the receivers in recording time
    (``device_time``: run time x speed, from the first epoch)."""

    def __init__(self, src: DatasetSource):
        self.src, self.t0_ns, self.speed = src, 0, src.speed
        self.letters = src.letters
        self.sc = src.imu_scenario(src.duration_s)
        self.imu = ImuGenerator(self.sc, build_trajectory(self.sc))
        self.horizon_margin_s = 0.0
        ds = src.ds
        baud = LOG_BAUDRATE if ds.kind == "ubx" else RX_BAUDRATE
        self.rx_ports = {r: _Port(f"gnss_{r}", baud) for r in "ab"}
        if ds.kind == "rinex":
            self.receivers = {r: receiver_driver(ds.receivers[r]).SimulatedReceiver(
                receiver_driver(ds.receivers[r]).SimulatedOptions(), src.sky, True) for r in "ab"}
        else:
            self.receivers = {}
        self.next_index = {"a": 0, "b": 0}
        self.pending: list[tuple[float, int, str, bytes]] = []
        self.n_msg = 0
        self.truth_tags = sorted({p.t_gps_s for r in "ab" for p in src.played[r]})
        self.by_tag = {r: {p.t_gps_s: p for p in src.played[r]} for r in "ab"}
        self.next_truth = 0

    def start(self, t0_ns: int) -> None:
        self.t0_ns = self.imu.t0_ns = t0_ns

    def device_time(self, t_s: float) -> float:
        return t_s * self.speed

    def _ns(self, t_s: float) -> int:
        return self.t0_ns + int(round(t_s * 1e9))

    def _tau(self, t_gps_s: float) -> float:
        return t_gps_s - self.src.t0_gps_s

    def block(self, t0_s: float, t1_s: float, last: bool) -> list[SimEvent]:
        out: list[SimEvent] = []
        if t0_s == 0.0:
            out.append(SimEvent(self._ns(0.0), TRUTH, truth_rows.encode_row(self._header())))
        self.imu.block(t0_s, t1_s, last, out)
        tau1 = t1_s * self.speed
        until = tau1 + 1e-9 if last else tau1       # epochs and truth rows before this; the last
        self._truth_rows(until, out)                # block's messages all go out
        if self.src.ds.kind == "rinex":
            self._rinex_block(t0_s * self.speed, tau1, until)
        else:
            self._log_block(until)
        self.pending.sort(key=lambda m: (m[0], m[1]))
        horizon = math.inf if last else tau1
        n = 0
        for t_ready, _, r, data in self.pending:
            if t_ready >= horizon:
                break
            out.append(SimEvent(self._ns(self.rx_ports[r].send(t_ready, data) / self.speed), f"gnss_{r}", data))
            n += 1
        del self.pending[:n]
        return out

    def _push(self, t_ready: float, r: str, data: bytes) -> None:
        self.pending.append((t_ready, self.n_msg, r, data))
        self.n_msg += 1

    def _rinex_block(self, tau0: float, tau1: float, until: float) -> None:
        for r in "ab":
            played = self.src.played[r]
            while self.next_index[r] < len(played) and self._tau(played[self.next_index[r]].t_gps_s) < until:
                p = played[self.next_index[r]]
                self.next_index[r] += 1
                tau = self._tau(p.t_gps_s)
                e = SimulatedEpoch(tau, tau, tau + OUTPUT_LATENCY_S, self._selected(p.epoch), p.position,
                                   {sv: v for sv, v in p.el_az_deg.items() if sv[0] in self.letters}, {})
                for data in self.receivers[r].epoch_messages(e):
                    self._push(e.t_ready_s, r, data)
        for r in "ab":
            for t_ready, data in self.receivers[r].navigation_messages(tau0, tau1):
                self._push(t_ready, r, data)

    def _selected(self, epoch: GnssEpoch) -> GnssEpoch:
        """The part of a RINEX epoch the receiver plays: the systems of the dataset's ``[gnss_dd]
        systems`` (what the daemon configures the receiver to track)."""
        if all(s.system in self.letters for s in epoch.sats):
            return epoch
        return dataclasses.replace(epoch, sats=tuple(s for s in epoch.sats if s.system in self.letters))

    def _log_block(self, tau1: float) -> None:
        for r in "ab":
            segs = self.src.logs[r]
            while self.next_index[r] < len(segs) and self._tau(segs[self.next_index[r]].t_gps_s) < tau1:
                seg = segs[self.next_index[r]]
                self.next_index[r] += 1
                t_ready = self._tau(seg.t_gps_s) + OUTPUT_LATENCY_S
                for k in range(0, len(seg.data), LOG_CHUNK_BYTES):
                    self._push(t_ready, r, seg.data[k:k + LOG_CHUNK_BYTES])

    # ---- truth ----
    def _header(self) -> dict:
        src, ds = self.src, self.src.ds
        yaw, pitch = ds.truth_yaw_pitch_deg()
        week0, tow0 = divmod(src.t0_gps_s, 604800.0)
        return {"type": "header", "format": truth_rows.FORMAT, "t_mono_ns": self.t0_ns, "t_s": 0.0,
                "yaw_deg": round(yaw, 9), "scenario": ds.name, "seed": src.seed,
                "baseline_m": round(ds.baseline_length_m, 9),
                "site_llh_deg_m": [self.sc.site.lat_deg, self.sc.site.lon_deg, self.sc.site.height_m],
                "start_week": int(week0), "start_tow_s": tow0, "receivers": dict(ds.receivers),
                "imu_setup": self.sc.imu.setup, "imu_transport": self.sc.imu.transport,
                "dd_convention": truth_rows.DD_CONVENTION, "dataset": ds.file, "speed": src.speed,
                "pitch_deg": round(pitch, 9)}

    def _truth_rows(self, tau1: float, out: list) -> None:
        ds = self.src.ds
        yaw, pitch = ds.truth_yaw_pitch_deg()
        euler = np.radians([0.0, pitch, yaw])
        while self.next_truth < len(self.truth_tags) and self._tau(self.truth_tags[self.next_truth]) < tau1:
            t_gps = self.truth_tags[self.next_truth]
            k = self.next_truth
            self.next_truth += 1
            eps = {r: self.by_tag[r].get(t_gps) for r in "ab"}
            t_s = self._tau(t_gps) / self.speed
            week, tow = divmod(t_gps, 604800.0)
            tr = EpochTruth(k, t_s, int(week), tow, np.asarray(ds.baseline_enu_m), euler, {}, {}, {},
                            {r: eps[r] is None or not eps[r].epoch.sats for r in "ab"},
                            {r: len(eps[r].epoch.sats) if eps[r] is not None else 0 for r in "ab"},
                            {r: eps[r].clock_s for r in "ab" if eps[r] is not None and math.isfinite(eps[r].clock_s)},
                            {r: list(eps[r].lli_slips) if eps[r] is not None else [] for r in "ab"})
            out.append(SimEvent(self._ns(t_s), TRUTH, truth_rows.encode_row(truth_rows.epoch_row(self._ns(t_s), tr))))



def receiver_logs(src: DatasetSource, duration_s: float | None = None, t0_ns: int = 0) -> dict[str, bytes]:
    """What each receiver port of ``src`` carries when nobody talks to it: for a RINEX dataset
    played as u-blox receivers, the two logs the receivers would have written (RXM-RAWX, NAV-PVT,
    RXM-SFRBX), which a dataset can name as ``master_ubx`` / ``slave_ubx``."""
    out = {"a": bytearray(), "b": bytearray()}
    for ev in src.events(t0_ns, duration_s):
        if ev.port in ("gnss_a", "gnss_b"):
            out[ev.port[-1]] += ev.data
    return {r: bytes(v) for r, v in out.items()}
