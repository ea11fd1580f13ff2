"""Configuration: one TOML file, every key validated at start.

The file maps onto frozen dataclasses. An unknown key, a value of the wrong type or a value
outside its allowed range raises :class:`ConfigError`, whose one-line message names the file,
the dotted key and what was expected; ``compass run`` prints it and exits with status 2.

A table whose meaning depends on one of its keys (``[gnss.x]`` on ``type``, a receiver type
of ``drivers.gnss.RECEIVERS``; ``[imu.gyro]`` on ``chip``, of ``drivers.imu.CHIPS``) holds
that variant's keys beside its own: the dataclass has a ``core.params.options_field``, which
:func:`build` fills with the variant's options dataclass made from the remaining keys of the
same table.

Service-level sections (ports, zenoh, recorder, state) are defined here. Algorithm sections
are the parameter dataclasses of the core, listed in :data:`SECTIONS` as ``module:Class``;
each validates itself in ``__post_init__`` (see ``core.params``).
"""

from __future__ import annotations

import dataclasses
import importlib
import re
import tomllib
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from core.params import ParamError, Variant, check, fill_options, options_field
from drivers.gnss import RECEIVERS, receiver_driver
from drivers.imu.decoder import AccSettings, GyroSettings, MagSettings
from drivers.imu.clock import ImuClockParams
from service import nmea


class ConfigError(Exception):
    """A configuration problem; ``str()`` is the one line shown to the user."""

    def __init__(self, file: str, key: str, expected: str):
        super().__init__(f"{file}: {key}: {expected}")
        self.file, self.key, self.expected = file, key, expected


LOOPBACK_PREFIXES = ("tcp/127.", "tcp/localhost:", "tcp/[::1]:")
_ENDPOINT = re.compile(r"tcp/(\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9.-]+):(\d{1,5})")


def _endpoint_ok(ep) -> bool:
    """``tcp/HOST:PORT`` with a port in 1..65535 (zenoh refuses others only when it opens)."""
    m = _ENDPOINT.fullmatch(ep) if isinstance(ep, str) else None
    return m is not None and 1 <= int(m.group(2)) <= 65535


@dataclass(frozen=True)
class ZenohConfig:
    mode: Literal["peer", "client"] = "peer"
    listen: list[str] = field(default_factory=lambda: ["tcp/127.0.0.1:17447"])
    connect: list[str] = field(default_factory=list)
    # Off by default: the daemon talks to loopback only. A site that really wants the LAN
    # must say so here; multicast scouting stays off regardless.
    allow_non_loopback: bool = False

    def __post_init__(self):
        for name in ("listen", "connect"):
            for ep in getattr(self, name):
                check(_endpoint_ok(ep), name, f"zenoh endpoints of the form tcp/HOST:PORT, PORT 1..65535 (got {ep!r})")
                if not self.allow_non_loopback:
                    check(ep.startswith(LOOPBACK_PREFIXES), name,
                          "loopback endpoints (tcp/127.0.0.1:PORT) unless allow_non_loopback = true")


RECEIVER_OPTIONS = Variant("type", lambda: RECEIVERS, lambda name: receiver_driver(name).Options)


@dataclass(frozen=True)
class GnssReceiverConfig:
    """One GNSS receiver port. ``port`` is a pyserial URL or device path; ``type`` names the
    receiver's driver (``drivers.gnss.RECEIVERS``), whose ``Options`` are the type's own keys
    of the same table (``ubx_generation``, ``ashtech_port`` ...), in ``options``."""

    type: str
    port: str
    baudrate: int = 115200
    configure: bool = True          # send the receiver's rate/message configuration at start
    config_timeout_s: float = 1.0   # wait for each ACK
    config_retries: int = 2
    epoch_interval_s: float = 1.0   # what the status expects until it has seen two epochs (service.health)
    options: Any = options_field(RECEIVER_OPTIONS)

    def __post_init__(self):
        check(self.baudrate > 0, "baudrate", "a positive integer")
        check(bool(self.port), "port", "a device path or pyserial URL")
        check(0.05 <= self.config_timeout_s <= 30.0, "config_timeout_s", "0.05..30 s")
        check(0 <= self.config_retries <= 10, "config_retries", "an integer 0..10")
        check(0.01 <= self.epoch_interval_s <= 3600.0, "epoch_interval_s", "0.01..3600 s")
        fill_options(self)

    def configure_options(self) -> dict:
        """Keyword options for the driver's ``configure(reader, **options)`` hook."""
        return {**self.options.configure_options(), "timeout_s": self.config_timeout_s,
                "retries": self.config_retries}


@dataclass(frozen=True)
class ImuConfig:
    """The IMU bridge (microcontroller forwarding the SPI/I2C sensors)."""

    transport: Literal["serial", "can"] = "serial"
    port: str = ""                  # serial: device path or pyserial URL
    baudrate: int = 921600
    can_interface: str = "socketcan"
    can_channel: str = "can0"
    setup: Literal["full", "leveled", "yaw_only"] = "leveled"
    gyro_rate_hz: float = 265.0     # nominal rate; the loop is paced by the samples themselves
    can_id_prefix: int = 1          # bits 28..24 of the bridge's CAN identifiers (drivers.imu.can_bridge)
    # device settings and calibration per sensor, clock fit (drivers.imu.decoder, drivers.imu.clock)
    gyro: GyroSettings = field(default_factory=GyroSettings)
    acc: AccSettings = field(default_factory=AccSettings)
    mag: MagSettings = field(default_factory=MagSettings)
    clock: ImuClockParams = field(default_factory=ImuClockParams)

    def __post_init__(self):
        check(self.baudrate > 0, "baudrate", "a positive integer")
        check(self.transport != "serial" or bool(self.port), "port",
              "a device path or pyserial URL when transport = \"serial\"")
        check(10.0 <= self.gyro_rate_hz <= 2000.0, "gyro_rate_hz", "a rate in 10..2000 Hz")
        check(0 <= self.can_id_prefix <= 0x1F, "can_id_prefix", "an integer in 0..31")


@dataclass(frozen=True)
class RecorderConfig:
    enabled: bool = True
    dir: str = "run/recordings"
    max_file_bytes: int = 64 * 1024 * 1024
    max_files: int = 20

    def __post_init__(self):
        check(self.max_file_bytes >= 4096, "max_file_bytes", "at least 4096")
        check(self.max_files >= 1, "max_files", "at least 1")


@dataclass(frozen=True)
class StateConfig:
    dir: str = "run/state"
    save_period_s: float = 60.0     # magnetometer calibration and gyro bias, also saved at shutdown

    def __post_init__(self):
        check(1.0 <= self.save_period_s <= 86400.0, "save_period_s", "1..86400 s")


@dataclass(frozen=True)
class OutputConfig:
    attitude_decimation: int = 1    # publish every Nth attitude step (1 = every 265 Hz step)
    status_period_s: float = 1.0

    def __post_init__(self):
        check(self.attitude_decimation >= 1, "attitude_decimation", "an integer >= 1")
        check(0.05 <= self.status_period_s <= 60.0, "status_period_s", "0.05..60 s")


@dataclass(frozen=True)
class NmeaConfig:
    """NMEA 0183 heading output on a serial port (service.nmea, docs/nmea.md)."""

    port: str                       # device path or pyserial URL
    baudrate: int = 4800            # NMEA 0183; 38400 for NMEA 0183-HS
    talker: str = "GP"              # "HE" for consumers that want a gyro-compass talker
    sentences: list[Literal["HDT", "THS", "ROT", "PSAT,HPR"]] = field(default_factory=lambda: ["HDT", "THS"])
    rate_hz: float = 10.0
    decimals: int = 2
    simulated: bool = False         # THS mode S (simulator) instead of A / E

    def __post_init__(self):
        check(bool(self.port), "port", "a device path or pyserial URL")
        check(self.baudrate in nmea.BAUDRATES, "baudrate", "one of " + ", ".join(map(str, nmea.BAUDRATES)))
        check(len(self.talker) == 2 and self.talker.isascii() and self.talker.isalpha() and self.talker.isupper(),
              "talker", "two upper-case letters (GP, HE, GN ...)")
        check(bool(self.sentences) and len(set(self.sentences)) == len(self.sentences)
              and set(self.sentences) <= set(nmea.SENTENCES), "sentences",
              "a non-empty list of distinct names from " + ", ".join(nmea.SENTENCES))
        check(1.0 <= self.rate_hz <= 50.0, "rate_hz", "1..50 Hz")
        check(0 <= self.decimals <= 4, "decimals", "an integer in 0..4")
        need = self.rate_hz * nmea.max_cycle_bytes(self.sentences, self.decimals)
        check(need <= self.baudrate / 10, "baudrate",
              f"at least {need * 10:.0f} baud for these sentences at {self.rate_hz:g} Hz "
              f"(or fewer sentences, a lower rate_hz)")


# Algorithm sections: TOML table name -> "module:Class" of a parameter dataclass in core.
SECTIONS: dict[str, str] = {
    "attitude": "core.attitude:AttitudeParams",
    "gyro_yaw": "core.attitude:GyroYawParams",
    "gnss_float": "core.gnss.float_filter:FloatFilterParams",
    "gnss_dd": "core.gnss.dd:DdParams",
    "ambiguity": "core.gnss.ambiguity.params:AmbiguityParams",
    "magcal": "core.magcal:MagCalParams",
    "aiding": "core.aiding_switch:AidingParams",
    "fusion": "core.gnss.fusion_params:FusionParams",
}


@dataclass(frozen=True)
class Config:
    device_id: str = "compass0"
    zenoh: ZenohConfig = field(default_factory=ZenohConfig)
    imu: ImuConfig | None = None
    gnss: dict[str, GnssReceiverConfig] = field(default_factory=dict)
    recorder: RecorderConfig = field(default_factory=RecorderConfig)
    state: StateConfig = field(default_factory=StateConfig)
    output: OutputConfig = field(default_factory=OutputConfig)
    nmea: NmeaConfig | None = None
    sections: dict[str, Any] = field(default_factory=dict)   # SECTIONS, parsed
    source: str = "<defaults>"

    def __post_init__(self):
        check(bool(self.device_id) and "/" not in self.device_id and "*" not in self.device_id,
              "device_id", "a non-empty name without '/' or '*'")
        for name in self.gnss:
            check(name in ("a", "b"), f"gnss.{name}", "receivers named a (master) and b (slave)")

    def section(self, name: str):
        """The parameter object of an algorithm section (its defaults if the file omits it)."""
        if name not in self.sections:
            return _section_class(name)()
        return self.sections[name]


def _section_class(name: str):
    module_name, cls_name = SECTIONS[name].split(":")
    return getattr(importlib.import_module(module_name), cls_name)


# ---- generic TOML -> dataclass conversion ------------------------------------------------

_NOUNS = {int: ("an integer", "integers"), float: ("a number", "numbers"),
          str: ("a string", "strings"), bool: ("true or false", "booleans")}


def _type_name(tp, plural: bool = False) -> str:
    """What a value of type ``tp`` looks like in TOML, for error messages."""
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        return _type_name([a for a in typing.get_args(tp) if a is not type(None)][0], plural)
    if origin is Literal:
        return "one of " + ", ".join(repr(a) for a in typing.get_args(tp))
    if origin in (list, tuple):
        args = typing.get_args(tp)
        if origin is tuple and args and args[-1] is not Ellipsis:
            what = f"{len(args)} {_type_name(args[0], plural=True)}"
        else:
            what = _type_name(args[0], plural=True) if args else "values"
        return f"arrays of {what}" if plural else f"an array of {what}"
    if origin is dict or dataclasses.is_dataclass(tp):
        return "tables" if plural else "a table"
    if tp in _NOUNS:
        return _NOUNS[tp][1 if plural else 0]
    return str(tp)


def _convert(tp, value, file: str, key: str):
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        return _convert(args[0], value, file, key)
    if origin is Literal:
        if value not in typing.get_args(tp):
            raise ConfigError(file, key, f"expected {_type_name(tp)}, got {value!r}")
        return value
    if origin in (list, tuple):
        if not isinstance(value, list):
            raise ConfigError(file, key, f"expected {_type_name(tp)}, got {value!r}")
        args = typing.get_args(tp)
        if origin is tuple and args and args[-1] is not Ellipsis:
            if len(value) != len(args):
                raise ConfigError(file, key, f"expected {_type_name(tp)}, got {len(value)} values")
            return tuple(_convert(a, v, file, f"{key}[{i}]") for i, (a, v) in enumerate(zip(args, value)))
        inner = args[0] if args else Any
        items = [_convert(inner, v, file, f"{key}[{i}]") for i, v in enumerate(value)]
        return tuple(items) if origin is tuple else items
    if origin is dict:
        if not isinstance(value, dict):
            raise ConfigError(file, key, f"expected a table, got {value!r}")
        _, vt = typing.get_args(tp)
        return {k: _convert(vt, v, file, f"{key}.{k}") for k, v in value.items()}
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, dict):
            raise ConfigError(file, key, f"expected a table, got {value!r}")
        return build(tp, value, file, key)
    if tp is Any:
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(file, key, f"expected a number, got {value!r}")
        return float(value)
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(file, key, f"expected an integer, got {value!r}")
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(file, key, f"expected true or false, got {value!r}")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(file, key, f"expected a string, got {value!r}")
        return value
    raise ConfigError(file, key, f"unsupported type {tp!r} in the schema")


def _variant_class(cls, variant_f, data: dict, file: str, dot: str):
    """The options dataclass of the variant a table names (see :func:`options_field`)."""
    v: Variant = variant_f.metadata["variant"]
    selector = next(f for f in dataclasses.fields(cls) if f.name == v.selector)
    if v.selector in data:
        name = data[v.selector]
    elif selector.default is not dataclasses.MISSING:
        name = selector.default
    else:
        hint = typing.get_type_hints(cls)[v.selector]
        raise ConfigError(file, f"{dot}{v.selector}", f"required key missing ({_type_name(hint)})")
    choices = tuple(v.choices())
    if not isinstance(name, str) or name not in choices:
        raise ConfigError(file, f"{dot}{v.selector}",
                          f"expected one of {', '.join(map(repr, choices))}, got {name!r}")
    try:
        return v.options_class(name)
    except ImportError as e:                # a driver whose dependency is not installed
        raise ConfigError(file, f"{dot}{v.selector}", f"{name!r} needs a missing package ({e})") from None


def build(cls, data: dict, file: str = "<dict>", prefix: str = ""):
    """Make a ``cls`` dataclass from a TOML table, validating every key."""
    hints = typing.get_type_hints(cls)
    fields = [f for f in dataclasses.fields(cls) if f.init and f.name not in ("sections", "source")]
    variant_f = next((f for f in fields if "variant" in f.metadata), None)
    names = [f.name for f in fields if f is not variant_f]
    dot = f"{prefix}." if prefix else ""
    v_cls, v_names = None, []
    if variant_f is not None:
        v_cls = _variant_class(cls, variant_f, data, file, dot)
        v_names = [f.name for f in dataclasses.fields(v_cls) if f.init]
    kwargs, v_data = {}, {}
    for k, v in data.items():
        if k in names:
            kwargs[k] = _convert(hints[k], v, file, f"{dot}{k}")
        elif k in v_names:
            v_data[k] = v
        else:
            raise ConfigError(file, f"{dot}{k}", "unknown key; expected one of " + ", ".join(names + v_names))
    missing = [f.name for f in fields
               if f.name in names and f.name not in kwargs
               and f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING]
    if missing:
        raise ConfigError(file, f"{dot}{missing[0]}", f"required key missing ({_type_name(hints[missing[0]])})")
    if v_cls is not None:
        kwargs[variant_f.name] = build(v_cls, v_data, file, prefix)
    try:
        return cls(**kwargs)
    except ParamError as e:
        raise ConfigError(file, f"{dot}{e.key}", f"expected {e.expected}") from None


def from_dict(data: dict, file: str = "<dict>") -> Config:
    data = dict(data)
    sections = {}
    for name in list(data):
        if name in SECTIONS:
            value = data.pop(name)
            if not isinstance(value, dict):
                raise ConfigError(file, name, "expected a table")
            sections[name] = build(_section_class(name), value, file, name)
    cfg = build(Config, data, file)
    return dataclasses.replace(cfg, sections=sections, source=file)


def load(path: str | Path) -> Config:
    """Read and validate a configuration file."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as e:
        raise ConfigError(str(path), "(file)", f"a readable TOML file ({e.strerror})") from None
    except UnicodeDecodeError as e:
        raise ConfigError(str(path), "(file)", f"a UTF-8 TOML file (byte {e.start}: {e.reason})") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(str(path), "(syntax)", f"valid TOML ({e})") from None
    return from_dict(data, str(path))
