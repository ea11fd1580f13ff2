"""IMU bridge frames -> calibrated body-frame gyro, accelerometer and magnetometer records.

:class:`ImuDecoder` takes :class:`drivers.imu.bridge.BridgeFrame` objects (from the serial parser
or the CAN parser, the same frames either way), decodes the register words with the reader of
the chip that plays each role (``[imu.gyro|acc|mag] chip``, a row of ``drivers.imu.CHIPS``;
the frame's sensor id says which chip sent it), maps the microcontroller timestamps to the host
monotonic clock (:class:`drivers.imu.clock.ImuClock`), applies the calibration and pushes
fixed-size records (``core.frames.GYRO_DTYPE`` / ``ACC_DTYPE`` / ``MAG_DTYPE``) into the rings.
Everything here is the same for every chip of a role; what is the chip's is in its module.

Word layouts per sensor id of the default chips (``drivers.imu.bridge``; optional words in
brackets)::

    0x10 0x11 0x12  ADIS16255 on body axis x, y, z   GYRO_OUT [, TEMP_OUT [, DIAG_STAT]]
    0x20            SCA3000-D01                      X, Y, Z [, TEMP]
    0x30            HMC5843                          X, Y, Z [, STATUS]

Calibration (per sensor, identity by default), in body axes (DESIGN.md: x forward, y right,
z down)::

    v_body = matrix @ (A @ v_sensor - bias)

``A`` is the axis map, a signed permutation given as ``axes``: ``axes[i]`` names the body axis
that sensor axis ``i`` points along, e.g. ``("x", "-y", "-z")`` for a chip mounted upside
down. For the ADIS16255 gyroscopes, sensor axis ``i`` is the chip with id ``0x10 + i``. ``bias`` is in
body axes in the unit of its name (deg/s, m/s^2, microtesla), ``matrix`` corrects scale and
misalignment. Units out: rad/s, m/s^2 (specific force: level and at rest the z axis reads
about -9.81), microtesla.

Sensor set-ups (paper Table 1) select the body axes used; the others are NaN, never zero:
``full`` 3 gyro + 3 acc, ``leveled`` y, z gyro + x, z acc (roll ~ 0), ``yaw_only`` z gyro.
The magnetometer is used in every set-up. A body axis whose value depends on an absent
sensor axis (through the matrix) is NaN too. Frames of chips that no used axis depends on
are counted in ``ignored``.

Gyro ticks: the gyro frames of one tick carry the same ``t_us``; they are grouped into one
record, emitted as soon as every sensor axis the set-up needs has arrived, or when a frame of a
later tick arrives (then the missing axes are NaN). A repeated reading (ADIS16255 ND = 0,
HMC5843 STATUS RDY = 0) is counted in ``repeats`` and not used; a chip's alarm (ADIS16255 EA
or a DIAG_STAT fault) sets ``FLAG_ALARM``, counts in ``alarms`` and shows in the status until
that chip reports a clean sample again. Sequence gaps (per sensor id) set
``FLAG_GAP`` on the next record; repeated or stale sequence numbers are rejected.

Every rejected frame is counted: ``rejected_unknown_sensor``, ``rejected_bad_length``,
``rejected_stale``, with their sum in ``rejected``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Callable, Iterable

import numpy as np

from core.frames import FLAG_ALARM, FLAG_GAP, FLAG_OVERFLOW, FLAG_SATURATED
from core.params import check, fill_options, options_field
from drivers.imu import chip_driver, chip_variant
from drivers.imu.bridge import BridgeFrame, encode_frame
from drivers.imu.clock import ImuClock, ImuClockParams, SeqTracker

NAN = math.nan
DEG = math.pi / 180.0

Vec3 = tuple[float, float, float]
Mat3 = tuple[Vec3, Vec3, Vec3]
_AXIS_INDEX = {"x": 0, "y": 1, "z": 2}
IDENTITY: Mat3 = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))

# Body axes used per set-up (paper Table 1): (gyro x, y, z), (acc x, y, z).
SETUPS: dict[str, tuple[tuple[bool, bool, bool], tuple[bool, bool, bool]]] = {
    "full": ((True, True, True), (True, True, True)),
    "leveled": ((False, True, True), (True, False, True)),
    "yaw_only": ((False, False, True), (False, False, False)),
}
MAG_AXES = (True, True, True)


# ---- configuration -----------------------------------------------------------------------

def axis_map_matrix(axes) -> np.ndarray:
    """The signed permutation ``A`` (body = A @ sensor) of an ``axes`` triple like ("x", "-y", "z")."""
    a = np.zeros((3, 3))
    for i, name in enumerate(axes):
        sign = -1.0 if name.startswith("-") else 1.0
        a[_AXIS_INDEX[name.lstrip("+-")], i] = sign
    return a


def _valid_axes(axes) -> bool:
    names = [str(a).lstrip("+-") for a in axes]
    return (len(axes) == 3 and all(str(a) in ("x", "y", "z", "+x", "+y", "+z", "-x", "-y", "-z")
                                   for a in axes) and sorted(names) == ["x", "y", "z"])


@dataclass(frozen=True)
class _AxisCalibration:
    """Axis map and scale/misalignment matrix of one sensor (see the module docstring); the
    subclasses add the bias in their unit and return it from ``_bias``."""

    axes: tuple[str, str, str] = ("x", "y", "z")
    matrix: Mat3 = IDENTITY

    def __post_init__(self):
        check(_valid_axes(self.axes), "axes",
              'three distinct signed axis names, e.g. ["x", "-y", "-z"]')
        m = np.asarray(self.matrix, dtype=float)
        check(m.shape == (3, 3) and bool(np.all(np.isfinite(m))), "matrix", "a 3x3 matrix of finite numbers")
        check(np.linalg.cond(m) < 1e6, "matrix", "a well-conditioned (invertible) 3x3 matrix")

    def _bias(self) -> np.ndarray:
        raise NotImplementedError

    def combined(self, unit_scale: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
        """(C, c) with v_body = C @ v_sensor - c; ``unit_scale`` converts the bias unit."""
        m = np.asarray(self.matrix, dtype=float)
        return m @ axis_map_matrix(self.axes), m @ (self._bias() * unit_scale)


def _finite3(v) -> bool:
    return len(v) == 3 and all(math.isfinite(x) for x in v)


@dataclass(frozen=True)
class GyroCalibration(_AxisCalibration):
    bias_dps: Vec3 = (0.0, 0.0, 0.0)

    def __post_init__(self):
        super().__post_init__()
        check(_finite3(self.bias_dps), "bias_dps", "three finite numbers (deg/s)")

    def _bias(self):
        return np.asarray(self.bias_dps, dtype=float)


@dataclass(frozen=True)
class AccCalibration(_AxisCalibration):
    bias_mps2: Vec3 = (0.0, 0.0, 0.0)

    def __post_init__(self):
        super().__post_init__()
        check(_finite3(self.bias_mps2), "bias_mps2", "three finite numbers (m/s^2)")

    def _bias(self):
        return np.asarray(self.bias_mps2, dtype=float)


@dataclass(frozen=True)
class MagCalibration(_AxisCalibration):
    bias_ut: Vec3 = (0.0, 0.0, 0.0)

    def __post_init__(self):
        super().__post_init__()
        check(_finite3(self.bias_ut), "bias_ut", "three finite numbers (microtesla)")

    def _bias(self):
        return np.asarray(self.bias_ut, dtype=float)


@dataclass(frozen=True)
class GyroSettings:
    """``[imu.gyro]``: the gyroscope chip (``drivers.imu.CHIPS``), its calibration, and the
    chip's own keys (``options``: e.g. ``range_dps`` of the ADIS16255) in the same table."""

    chip: str = "adis16255"
    calibration: GyroCalibration = field(default_factory=GyroCalibration)
    options: Any = options_field(chip_variant("gyro"))

    def __post_init__(self):
        fill_options(self)


@dataclass(frozen=True)
class AccSettings:
    """``[imu.acc]``: the accelerometer chip, its calibration and its own keys."""

    chip: str = "sca3000"
    calibration: AccCalibration = field(default_factory=AccCalibration)
    options: Any = options_field(chip_variant("acc"))

    def __post_init__(self):
        fill_options(self)


@dataclass(frozen=True)
class MagSettings:
    """``[imu.mag]``: the magnetometer chip, its calibration and its own keys."""

    chip: str = "hmc5843"
    calibration: MagCalibration = field(default_factory=MagCalibration)
    options: Any = options_field(chip_variant("mag"))

    def __post_init__(self):
        fill_options(self)


# ---- the calibrated linear map with NaN propagation -----------------------------------------

class _LinearMap:
    """v_body = C @ v_sensor - c for the used body rows; a row is NaN if it needs a NaN input."""

    __slots__ = ("rows", "needed")

    def __init__(self, c_mat: np.ndarray, c_off: np.ndarray, used: tuple[bool, bool, bool]):
        self.rows = [(i, [(j, float(c_mat[i, j])) for j in range(3) if c_mat[i, j] != 0.0],
                      float(c_off[i])) for i in range(3) if used[i]]
        self.needed = tuple(any(j == k for _, terms, _ in self.rows for j, _ in terms)
                            for k in range(3))

    def apply(self, s) -> list[float]:
        out = [NAN, NAN, NAN]
        for i, terms, off in self.rows:
            acc = -off
            for j, cij in terms:
                acc += cij * s[j]          # NaN in, NaN out
            out[i] = acc
        return out


# ---- decoder ----------------------------------------------------------------------------

class _GyroTick:
    __slots__ = ("t_us", "t_ns", "seq", "rate", "temp", "flags", "have")

    def __init__(self, t_us: int, t_ns: int, seq: int):
        self.t_us, self.t_ns, self.seq = t_us, t_ns, seq
        self.rate = [NAN, NAN, NAN]
        self.temp = [NAN, NAN, NAN]
        self.flags = 0
        self.have = [False, False, False]


COUNTER_NAMES = ("frames", "gyro_records", "acc_records", "mag_records", "repeats", "alarms",
                 "gaps", "saturations", "overflows", "ignored",
                 "rejected", "rejected_unknown_sensor", "rejected_bad_length", "rejected_stale")


class ImuDecoder:
    """Bridge frames -> calibrated records in the rings (one instance per bridge, one thread).

    ``feed(frame)`` or calling the decoder as a reader sink ``(frame, t_rx_ns)`` takes one frame;
    ``flush()`` emits a gyro tick still waiting for its chips. ``notify()`` (optional) is
    called after each gyro record. ``counters`` and ``status()`` report what happened;
    nothing raises on any frame content.
    """

    def __init__(self, setup: str = "leveled", gyro: GyroSettings = GyroSettings(),
                 acc: AccSettings = AccSettings(), mag: MagSettings = MagSettings(),
                 clock: ImuClock | ImuClockParams | None = None,
                 gyro_ring=None, acc_ring=None, mag_ring=None,
                 notify: Callable[[], None] | None = None):
        if setup not in SETUPS:
            raise ValueError(f"unknown sensor set-up {setup!r}; expected one of {', '.join(SETUPS)}")
        self.setup = setup
        gyro_used, acc_used = SETUPS[setup]
        self.gyro_settings, self.acc_settings, self.mag_settings = gyro, acc, mag
        self._gyro_map = _LinearMap(*gyro.calibration.combined(DEG), gyro_used)
        self._acc_map = _LinearMap(*acc.calibration.combined(), acc_used)
        self._mag_map = _LinearMap(*mag.calibration.combined(), MAG_AXES)
        # temperature of body axis i comes from the chip mapped onto it
        a = axis_map_matrix(gyro.calibration.axes)
        self._temp_chip = [int(np.flatnonzero(a[i])[0]) for i in range(3)]
        self._gyro_needed = self._gyro_map.needed
        # bridge sensor id -> (role, the chip's reader, sensor axes of its frames, (min, max) words)
        self._sensors: dict[int, tuple[str, Any, tuple[int, ...], tuple[int, int]]] = {}
        self._alarm_names: dict[int, str] = {}
        for role, settings in (("gyro", gyro), ("acc", acc), ("mag", mag)):
            chip = chip_driver(settings.chip, role)
            reader = chip.Reader(settings.options)
            for sid, axes in chip.SENSOR_IDS.items():
                self._sensors[sid] = (role, reader, axes, chip.WORDS)
                self._alarm_names[sid] = f"{role}_{'xyz'[axes[0]]}" if len(axes) == 1 else role
        if clock is None or isinstance(clock, ImuClockParams):
            clock = ImuClock(clock or ImuClockParams())
        self.clock = clock
        self.gyro_ring, self.acc_ring, self.mag_ring = gyro_ring, acc_ring, mag_ring
        self.notify = notify
        self._seq = {sid: SeqTracker(16) for sid in self._sensors}
        self._tick: _GyroTick | None = None
        self.counters = {k: 0 for k in COUNTER_NAMES}
        self._alarms: dict[str, list[str]] = {}
        self.acc_temp_c = NAN

    @classmethod
    def from_config(cls, imu, gyro_ring=None, acc_ring=None, mag_ring=None,
                    notify: Callable[[], None] | None = None) -> "ImuDecoder":
        """From a ``service.config.ImuConfig`` (its setup, gyro, acc, mag and clock sections)."""
        return cls(imu.setup, imu.gyro, imu.acc, imu.mag, imu.clock, gyro_ring, acc_ring, mag_ring,
                   notify=notify)

    # ---- entry points -----------------------------------------------------------------------
    def __call__(self, frame: BridgeFrame, t_rx_ns: int | None = None) -> None:
        """The reader threads' sink, ``sink(frame, t_rx_ns)``."""
        self.feed(frame, t_rx_ns)

    def feed_all(self, frames: Iterable[BridgeFrame]) -> None:
        for f in frames:
            self.feed(f)

    def feed(self, frame: BridgeFrame, t_rx_ns: int | None = None) -> None:
        c = self.counters
        c["frames"] += 1
        sid = frame.sensor_id
        sensor = self._sensors.get(sid)
        if sensor is None:
            self._reject("rejected_unknown_sensor")
            return
        role, reader, axes, (lo, hi) = sensor
        if not lo <= len(frame.words) <= hi:
            self._reject("rejected_bad_length")
            return
        missing = self._seq[sid].update(frame.seq)
        if missing < 0:
            self._reject("rejected_stale")
            return
        if missing:
            c["gaps"] += 1                      # missing samples or a counter restart
        t_rx = frame.t_rx_ns if t_rx_ns is None else t_rx_ns
        gap_flag = FLAG_GAP if missing else 0
        if role == "acc":
            self._acc(frame, reader, t_rx, gap_flag)
        elif role == "mag":
            self._mag(frame, reader, t_rx, gap_flag)
        else:
            self._gyro(frame, reader, axes, t_rx, gap_flag)

    def flush(self) -> None:
        """Emit the pending gyro tick (end of a stream or of a replay)."""
        if self._tick is not None:
            self._emit_gyro(self._tick)
            self._tick = None

    # ---- status -----------------------------------------------------------------------------
    @property
    def missing_samples(self) -> int:
        """Samples lost before the bridge (sequence gaps, all sensors)."""
        return sum(s.missing for s in self._seq.values())

    def status(self) -> dict:
        """JSON-ready counters, alarms and clock fit (safe to call from another thread)."""
        alarms = dict(self._alarms)             # one C-level copy: the reader thread mutates it
        seq = self._seq.values()
        return {**self.counters,
                "missing": self.missing_samples,
                "seq_restarts": sum(s.restarts for s in seq),
                "alarm": bool(alarms),
                "alarms_active": {k: list(v) for k, v in alarms.items()},
                "acc_temp_c": None if math.isnan(self.acc_temp_c) else round(self.acc_temp_c, 2),
                **self.clock.status()}

    def _reject(self, reason: str) -> None:
        self.counters[reason] += 1
        self.counters["rejected"] += 1

    def _set_alarm(self, name: str, reasons: list[str]) -> None:
        if reasons:
            self.counters["alarms"] += 1
            self._alarms[name] = reasons
        elif name in self._alarms:
            del self._alarms[name]

    # ---- per device ---------------------------------------------------------------------------
    def _gyro(self, frame: BridgeFrame, reader, axes: tuple[int, ...], t_rx_ns: int, gap_flag: int) -> None:
        need = self._gyro_needed
        if not any(need[a] for a in axes):
            self.counters["ignored"] += 1
            return
        c = self.counters
        r = reader.read(frame.words)
        flags = gap_flag
        self._set_alarm(self._alarm_names[frame.sensor_id], r.alarms)
        if r.alarms:
            flags |= FLAG_ALARM
        if r.saturated:
            flags |= FLAG_SATURATED
            c["saturations"] += 1
        tick = self._tick
        if tick is not None and (tick.t_us != frame.t_us or any(tick.have[a] for a in axes)):
            self._emit_gyro(tick)
            tick = None
        if tick is None:
            tick = self._tick = _GyroTick(frame.t_us, self.clock.update(frame.t_us, t_rx_ns), frame.seq)
        tick.flags |= flags
        temp = NAN if r.temp_c is None else r.temp_c
        for k, a in enumerate(axes):
            tick.have[a] = True
            tick.temp[a] = temp
            if r.new_data:
                tick.rate[a] = r.values[k]
        if not r.new_data:
            c["repeats"] += 1                   # the same register value again: not fed twice
        if all(tick.have[i] or not need[i] for i in range(3)):
            self._emit_gyro(tick)
            self._tick = None

    def _emit_gyro(self, tick: _GyroTick) -> None:
        if all(math.isnan(r) for r in tick.rate):
            return                              # every chip repeated: nothing new this tick
        body = self._gyro_map.apply(tick.rate)
        if all(math.isnan(v) for v in body):
            return
        temp = [tick.temp[j] for j in self._temp_chip]
        self.counters["gyro_records"] += 1
        if self.gyro_ring is not None:
            self.gyro_ring.push((tick.t_ns, tick.seq, body, temp, tick.flags))
        if self.notify is not None:
            self.notify()                       # the attitude loop is paced by gyro records

    def _acc(self, frame: BridgeFrame, reader, t_rx_ns: int, flags: int) -> None:
        c = self.counters
        r = reader.read(frame.words)
        if r.temp_c is not None:
            self.acc_temp_c = r.temp_c
        if r.saturated:
            flags |= FLAG_SATURATED
            c["saturations"] += 1
        t_ns = self.clock.update(frame.t_us, t_rx_ns)
        if not any(self._acc_map.needed):
            c["ignored"] += 1
            return
        body = self._acc_map.apply(r.values)
        c["acc_records"] += 1
        if self.acc_ring is not None:
            self.acc_ring.push((t_ns, frame.seq, body, flags))

    def _mag(self, frame: BridgeFrame, reader, t_rx_ns: int, flags: int) -> None:
        c = self.counters
        r = reader.read(frame.words)
        t_ns = self.clock.update(frame.t_us, t_rx_ns)
        if not r.new_data:
            c["repeats"] += 1                   # no new measurement since the last read
            return
        if r.overflow:
            flags |= FLAG_OVERFLOW
            c["overflows"] += 1
        if r.saturated:
            flags |= FLAG_SATURATED
            c["saturations"] += 1
        body = self._mag_map.apply(r.values)
        c["mag_records"] += 1
        if self.mag_ring is not None:
            self.mag_ring.push((t_ns, frame.seq, body, flags))


# ---- encoder (simulator, tests) --------------------------------------------------------------

def _per_chip(value, n: int = 3) -> tuple:
    return tuple(value) if isinstance(value, (tuple, list)) else (value,) * n


class ImuEncoder:
    """Physical body-frame samples -> bridge frames: the inverse of :class:`ImuDecoder`.

    The calibration is inverted (``v_sensor = C^-1 (v_body + c)``), then each sensor axis is
    quantised by its chip's encoder (the simulated chip, ``encode`` of its module: rounding to
    the nearest LSB, saturating at the register limits; the HMC5843 reads -4096 beyond its
    range, as the device does). Frames are emitted only for the chips the set-up has
    (``leveled``: the ADIS16255 of axes y, z), each sensor id with its own sequence counter.
    ``words_*`` choose how many words are sent (default: all the chip has). An accelerometer or magnetometer chip
    sends all three axes in one frame. The simulator models the sensor errors in physical units
    before calling this.
    """

    def __init__(self, setup: str = "leveled", gyro: GyroSettings = GyroSettings(),
                 acc: AccSettings = AccSettings(), mag: MagSettings = MagSettings(), *,
                 words_gyro: int | None = None, words_acc: int | None = None, words_mag: int | None = None):
        if setup not in SETUPS:
            raise ValueError(f"unknown sensor set-up {setup!r}; expected one of {', '.join(SETUPS)}")
        self._chips = {role: chip_driver(settings.chip, role)
                       for role, settings in (("gyro", gyro), ("acc", acc), ("mag", mag))}
        words = {}
        for n, role, name in ((words_gyro, "gyro", "words_gyro"), (words_acc, "acc", "words_acc"),
                              (words_mag, "mag", "words_mag")):
            lo, hi = self._chips[role].WORDS
            words[role] = hi if n is None else n            # default: every word the chip has
            if not lo <= words[role] <= hi:
                raise ValueError(f"{name} = {n}: expected {lo}..{hi}")
        words_gyro, words_acc, words_mag = words["gyro"], words["acc"], words["mag"]
        gyro_used, acc_used = SETUPS[setup]
        self.gyro_settings, self.acc_settings, self.mag_settings = gyro, acc, mag
        self.words_gyro, self.words_acc, self.words_mag = words_gyro, words_acc, words_mag
        self._inv = {}
        for key, cal, scale in (("gyro", gyro.calibration, DEG), ("acc", acc.calibration, 1.0),
                                ("mag", mag.calibration, 1.0)):
            c_mat, c_off = cal.combined(scale)
            self._inv[key] = (np.linalg.inv(c_mat), c_off)
        needed = _LinearMap(*gyro.calibration.combined(DEG), gyro_used).needed
        self._gyro_frames = tuple((sid, axes) for sid, axes in self._chips["gyro"].SENSOR_IDS.items()
                                  if any(needed[a] for a in axes))
        (self._acc_sid, _), = self._chips["acc"].SENSOR_IDS.items()
        (self._mag_sid, _), = self._chips["mag"].SENSOR_IDS.items()
        self.has_acc = any(acc_used)
        self._seq = {sid: 0 for chip in self._chips.values() for sid in chip.SENSOR_IDS}

    def _sensor(self, key: str, body) -> np.ndarray:
        inv, off = self._inv[key]
        return inv @ (np.asarray(body, dtype=float) + off)

    def _next_seq(self, sid: int) -> int:
        s = self._seq[sid]
        self._seq[sid] = (s + 1) & 0xFFFF
        return s

    def gyro_frames(self, t_us: int, rate_body_rps, temp_c=25.0, *, new_data=True,
                    alarm=False, diag=0, saturated=False) -> list[BridgeFrame]:
        """One frame per gyro chip of the set-up. ``temp_c``, ``new_data``, ``alarm``, ``diag``
        (ADIS16255 DIAG_STAT bits) and ``saturated`` (reported the chip's way) are one value
        for all chips or one per sensor axis x, y, z."""
        s = self._sensor("gyro", rate_body_rps)
        temps, nds, eas, diags, sats = (_per_chip(v) for v in (temp_c, new_data, alarm, diag, saturated))
        encode, options = self._chips["gyro"].encode, self.gyro_settings.options
        out = []
        for sid, axes in self._gyro_frames:
            a = axes[0]
            words = encode(tuple(float(s[k]) for k in axes), options, self.words_gyro, temp_c=float(temps[a]),
                           new_data=bool(nds[a]), alarm=bool(eas[a]), diag=diags[a], saturated=bool(sats[a]))
            out.append(BridgeFrame(sid, self._next_seq(sid), t_us & 0xFFFFFFFF, words))
        return out

    def acc_frame(self, t_us: int, accel_body_mps2, temp_c: float = 25.0) -> BridgeFrame | None:
        """The accelerometer chip's frame, or None in a set-up without accelerometers."""
        if not self.has_acc:
            return None
        s = self._sensor("acc", accel_body_mps2)
        words = self._chips["acc"].encode(s, self.acc_settings.options, self.words_acc, temp_c=temp_c)
        sid = self._acc_sid
        return BridgeFrame(sid, self._next_seq(sid), t_us & 0xFFFFFFFF, words)

    def mag_frame(self, t_us: int, field_body_ut, ready: bool = True) -> BridgeFrame:
        """The magnetometer chip's frame; ``ready`` False: it says it has no new measurement."""
        s = self._sensor("mag", field_body_ut)
        words = self._chips["mag"].encode(s, self.mag_settings.options, self.words_mag, new_data=ready)
        sid = self._mag_sid
        return BridgeFrame(sid, self._next_seq(sid), t_us & 0xFFFFFFFF, words)


def to_bridge_bytes(frames: Iterable[BridgeFrame]) -> bytes:
    """The serial byte stream of ``frames`` (``drivers.imu.bridge.encode_frame`` each)."""
    return b"".join(encode_frame(f.sensor_id, f.seq, f.t_us, f.words) for f in frames)
