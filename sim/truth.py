"""The simulator's truth file: format, row builders and a reader.

JSON lines, one object per line, in time order (written by the ``compass sim`` runner from the
source's truth events). Every row has ``type``, ``t_mono_ns`` (the host monotonic time axis of
the recording or live run: the runner's time origin plus the scenario time), ``t_s``
(scenario time, s, of the true instant the row describes) and ``yaw_deg`` (so a consumer that
only wants the latest heading, like ``compass demo``, can read any row).

``type = "header"`` (first row)
    ``format`` ("compass-sim-truth/1"), ``scenario``, ``seed``, ``baseline_m``,
    ``site_llh_deg_m`` [lat_deg, lon_deg, h_m], ``start_week``, ``start_tow_s``,
    ``receivers`` {"a": "ubx"|"ashtech", "b": ...}, ``imu_setup``, ``imu_transport``,
    ``dd_convention``, ``yaw_deg`` (initial).

``type = "att"`` (at ``truth.rate_hz``, on bridge sample ticks)
    ``yaw_deg`` [0, 360), ``pitch_deg``, ``roll_deg``, ``rate_body_dps`` [x, y, z] (rate of the
    body relative to the local level frame), ``gyro_bias_dps`` [x, y, z] (true total gyro bias
    of the chips in sensor axes), ``mcu_t_us`` (the bridge stamp of that tick).

``type = "epoch"`` (every GNSS epoch)
    ``week``, ``tow_s`` (the receivers' time tag of the epoch), ``t_s`` = true sampling instant
    of receiver a, attitude at ``t_s`` (``yaw_deg``, ``pitch_deg``, ``roll_deg``),
    ``baseline_enu_m`` [e, n, u] (antenna a -> antenna b, local ENU at a),
    ``refs`` {"G": "G13", "E": "E04", ...} (per system, the highest-elevation satellite tracked
    by both receivers; empty if none), ``dd_cycles`` {"G05": N} the true double-difference
    integer ambiguities N = (N_a^i - N_b^i) - (N_a^ref - N_b^ref) of the common satellites other
    than the references, each against its own system's reference, so that
    phi_dd = (Phi_a - Phi_b)^i - (Phi_a - Phi_b)^ref = (e_i - e_ref)^T r / lambda_i + N + half + noise
    (paper eq. (1) with r = baseline_enu_m and e pointing from the antenna to the satellite),
    ``half_dd`` {"G05": +-0.5} unresolved half cycles in that DD (only nonzero entries),
    ``outage`` {"a": bool, "b": bool} (no satellite reported), ``n_sats`` {"a": n, "b": n},
    ``clock_s`` {"a": dt, "b": dt} receiver clock offsets, ``slips`` {"a": ["G05"...], "b": [...]}
    satellites whose ambiguity changed at this epoch.

``type = "fault"`` (at the start and at the end of each ``[[faults]]`` entry, sim/faults.py)
    ``event`` ("start" | "end"), ``index`` (the entry's place in the scenario), ``kind``,
    ``target``, ``t_start_s``, ``t_end_s``, ``params`` {the kind's keys and values, defaults
    included}; the end row also has ``effects`` {what the fault did to the bytes: counters such
    as ``events_dropped``, ``bytes_dropped``, ``bytes_injected``, ``headers_injected``,
    ``frames_corrupted`` (only those of its kind)}. ``t_s`` is ``t_start_s`` or ``t_end_s``.

The DD ambiguities of another reference satellite of the same system follow from the same row:
N(i, ref2) = N(i, ref) - N(ref2, ref). Files of format 1 (GPS only: ``ref_prn`` and PRN keys)
are read into the same form.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

FORMAT = "compass-sim-truth/2"
FORMATS_READ = ("compass-sim-truth/1", FORMAT)
DD_CONVENTION = "N = (N_a^i - N_b^i) - (N_a^ref - N_b^ref); phi_dd = (e_i - e_ref).r/lambda + N"


def _gps_key(prn) -> str:
    return f"G{int(prn):02d}"


def _deg(x: float) -> float:
    return round(math.degrees(x), 9)


def yaw_deg(yaw_rad: float) -> float:
    return round(math.degrees(yaw_rad) % 360.0, 9)


def encode_row(row: dict) -> bytes:
    return (json.dumps(row, separators=(",", ":")) + "\n").encode()


def attitude_row(t_mono_ns: int, t_s: float, euler_rad, rate_body_rps, gyro_bias_dps, mcu_t_us: int) -> dict:
    return {"type": "att", "t_mono_ns": int(t_mono_ns), "t_s": round(float(t_s), 9),
            "yaw_deg": yaw_deg(euler_rad[2]), "pitch_deg": _deg(euler_rad[1]), "roll_deg": _deg(euler_rad[0]),
            "rate_body_dps": [_deg(w) for w in rate_body_rps],
            "gyro_bias_dps": [round(float(b), 9) for b in gyro_bias_dps], "mcu_t_us": int(mcu_t_us)}


def epoch_row(t_mono_ns: int, tr) -> dict:
    """Row of a :class:`sim.gnss.EpochTruth`."""
    e = tr.euler_rad
    return {"type": "epoch", "t_mono_ns": int(t_mono_ns), "t_s": round(float(tr.t_s), 9),
            "week": int(tr.week), "tow_s": round(float(tr.tow_s), 9),
            "yaw_deg": yaw_deg(e[2]), "pitch_deg": _deg(e[1]), "roll_deg": _deg(e[0]),
            "baseline_enu_m": [round(float(x), 9) for x in tr.baseline_enu_m],
            "refs": dict(sorted(tr.refs.items())),
            "dd_cycles": {str(k): int(v) for k, v in sorted(tr.dd_cycles.items())},
            "half_dd": {str(k): float(v) for k, v in sorted(tr.half_dd.items())},
            "outage": dict(tr.outage), "n_sats": dict(tr.n_sats),
            "clock_s": {k: float(v) for k, v in tr.clock_s.items()},
            "slips": {k: sorted(v) for k, v in tr.slips.items()}}


@dataclass
class TruthEpoch:
    t_mono_ns: int
    t_s: float
    week: int
    tow_s: float
    yaw_deg: float
    pitch_deg: float
    baseline_enu_m: np.ndarray
    refs: dict[str, str]                 # system -> reference sv
    dd_cycles: dict[str, int]            # sv -> N against its system's reference
    half_dd: dict[str, float]
    outage: dict[str, bool]
    n_sats: dict[str, int]
    slips: dict[str, list[str]]

    def n_true(self, sv: str, ref: str) -> int | None:
        """The true DD integer of ``sv`` against ``ref`` (same system), None if unknown."""
        tref = self.refs.get(sv[0])

        def n(q):
            return 0 if q == tref else self.dd_cycles.get(q)

        a, b = n(sv), n(ref)
        return None if a is None or b is None else a - b


def fault_row(t_mono_ns: int, yaw: float, index: int, fault, event: str, effects: dict | None = None) -> dict:
    """Row of the start or end (``event``) of a :class:`sim.faults.Fault`; ``yaw`` in radians."""
    t_s = fault.t_start_s if event == "start" else fault.t_end_s
    row = {"type": "fault", "event": event, "t_mono_ns": int(t_mono_ns), "t_s": round(float(t_s), 9),
           "yaw_deg": yaw_deg(yaw), "index": index, "kind": fault.kind, "target": fault.target,
           "t_start_s": fault.t_start_s, "t_end_s": fault.t_end_s, "params": fault.params()}
    if effects is not None:
        row["effects"] = dict(effects)
    return row


@dataclass
class TruthFault:
    """A fault of the truth file: its start row, and its end row's time and effects once read."""

    index: int
    kind: str
    target: str
    t_start_s: float
    t_end_s: float
    params: dict
    start_mono_ns: int
    end_mono_ns: int | None = None
    effects: dict = field(default_factory=dict)

    def active(self, t_mono_ns: int) -> bool:
        return self.start_mono_ns <= t_mono_ns < (self.end_mono_ns if self.end_mono_ns is not None else 2 ** 63)


@dataclass
class Truth:
    header: dict
    att_t_mono_ns: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    att_t_s: np.ndarray = field(default_factory=lambda: np.zeros(0))
    att_deg: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))     # yaw, pitch, roll
    gyro_bias_dps: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    epochs: list[TruthEpoch] = field(default_factory=list)
    faults: list[TruthFault] = field(default_factory=list)

    def epoch_at(self, week: int, tow_s: float) -> TruthEpoch | None:
        """The epoch row with this time tag (to within 1 ms), or None."""
        if not hasattr(self, "_by_time"):
            self._by_time = {(e.week, round(e.tow_s * 1000)): e for e in self.epochs}
        return self._by_time.get((week, round(tow_s * 1000)))

    def yaw_at(self, t_mono_ns) -> np.ndarray:
        """True yaw (deg, [0, 360)) interpolated on the attitude rows (unwrapped in between)."""
        yaw = np.unwrap(np.radians(self.att_deg[:, 0]))
        return np.degrees(np.interp(np.asarray(t_mono_ns, float), self.att_t_mono_ns.astype(float), yaw)) % 360.0


def read_truth(path: str | Path) -> Truth:
    """Read a truth file (raises ValueError on a row that is not valid JSON or of unknown type)."""
    header = None
    att_t, att_s, att, bias, epochs = [], [], [], [], []
    faults: dict[int, TruthFault] = {}
    with open(path) as f:
        for n, line in enumerate(f, 1):
            if not line.strip():
                continue
            try:
                row = json.loads(line)
            except json.JSONDecodeError as e:
                raise ValueError(f"{path}:{n}: not JSON ({e})") from None
            kind = row.get("type")
            if kind == "header":
                header = row
            elif kind == "att":
                att_t.append(row["t_mono_ns"])
                att_s.append(row["t_s"])
                att.append((row["yaw_deg"], row["pitch_deg"], row["roll_deg"]))
                bias.append(row["gyro_bias_dps"])
            elif kind == "epoch":
                if "ref_prn" in row:             # format 1: GPS PRNs
                    refs = {} if row["ref_prn"] is None else {"G": f"G{row['ref_prn']:02d}"}
                    key = _gps_key
                    slips = {r: [_gps_key(p) for p in v] for r, v in row["slips"].items()}
                else:
                    refs, key, slips = row["refs"], str, row["slips"]
                epochs.append(TruthEpoch(
                    row["t_mono_ns"], row["t_s"], row["week"], row["tow_s"], row["yaw_deg"],
                    row["pitch_deg"], np.array(row["baseline_enu_m"]), refs,
                    {key(k): v for k, v in row["dd_cycles"].items()},
                    {key(k): v for k, v in row["half_dd"].items()},
                    row["outage"], row["n_sats"], slips))
            elif kind == "fault":
                if row["event"] == "start":
                    faults[row["index"]] = TruthFault(row["index"], row["kind"], row["target"], row["t_start_s"],
                                                      row["t_end_s"], row["params"], row["t_mono_ns"])
                elif row["index"] in faults:
                    faults[row["index"]].end_mono_ns = row["t_mono_ns"]
                    faults[row["index"]].effects = row.get("effects", {})
            else:
                raise ValueError(f"{path}:{n}: unknown row type {kind!r}")
    if header is None or header.get("format") not in FORMATS_READ:
        raise ValueError(f"{path}: not a {FORMAT} file (no header row)")
    return Truth(header, np.array(att_t, np.int64), np.array(att_s), np.array(att).reshape(-1, 3),
                 np.array(bias).reshape(-1, 3), epochs, sorted(faults.values(), key=lambda f: f.start_mono_ns))
