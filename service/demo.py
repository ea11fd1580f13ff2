"""``compass demo`` (what ``make run`` does): the simulator and the daemon as two processes on
virtual serial ports, and a zenoh listener here printing the live heading next to the truth.

The simulator plays a scenario (``--scenario``, the daemon on ``--config``) or a real receiver
pair's recording (``--dataset datasets/NAME.toml``, ``make run DATASET=NAME``): then the daemon
runs on the configuration the simulator writes for the dataset, the recording starts once the
daemon publishes its first status (``compass sim --wait-start``), and the demo ends when the
recording has been played.

``--seconds N`` stops after N seconds, 0 runs until Ctrl-C (or the recording's end); both
children get SIGTERM and the demo exits 0 when both exited 0.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

from service.config import ConfigError, load
from service.zenoh_io import client_session, key

PRINT_PERIOD_S = 0.5
START_TIMEOUT_S = 30.0


def add_arguments(p):
    p.add_argument("--config", default="config/sim.toml", help="daemon configuration (default %(default)s)")
    p.add_argument("--scenario", default="sim/scenarios/paper-static.toml",
                   help="simulator scenario (default %(default)s)")
    p.add_argument("--dataset", help="play a real recording instead (datasets/*.toml); the daemon runs on "
                                     "the configuration the simulator writes for it")
    p.add_argument("--speed", type=float, default=1.0, help="dataset: play N times faster (default 1)")
    p.add_argument("--run-dir", default="run/sim", help="dataset: the simulator's run directory (default %(default)s)")
    p.add_argument("--zenoh-port", type=int, default=17447,
                   help="dataset: the daemon's loopback zenoh port (default %(default)s)")
    p.add_argument("--seconds", type=float, default=0.0, help="stop after S seconds (0 = until Ctrl-C)")


def _compass(*args) -> list[str]:
    return [sys.executable, "-m", "service.cli", *args]


class TruthTail:
    """The newest row of the simulator's truth file (JSON lines), read incrementally."""

    def __init__(self, path: str | None):
        self.path = Path(path) if path else None
        self._f = None
        self.row: dict | None = None

    def poll(self) -> dict | None:
        if self.path is None:
            return None
        if self._f is None:
            if not self.path.exists():
                return None
            self._f = open(self.path)
        for line in self._f:
            if line.endswith("\n"):
                self.row = json.loads(line)
        return self.row


def _stop(procs) -> list[int]:
    for p in procs:
        if p.poll() is None:
            p.send_signal(signal.SIGTERM)
    codes = []
    for p in procs:
        try:
            codes.append(p.wait(10))
        except subprocess.TimeoutExpired:
            p.kill()
            codes.append(p.wait())
    return codes


def main(args) -> int:
    stop = []
    signal.signal(signal.SIGINT, lambda *a: stop.append(1))
    signal.signal(signal.SIGTERM, lambda *a: stop.append(1))
    if args.dataset:
        cmd = ("sim", "--dataset", args.dataset, "--speed", str(args.speed), "--wait-start",
               "--run-dir", args.run_dir, "--zenoh-port", str(args.zenoh_port))
    else:
        cmd = ("sim", "--scenario", args.scenario, "--duration", "0")
    sim = subprocess.Popen(_compass(*cmd), stdout=subprocess.PIPE, text=True, start_new_session=True)
    procs = [sim]
    truth_path, config = None, args.config
    for line in sim.stdout:
        print(f"sim: {line.rstrip()}")
        if line.startswith("truth "):
            truth_path = line.split(maxsplit=1)[1].strip()
        if line.startswith("config "):
            config = line.split(maxsplit=1)[1].strip()
        if line.strip() == "ready":
            break
    if sim.poll() is not None:
        print("compass demo: the simulator did not start", file=sys.stderr)
        return 1
    try:
        cfg = load(config)
    except ConfigError as e:
        print(f"compass demo: {e}", file=sys.stderr)
        _stop([sim])
        return 2
    t_daemon = time.monotonic()
    daemon = subprocess.Popen(_compass("run", "--config", config), start_new_session=True)
    procs.append(daemon)
    session = client_session(cfg.zenoh)
    att = session.declare_subscriber(key(cfg.device_id, "attitude"))
    status_sub = session.declare_subscriber(key(cfg.device_id, "status"))
    truth = TruthTail(truth_path)
    t_start = time.monotonic()
    end = t_start + args.seconds if args.seconds > 0 else None
    last_print, latest, status = 0.0, None, {}
    waiting = bool(args.dataset)                 # the recording starts once the daemon is up
    first_fixed = None
    print("  time   heading (daemon)   truth     source          loop      worst lag")
    try:
        while not stop and (end is None or time.monotonic() < end):
            if daemon.poll() is not None or sim.poll() is not None:
                if args.dataset and sim.poll() == 0 and daemon.poll() is None:
                    print("demo: the recording has been played")
                else:
                    print("compass demo: a child process ended", file=sys.stderr)
                break
            s = att.try_recv()
            while s is not None:
                latest = json.loads(s.payload.to_string())
                if first_fixed is None and latest["source"] == "gnss_fixed":
                    first_fixed = time.monotonic()
                    print(f"demo: first fixed heading {first_fixed - t_daemon:.1f} s after the daemon started")
                s = att.try_recv()
            st = status_sub.try_recv()
            if st is not None:
                status = json.loads(st.payload.to_string()).get("loop", {})
                if waiting:
                    waiting = False
                    sim.send_signal(signal.SIGUSR1)
                    print(f"demo: daemon up after {time.monotonic() - t_daemon:.1f} s, playing {args.dataset}")
            now = time.monotonic()
            if latest is not None and now - last_print >= PRINT_PERIOD_S:
                last_print = now
                row = truth.poll()
                truth_txt = f"{row['yaw_deg']:7.2f} deg" if row else "     -    "
                print(f"{now - t_start:6.1f} s  {latest['yaw_deg']:7.2f} deg        {truth_txt}  "
                      f"{latest['source']:<14}  {status.get('rate_hz', 0):6.1f} Hz  "
                      f"{status.get('worst_lag_ms', 0):6.1f} ms", flush=True)
            elif latest is None and now - t_start > START_TIMEOUT_S + (60.0 if waiting else 0.0):
                print("compass demo: no heading from the daemon", file=sys.stderr)
                break
            time.sleep(0.02)
    finally:
        att.undeclare()
        status_sub.undeclare()
        session.close()
        codes = _stop([daemon, sim])
    print(f"demo: daemon exit {codes[0]}, simulator exit {codes[1]}")
    return 0 if codes == [0, 0] else 1
