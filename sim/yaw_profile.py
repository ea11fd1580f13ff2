"""Simulated IMU-only hardware: a levelled tripod turning to a scripted yaw-rate
profile, seen by three ADIS16255 gyro chips, an SCA3000 accelerometer and an HMC5843
magnetometer behind the IMU bridge.

The source yields :class:`sim.source.SimEvent` in time order: one event per sample tick with
the three gyro bridge frames (body x, y, z chips, words GYRO_OUT, TEMP_OUT), the accelerometer
frame (level and at rest: specific force -g along body z, which points down), and at 10 Hz the
magnetometer frame (the field :data:`MAG_NED_UT` seen at the current yaw), and, at the truth rate,
a truth row (JSON line: ``t_mono_ns``, ``t_s``, ``yaw_deg``, ``yaw_rate_dps``). The bridge's
microsecond clock is the host monotonic clock (mod 2^32), so truth and daemon output share one
time axis. Measured rate = true rate + bias + white noise (seeded), quantised by the encoder.

Scenario file (TOML; every key validated like the daemon's configuration)::

    source = "yaw_profile"
    [scenario]   name, duration_s, seed, rate_hz, initial_yaw_deg, repeat
    [ports]      imu = "run/sim/imu"          # symlink made to the pty slave
    [truth]      path = "run/sim/truth.jsonl", rate_hz = 50
    [gyro]       bias_dps = [bx, by, bz], noise_dps = 0.2
    [[profile]]  duration_s = 5.0, yaw_rate_dps = 0.0     # piecewise-constant segments
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from typing import Iterator

import numpy as np

from core.constants import G0_MPS2
from core.params import check
from drivers.imu.decoder import ImuEncoder, to_bridge_bytes
from service.config import build
from sim.source import TRUTH, SimEvent

MAG_NED_UT = (20.0, 0.0, 45.0)      # a mid-latitude field (north, east, down), microtesla


@dataclass(frozen=True)
class ScenarioInfo:
    name: str = "yaw_profile"
    duration_s: float = 60.0
    seed: int = 0
    rate_hz: float = 265.0
    initial_yaw_deg: float = 0.0
    repeat: bool = True              # run the profile again when it ends

    def __post_init__(self):
        check(self.duration_s >= 0.0, "duration_s", "a duration >= 0 s (0 = forever)")
        check(10.0 <= self.rate_hz <= 2000.0, "rate_hz", "a rate in 10..2000 Hz")


@dataclass(frozen=True)
class TruthOutput:
    path: str = ""
    rate_hz: float = 50.0

    def __post_init__(self):
        check(0.0 < self.rate_hz <= 2000.0, "rate_hz", "a rate in (0, 2000] Hz")


@dataclass(frozen=True)
class GyroModel:
    bias_dps: tuple[float, float, float] = (0.0, 0.0, 0.0)
    noise_dps: float = 0.2           # white noise, standard deviation per sample

    def __post_init__(self):
        check(self.noise_dps >= 0.0, "noise_dps", "a standard deviation >= 0")


@dataclass(frozen=True)
class Segment:
    duration_s: float
    yaw_rate_dps: float = 0.0

    def __post_init__(self):
        check(self.duration_s > 0.0, "duration_s", "a duration > 0 s")
        check(abs(self.yaw_rate_dps) < 300.0, "yaw_rate_dps", "a rate within the +-320 deg/s range")


@dataclass(frozen=True)
class YawProfileScenario:
    scenario: ScenarioInfo = field(default_factory=ScenarioInfo)
    ports: dict[str, str] = field(default_factory=lambda: {"imu": ""})
    truth: TruthOutput = field(default_factory=TruthOutput)
    gyro: GyroModel = field(default_factory=GyroModel)
    profile: list[Segment] = field(default_factory=lambda: [Segment(10.0, 0.0)])

    def __post_init__(self):
        check(list(self.ports) == ["imu"], "ports", "exactly one port, imu")
        check(len(self.profile) >= 1, "profile", "at least one [[profile]] segment")


class YawProfile:
    """Piecewise-constant yaw rate and its exact integral."""

    def __init__(self, initial_yaw_deg: float, segments: list[Segment], repeat: bool):
        self.y0 = initial_yaw_deg
        self.durations = [s.duration_s for s in segments]
        self.rates = [s.yaw_rate_dps for s in segments]
        self.ends = np.cumsum(self.durations)
        self.period = float(self.ends[-1])
        self.turn_per_period = sum(d * r for d, r in zip(self.durations, self.rates))
        self.repeat = repeat

    def at(self, t_s: float) -> tuple[float, float]:
        """(yaw in deg, unwrapped; yaw rate in deg/s) at time ``t_s`` from the start."""
        n = 0
        if self.repeat:
            n = math.floor(t_s / self.period)
            t_s -= n * self.period
        yaw = self.y0 + n * self.turn_per_period
        start = 0.0
        for d, r, end in zip(self.durations, self.rates, self.ends):
            if t_s < end:
                return yaw + (t_s - start) * r, r
            yaw += d * r
            start = end
        return yaw, 0.0                          # past the end of a non-repeating profile


class YawProfileSource:
    def __init__(self, sc: YawProfileScenario):
        self.sc = sc
        self.ports = dict(sc.ports)
        self.truth_path = sc.truth.path or None
        self.duration_s = sc.scenario.duration_s
        self.profile = YawProfile(sc.scenario.initial_yaw_deg, sc.profile, sc.scenario.repeat)

    def on_input(self, port: str, data: bytes, t_ns: int | None = None) -> list[SimEvent]:
        return []                                # the bridge takes no commands

    def events(self, t0_ns: int, duration_s: float | None = None) -> Iterator[SimEvent]:
        sc = self.sc
        duration_s = self.duration_s if duration_s is None else duration_s
        rate = sc.scenario.rate_hz
        n_ticks = math.inf if duration_s == 0 else int(duration_s * rate)
        truth_every = max(1, round(rate / sc.truth.rate_hz))
        rng = np.random.default_rng(sc.scenario.seed)
        bias = np.array(sc.gyro.bias_dps)
        enc = ImuEncoder("full", words_gyro=2)   # GYRO_OUT, TEMP_OUT (25 degC); acc, mag 4 words
        mag_every = max(1, round(rate / enc.mag_settings.options.rate_hz))
        k = 0
        while k < n_ticks:
            t_s = k / rate
            t_ns = t0_ns + round(k * 1e9 / rate)
            yaw_deg, rate_dps = self.profile.at(t_s)
            if k % truth_every == 0:
                row = {"t_mono_ns": t_ns, "t_s": round(t_s, 9), "yaw_deg": yaw_deg % 360.0,
                       "yaw_rate_dps": rate_dps}
                yield SimEvent(t_ns, TRUTH, (json.dumps(row) + "\n").encode())
            measured = np.array([0.0, 0.0, rate_dps]) + bias + sc.gyro.noise_dps * rng.standard_normal(3)
            t_us = (t_ns // 1000) & 0xFFFFFFFF
            frames = enc.gyro_frames(t_us, np.radians(measured))
            frames.append(enc.acc_frame(t_us, (0.0, 0.0, -G0_MPS2)))
            if k % mag_every == 0:
                cy, sy = math.cos(math.radians(yaw_deg)), math.sin(math.radians(yaw_deg))
                hn, he, hd = MAG_NED_UT                # body = Rz(yaw)^T h_n, level
                frames.append(enc.mag_frame(t_us, (cy * hn + sy * he, -sy * hn + cy * he, hd)))
            yield SimEvent(t_ns, "imu", to_bridge_bytes(frames))
            k += 1


def from_scenario(data: dict, file: str) -> YawProfileSource:
    return YawProfileSource(build(YawProfileScenario, data, file))
