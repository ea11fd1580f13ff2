"""Scenario files of the realistic simulator (``source = "world"``): TOML -> frozen dataclasses.

Every key is validated by the same generic loader as the daemon's configuration
(``service.config.build``): an unknown key, a wrong type or a bad value stops with one line
naming the file, the dotted key and what was expected. All randomness derives from
``scenario.seed`` (one independent stream per named part, ``sim.gnss.stream``), so the same
file gives the same bytes.

Sections (all optional; defaults are the paper's static campaign). The full key list with
units and defaults is in docs/simulator.md; the parameter classes live next to the models:

    [scenario]                 name, duration_s (0 = forever), seed, start_gpst
    [site]                     lat_deg, lon_deg, height_m (the rotation centre of the tripod head)
    [sky]                      nav_file, elevation_mask_deg, [[sky.obstructions]]
    [trajectory]               kind = static | hand_rotation | script, yaw0_deg, pitch0_deg,
                               roll0_deg, tremor_deg, [trajectory.hand], [[trajectory.moves]]
    [gnss]                     sim.gnss.GnssParams: baseline_m, rate_hz, ... [gnss.noise],
                               [gnss.a], [gnss.b] (receiver type, clock, timing),
                               [[gnss.slips]], [[gnss.losses]], [[gnss.outages]]
    [imu]                      transport, setup, [imu.bridge], [imu.gyro], [imu.accel], [imu.mag]
    [ports]                    port name -> symlink path of its pty (imu, gnss_a, gnss_b)
    [truth]                    path, rate_hz
    [[faults]]                 kind, target, t_start_s, t_end_s and the kind's keys (sim/faults.py)
"""

from __future__ import annotations

import datetime as dt
import math
from dataclasses import dataclass, field
from typing import Literal

from core.gnss.timescales import GPS_EPOCH
from core.params import check
from service.config import build
from sim.constellation import Obstruction
from sim.faults import Fault, check_scenario
from sim.gnss import GnssParams
from sim.sensors import AccelParams, BridgeClockParams, GyroParams, MagParams
from sim.trajectory import AXES



def parse_gpst(text: str) -> dt.datetime:
    """``YYYY-MM-DDTHH:MM:SS`` in the GPS time scale (no leap seconds, no time zone)."""
    return dt.datetime.strptime(text, "%Y-%m-%dT%H:%M:%S")


@dataclass(frozen=True)
class ScenarioInfo:
    name: str = "paper-static"
    duration_s: float = 900.0
    seed: int = 1
    # Inside the validity of the shipped ephemerides (sim/data/SOURCE.txt): 08:00 .. 12:00.
    start_gpst: str = "2024-06-24T08:20:00"

    def __post_init__(self):
        check(self.duration_s >= 0.0, "duration_s", "a duration >= 0 s (0 = forever)")
        check(0 <= self.seed < 2 ** 32, "seed", "an integer 0 .. 2^32-1")
        try:
            parse_gpst(self.start_gpst)
        except ValueError:
            check(False, "start_gpst", "a GPS time YYYY-MM-DDTHH:MM:SS")

    def start_week_tow(self) -> tuple[int, float]:
        d = parse_gpst(self.start_gpst) - GPS_EPOCH
        total = d.days * 86400.0 + d.seconds
        week = int(total // 604800.0)
        return week, total - week * 604800.0


@dataclass(frozen=True)
class Site:
    # Karlsruhe's latitude (the paper's roof, 49.0 N) on the longitude of the receiver that
    # decoded the shipped ephemerides (137 E): every satellite in view has its ephemeris, and the
    # sky has the paper site's northern gap (no satellites low in the north at 49 N), which is
    # what makes pitch ~3x noisier than yaw (docs/simulator.md, "Table 4").
    lat_deg: float = 49.0
    lon_deg: float = 137.0
    height_m: float = 150.0

    def __post_init__(self):
        check(-89.0 <= self.lat_deg <= 89.0, "lat_deg", "a latitude in -89..89 deg")
        check(-180.0 <= self.lon_deg <= 360.0, "lon_deg", "a longitude in -180..360 deg")
        check(-500.0 <= self.height_m <= 9000.0, "height_m", "an ellipsoidal height in -500..9000 m")

    def llh(self) -> tuple[float, float, float]:
        return math.radians(self.lat_deg), math.radians(self.lon_deg), self.height_m


@dataclass(frozen=True)
class Sky:
    nav_file: str = ""                     # RINEX navigation file; empty: the shipped one
    elevation_mask_deg: float = 10.0
    obstructions: tuple[Obstruction, ...] = ()

    def __post_init__(self):
        check(0.0 <= self.elevation_mask_deg < 60.0, "elevation_mask_deg", "0..60 deg")


@dataclass(frozen=True)
class Move:
    t_s: float                             # start of the move, scenario time
    duration_s: float
    axis: Literal["yaw", "pitch", "roll"]
    delta_deg: float

    def __post_init__(self):
        check(self.t_s >= 0.0, "t_s", "a time >= 0 s")
        check(self.duration_s > 0.0, "duration_s", "a duration > 0 s")
        check(abs(self.delta_deg) <= 3600.0, "delta_deg", "|delta| <= 3600 deg")


@dataclass(frozen=True)
class HandRotation:
    """The paper's dynamic test: turns about the vertical by hand at varying rates."""

    t_start_s: float = 10.0
    t_end_s: float = 390.0
    rate_min_dps: float = 5.0
    rate_max_dps: float = 60.0
    angle_min_deg: float = 20.0
    angle_max_deg: float = 180.0
    pause_min_s: float = 1.0
    pause_max_s: float = 8.0
    return_to_start: bool = True

    def __post_init__(self):
        check(self.t_end_s > self.t_start_s >= 0.0, "t_end_s", "t_end_s > t_start_s >= 0")
        check(0.0 < self.rate_min_dps <= self.rate_max_dps <= 300.0, "rate_max_dps",
              "0 < rate_min_dps <= rate_max_dps <= 300 deg/s")
        check(0.0 < self.angle_min_deg <= self.angle_max_deg <= 720.0, "angle_max_deg",
              "0 < angle_min_deg <= angle_max_deg <= 720 deg")
        check(0.0 <= self.pause_min_s <= self.pause_max_s, "pause_max_s", "0 <= pause_min_s <= pause_max_s")


@dataclass(frozen=True)
class TrajectoryConfig:
    kind: Literal["static", "hand_rotation", "script"] = "static"
    yaw0_deg: float = 6.53                 # Table 4 mean yaw
    pitch0_deg: float = 0.0
    roll0_deg: float = 0.0
    tremor_deg: float = 0.3                # rms pitch/roll wobble while turned by hand
    hand: HandRotation = field(default_factory=HandRotation)
    moves: tuple[Move, ...] = ()           # added to any kind

    def __post_init__(self):
        check(abs(self.pitch0_deg) <= 45.0, "pitch0_deg", "|pitch| <= 45 deg")
        check(abs(self.roll0_deg) <= 45.0, "roll0_deg", "|roll| <= 45 deg")
        check(0.0 <= self.tremor_deg <= 5.0, "tremor_deg", "0..5 deg")


@dataclass(frozen=True)
class ImuConfig:
    transport: Literal["serial", "can"] = "serial"
    setup: Literal["full", "leveled", "yaw_only"] = "leveled"
    magnetometer: bool = True
    bridge: BridgeClockParams = field(default_factory=BridgeClockParams)
    gyro: GyroParams = field(default_factory=GyroParams)
    accel: AccelParams = field(default_factory=AccelParams)
    mag: MagParams = field(default_factory=MagParams)


@dataclass(frozen=True)
class TruthConfig:
    path: str = "run/sim/truth.jsonl"
    rate_hz: float = 10.0                  # attitude rows; GNSS epoch rows come with every epoch

    def __post_init__(self):
        check(0.0 < self.rate_hz <= 1000.0, "rate_hz", "a rate in (0, 1000] Hz")


PORT_NAMES = ("imu", "gnss_a", "gnss_b")


@dataclass(frozen=True)
class Scenario:
    scenario: ScenarioInfo = field(default_factory=ScenarioInfo)
    site: Site = field(default_factory=Site)
    sky: Sky = field(default_factory=Sky)
    trajectory: TrajectoryConfig = field(default_factory=TrajectoryConfig)
    gnss: GnssParams = field(default_factory=GnssParams)
    imu: ImuConfig = field(default_factory=ImuConfig)
    ports: dict[str, str] = field(default_factory=lambda: {
        "imu": "run/sim/imu", "gnss_a": "run/sim/gnss_a", "gnss_b": "run/sim/gnss_b"})
    truth: TruthConfig = field(default_factory=TruthConfig)
    faults: tuple[Fault, ...] = ()

    def __post_init__(self):
        check(all(k in PORT_NAMES for k in self.ports), "ports",
              "port names among " + ", ".join(PORT_NAMES))
        for m in self.trajectory.moves:
            check(m.axis in AXES, "trajectory.moves", "axis yaw, pitch or roll")
        check_scenario(self.faults, self.imu.transport, {"a": self.gnss.a.type, "b": self.gnss.b.type},
                       self.imu.gyro.options.full_scale)


def load_scenario(data: dict, file: str = "<dict>") -> Scenario:
    """Validate a parsed scenario table (without the runner's ``source`` key)."""
    return build(Scenario, data, file)
