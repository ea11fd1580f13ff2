"""The daemon configuration that matches a dataset played by ``compass sim --dataset``.

``compass sim --dataset D`` writes it beside its ports (``RUN_DIR/compass.toml``), or into the
recording (``DIR/compass.toml`` with ``--record DIR``), so that ``compass run --config`` and
``compass replay DIR --config DIR/compass.toml`` need nothing else:

* the ports: the IMU bridge and the two receivers on the simulator's pseudo-terminals, each
  receiver of the dataset's type (``[receivers]``; u-blox for a u-blox log, which cannot be
  configured: ``configure = false``);
* zenoh on loopback (``tcp/127.0.0.1:PORT``), the recorder and the state in ``RUN_DIR``;
* the dataset's ``[fusion]``, ``[gnss_dd]`` (systems, masks, sigmas) and ``[gnss_float]`` tables,
  ``[fusion] baseline_length_m`` defaulting to the truth baseline's length, ``gnss_latency_s``
  the player's output latency at the run's speed, and the sigma floors of the GNSS yaw and
  pitch fused into the inertial filter (``yaw_sigma_floor_deg``, ``pitch_sigma_floor_deg``)
  scaled from the defaults, which belong to the default 0.20 m bar, by 0.20 m / baseline: a
  fix's angles come from carrier phase over the baseline, their errors scale with 1 / length
  (on the 0.99 m Septentrio pair: 0.10 and 0.20 deg; with the 0.5 deg default the filter trusts
  a 0.07 deg heading too little and coasts on the gyro, 0.17 deg RMS off the truth at 1 Hz);
* each receiver's ``epoch_interval_s``: the recording's epoch interval, which the status
  expects until it has seen two epochs (a 30 s recording raises no "silent" alarm between its
  first two epochs);
* ``[gyro_yaw] initial_yaw_deg``: the dataset's ``[attitude] yaw_deg`` (its window centre, a
  heading such as a user would give) when it has one.

The text is checked with the daemon's own loader (``service.config.from_dict``) before it is
written: a dataset whose tables the daemon would refuse stops here with the same message.
"""

from __future__ import annotations

import math
import tomllib
from pathlib import Path

from core.gnss.fusion_params import FusionParams
from service.config import from_dict
from sim.dataset import Dataset

SETUP = "leveled"           # the simulated IMU's set-up (the scenario default of [imu])


def _value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if not math.isfinite(v):
            raise ValueError(f"{v}: not a TOML number")
        return repr(v)
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{k} = {_value(x)}" for k, x in v.items()) + "}"
    raise ValueError(f"{v!r}: no TOML form")


def _table(name: str, values: dict) -> list[str]:
    return [f"[{name}]"] + [f"{k} = {_value(v)}" for k, v in values.items()]


def daemon_config(ds: Dataset, run_dir: str | Path, zenoh_port: int = 17447, speed: float = 1.0,
                  output_latency_s: float = 0.05, device_id: str = "compass0", epoch_interval_s: float = 1.0) -> str:
    """The configuration text (module docstring); ConfigError if the daemon would refuse it."""
    d = Path(run_dir).resolve()
    log = ds.kind == "ubx"
    lines = [f"# Written by `compass sim --dataset {ds.file}` (sim/daemon_config.py): the daemon on the",
             "# simulator's ports for this dataset.",
             f"device_id = {_value(device_id)}", ""]
    lines += _table("zenoh", {"listen": [f"tcp/127.0.0.1:{zenoh_port}"]}) + [""]
    lines += _table("imu", {"transport": "serial", "port": str(d / "imu"), "setup": SETUP}) + [""]
    for r in "ab":
        rx = {"type": ds.receivers[r], "port": str(d / f"gnss_{r}"), "epoch_interval_s": float(epoch_interval_s)}
        if log:
            rx["configure"] = False          # a recording answers no command
        lines += _table(f"gnss.{r}", rx) + [""]
    lines += _table("recorder", {"enabled": True, "dir": str(d / "recordings")}) + [""]
    lines += _table("state", {"dir": str(d / "state")}) + [""]
    if "yaw_deg" in ds.attitude:
        lines += _table("gyro_yaw", {"initial_yaw_deg": ds.attitude["yaw_deg"]}) + [""]
    fusion = {"baseline_length_m": round(ds.baseline_length_m, 4), **ds.tables.get("fusion", {})}
    fusion.setdefault("gnss_latency_s", round(output_latency_s / speed, 6))
    scale = FusionParams().baseline_length_m / fusion["baseline_length_m"]
    for key in ("yaw_sigma_floor_deg", "pitch_sigma_floor_deg"):
        fusion.setdefault(key, round(min(45.0, getattr(FusionParams(), key) * scale), 4))
    lines += _table("fusion", fusion) + [""]
    for name in ("gnss_dd", "gnss_float"):
        if ds.tables.get(name):
            lines += _table(name, ds.tables[name]) + [""]
    text = "\n".join(lines)
    from_dict(tomllib.loads(text), f"the configuration of {ds.file}")
    return text
