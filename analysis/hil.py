"""Hardware in the loop with real carrier phase: a dataset through the running daemon.

``python -m analysis.hil datasets/septentrio-1m.toml [--speed 10] [--duration S] [--json]``

1. ``compass sim --dataset D --wait-start`` (the pair's observations as the receivers' byte
   streams on pseudo-terminals, a simulated IMU, the truth file and the matching daemon
   configuration in a work directory), then ``compass run`` on that configuration as a second
   process; a zenoh subscriber here takes every attitude, fix and status message. Once the
   daemon publishes its first status the simulator is told to start (SIGUSR1), so the daemon
   hears the recording from its first epoch.
2. Offline, ``compass ttff D --continuous`` (``analysis.ttff.run_continuous``): one fixer
   through the same epochs with the dataset's window centres, the epochs it holds fixed.
3. ``compass replay`` of the daemon's own recording, twice, with ``--json --fixes``.

Figures (:func:`figures`): the share of the epochs fixed offline (from the daemon's first fixed
epoch on) that the daemon fixed too; the published heading while ``source = gnss_fixed`` against
the truth baseline's yaw (RMS, largest error, largest error in published sigmas, samples beyond
5 sigma); fixed epochs whose baseline is more than a quarter wavelength from the truth (wrong
fixes); the time from the daemon's start (and from the first epoch on the port) to the first
fixed heading; alarms raised while the recording played (false alarms: the ports are silent
before it and after it, and the alarms then are listed apart); whether the two replays are identical and give the
live run's fixes; the daemon's counters of what it met in the data (slips, rejected double
differences, lost fixes).
"""

from __future__ import annotations

import argparse
import json
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import zenoh

from analysis.ttff import load_dataset as load_experiment
from analysis.ttff import run_continuous
from core.constants import LAMBDA_L1_M
from service.zenoh_io import session_config
from sim.dataset import load_dataset
from sim.truth import read_truth

REPO = Path(__file__).resolve().parents[1]
DEVICE = "compass0"
START_TIMEOUT_S = 180.0
CONNECT_RETRY = {"period_init_ms": 20, "period_max_ms": 100, "period_increase_factor": 1.5}


def _compass(*args) -> list[str]:
    return [sys.executable, "-m", "service.cli", *map(str, args)]


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _key(tow_s: float) -> int:
    """An epoch's key: its GPS time of week to 10 ms (the daemon's and the offline fixer's
    measurement times differ by the broadcast-grid orbits only, nanoseconds)."""
    return int(round(tow_s * 100.0))


class _Collector:
    """Every message of the daemon, with the monotonic time it arrived here."""

    def __init__(self, zenoh_port: int):
        conf = session_config("peer", [], [f"tcp/127.0.0.1:{zenoh_port}"])
        conf.insert_json5("connect/retry", json.dumps(CONNECT_RETRY))
        self.session = zenoh.open(conf)
        self.lock = threading.Lock()
        self.msgs: dict[str, list] = {"attitude": [], "fix": [], "status": []}
        self.sub = self.session.declare_subscriber(f"compass/{DEVICE}/**", self._on)

    def _on(self, s) -> None:
        kind = str(s.key_expr).rsplit("/", 1)[-1]
        msg = json.loads(s.payload.to_string())
        with self.lock:
            self.msgs.setdefault(kind, []).append((time.monotonic(), msg))

    def count(self, kind: str) -> int:
        with self.lock:
            return len(self.msgs.get(kind, []))

    def close(self) -> None:
        self.sub.undeclare()
        self.session.close()


def _wait(pred, timeout_s: float, poll_s: float = 0.05) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(poll_s)
    return False


def live_run(dataset: str, work: Path, speed: float, duration_s: float | None, log=print) -> dict:
    """Simulator and daemon as processes (module docstring, 1.); the messages and times."""
    zport = _free_port()
    cmd = ["sim", "--dataset", dataset, "--speed", speed, "--run-dir", work, "--zenoh-port", zport, "--wait-start"]
    if duration_s is not None:
        cmd += ["--duration", duration_s]
    sim = subprocess.Popen(_compass(*cmd), cwd=REPO, stdout=subprocess.PIPE, stderr=open(work / "sim.err", "w"),
                           text=True)
    config = None
    for line in sim.stdout:
        if line.startswith("config "):
            config = line.split(maxsplit=1)[1].strip()
        if line.strip() == "ready":
            break
    if config is None or sim.poll() is not None:
        raise RuntimeError(f"compass sim did not start: {(work / 'sim.err').read_text()}")
    col = _Collector(zport)
    daemon = None
    try:
        t_daemon = time.monotonic()
        daemon = subprocess.Popen(_compass("run", "--config", config), cwd=REPO,
                                  stdout=subprocess.DEVNULL, stderr=open(work / "daemon.err", "w"))
        if not _wait(lambda: col.count("status") > 0 or daemon.poll() is not None, START_TIMEOUT_S):
            raise RuntimeError("no status from the daemon")
        if daemon.poll() is not None:
            raise RuntimeError(f"the daemon ended: {(work / 'daemon.err').read_text()[-2000:]}")
        t_ready = time.monotonic()
        sim.send_signal(signal.SIGUSR1)
        t_go = time.monotonic()
        log(f"daemon ready {t_ready - t_daemon:.1f} s after its start; playing {dataset} at {speed:g}x")
        sim.wait()
        n = -1                                     # the daemon's last epochs: until no fix comes for 1 s
        while col.count("fix") != n:
            n = col.count("fix")
            time.sleep(1.0)
        daemon.send_signal(signal.SIGTERM)
        rc_daemon = daemon.wait(30)
    finally:
        col.close()
        for p in (sim, daemon):
            if p is not None and p.poll() is None:
                p.kill()
                p.wait()
    truth = read_truth(work / "truth.jsonl")
    t_last_imu_ns = int(truth.att_t_mono_ns[-1]) if len(truth.att_t_mono_ns) else int(time.monotonic() * 1e9)
    t_first_ns = int(truth.header.get("t_mono_ns", t_go * 1e9))       # the run's time 0: its first bytes
    return {"config": config, "msgs": col.msgs, "t_daemon": t_daemon, "t_ready": t_ready, "t_go": t_go,
            "t_first_ns": t_first_ns, "t_last_imu_ns": t_last_imu_ns,
            "rc_daemon": rc_daemon, "rc_sim": sim.returncode, "zenoh_port": zport}


def replay_output(recordings: Path, config: str) -> str:
    """``compass replay`` of the daemon's recording with ``--json --fixes`` (its stdout)."""
    p = subprocess.run(_compass("replay", recordings, "--config", config, "--json", "--fixes"), cwd=REPO,
                       capture_output=True, text=True, check=True)
    return p.stdout


def _fix_signature(f: dict) -> tuple:
    """What makes two fix payloads the same fix: state, integers' result (baseline, yaw)."""
    return (f["state"], tuple(f["baseline_enu_m"]) if f["state"] == "fixed" else None,
            f["yaw_deg"] if f["state"] == "fixed" else None, tuple(f["svs"]))


def figures(ds, live: dict, offline_rows: list[dict], replays: list[str]) -> dict:
    """The figures of the module docstring from a live run, the offline rows and the replays."""
    yaw_true, _ = ds.truth_yaw_pitch_deg()
    r_true = np.array(ds.baseline_enu_m)
    msgs = live["msgs"]
    fixes = [m for _, m in msgs["fix"]]
    live_by = {_key(f["gps_tow_s"]): f for f in fixes}
    fixed = [f for f in fixes if f["state"] == "fixed"]
    out: dict = {"dataset": ds.name, "epochs_live": len(fixes), "fixed_live": len(fixed)}
    if fixed:
        k0 = _key(fixed[0]["gps_tow_s"])
        k1 = max(live_by)
        off = [r for r in offline_rows if r["state"] == "fixed" and k0 <= _key(r["gps_tow_s"]) <= k1]
        both = [r for r in off if live_by.get(_key(r["gps_tow_s"]), {}).get("state") == "fixed"]
        out["offline_fixed_after_first_fix"] = len(off)
        out["also_fixed_live"] = len(both)
        out["share"] = round(len(both) / len(off), 4) if off else None
        out["missed_epochs_tow_s"] = [r["gps_tow_s"] for r in off if r not in both][:20]
        wrong = [f for f in fixed if np.linalg.norm(np.array(f["baseline_enu_m"], float) - r_true) > 0.25 * LAMBDA_L1_M]
        out["wrong_fixes"] = len(wrong)
        out["fix_yaw_error_rms_deg"] = round(float(np.sqrt(np.mean([((f["yaw_deg"] - yaw_true + 180) % 360 - 180) ** 2
                                                                    for f in fixed]))), 4)
    att = [(t, a) for t, a in msgs["attitude"] if a["source"] == "gnss_fixed"]
    out["gnss_fixed_samples"] = len(att)
    if att:
        err = np.array([(a["yaw_deg"] - yaw_true + 180.0) % 360.0 - 180.0 for _, a in att])
        sig = np.array([a["sigma_yaw_deg"] for _, a in att], float)
        out["heading_error_rms_deg"] = round(float(np.sqrt(np.mean(err ** 2))), 4)
        out["heading_error_max_deg"] = round(float(np.max(np.abs(err))), 4)
        out["heading_error_max_sigmas"] = round(float(np.max(np.abs(err) / sig)), 3)
        out["beyond_5_sigma"] = int(np.sum(np.abs(err) > 5.0 * sig))
        out["published_sigma_median_deg"] = round(float(np.median(sig)), 4)
        out["first_fixed_heading_after_daemon_start_s"] = round(att[0][0] - live["t_daemon"], 2)
        out["first_fixed_heading_after_first_epoch_s"] = round(att[0][0] - live["t_first_ns"] * 1e-9, 2)
    out["daemon_ready_after_start_s"] = round(live["t_ready"] - live["t_daemon"], 2)
    status = [m for _, m in msgs["status"]]
    out["status_messages"] = len(status)
    # Alarms raised while the recording played (from the run's time 0, its first bytes, to the
    # simulator's last IMU sample): false alarms. Before it the ports are silent (the simulator
    # waits for the daemon), after it the simulator has ended; those alarms are true, only listed.
    t0_ns, t1_ns = live["t_first_ns"], live["t_last_imu_ns"]
    events = {(e["alarm"], e["event"], e["t_mono_ns"]) for s in status for e in s.get("alarm_events", [])}
    raised = sorted((t, a) for a, ev, t in events if ev == "raised")
    out["alarms_raised_while_playing"] = [a for t, a in raised if t0_ns < t <= t1_ns]
    out["alarms_raised_while_playing_at_s"] = [round((t - t0_ns) * 1e-9, 2) for t, a in raised if t0_ns < t <= t1_ns]
    out["play_s"] = round((t1_ns - t0_ns) * 1e-9, 2)
    out["alarms_outside_play"] = sorted({a for t, a in raised if not t0_ns < t <= t1_ns})
    during = [m for t, m in msgs["status"] if t0_ns * 1e-9 < t <= t1_ns * 1e-9]
    out["alarms_active_at_end_of_play"] = during[-1].get("alarms", []) if during else None
    if status:
        last = status[-1]
        gnss = last.get("fusion", {}).get("gnss", {})
        out["counters"] = {"dd_rejected": gnss.get("dd_rejected"), "fixer": gnss.get("fixer"),
                           "dd_slips": gnss.get("slips"),
                           "front_end": gnss.get("front_end"),
                           "parser_slips": {n: p.get("slips") for n, p in last["ports"].items() if n.startswith("gnss")},
                           "late_gnss": last["loop"].get("late_gnss")}
    out["exit_codes"] = {"daemon": live["rc_daemon"], "sim": live["rc_sim"]}
    if replays:
        out["replays_identical"] = all(r == replays[0] for r in replays)
        rep = [json.loads(line) for line in replays[0].splitlines() if '"compass.fix"' in line[:40]]
        rep_by = {_key(f["gps_tow_s"]): f for f in rep}
        common = sorted(set(rep_by) & set(live_by))
        same = [k for k in common if _fix_signature(rep_by[k]) == _fix_signature(live_by[k])]
        out["replay_epochs"] = len(rep)
        out["replay_fixes_equal_live"] = f"{len(same)}/{len(common)}"
        out["replay_differs_at_tow_s"] = [live_by[k]["gps_tow_s"] for k in common if k not in same][:20]
        out["epochs_only_live"] = len(set(live_by) - set(rep_by))
        out["epochs_only_replay"] = len(set(rep_by) - set(live_by))
    return out


def run(dataset: str, speed: float = 10.0, duration_s: float | None = None, work: Path | None = None,
        replays: int = 2, log=print) -> dict:
    """The whole experiment (module docstring) in ``work`` (a new temporary directory if None)."""
    work = Path(work) if work is not None else Path(tempfile.mkdtemp(prefix="compass-hil-"))
    work.mkdir(parents=True, exist_ok=True)
    ds = load_dataset(dataset)
    t = [time.monotonic()]
    offline = run_continuous(load_experiment(Path(dataset)))
    t.append(time.monotonic())
    live = live_run(str(Path(dataset).resolve()), work, speed, duration_s, log)
    t.append(time.monotonic())
    outs = [replay_output(work / "recordings", live["config"]) for _ in range(replays)]
    t.append(time.monotonic())
    res = figures(ds, live, offline, outs)
    res.update({"speed": speed, "work_dir": str(work),
                "offline_fixed": sum(r["state"] == "fixed" for r in offline), "offline_epochs": len(offline),
                "wall_s": {k: round(b - a, 1) for k, a, b in zip(("offline", "live", "replays"), t, t[1:])}})
    return res


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m analysis.hil", description=__doc__.split("\n\n")[0])
    p.add_argument("dataset", help="dataset TOML (datasets/*.toml)")
    p.add_argument("--speed", type=float, default=1.0, help="play N times faster (default 1)")
    p.add_argument("--duration", type=float, help="only this many seconds of the run")
    p.add_argument("--work", help="work directory (default: a new temporary one)")
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)
    res = run(args.dataset, args.speed, args.duration, Path(args.work) if args.work else None,
              log=(lambda *a: None) if args.json else print)
    print(json.dumps(res) if args.json else "\n".join(f"{k}: {v}" for k, v in res.items()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
