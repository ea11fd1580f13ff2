"""The realistic simulated hardware (scenario ``source = "world"``): trajectory + sensor models +
two GNSS receivers -> the byte streams of the three ports, and the truth rows.

A :class:`WorldSource` is a source for the ``compass sim`` runner (``sim/source.py``): it yields
``SimEvent(t_ns, port, data)`` in time order, where ``t_ns`` is when the host would read the
bytes (device timing + transport latency), ``port`` one of

* ``imu``: the bridge microcontroller. Serial: one event per sample tick with the v1 frames
  of every chip sampled on that tick (``drivers.imu.ImuEncoder`` -> ``drivers.imu.bridge``); the
  magnetometer frames on their own ticks. CAN (``imu.transport = "can"``): the same frames as
  16-byte ``struct can_frame`` records (``drivers.imu.can_bridge``), the form a CAN recording
  stores;
* ``gnss_a`` / ``gnss_b``: what the receiver type's simulated device sends
  (``SimulatedReceiver`` of its driver, ``drivers.gnss.RECEIVERS``: e.g. u-blox RXM-RAWX +
  NAV-PVT each epoch and RXM-SFRBX of every system flown as its message pieces complete on the
  air, Ashtech PBN + MCA each epoch and SNV of GPS), serialised at the port's baud rate;

and ``truth`` rows (``sim/truth.py``). Generation runs in blocks of :data:`BLOCK_S` seconds
with every random process continued across blocks, so a run of any length (0 = forever)
streams with bounded memory and the bytes do not depend on the block size.

Receiver configuration: the bytes the daemon writes to a GNSS port go to that port's
simulated device, whose answers (ACK/NAK, polled ephemerides; ``drivers.gnss.ubx.simulated``,
``drivers.gnss.ashtech.simulated``) are sent a short time after they arrive.
"""

from __future__ import annotations

import heapq
import math
import threading
from pathlib import Path
from typing import Iterator

import can
import numpy as np

from core.wmm import local_field
from drivers.gnss import beidou_d1d2, galileo_inav, receiver_driver
from drivers.gnss.simulated import SimulatedEpoch
from drivers.imu.bridge import encode_frame
from drivers.imu.can_bridge import CAN_EFF_FLAG, CAN_EFF_MASK, RECORD, RECORD_LEN, can_id, encode_payload, encode_record
from drivers.imu.decoder import AccSettings, GyroSettings, ImuEncoder, MagSettings
from drivers.gnss.lnav import ephemeris_from_subframes, subframes_from_ephemeris, transmission_week
from sim import truth as truth_rows
from sim.constellation import Constellation, gps_time_add
from sim.fault_bytes import ByteFaults
from sim.faults import of_kind
from sim.gnss import GnssSimulator, stream
from sim.scenario import Scenario, load_scenario, parse_gpst
from sim.sensors import (DEG, BridgeTicks, ErrorChain, accel_truth_mps2, disturbance_ned_ut, gyro_truth_rps,
                         mag_distort, mag_truth_ut, normal_gravity_mps2, tick_times)
from sim.source import TRUTH, SimEvent
from sim.trajectory import MoveTerm, Trajectory, dcm_bn, hand_rotation_moves, tremor_terms

BLOCK_S = 1.0
REPLY_DELAY_NS = 20_000_000
AXIS_INDEX = {"roll": 0, "pitch": 1, "yaw": 2}


def streams(seed: int, name: str) -> tuple[np.random.Generator, ...]:
    """The four generators of one sensor's :class:`sim.sensors.ErrorChain`."""
    return tuple(stream(seed, f"{name}.{part}") for part in ("constant", "drift", "noise", "white"))


def build_trajectory(sc: Scenario) -> Trajectory:
    tc = sc.trajectory
    rng = stream(sc.scenario.seed, "trajectory")
    moves = [MoveTerm(AXIS_INDEX[m.axis], m.t_s, m.duration_s, math.radians(m.delta_deg)) for m in tc.moves]
    for _, f in of_kind(sc.faults, "saturating_slew"):
        moves.append(MoveTerm(AXIS_INDEX[f.options.axis], f.t_start_s, f.duration_s, math.radians(f.options.delta_deg)))
    tremors = []
    if tc.kind == "hand_rotation":
        h = tc.hand
        moves += hand_rotation_moves(rng, h.t_start_s, h.t_end_s, math.radians(h.rate_min_dps),
                                     math.radians(h.rate_max_dps), math.radians(h.angle_min_deg),
                                     math.radians(h.angle_max_deg), h.pause_min_s, h.pause_max_s,
                                     h.return_to_start)
        tremors = tremor_terms(rng, h.t_start_s, h.t_end_s, math.radians(tc.tremor_deg))
    euler0 = [math.radians(tc.roll0_deg), math.radians(tc.pitch0_deg), math.radians(tc.yaw0_deg)]
    return Trajectory(euler0, moves, tremors)


def broadcast_ephemerides(ephs, week: int, tow_s: float):
    """Each ephemeris as a receiver decodes it from the air (values on the LSB grid of its
    message: GPS/QZSS LNAV, Galileo I/NAV, BeiDou D1/D2), so the simulated orbits are exactly the
    ones the daemon will compute from SFRBX or SNV."""
    out = []
    for e in ephs:
        if e.system in "GJ":
            wk = transmission_week(e.week, e.toe_s, tow_s)
            out.append(ephemeris_from_subframes(*subframes_from_ephemeris(e, wk), e.prn, tow_s, ref_week=wk,
                                                system=e.system))
        elif e.system == "E":
            out.append(galileo_inav.broadcast(e, tow_s))
        elif e.system == "C":
            out.append(beidou_d1d2.broadcast(e, int(tow_s - 14.0) // 30 * 30 % 604800))
        else:
            out.append(e)
    return out


class BroadcastSky:
    """The sky as the simulated receivers see it (``drivers.gnss.simulated.Sky``): the ephemerides
    of ``con`` and GPS time ``(week0, tow0)`` at device time 0."""

    def __init__(self, con: Constellation | None, week0: int, tow0: float):
        self.con, self.week0, self.tow0 = con, week0, tow0

    def gps_time(self, t_s: float) -> tuple[int, float]:
        return gps_time_add(self.week0, self.tow0, t_s)

    def ephemeris(self, sv: str, week: int, tow_s: float):
        return self.con.ephemeris(sv, week, tow_s) if self.con is not None else None


def simulated_receivers(sc: Scenario, sky) -> dict[str, object]:
    """The simulated device of each receiver, of its type's driver (an unknown type is an error)."""
    return {r: receiver_driver(p.type).SimulatedReceiver(p.options, sky, sc.gnss.ephemeris_at_start)
            for r, p in (("a", sc.gnss.a), ("b", sc.gnss.b))}


class _Port:
    """Serialises the messages of one device port at its baud rate (8N1: 10 bits per byte)."""

    def __init__(self, name: str, baudrate: int):
        self.name = name
        self.s_per_byte = 10.0 / baudrate
        self.busy_until_s = -math.inf

    def send(self, t_ready_s: float, data: bytes) -> float:
        start = max(t_ready_s, self.busy_until_s)
        self.busy_until_s = start + len(data) * self.s_per_byte
        return self.busy_until_s


class WorldSource:
    """The source object of the ``compass sim`` runner (see the module docstring)."""

    def __init__(self, sc: Scenario, scenario_dir: Path | None = None):
        self.sc = sc
        self.ports = {k: (v or None) for k, v in sc.ports.items()}
        self.truth_path = sc.truth.path or None
        self.duration_s = sc.scenario.duration_s
        self.scenario_dir = scenario_dir or Path.cwd()
        self._replies: list[tuple[str, bytes]] = []
        self._gen: _Generator | None = None
        # the devices that answer before a run has begun (they track no satellite yet)
        self._idle_receivers = simulated_receivers(sc, BroadcastSky(None, *sc.scenario.start_week_tow()))
        self._now_s = 0.0                         # scenario time of the latest event yielded
        self._t0_ns = 0
        self._prepared = False
        self._faults: ByteFaults | None = None
        # the runner's thread answers while the generator's thread advances the same devices
        self._lock = threading.Lock()

    # ---- runner interface ----
    def on_input(self, port: str, data: bytes, t_ns: int | None = None) -> list[SimEvent]:
        """Hand what the daemon wrote to a receiver port to its simulated device. With the
        host time ``t_ns`` of the write (the live runner), the device's replies are returned, as
        events :data:`REPLY_DELAY_NS` later (none on a port a fault keeps silent); without it
        (in-process use), they come out of :meth:`events` after the event yielded last."""
        rx = {"gnss_a": "a", "gnss_b": "b"}.get(port)
        if rx is None:
            return []
        with self._lock:
            receivers = self._gen.receivers if self._gen is not None else self._idle_receivers
            now_s = self._now_s if t_ns is None else (t_ns - self._t0_ns) * 1e-9
            replies = receivers[rx].answer(data, now_s)
        if t_ns is None:
            self._replies += [(port, reply) for reply in replies]
            return []
        t_reply = t_ns + REPLY_DELAY_NS
        if self._faults is not None and self._faults.blocked(port, t_reply) is not None:
            return []
        return [SimEvent(t_reply, port, reply) for reply in replies]

    def unplugged(self) -> list[tuple[str, float, float]]:
        """(port, t_start_s, t_end_s) of every ``port_unplugged`` fault: the live runner removes
        the port's pty in the interval (its bytes are dropped in :meth:`events` already)."""
        return [(f.target, f.t_start_s, f.t_end_s) for _, f in of_kind(self.sc.faults, "port_unplugged")]

    def prepare(self) -> None:
        """Build the models now (orbits, sensor chains, compiled kernels), so that the next
        :meth:`events` starts generating at once (the live runner calls it before its time origin)."""
        with self._lock:
            # the first block of a run pays for lazy imports and kernel loading: once, here
            _Generator(self.sc, self.scenario_dir, 0).block(0.0, min(BLOCK_S, self.duration_s or BLOCK_S), False)
            self._gen = _Generator(self.sc, self.scenario_dir, 0)
            self._prepared = True

    def events(self, t0_ns: int, duration_s: float | None = None) -> Iterator[SimEvent]:
        duration = self.duration_s if duration_s is None else duration_s
        self._t0_ns = t0_ns
        with self._lock:
            if not self._prepared:
                self._gen = _Generator(self.sc, self.scenario_dir, t0_ns)
            self._prepared = False
            gen = self._gen
            gen.t0_ns = gen.imu.t0_ns = t0_ns
        faults = self._faults = ByteFaults(self.sc.faults, self.sc.scenario.seed, t0_ns,
                                           lambda t_s: float(gen.traj.state(np.array([t_s])).euler_rad[0, 2]))
        yield from faults.apply(self._device_events(gen, t0_ns, duration))

    def _device_events(self, gen: _Generator, t0_ns: int, duration: float) -> Iterator[SimEvent]:
        return merged_blocks(self, gen, t0_ns, duration)


def merged_blocks(src, gen, t0_ns: int, duration: float) -> Iterator[SimEvent]:
    """The events of ``gen`` (its ``block(t0_s, t1_s, last)`` under ``src._lock``) in time order,
    block by block: an event leaves once no later block can bring an earlier one (the
    generator's ``horizon_margin_s``); ``src._now_s`` follows the run, and the configuration
    replies queued in ``src._replies`` go out just after the event that follows them. Shared by
    the world source and the dataset player (``sim.dataset_source``)."""
    heap: list = []
    seq = 0
    block = 0
    while duration == 0 or block * BLOCK_S < duration:
        t1 = (block + 1) * BLOCK_S if duration == 0 else min((block + 1) * BLOCK_S, duration)
        with src._lock:
            new = gen.block(block * BLOCK_S, t1, last=(duration != 0 and t1 >= duration))
        for ev in new:
            heapq.heappush(heap, (ev.t_ns, seq, ev))
            seq += 1
        limit = t0_ns + round((t1 + gen.horizon_margin_s) * 1e9)
        while heap and heap[0][0] < limit:
            ev = heapq.heappop(heap)[2]
            src._now_s = (ev.t_ns - t0_ns) * 1e-9
            while src._replies:
                port, data = src._replies.pop(0)
                yield SimEvent(ev.t_ns + REPLY_DELAY_NS, port, data)
            yield ev
        block += 1
    while heap:
        yield heapq.heappop(heap)[2]


class ImuGenerator:
    """The IMU bridge of a run: gyros, accelerometer and magnetometer on the ``imu`` port, and the
    truth file's attitude rows, for a trajectory ``traj`` at the site of ``sc`` (the scenario's
    ``[imu]``, ``[truth]``, ``[site]``, start time and IMU faults), advanced block by block. The
    world source and the dataset player (``sim.dataset_source``) both use it."""

    def __init__(self, sc: Scenario, traj: Trajectory, t0_ns: int = 0):
        self.sc = sc
        self.traj = traj
        self.t0_ns = t0_ns                        # host time of scenario time 0
        seed = sc.scenario.seed
        self.lat, self.lon, self.h = sc.site.llh()
        im = sc.imu
        # the chips the scenario names, configured as it says (drivers.imu.CHIPS)
        self.encoder = ImuEncoder(im.setup, GyroSettings(chip=im.gyro.chip, options=im.gyro.options),
                                  AccSettings(chip=im.accel.chip, options=im.accel.options),
                                  MagSettings(chip=im.mag.chip, options=im.mag.options))
        self.rate = im.bridge.rate_hz
        brng = stream(seed, "bridge")
        self.clock_ppm = im.bridge.clock_ppm if im.bridge.clock_ppm is not None else brng.standard_normal() * 20.0
        self.t_us0 = im.bridge.t_us0 if im.bridge.t_us0 is not None else int(brng.integers(0, 2 ** 32))
        self.latency_rng = stream(seed, "imu.latency")
        self.mag_latency_rng = stream(seed, "mag.latency")
        self.gyro = ErrorChain(im.gyro, streams(seed, "gyro"), self.rate, im.gyro.options.full_scale)
        self.accel = ErrorChain(im.accel, streams(seed, "accel"), self.rate, im.accel.options.full_scale)
        self.mag = ErrorChain(im.mag, streams(seed, "mag"), im.mag.options.rate_hz, im.mag.options.full_scale,
                              white_sd=im.mag.white_sd)
        self.g = normal_gravity_mps2(self.lat, self.h)
        start = parse_gpst(sc.scenario.start_gpst)
        self.field_ned = (np.asarray(im.mag.field_ned_ut) if im.mag.field_ned_ut is not None
                          else local_field(self.lat, self.lon, self.h, start).field_ned_ut)
        self.truth_every = max(1, int(round(self.rate / sc.truth.rate_hz)))
        self.ticks = BridgeTicks(self.rate, self.clock_ppm, self.t_us0, self.truth_every,
                                 [(f.t_start_s, f.t_end_s, f.options.rate_hz)
                                  for _, f in of_kind(sc.faults, "imu_rate_change")], sc.truth.rate_hz)
        self.glitches = of_kind(sc.faults, "gyro_glitch")
        self.k_mag = 0
        self.last_gyro_dps = None
        self.last_internal = -1
        self.imu_port = _Port("imu", 921600)

    def _ns(self, t_s: float) -> int:
        return self.t0_ns + int(round(t_s * 1e9))

    def block(self, t0_s, t1_s, last, out) -> None:
        """The IMU port's events and the attitude truth rows of ``[t0_s, t1_s)`` into ``out``."""
        sc, im = self.sc, self.sc.imu
        msgs: list[tuple[float, int, float, bytes]] = []      # (sample time, kind, ready, bytes)
        scale = 1.0 + self.clock_ppm * 1e-6
        t, t_us, truth_tick = self.ticks.block(t1_s, last)
        if t.size:
            st = self.traj.state(t)
            c_bn = dcm_bn(st.euler_rad)
            gyro = self.gyro.sample(gyro_truth_rps(c_bn, st.omega_nb_b_rps, self.lat, im.gyro.earth_rate) / DEG)
            for _, f in self.glitches:
                self._glitch(gyro, t, f)
            acc = self.accel.sample(accel_truth_mps2(c_bn, st.omega_nb_b_rps, st.omega_dot_b_rps2, self.g,
                                                     im.accel.lever_arm_m))
            lat_us = im.bridge.latency_us + self.latency_rng.uniform(0.0, im.bridge.jitter_us, t.size)
            new_data = np.ones(t.size, bool)
            if im.gyro.internal_rate_hz > 0.0:
                internal = np.floor(t * im.gyro.internal_rate_hz).astype(np.int64)
                prev = np.concatenate(([self.last_internal], internal[:-1]))
                new_data = internal != prev
                self.last_internal = int(internal[-1])
            rates = gyro.value
            for i in range(t.size):
                if not new_data[i] and self.last_gyro_dps is not None:
                    rates[i] = self.last_gyro_dps
                self.last_gyro_dps = rates[i]
                sat = tuple(bool(x) for x in gyro.saturated[i])
                frames = self.encoder.gyro_frames(int(t_us[i]), rates[i] * DEG, im.gyro.temperature_c,
                                                  new_data=bool(new_data[i]), saturated=sat)
                if self.encoder.has_acc:
                    frames.append(self.encoder.acc_frame(int(t_us[i]), acc.value[i]))
                msgs.append((float(t[i]), 0, t[i] + lat_us[i] * 1e-6, self._bridge_bytes(frames)))
                if truth_tick[i]:
                    out.append(SimEvent(self._ns(t[i]), TRUTH, truth_rows.encode_row(truth_rows.attitude_row(
                        self._ns(t[i]), t[i], st.euler_rad[i], st.omega_nb_b_rps[i], gyro.bias[i], t_us[i]))))
        if sc.imu.magnetometer:
            self._mag_block(t1_s, last, scale, msgs)
        # the bridge sends in the order it samples; the link delivers in that order
        msgs.sort(key=lambda m: (m[0], m[1]))
        for _, _, ready, data in msgs:
            out.append(SimEvent(self._ns(self.imu_port.send(ready, data)), "imu", data))

    def _glitch(self, gyro, t, f) -> None:
        """A ``gyro_glitch`` fault: its offset on its axes in its interval, clipped and flagged
        at the chip's range like any reading."""
        inside = (t >= f.t_start_s) & (t < f.t_end_s)
        if not inside.any():
            return
        limit = self.sc.imu.gyro.options.full_scale
        for name in f.options.axes:
            a = "xyz".index(name)
            v = gyro.value[inside, a] + f.options.rate_offset_dps
            gyro.saturated[inside, a] |= np.abs(v) >= limit
            gyro.value[inside, a] = np.clip(v, -limit, limit)

    def _mag_block(self, t1_s, last, scale, msgs):
        im = self.sc.imu
        mrate = im.mag.options.rate_hz
        scale_m = mrate * scale
        j_end = int(math.floor(t1_s * scale_m))
        if not last and j_end / scale_m >= t1_s:
            j_end -= 1
        j = np.arange(self.k_mag, j_end + 1)
        self.k_mag = j_end + 1
        if j.size:
            t, t_us = tick_times(j, mrate, self.clock_ppm, self.t_us0)
            c_bn = dcm_bn(self.traj.state(t).euler_rad)
            h_ned = self.field_ned[None, :] + disturbance_ned_ut(im.mag.disturbances, t)
            mag = self.mag.sample(mag_distort(im.mag, mag_truth_ut(c_bn, h_ned)))
            lat_us = im.bridge.latency_us + self.mag_latency_rng.uniform(0.0, im.bridge.jitter_us, j.size)
            for i in range(j.size):
                data = self._bridge_bytes([self.encoder.mag_frame(int(t_us[i]), mag.value[i])])
                msgs.append((float(t[i]), 1, t[i] + lat_us[i] * 1e-6, data))

    def _bridge_bytes(self, frames) -> bytes:
        if self.sc.imu.transport == "can":
            return b"".join(encode_record(can_id(f.sensor_id, f.seq), encode_payload(f.sensor_id, f.t_us, f.words))
                            for f in frames)
        return b"".join(encode_frame(f.sensor_id, f.seq, f.t_us, f.words) for f in frames)


class _Generator:
    """All models of one run, advanced block by block."""

    def __init__(self, sc: Scenario, scenario_dir: Path, t0_ns: int):
        self.sc = sc
        self.t0_ns = t0_ns
        seed = sc.scenario.seed
        self.week0, self.tow0 = sc.scenario.start_week_tow()
        self.lat, self.lon, self.h = sc.site.llh()
        nav = sc.sky.nav_file
        nav_path = (scenario_dir / nav) if nav and not Path(nav).is_absolute() else (Path(nav) if nav else None)
        raw = Constellation.from_file(nav_path, systems=sc.gnss.system_letters)
        self.con = Constellation(broadcast_ephemerides(raw.ephemerides, self.week0, self.tow0), raw.iono,
                                 sc.sky.elevation_mask_deg, sc.sky.obstructions, sc.gnss.system_letters)
        self.traj = build_trajectory(sc)
        self.gnss = GnssSimulator(sc.gnss, self.con, self.traj, (self.lat, self.lon, self.h),
                                  self.week0, self.tow0, seed, sc.scenario.duration_s,
                                  resets=[(f.target[-1], f.t_start_s, f.t_end_s, f.options.half_cycle_unresolved_s)
                                          for _, f in of_kind(sc.faults, "receiver_reset")])
        self.n_epoch = 0
        self.imu = ImuGenerator(sc, self.traj, t0_ns)
        # ---- GNSS ports ----
        self.rx_ports = {r: _Port(f"gnss_{r}", getattr(sc.gnss, r).baudrate) for r in "ab"}
        self.receivers = simulated_receivers(sc, BroadcastSky(self.con, self.week0, self.tow0))
        self.gnss_pending: list[tuple[float, int, str, bytes]] = []
        self.n_msg = 0
        # GNSS messages of later blocks are ready no earlier than the block end plus this margin
        # (a receiver samples up to ~1 ms before its tag, plus any configured early offset)
        self.horizon_margin_s = min(0.0, min(getattr(sc.gnss, r).output_latency_s
                                             - max(0.0, getattr(sc.gnss, r).measurement_time_offset_s)
                                             for r in "ab") - 1.2e-3)

    def _ns(self, t_s: float) -> int:
        return self.t0_ns + int(round(t_s * 1e9))

    # ---- one block of events ----
    def block(self, t0_s: float, t1_s: float, last: bool) -> list[SimEvent]:
        out: list[SimEvent] = []
        if t0_s == 0.0:
            out.append(SimEvent(self._ns(0.0), TRUTH, truth_rows.encode_row(self._header())))
        self.imu.block(t0_s, t1_s, last, out)
        self._gnss_block(t0_s, t1_s, last, out)
        return out

    def _header(self) -> dict:
        sc = self.sc
        return {"type": "header", "format": truth_rows.FORMAT, "t_mono_ns": self.t0_ns, "t_s": 0.0,
                "yaw_deg": round(sc.trajectory.yaw0_deg % 360.0, 9), "scenario": sc.scenario.name,
                "seed": sc.scenario.seed, "baseline_m": sc.gnss.baseline_m,
                "site_llh_deg_m": [sc.site.lat_deg, sc.site.lon_deg, sc.site.height_m],
                "start_week": self.week0, "start_tow_s": self.tow0,
                "receivers": {"a": sc.gnss.a.type, "b": sc.gnss.b.type},
                "imu_setup": sc.imu.setup, "imu_transport": sc.imu.transport,
                "dd_convention": truth_rows.DD_CONVENTION}

    # ---- GNSS ----
    def _gnss_block(self, t0_s, t1_s, last, out):
        p = self.sc.gnss
        pending: list[tuple[float, int, str, bytes]] = []
        while True:
            t_tag = self.n_epoch / p.rate_hz
            if t_tag >= t1_s and not (last and t_tag <= t1_s + 1e-9):
                break
            if t_tag > self.sc.scenario.duration_s + 1e-9 and self.sc.scenario.duration_s > 0:
                break
            eo = self.gnss.epoch(self.n_epoch)
            self.n_epoch += 1
            out.append(SimEvent(self._ns(eo.truth.t_s), TRUTH,
                                truth_rows.encode_row(truth_rows.epoch_row(self._ns(eo.truth.t_s), eo.truth))))
            for r in "ab":
                e = SimulatedEpoch(eo.truth.t_s, eo.truth.index / p.rate_hz, eo.t_out_s[r], eo.epochs[r],
                                   eo.positions[r], eo.el_az_deg[r], eo.half_sub[r])
                for data in self.receivers[r].epoch_messages(e):
                    pending.append((e.t_ready_s, len(pending), r, data))
        for r in "ab":
            for t_ready, data in self.receivers[r].navigation_messages(t0_s, t1_s):
                pending.append((t_ready, len(pending), r, data))
        # Messages leave each port in the order they are ready, one after the other. Those ready
        # after the horizon wait for the next block, which may still make earlier ones.
        self.gnss_pending += [(t, self.n_msg + i, r, d) for i, (t, _, r, d) in enumerate(pending)]
        self.n_msg += len(pending)
        self.gnss_pending.sort(key=lambda m: (m[0], m[1]))
        horizon = math.inf if last else t1_s + self.horizon_margin_s
        n = 0
        for t_ready, _, r, data in self.gnss_pending:
            if t_ready >= horizon:
                break
            out.append(SimEvent(self._ns(self.rx_ports[r].send(t_ready, data)), f"gnss_{r}", data))
            n += 1
        del self.gnss_pending[:n]


def send_can_records(bus, data: bytes) -> int:
    """Put the CAN records of an ``imu`` event (``imu.transport = "can"``) on a python-can bus
    (e.g. ``can.Bus(interface="virtual", channel=...)`` in the daemon's process); returns the count."""
    n = 0
    for i in range(len(data) // RECORD_LEN):
        raw_id, length, payload = RECORD.unpack_from(data, i * RECORD_LEN)
        bus.send(can.Message(arbitration_id=raw_id & CAN_EFF_MASK, data=payload[:length],
                             is_extended_id=bool(raw_id & CAN_EFF_FLAG)))
        n += 1
    return n


def from_scenario(data: dict, file: str) -> WorldSource:
    """The ``compass sim`` runner's entry point (``source = "world"``)."""
    return WorldSource(load_scenario(data, file), Path(file).parent)
