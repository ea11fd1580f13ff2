"""``compass ttff SOURCE``: the paper's time-to-first-fix experiment (Figure 3, Tables 2 and 3).

A new GNSS filter (float filter and fixer, ``core.gnss.fixer.GnssFixer``) is started at every GNSS
epoch of SOURCE and run to its first accepted fix or the end of the data; the inertial filter
keeps running (one filter through the whole recording, magnetometer and gyro aided, never
GNSS-aided here, so the window centres do not depend on the fixes being measured). Per
constraint set: starts, fixes, wrong fixes (``wrong_fixes``: against the truth integers; the
paper's criterion, a fixed length 10 % or more off the truth, in ``wrong_fixes_length_10pct``),
mean and maximum TTFF. TTFF counts epochs from the start epoch inclusive (one epoch at 1 Hz = 1 s).

"First accepted fix" means the acceptance rule (``core.integrity.accept_fix``) accepted it; the
integrity checks the daemon applies right after (baseline length, attitude gate) are *not* part
of it, so their effect shows separately: ``integrity_rejected`` counts the accepted fixes those
checks would have refused at once.

SOURCE is one of

* a **scenario** TOML of the simulator (``source = "world"``, e.g. sim/scenarios/paper-static.toml):
  it is simulated in memory (the same bytes ``compass sim --record`` writes) and run through the
  daemon's own parsers, decoders and loop; the truth rows give the true DD integers;
* a **recording** (a .crec file or directory) of the simulator with ``--truth FILE`` (default:
  ``truth.jsonl`` in the recording's directory);
* a **dataset** TOML (``datasets/*.toml``, documented in datasets/README.md, read by ``sim.dataset``):
  two RINEX observation files and a navigation file, or the two receivers' u-blox logs (read
  through the daemon's parser), the baseline truth (ENU, m) and, for data without an IMU, the yaw
  and pitch the windows are centred on.

A wrong fix is an accepted integer vector that differs from the truth integers where the truth has
them (simulation), else a fixed baseline more than a quarter wavelength from the truth vector.

Speed: the double differences and the inertial hints are computed once; the starts are shared
out to ``--workers`` processes (fork).
"""

from __future__ import annotations

import dataclasses
import io
import json
import math
import multiprocessing as mp
import os
import sys
import time
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from core.constants import LAMBDA_L1_M
from core.frames import GnssEpoch
from core.geodesy import ecef_to_geodetic
from core.gnss.ambiguity import warm_up
from core.gnss.dd import DdParams
from core.gnss.engine import GnssFrontEnd
from core.gnss.fix_records import AttitudeHint, FixEvent
from core.gnss.fixed_baseline import solve_fixed
from core.gnss.fixer import GnssFixer
from core.gnss.float_filter import FloatFilterParams
from core.gnss.fusion_params import CONSTRAINT_SETS, FusionParams
from core.gnss.signals import SYSTEM_NAMES
from core.params import ParamError
from drivers.recording import RecordingReader
from service.config import ConfigError, from_dict
from service.config import load as load_config
from service.fixer import build_fusion
from service.pipeline import Pipeline
from service.replay import replay
from sim.cli import RECORD_T0_NS
from sim.cli import load_source as load_sim_source
from sim.dataset import is_dataset, read_rinex
from sim.dataset import load_dataset as load_dataset_file
from sim.source import TRUTH
from sim.truth import TruthEpoch, read_truth
from sim.ubx_log import read_log

PAPER = {   # Table 2 (static, 900 starts) and Table 3 (dynamic, 400 starts)
    "paper-static": {"none": (228.97, 700, 423), "length": (48.13, 900, 3),
                     "length+pitch": (1.37, 900, 0), "length+pitch+yaw": (1.0155, 900, 0)},
    "paper-dynamic": {"length+pitch": (1.46, 400, 1), "length+pitch+yaw": (1.08, 400, 1)},
}


def add_arguments(p):
    p.add_argument("source", help="scenario TOML (simulated in memory), recording (.crec or directory) "
                                  "or dataset TOML (datasets/*.toml)")
    p.add_argument("--constraints", choices=CONSTRAINT_SETS, action="append",
                   help="constraint set (repeatable; default: all four, one table)")
    p.add_argument("--dl-m", type=float, help="least half-width of the length shell (default: the configuration's, 0.05)")
    p.add_argument("--max-fail-prob", type=float,
                   help="accept a fix only with p_fail at most this (default: the configuration's, 1e-4)")
    p.add_argument("--truth", help="truth file of a recording (default: truth.jsonl beside it)")
    p.add_argument("--config", default="config/sim.toml",
                   help="configuration whose [fusion] [gnss_dd] [gnss_float] [attitude] sections apply to "
                        "simulated sources (default %(default)s)")
    p.add_argument("--duration", type=float, help="simulate only this many seconds of a scenario")
    p.add_argument("--elevation-mask-deg", type=float,
                   help="the double differences' elevation mask, overriding the source's [gnss_dd]")
    p.add_argument("--systems", help="comma-separated systems of the double differences (gps, galileo, "
                                     "beidou, qzss), overriding the source's [gnss_dd] systems")
    p.add_argument("--max-starts", type=int, help="only the first N starts (quick looks)")
    p.add_argument("--workers", type=int, default=min(2, os.cpu_count() or 1),
                   help="processes for the starts (default %(default)s)")
    p.add_argument("--continuous", action="store_true",
                   help="one fixer through the whole source from its first epoch, as the daemon runs it "
                        "(the configuration's constraint set, or --constraints): each epoch's state")
    p.add_argument("--json", action="store_true", help="the table as a JSON list of rows")
    p.add_argument("--plot", metavar="FILE.png", help="TTFF against start time per constraint set")


# ---- the experiment's data ------------------------------------------------------------------

@dataclass
class Epoch:
    """One GNSS epoch of SOURCE: its DDs (None if none could be formed), the inertial hint,
    and what is needed to judge a fix."""

    t_s: float                               # seconds since the first epoch
    dd: object | None
    hint: AttitudeHint | None
    truth_r_enu_m: np.ndarray | None = None
    truth: TruthEpoch | None = None          # the simulator's truth row (true DD integers)


@dataclass
class Experiment:
    name: str
    epochs: list[Epoch]
    params: FusionParams
    float_params: FloatFilterParams
    dt_s: float = 1.0
    info: dict = field(default_factory=dict)
    load_s: float = 0.0


def _dd_overrides(dd_params: DdParams, over: dict | None, file: str) -> DdParams:
    """``--elevation-mask-deg`` / ``--systems`` on a source's DD parameters."""
    if not over:
        return dd_params
    try:
        return dataclasses.replace(dd_params, **over)
    except ParamError as e:
        raise ConfigError(file, f"gnss_dd.{e.key}", f"expected {e.expected}") from None


def load_dataset(path: Path, dd_over: dict | None = None) -> Experiment:
    """A dataset TOML (``sim.dataset``, datasets/README.md): a RINEX pair + nav, or the two
    receivers' u-blox logs read through the daemon's parser (``sim.ubx_log``), with the truth
    and the window centres."""
    t0 = time.perf_counter()
    ds = load_dataset_file(path).with_dd(**(dd_over or {}))
    r_true = np.array(ds.baseline_enu_m, dtype=float)
    att = ds.attitude
    front = GnssFrontEnd(ds.dd)
    if ds.kind == "rinex":
        obs_a, obs_b, nav = read_rinex(ds)
        for e in nav.ephemerides:
            front.on_frame(e)
        front.store.iono = nav.iono
        frames = ((frame.t_rx_ns, frame) for ea, eb in _merge(obs_a.epochs, obs_b.epochs)
                  for frame in (ea, eb) if frame is not None)
    else:
        frames = _log_frames(ds)
    epochs: list[Epoch] = []
    t_first = None
    for t_rx_ns, frame in frames:
        hint = None
        if isinstance(frame, GnssEpoch) and frame.receiver_id == "a":
            hint = AttitudeHint(t_rx_ns, math.radians(att.get("yaw_deg", math.nan)),
                                math.radians(att.get("sigma_yaw_deg", 0.0)),
                                math.radians(att.get("pitch_deg", math.nan)),
                                math.radians(att.get("sigma_pitch_deg", 0.0)))
        for e_a, dd, h in front.on_frame(frame, hint):
            ta = e_a.gps_week * 604800.0 + e_a.tow_s
            t_first = ta if t_first is None else t_first
            epochs.append(Epoch(ta - t_first, dd, h, r_true))
    info = {"kind": "dataset", "file": ds.file, "data_dir": str(ds.data_dir), "data": ds.kind,
            "yaw_deg": att.get("yaw_deg"), "pitch_deg": att.get("pitch_deg"),
            "truth_baseline_enu_m": list(r_true), "systems": list(ds.dd.systems),
            "elevation_mask_deg": ds.dd.elevation_mask_deg, "interval_s": ds.interval_s}
    return Experiment(ds.name, epochs, ds.fusion, ds.float_filter, _interval(epochs), info,
                      time.perf_counter() - t0)


def _log_frames(ds):
    """The frames of both u-blox logs (``sim.ubx_log.read_log``) in time order, a before b, each
    stamped with its stretch's GPS time in ns."""
    both = [(t, 0 if rid == "a" else 1, k, f) for rid, key in (("a", "master_ubx"), ("b", "slave_ubx"))
            for k, (t, f) in enumerate(read_log(ds.files[key], rid)[0])]
    for t, _, _, f in sorted(both, key=lambda x: x[:3]):
        yield int(round(t * 1e9)), f


def _merge(obs_a, obs_b):
    """Both receivers' epochs in time order (a before b at equal tags)."""
    i = j = 0
    while i < len(obs_a) or j < len(obs_b):
        ta = obs_a[i].gps_week * 604800.0 + obs_a[i].tow_s if i < len(obs_a) else math.inf
        tb = obs_b[j].gps_week * 604800.0 + obs_b[j].tow_s if j < len(obs_b) else math.inf
        if ta <= tb:
            yield obs_a[i], None
            i += 1
        else:
            yield None, obs_b[j]
            j += 1


def _interval(epochs: list[Epoch]) -> float:
    if len(epochs) < 2:
        return 1.0
    return float(np.median(np.diff([e.t_s for e in epochs])))


class _CollectLink:
    """The fusion's GNSS link for ``compass ttff``: DDs are formed once and kept with the
    inertial hint; the attitude side only learns the position (for the WMM field), never a fix."""

    def __init__(self, dd_params: DdParams):
        self.front = GnssFrontEnd(dd_params)
        self.pairs: list = []
        self._events: list = []

    def submit(self, frame, t_rx_ns: int, hint) -> None:
        for ea, dd, h in self.front.on_frame(frame, hint):
            self.pairs.append((ea, dd, h))
            if dd is not None:
                ev = FixEvent(-1, dd.week, dd.t_gps_s, reason="ttff: no fixer on the attitude side")
                ev.position = (dd.lat_rad, dd.lon_rad, float(ecef_to_geodetic(dd.master_ecef_m)[2]))
                self._events.append(ev)

    def poll(self) -> list:
        out, self._events = self._events, []
        return out


def _run_stream(records_or_events, header: dict, cfg) -> tuple[list, object]:
    """Feed a simulator stream (recording records or SimEvents) through the daemon's pipeline
    with the daemon's fusion (``service.fixer.build_fusion``: the configuration's algorithm
    sections, the recording's ports) whose GNSS link only collects; returns the (epoch_a, dd,
    hint) pairs and the fusion."""
    imu = {"transport": header.get("imu_transport", "serial"), "setup": header.get("imu_setup", "leveled")}
    if imu["transport"] == "serial":
        imu["port"] = "unused"
    rx = header.get("receivers", {"a": "ubx", "b": "ubx"})
    pcfg = dataclasses.replace(from_dict({"imu": imu, "gnss": {r: {"type": rx[r], "port": "unused"} for r in "ab"}}),
                               sections=cfg.sections)
    link = _CollectLink(pcfg.section("gnss_dd"))
    fusion = build_fusion(pcfg, link)
    pipe = Pipeline(pcfg, estimator=fusion)
    replay(pipe, records_or_events, lambda payload: None)
    return link.pairs, fusion


def _truth_epochs(pairs, truth) -> list[Epoch]:
    epochs = []
    t_first = None
    for ea, dd, h in pairs:
        ta = ea.gps_week * 604800.0 + ea.tow_s
        t_first = ta if t_first is None else t_first
        te = truth.epoch_at(ea.gps_week, ea.tow_s) if truth is not None else None
        if te is None:
            epochs.append(Epoch(ta - t_first, dd, h))
        else:
            epochs.append(Epoch(ta - t_first, dd, h, np.asarray(te.baseline_enu_m, float), te))
    return epochs


def load_recording(path: Path, truth_path: Path | None, cfg) -> Experiment:
    t0 = time.perf_counter()
    if truth_path is None:
        truth_path = (path if path.is_dir() else path.parent) / "truth.jsonl"
    truth = read_truth(truth_path)
    pairs, fusion = _run_stream(RecordingReader(path), truth.header, cfg)
    epochs = _truth_epochs(pairs, truth)
    params = cfg.section("fusion")
    params = dataclasses.replace(params, baseline_length_m=float(truth.header["baseline_m"]))
    return Experiment(truth.header.get("scenario", path.stem), epochs, params,
                      cfg.section("gnss_float"), _interval(epochs),
                      {"kind": "recording", "file": str(path), "truth": str(truth_path)},
                      time.perf_counter() - t0)


def load_scenario(path: Path, cfg, duration_s: float | None, systems=None) -> Experiment:
    """Simulate a scenario in memory (the bytes of ``compass sim --record``) and run it;
    ``systems`` (names) replaces the scenario's ``[gnss] systems``."""
    t0 = time.perf_counter()
    src = load_sim_source(str(path), {"gnss": {"systems": list(systems)}} if systems else None)
    truth_buf = io.BytesIO()

    def events():
        for ev in src.events(RECORD_T0_NS, duration_s if duration_s is not None else src.duration_s):
            if ev.port == TRUTH:
                truth_buf.write(ev.data)
            else:
                yield ev

    gen = events()
    first = next(gen)               # the truth header (the pipeline's set-up needs it) is out by now
    header = next(row for row in map(json.loads, truth_buf.getvalue().splitlines()) if row["type"] == "header")

    def chain():
        yield first
        yield from gen

    pairs, fusion = _run_stream(chain(), header, cfg)
    tmp = Path(os.environ.get("TMPDIR", "/tmp")) / f"compass-ttff-truth-{os.getpid()}.jsonl"
    tmp.write_bytes(truth_buf.getvalue())
    try:
        truth = read_truth(tmp)
    finally:
        tmp.unlink(missing_ok=True)
    epochs = _truth_epochs(pairs, truth)
    params = dataclasses.replace(cfg.section("fusion"), baseline_length_m=float(header["baseline_m"]))
    return Experiment(header.get("scenario", path.stem), epochs, params,
                      cfg.section("gnss_float"), _interval(epochs),
                      {"kind": "scenario", "file": str(path), "seed": header.get("seed")},
                      time.perf_counter() - t0)


def _config_with(config: str, dd_over: dict | None):
    """The configuration file with the command line's [gnss_dd] overrides."""
    cfg = load_config(config)
    if not dd_over:
        return cfg
    sections = dict(cfg.sections, gnss_dd=_dd_overrides(cfg.section("gnss_dd"), dd_over, "command line"))
    return dataclasses.replace(cfg, sections=sections)


def load_source(source: str, truth: str | None, config: str, duration_s: float | None,
                dd_over: dict | None = None) -> Experiment:
    path = Path(source)
    if path.suffix == ".toml":
        data = tomllib.loads(path.read_text())
        if is_dataset(data):
            return load_dataset(path, dd_over)
        return load_scenario(path, _config_with(config, dd_over), duration_s, (dd_over or {}).get("systems"))
    return load_recording(path, Path(truth) if truth else None, _config_with(config, dd_over))


# ---- judging a fix ------------------------------------------------------------------------------

def judge(ep: Epoch, candidate, dd) -> tuple[bool, bool, float, float]:
    """(wrong, wrong by the paper's 10 % length criterion, fixed length, yaw error in deg
    against the truth baseline: NaN without one) of an accepted fix."""
    fx = solve_fixed(dd, np.asarray(candidate, dtype=float))
    r_true = ep.truth_r_enu_m
    wrong10 = r_true is not None and abs(fx.length_m - np.linalg.norm(r_true)) >= 0.10 * np.linalg.norm(r_true)
    yaw_err = math.nan
    if r_true is not None:
        yaw_err = math.degrees((fx.yaw_rad - math.atan2(r_true[0], r_true[1]) + math.pi) % (2 * math.pi) - math.pi)
    if ep.truth is not None and all(ep.truth.n_true(m, m) is not None for m in dd.refs.values()):
        pairs = [(c, ep.truth.n_true(q, m)) for q, m, c in zip(dd.svs, dd.row_ref, candidate)]
        wrong = any(nt is not None and c != nt for c, nt in pairs)
        return wrong, wrong10, fx.length_m, yaw_err
    if r_true is None:
        return False, False, fx.length_m, yaw_err
    return bool(np.linalg.norm(fx.r_enu_m - r_true) > 0.25 * LAMBDA_L1_M), wrong10, fx.length_m, yaw_err


@dataclass
class StartResult:
    start: int
    t_start_s: float
    fixed: bool
    ttff_s: float = math.nan
    wrong: bool = False
    wrong10: bool = False
    integrity_rejected: bool = False
    ratio: float = math.nan
    p_fail: float = math.nan
    length_m: float = math.nan
    yaw_err_deg: float = math.nan          # fixed yaw minus the truth baseline's yaw


def run_start(exp: Experiment, constraints: str, k: int) -> StartResult:
    fixer = GnssFixer(exp.params, exp.float_params, constraints)
    for j in range(k, len(exp.epochs)):
        ep = exp.epochs[j]
        if ep.dd is None:
            continue
        ev = fixer.update(ep.dd, ep.hint)
        if ev.accepted:
            wrong, wrong10, length, yaw_err = judge(ep, ev.candidate, ep.dd)
            return StartResult(k, exp.epochs[k].t_s, True, (j - k + 1) * exp.dt_s, bool(wrong), bool(wrong10),
                               bool(ev.integrity), float(ev.ratio), float(ev.p_fail), float(length), float(yaw_err))
    return StartResult(k, exp.epochs[k].t_s, False)


def run_continuous(exp: Experiment, constraints: str | None = None) -> list[dict]:
    """One fixer through every epoch from the first (the daemon's way, where ``run_start``
    restarts one per epoch): per epoch with double differences its time, state and fixed yaw,
    and whether the fix is wrong (``judge``)."""
    fixer = GnssFixer(exp.params, exp.float_params, constraints)
    rows = []
    for ep in exp.epochs:
        if ep.dd is None:
            continue
        ev = fixer.update(ep.dd, ep.hint)
        row = {"t_s": round(ep.t_s, 6), "gps_week": ev.week, "gps_tow_s": round(ev.t_gps_s, 6), "state": ev.state,
               "yaw_deg": None, "sigma_yaw_deg": None, "wrong": False}
        if ev.fixed:
            row["yaw_deg"] = round(math.degrees(ev.yaw_rad) % 360.0, 6)
            row["sigma_yaw_deg"] = round(math.degrees(ev.sigma_yaw_rad), 6)
            ints = np.array([fixer.ints[q] for q in ep.dd.svs if q in fixer.ints])
            if len(ints) == ep.dd.n:
                row["wrong"] = bool(judge(ep, ints, ep.dd)[0])
        rows.append(row)
    return rows


def continuous_summary(rows: list[dict], exp: Experiment) -> dict:
    fixed = [r for r in rows if r["state"] == "fixed"]
    err = []
    for r in fixed:
        e = exp.epochs[0].truth_r_enu_m
        if e is not None:
            err.append((r["yaw_deg"] - math.degrees(math.atan2(e[0], e[1])) + 180.0) % 360.0 - 180.0)
    err = np.array(err)
    return {"epochs": len(rows), "fixed": len(fixed), "wrong": sum(r["wrong"] for r in fixed),
            "first_fixed_t_s": fixed[0]["t_s"] if fixed else None,
            "yaw_error_rms_deg": round(float(np.sqrt(np.mean(err ** 2))), 4) if err.size else None,
            "yaw_error_max_deg": round(float(np.max(np.abs(err))), 4) if err.size else None}


_EXP: Experiment | None = None       # shared with forked workers


def _work(task):
    constraints, ks = task
    return [run_start(_EXP, constraints, k) for k in ks]


def run_set(exp: Experiment, constraints: str, starts: list[int], workers: int) -> list[StartResult]:
    global _EXP
    if workers <= 1 or len(starts) < 20:
        return [run_start(exp, constraints, k) for k in starts]
    _EXP = exp
    # interleaved chunks: early starts run longest (unconstrained), so deal them out evenly
    chunks = [(constraints, starts[i::workers * 4]) for i in range(workers * 4)]
    with mp.get_context("fork").Pool(workers) as pool:
        parts = pool.map(_work, chunks)
    out = [r for part in parts for r in part]
    return sorted(out, key=lambda r: r.start)


def summarize(constraints: str, res: list[StartResult], exp: Experiment) -> dict:
    fixed = [r for r in res if r.fixed]
    t = [r.ttff_s for r in fixed]
    p = exp.params
    yaw = np.array([r.yaw_err_deg for r in fixed if math.isfinite(r.yaw_err_deg)])
    return {"constraints": constraints, "starts": len(res), "fixes": len(fixed),
            "first_epoch_fixes": int(sum(r.ttff_s <= exp.dt_s + 1e-9 and not r.wrong for r in fixed)),
            "wrong_fixes": int(sum(r.wrong for r in fixed)),
            "wrong_fixes_length_10pct": int(sum(r.wrong10 for r in fixed)),
            "mean_ttff_s": round(float(np.mean(t)), 4) if t else None,
            "max_ttff_s": round(float(np.max(t)), 4) if t else None,
            "integrity_rejected": int(sum(r.integrity_rejected for r in fixed)),
            "mean_p_fail": float(f"{np.mean([r.p_fail for r in fixed]):.3g}") if fixed else None,
            "max_fail_prob": p.max_fail_prob,
            "dl_m": p.dlength_m if constraints != "none" else None,
            "yaw_error_rms_deg": round(float(np.sqrt(np.mean(yaw ** 2))), 4) if yaw.size else None,
            "yaw_error_max_deg": round(float(np.max(np.abs(yaw))), 4) if yaw.size else None,
            "satellites_by_system": satellites_by_system(exp)}


def satellites_by_system(exp: Experiment) -> dict:
    """Mean number of satellites in the double differences per system (references included),
    over the epochs with double differences: {"gps": 9.0, "galileo": 6.0, ...}."""
    counts = [ep.dd.satellites_by_system() for ep in exp.epochs if ep.dd is not None]
    systems = sorted({s for c in counts for s in c}, key="GECJ".index)
    return {SYSTEM_NAMES[s]: round(sum(c.get(s, 0) for c in counts) / len(counts), 2) for s in systems}


def plot(path: str, exp: Experiment, results: dict[str, list[StartResult]]) -> None:
    # matplotlib only here: heavy, optional (--plot), and its backend must be chosen before pyplot
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    sets = list(results)
    fig, axes = plt.subplots(len(sets), 1, figsize=(8, 2.2 * len(sets) + 0.6), sharex=True, squeeze=False)
    for ax, name in zip(axes[:, 0], sets):
        res = results[name]
        ok = [r for r in res if r.fixed and not r.wrong]
        bad = [r for r in res if r.fixed and r.wrong]
        none = [r for r in res if not r.fixed]
        ax.plot([r.t_start_s for r in ok], [r.ttff_s for r in ok], ".", ms=3, color="tab:blue", label="fix")
        ax.plot([r.t_start_s for r in bad], [r.ttff_s for r in bad], ".", ms=4, color="red", label="wrong fix")
        if none:
            top = max([r.ttff_s for r in res if r.fixed] + [exp.dt_s])
            ax.plot([r.t_start_s for r in none], [top] * len(none), "|", ms=4, color="0.6", label="no fix")
        ax.set_yscale("log")
        ax.set_ylabel("TTFF [s]")
        row = summarize(name, res, exp)
        ax.set_title(f"{name}: {row['fixes']}/{row['starts']} fixes, {row['wrong_fixes']} wrong, "
                     f"mean {row['mean_ttff_s']} s", fontsize=9)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7, loc="upper right")
    axes[-1, 0].set_xlabel("start time [s]")
    fig.suptitle(f"Time to first fix: {exp.name}", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def window_report(exp: Experiment) -> str:
    """How often the inertial estimate could centre a yaw / pitch window (its sigma within
    ``max_prior_sigma_deg``), and how far the centre was from the truth baseline's angle."""
    p = exp.params
    lim = math.radians(p.max_prior_sigma_deg)
    parts = []
    for ang in ("yaw", "pitch"):
        err = []
        n_act = 0
        for ep in exp.epochs:
            h = ep.hint
            if h is None or not (getattr(h, f"sigma_{ang}_rad") <= lim) or not math.isfinite(getattr(h, f"{ang}_rad")):
                continue
            n_act += 1
            if ep.truth_r_enu_m is not None:
                e, n, u = ep.truth_r_enu_m
                true = math.atan2(e, n) if ang == "yaw" else math.asin(u / math.sqrt(e * e + n * n + u * u))
                err.append(abs((getattr(h, f"{ang}_rad") - true + math.pi) % (2 * math.pi) - math.pi))
        txt = f"{ang} window centred in {n_act}/{len(exp.epochs)} epochs"
        if err:
            txt += (f", centre off the truth by median {math.degrees(float(np.median(err))):.1f} deg, "
                    f"max {math.degrees(max(err)):.1f} deg")
        parts.append(txt)
    return "; ".join(parts)


def _table(rows: list[dict], exp: Experiment) -> str:
    paper = PAPER.get(exp.name, {})
    head = (f"{'constraints':<18} {'starts':>6} {'fixes':>6} {'1st ep':>6} {'wrong':>6} {'wrong10%':>8} {'mean s':>8} "
            f"{'max s':>7} {'integ.rej':>9} {'p_fail':>8} {'yaw rms':>7} {'yaw max':>7}")
    if paper:
        head += "   paper: mean / fixes / wrong"
    lines = [head]
    for r in rows:
        def opt(x, w):
            return f"{x if x is not None else '-':>{w}}"
        s = (f"{r['constraints']:<18} {r['starts']:>6} {r['fixes']:>6} {r['first_epoch_fixes']:>6} {r['wrong_fixes']:>6} "
             f"{r['wrong_fixes_length_10pct']:>8} {opt(r['mean_ttff_s'], 8)} {opt(r['max_ttff_s'], 7)} "
             f"{r['integrity_rejected']:>9} {opt(r['mean_p_fail'], 8)} {opt(r['yaw_error_rms_deg'], 7)} "
             f"{opt(r['yaw_error_max_deg'], 7)}")
        if r["constraints"] in paper:
            m, f, w = paper[r["constraints"]]
            s += f"   {m} / {f} / {w}"
        lines.append(s)
    return "\n".join(lines)


def main(args) -> int:
    t0 = time.perf_counter()
    dd_over = {}
    if args.elevation_mask_deg is not None:
        dd_over["elevation_mask_deg"] = args.elevation_mask_deg
    if args.systems is not None:
        dd_over["systems"] = tuple(x.strip() for x in args.systems.split(",") if x.strip())
    try:
        exp = load_source(args.source, args.truth, args.config, args.duration, dd_over)
    except (ConfigError, FileNotFoundError, ValueError, OSError) as e:
        print(f"compass ttff: {e}", file=sys.stderr)
        return 2
    over = {}
    if args.dl_m is not None:
        over["dlength_m"] = args.dl_m
    if args.max_fail_prob is not None:
        over["max_fail_prob"] = args.max_fail_prob
    if over:
        try:
            exp.params = dataclasses.replace(exp.params, **over)
        except ValueError as e:
            print(f"compass ttff: {e}", file=sys.stderr)
            return 2
    warm_up()                        # compile once here, not in every forked worker
    if args.continuous:
        rows = run_continuous(exp, args.constraints[0] if args.constraints else None)
        if args.json:
            print(json.dumps(rows))
        else:
            summary = continuous_summary(rows, exp)
            print(f"continuous fixer over {exp.name}: {summary}")
        return 0
    sets = args.constraints or list(CONSTRAINT_SETS)
    starts = list(range(len(exp.epochs)))
    if args.max_starts is not None:
        starts = starts[:args.max_starts]
    results, rows, times = {}, [], {}
    for name in sets:
        t1 = time.perf_counter()
        results[name] = run_set(exp, name, starts, args.workers)
        rows.append(summarize(name, results[name], exp))
        times[name] = round(time.perf_counter() - t1, 2)
    total = time.perf_counter() - t0
    if args.json:
        print(json.dumps(rows))
    else:
        print(f"TTFF {exp.name} ({exp.info.get('kind')}: {exp.info.get('file')}), {len(exp.epochs)} epochs, "
              f"epoch interval {exp.dt_s:g} s; tolerances dl = {exp.params.dlength_m} m, "
              f"max_fail_prob = {exp.params.max_fail_prob:g}")
        print("satellites in the double differences (mean per epoch): "
              + ", ".join(f"{k} {v:g}" for k, v in satellites_by_system(exp).items()))
        print(window_report(exp))
        print(_table(rows, exp))
        print(f"time: load {exp.load_s:.1f} s, sets {times}, total {total:.1f} s ({args.workers} workers)")
    if args.plot:
        plot(args.plot, exp, results)
    return 0
