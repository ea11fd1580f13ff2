"""Dataset files (``datasets/*.toml``, keys in datasets/README.md): real recordings of a receiver
pair, the truth of their baseline and what the recording lacks (window centres without an IMU).

Two readers take them: ``compass ttff DATASET`` (the observations straight into the fixer,
``analysis.ttff``) and ``compass sim --dataset DATASET`` (the observations played as the
receivers' byte streams on virtual serial ports, ``sim.dataset_source``). Both validate the
file here, with one message naming the file and the dotted key of the first problem
(:class:`service.config.ConfigError`), and both read the observations with the functions here.

A dataset holds either

* RINEX: ``master_obs`` and ``slave_obs`` (RINEX 2/3 observations of receiver a, the master
  antenna, and b) and ``nav`` (RINEX navigation), read by ``drivers.gnss.rinex``; or
* u-blox logs: ``master_ubx`` and ``slave_ubx``, the raw UBX stream each receiver wrote (NMEA or
  RTCM3 mixed in), read through the daemon's own parser (``drivers.gnss.ubx``), ephemerides from
  their RXM-SFRBX (``sim.ubx_log``).

``interval_s`` keeps only the RINEX epochs on multiples of that many seconds of GPS time (a
30 s recording made from a 1 s one).
"""

from __future__ import annotations

import dataclasses
import math
import os
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from core.constants import SECONDS_PER_WEEK
from core.gnss.dd import DdParams
from core.gnss.float_filter import FloatFilterParams
from core.gnss.fusion_params import FusionParams
from core.params import ParamError
from drivers.gnss import RECEIVERS
from drivers.gnss.rinex import RinexNav, RinexObs, read_nav, read_obs
from service.config import ConfigError, build
from sim.shared_data import real_data

TOP_KEYS = ("name", "description", "data", "truth", "attitude", "receivers", "fusion", "gnss_dd", "gnss_float")
DATA_KEYS = ("real", "dir", "master_obs", "slave_obs", "nav", "master_ubx", "slave_ubx", "interval_s")
RINEX_FILES = ("master_obs", "slave_obs", "nav")
UBX_FILES = ("master_ubx", "slave_ubx")
ATTITUDE_KEYS = ("yaw_deg", "pitch_deg", "sigma_yaw_deg", "sigma_pitch_deg")


@dataclass(frozen=True)
class Dataset:
    """A validated dataset file (the module docstring); paths are resolved."""

    file: str
    name: str
    description: str
    data_dir: Path
    files: dict[str, Path]                   # master_obs/slave_obs/nav or master_ubx/slave_ubx
    baseline_enu_m: tuple[float, float, float]
    attitude: dict[str, float]               # [attitude]: window centres, optional sigmas (deg)
    receivers: dict[str, str]                # "a"/"b" -> receiver type the observations play as
    interval_s: float | None
    tables: dict[str, dict] = field(default_factory=dict)   # the raw [fusion] [gnss_dd] [gnss_float]
    fusion: FusionParams = FusionParams()
    dd: DdParams = DdParams()
    float_filter: FloatFilterParams = FloatFilterParams()

    @property
    def kind(self) -> str:
        """"rinex" or "ubx" (the two receivers' own logs)."""
        return "ubx" if "master_ubx" in self.files else "rinex"

    @property
    def baseline_length_m(self) -> float:
        return float(np.linalg.norm(self.baseline_enu_m))

    def truth_yaw_pitch_deg(self) -> tuple[float, float]:
        """The yaw (clockwise from north, [0, 360)) and pitch of the truth baseline, degrees
        (DESIGN.md: yaw = atan2(r_e, r_n), pitch = asin(r_u / |r|))."""
        e, n, u = self.baseline_enu_m
        return math.degrees(math.atan2(e, n)) % 360.0, math.degrees(math.asin(u / self.baseline_length_m))

    def with_dd(self, **over) -> "Dataset":
        """The dataset with ``[gnss_dd]`` keys replaced (``compass ttff --systems`` ...)."""
        if not over:
            return self
        try:
            dd = dataclasses.replace(self.dd, **over)
        except ParamError as e:
            raise ConfigError("command line", f"gnss_dd.{e.key}", f"expected {e.expected}") from None
        return dataclasses.replace(self, dd=dd, tables={**self.tables, "gnss_dd": {**self.tables.get("gnss_dd", {}),
                                                                                   **over}})


def is_dataset(data: dict) -> bool:
    """Whether a parsed TOML file is a dataset (it has a ``[data]`` table), not a scenario."""
    return "data" in data


def data_dir(d: dict, toml_dir: Path, file: str) -> Path:
    """The data directory of a dataset's ``[data]`` table: ``real = NAME`` is a folder of the shared
    real data (``shared/data/real/NAME`` beside the clone, or under $COMPASS_SHARED_DIR;
    ``sim.shared_data``), ``dir = PATH`` a directory, absolute or relative to the dataset file."""
    if ("real" in d) == ("dir" in d):
        raise ConfigError(file, "data", "exactly one of real = NAME (shared/data/real/NAME) or dir = PATH")
    if "real" in d:
        return real_data(d["real"])
    p = Path(os.path.expanduser(d["dir"]))
    return p if p.is_absolute() else (toml_dir / p).resolve()


def _table(data: dict, name: str, file: str) -> dict:
    t = data.get(name, {})
    if not isinstance(t, dict):
        raise ConfigError(file, name, "expected a table")
    return t


def load_dataset(path: str | Path) -> Dataset:
    """Read and validate a dataset file; ConfigError naming the key, FileNotFoundError naming
    the data files that are not there."""
    path = Path(path)
    file = str(path)
    try:
        data = tomllib.loads(path.read_text())
    except OSError as e:
        raise ConfigError(file, "(file)", f"a readable TOML file ({e.strerror})") from None
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(file, "(syntax)", f"valid TOML ({e})") from None
    for k in data:
        if k not in TOP_KEYS:
            raise ConfigError(file, k, "unknown key; expected one of " + ", ".join(sorted(TOP_KEYS)))
    d = _table(data, "data", file)
    for k in d:
        if k not in DATA_KEYS:
            raise ConfigError(file, f"data.{k}", "unknown key; expected real or dir, master_obs, slave_obs, nav "
                                                 "(or master_ubx, slave_ubx), interval_s")
    ubx = any(k in d for k in UBX_FILES)
    wanted = UBX_FILES if ubx else RINEX_FILES
    for k in wanted:
        if k not in d:
            raise ConfigError(file, f"data.{k}", "required key missing"
                              + (" (u-blox logs: master_ubx and slave_ubx)" if ubx else ""))
    if ubx and any(k in d for k in RINEX_FILES):
        raise ConfigError(file, "data", "either RINEX files (master_obs, slave_obs, nav) or u-blox logs "
                                        "(master_ubx, slave_ubx), not both")
    interval = d.get("interval_s")
    if interval is not None:
        if ubx:
            raise ConfigError(file, "data.interval_s", "RINEX data only (a log is played as it is)")
        if isinstance(interval, bool) or not isinstance(interval, (int, float)) or not 0.0 < interval <= 3600.0:
            raise ConfigError(file, "data.interval_s", "a number of seconds in (0, 3600]")
        interval = float(interval)
    root = data_dir(d, path.parent, file)
    files = {k: root / d[k] for k in wanted}
    missing = [str(f) for f in files.values() if not f.is_file()]
    if missing:
        raise FileNotFoundError(f"{file}: data files not found: {', '.join(missing)} (the shared data "
                                f"belongs beside the clone as ../shared, or set COMPASS_SHARED_DIR)")
    truth = _table(data, "truth", file)
    if "baseline_enu_m" not in truth:
        raise ConfigError(file, "truth.baseline_enu_m", "required key missing (ENU metres)")
    r = truth["baseline_enu_m"]
    if (not isinstance(r, list) or len(r) != 3 or not all(isinstance(x, (int, float)) and not isinstance(x, bool)
                                                          for x in r) or not 0.05 <= float(np.linalg.norm(r)) <= 100.0):
        raise ConfigError(file, "truth.baseline_enu_m", "three numbers, east north up (m), 0.05..100 m long")
    for k in truth:
        if k != "baseline_enu_m":
            raise ConfigError(file, f"truth.{k}", "unknown key; expected baseline_enu_m")
    att = _table(data, "attitude", file)
    for k, v in att.items():
        if k not in ATTITUDE_KEYS:
            raise ConfigError(file, f"attitude.{k}", "unknown key; expected one of " + ", ".join(ATTITUDE_KEYS))
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise ConfigError(file, f"attitude.{k}", "a number (deg)")
    rx = _table(data, "receivers", file)
    receivers = {"a": "ubx", "b": "ubx"}
    for k, v in rx.items():
        if k not in ("a", "b"):
            raise ConfigError(file, f"receivers.{k}", "unknown key; expected a (master) or b (slave)")
        if v not in RECEIVERS:
            raise ConfigError(file, f"receivers.{k}", "one of " + ", ".join(map(repr, RECEIVERS)))
        if ubx and v != "ubx":
            raise ConfigError(file, f"receivers.{k}", "\"ubx\" for u-blox logs")
        receivers[k] = v
    tables = {k: dict(_table(data, k, file)) for k in ("fusion", "gnss_dd", "gnss_float")}
    fusion = build(FusionParams, tables["fusion"], file, "fusion")
    dd = build(DdParams, tables["gnss_dd"], file, "gnss_dd")
    float_filter = build(FloatFilterParams, tables["gnss_float"], file, "gnss_float")
    return Dataset(file, data.get("name", path.stem), data.get("description", ""), root, files,
                   tuple(float(x) for x in r), {k: float(v) for k, v in att.items()}, receivers, interval,
                   tables, fusion, dd, float_filter)


# ---- the observations ------------------------------------------------------------------------

def gps_seconds(week: int, tow_s: float) -> float:
    return week * SECONDS_PER_WEEK + tow_s


def on_interval(epochs: list, interval_s: float | None) -> list:
    """The epochs whose GPS time is a multiple of ``interval_s`` (to 1 ms); all without one."""
    if interval_s is None:
        return list(epochs)
    out = []
    for e in epochs:
        t = gps_seconds(e.gps_week, e.tow_s)
        k = round(t / interval_s)
        if abs(t - k * interval_s) < 1e-3:
            out.append(e)
    return out


def read_rinex(ds: Dataset) -> tuple[RinexObs, RinexObs, RinexNav]:
    """The two receivers' observation files (epochs with ``receiver_id`` "a" and "b", the
    systems of ``[gnss_dd] systems`` and GLONASS (tracked and counted, never differenced),
    ``interval_s`` applied) and the navigation file of a RINEX dataset."""
    nav = read_nav(ds.files["nav"])
    keep = "".join(ds.dd.system_letters) + "R"
    out = []
    for rid, key in (("a", "master_obs"), ("b", "slave_obs")):
        obs = read_obs(ds.files[key], rid, keep)
        out.append(dataclasses.replace(obs, epochs=on_interval(obs.epochs, ds.interval_s)))
    return out[0], out[1], nav
