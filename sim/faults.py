"""Faults as scenario data: the ``[[faults]]`` entries of a world scenario (docs/simulator.md,
"Faults").

Each entry has a ``kind``, a ``target`` (the port or sensor it hits; empty: the kind's first
target), an interval ``[t_start_s, t_end_s)`` of scenario time and the kind's own keys, in
the same table (a :class:`core.params.Variant` on ``kind``, so a key of another kind is an
unknown key). Where each kind acts:

* on the bytes of a port, after the devices made them (``sim/fault_bytes.py``):
  ``port_unplugged``, ``port_silent``, ``garbage_burst``, ``false_header``, ``corrupt_frames``,
  and the boot silence of ``receiver_reset``; the live runner also removes and re-creates the
  pty of an unplugged port (``sim/cli.py``);
* in the models (``sim/world.py``, ``sim/gnss.py``): ``gyro_glitch`` (a rate offset in the
  gyro output), ``saturating_slew`` (a move of the tripod faster than the gyro's range),
  ``receiver_reset`` (every lock lost, tracking restarts), ``imu_rate_change`` (the bridge
  samples at another rate).

Random choices of a fault (garbage bytes, which frames are corrupted and how) draw from the
stream ``fault.<index>`` of the scenario seed (``sim.gnss.stream``), so a fault never moves
another part's random numbers, and the same file gives the same bytes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, ClassVar, Literal

from core.params import Variant, check, fill_options, options_field

PORTS = ("imu", "gnss_a", "gnss_b")
GNSS_PORTS = ("gnss_a", "gnss_b")
AXES = ("x", "y", "z")


@dataclass(frozen=True)
class PortUnplugged:
    """The device is unplugged: live, its pty and the symlink vanish (the daemon's open fd
    reads EOF/EIO) and a new pty appears at the same path at ``t_end_s``; in a recording the
    port has no bytes in the interval. No keys."""

    TARGETS: ClassVar[tuple[str, ...]] = PORTS


@dataclass(frozen=True)
class PortSilent:
    """The port stays open and sends nothing in the interval. No keys."""

    TARGETS: ClassVar[tuple[str, ...]] = PORTS


@dataclass(frozen=True)
class GarbageBurst:
    """Random bytes (uniform 0..255) on the port at ``rate_bytes_per_s``, in chunks every
    10 ms between the device's own messages, which still flow."""

    TARGETS: ClassVar[tuple[str, ...]] = PORTS
    rate_bytes_per_s: float = 2000.0

    def __post_init__(self):
        check(0.0 < self.rate_bytes_per_s <= 1e6, "rate_bytes_per_s", "a rate in (0, 1e6] bytes/s")


@dataclass(frozen=True)
class FalseHeader:
    """A frame header with an implausible length, alone (no payload follows), at ``t_start_s``
    and then every ``period_s`` (0: once) before ``t_end_s``. On a u-blox port the six bytes
    ``B5 62 <ubx_class> <ubx_id> <payload_bytes, U2 LE>`` (default: class 0x0A, an undecoded
    MON message, with a length of 8192); on the IMU bridge an 11-byte v1 header (sync, version
    1, sensor id ``sensor_id``, sequence 0, time 0) declaring ``words`` register words (more than
    the 16 a frame may have)."""

    TARGETS: ClassVar[tuple[str, ...]] = PORTS
    period_s: float = 0.0
    ubx_class: int = 0x0A
    ubx_id: int = 0x04
    payload_bytes: int = 8192
    sensor_id: int = 0x12
    words: int = 255

    def __post_init__(self):
        check(self.period_s >= 0.0, "period_s", "a period >= 0 s (0 = once)")
        check(0 <= self.ubx_class <= 255 and 0 <= self.ubx_id <= 255, "ubx_class", "class and id 0..255")
        check(0 <= self.payload_bytes <= 0xFFFF, "payload_bytes", "a length 0..65535")
        check(0 <= self.sensor_id <= 255, "sensor_id", "a sensor id 0..255")
        check(17 <= self.words <= 255, "words", "a word count 17..255 (a frame has at most 16)")


@dataclass(frozen=True)
class CorruptFrames:
    """Frames with a valid checksum/CRC and nonsense content: each frame of the port in the
    interval is replaced with probability ``fraction`` by a corrupted copy (the corruptions of
    each protocol: ``sim.fault_bytes``)."""

    TARGETS: ClassVar[tuple[str, ...]] = PORTS
    fraction: float = 1.0

    def __post_init__(self):
        check(0.0 < self.fraction <= 1.0, "fraction", "a fraction in (0, 1]")


@dataclass(frozen=True)
class GyroGlitch:
    """``rate_offset_dps`` added to the gyro output of body axes ``axes`` in the interval, in
    valid frames (the chip's range still clips and flags, as for any reading)."""

    TARGETS: ClassVar[tuple[str, ...]] = ("imu",)
    rate_offset_dps: float = 100.0
    axes: tuple[str, ...] = ("z",)

    def __post_init__(self):
        check(math.isfinite(self.rate_offset_dps) and abs(self.rate_offset_dps) <= 2000.0,
              "rate_offset_dps", "an offset within +-2000 deg/s")
        check(len(self.axes) >= 1 and all(a in AXES for a in self.axes) and len(set(self.axes)) == len(self.axes),
              "axes", 'distinct body axes among "x", "y", "z"')


@dataclass(frozen=True)
class SaturatingSlew:
    """The tripod turns ``delta_deg`` about ``axis`` in the interval (a raised-cosine move:
    peak rate 2 delta / duration, which must exceed the gyro's range); the gyro clips at its
    range and flags it as the ADIS16255 does (EA in GYRO_OUT and TEMP_OUT, DIAG_STAT
    OVERRANGE)."""

    TARGETS: ClassVar[tuple[str, ...]] = ("imu",)
    delta_deg: float = 180.0
    axis: Literal["yaw", "pitch", "roll"] = "yaw"

    def __post_init__(self):
        check(0.0 < abs(self.delta_deg) <= 3600.0, "delta_deg", "0 < |delta| <= 3600 deg")


@dataclass(frozen=True)
class ReceiverReset:
    """The receiver resets at ``t_start_s``: nothing on its port for ``boot_s``, then epochs
    without observations until ``t_end_s``, when it tracks every visible satellite again with
    new locks (lock time from 0, new integer ambiguities, flagged as slips) whose half cycle is
    unresolved (RAWX halfCyc = 0) for ``half_cycle_unresolved_s``."""

    TARGETS: ClassVar[tuple[str, ...]] = GNSS_PORTS
    boot_s: float = 1.0
    half_cycle_unresolved_s: float = 12.0

    def __post_init__(self):
        check(self.boot_s >= 0.0, "boot_s", "a time >= 0 s")
        check(self.half_cycle_unresolved_s >= 0.0, "half_cycle_unresolved_s", "a time >= 0 s")


@dataclass(frozen=True)
class ImuRateChange:
    """The bridge samples at ``rate_hz`` (its own crystal) in the interval instead of the
    scenario's ``imu.bridge.rate_hz``; before and after, on its usual tick grid."""

    TARGETS: ClassVar[tuple[str, ...]] = ("imu",)
    rate_hz: float = 1000.0

    def __post_init__(self):
        check(10.0 <= self.rate_hz <= 2000.0, "rate_hz", "a rate in 10..2000 Hz")


KINDS: dict[str, type] = {
    "port_unplugged": PortUnplugged, "port_silent": PortSilent, "garbage_burst": GarbageBurst,
    "false_header": FalseHeader, "corrupt_frames": CorruptFrames, "gyro_glitch": GyroGlitch,
    "saturating_slew": SaturatingSlew, "receiver_reset": ReceiverReset, "imu_rate_change": ImuRateChange,
}
# kinds that act on the bytes of a serial port (not on a CAN bridge's records)
SERIAL_BYTE_KINDS = ("garbage_burst", "false_header", "corrupt_frames")
# kinds a receiver type must support on its port (u-blox only today)
UBX_ONLY_KINDS = ("false_header", "corrupt_frames")

FAULT_OPTIONS = Variant("kind", lambda: KINDS, lambda name: KINDS[name])


@dataclass(frozen=True)
class Fault:
    """One ``[[faults]]`` entry (see the module docstring)."""

    kind: str
    t_start_s: float
    t_end_s: float
    target: str = ""                       # empty: the kind's first target
    options: Any = options_field(FAULT_OPTIONS)

    def __post_init__(self):
        fill_options(self)
        check(self.t_start_s >= 0.0, "t_start_s", "a time >= 0 s")
        check(self.t_end_s > self.t_start_s, "t_end_s", "a time after t_start_s")
        targets = type(self.options).TARGETS
        if not self.target:
            object.__setattr__(self, "target", targets[0])
        check(self.target in targets, "target", f"for {self.kind} one of " + ", ".join(map(repr, targets)))

    @property
    def duration_s(self) -> float:
        return self.t_end_s - self.t_start_s

    def active(self, t_s: float) -> bool:
        return self.t_start_s <= t_s < self.t_end_s

    def params(self) -> dict:
        """The kind's own keys and values (for the truth file)."""
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in vars(self.options).items()}


def of_kind(faults, *kinds: str) -> list[tuple[int, Fault]]:
    """(index in the scenario, fault) of every fault of these kinds."""
    return [(i, f) for i, f in enumerate(faults) if f.kind in kinds]


def check_scenario(faults, imu_transport: str, receiver_types: dict[str, str], gyro_range_dps: float) -> None:
    """What a fault needs from the rest of the scenario (raises ParamError on ``faults[i]...``)."""
    for i, f in enumerate(faults):
        key = f"faults[{i}]"
        if f.kind in SERIAL_BYTE_KINDS and f.target == "imu":
            check(imu_transport == "serial", f"{key}.kind", f"{f.kind} on a serial IMU bridge (imu.transport = \"serial\")")
        if f.kind in UBX_ONLY_KINDS and f.target in GNSS_PORTS:
            rx_type = receiver_types[f.target[-1]]
            check(rx_type == "ubx", f"{key}.kind", f"{f.kind} on a u-blox port (gnss.{f.target[-1]}.type is {rx_type!r})")
        if f.kind == "saturating_slew":
            peak_dps = 2.0 * abs(f.options.delta_deg) / f.duration_s
            check(peak_dps > gyro_range_dps, f"{key}.delta_deg",
                  f"a peak rate 2 delta / duration above the gyro range ({peak_dps:.0f} <= {gyro_range_dps:.0f} deg/s)")
        if f.kind == "receiver_reset":
            check(f.options.boot_s <= f.duration_s, f"{key}.boot_s", "a boot time within the interval")
