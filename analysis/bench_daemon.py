"""``compass bench daemon``: the daemon's cost at 265 Hz, measured from /proc.

`compass sim` (world source: the IMU bridge at 265 Hz and two u-blox receivers on
pseudo-terminals, the tripod turned by hand after 10 s) and `compass run` (recording on) are
started as processes in a temporary directory, zenoh on a free loopback port. After READY and
a settling time (the fusion's first fixes) the daemon is measured over a fixed span of
simulated time, once per number of subscribers (0, 1, 30; each subscriber its own zenoh session
in this process, subscribed to ``compass/<id>/**``; the status is always read, by one more
session subscribed to the status key alone):

* ``cpu`` -- utime + stime of /proc/<pid>/stat over the span, in % of one core;
* ``rss`` / ``rss_peak`` -- VmRSS / VmHWM of /proc/<pid>/status (MB); ``threads`` -- Threads;
* ``loop rate`` / ``worst lag`` -- the median of the periodic status messages' ``loop.rate_hz``
  and ``loop.worst_lag_ms`` over the span (and the min / max);
* the simulator's CPU beside it, and the 1-minute load average at the end of each run (the
  machine is shared: report it with every figure).

Benchmarks report; they never assert (the goals live in the issue and the README).
"""

from __future__ import annotations

import json
import os
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import textwrap
import threading
import time
from pathlib import Path

import zenoh

from service.zenoh_io import session_config

REPO = Path(__file__).resolve().parent.parent
CLK_TCK = os.sysconf("SC_CLK_TCK")
SETTLE_S = 15.0
SPAN_S = 30.0
SUBSCRIBERS = (0, 1, 30)

SCENARIO = """\
source = "world"
[scenario]
name = "bench"
duration_s = 0.0
seed = 3
start_gpst = "2024-06-24T09:10:00"
[trajectory]
kind = "hand_rotation"
yaw0_deg = 40.0
[trajectory.hand]
t_start_s = 10.0
t_end_s = 3600.0
rate_max_dps = 30.0
[gnss]
baseline_m = 0.20
[gnss.a]
type = "ubx"
[gnss.b]
type = "ubx"
[imu]
setup = "leveled"
[ports]
imu = "{d}/imu"
gnss_a = "{d}/gnss_a"
gnss_b = "{d}/gnss_b"
"""

CONFIG = """\
device_id = "bench"
[zenoh]
listen = ["tcp/127.0.0.1:{port}"]
[imu]
port = "{d}/imu"
setup = "leveled"
[gnss.a]
type = "ubx"
port = "{d}/gnss_a"
[gnss.b]
type = "ubx"
port = "{d}/gnss_b"
[recorder]
dir = "{d}/rec"
[state]
dir = "{d}/state"
[gnss_dd]
sigma_phase_cyc = 0.012
sigma_code_m = 0.77
[fusion]
baseline_length_m = 0.20
gnss_latency_s = 0.075
"""


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def cpu_s(pid: int) -> float:
    """utime + stime of a process (s), from /proc/<pid>/stat."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / CLK_TCK


def proc_status(pid: int) -> dict:
    """VmRSS, VmHWM (MB) and Threads of /proc/<pid>/status."""
    out = {}
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        key, _, value = line.partition(":")
        if key in ("VmRSS", "VmHWM"):
            out[key] = int(value.split()[0]) / 1024.0
        elif key == "Threads":
            out[key] = int(value)
    return out


def load_average() -> float:
    return os.getloadavg()[0]


def connect(port: int) -> zenoh.Session:
    conf = session_config("peer", [], [f"tcp/127.0.0.1:{port}"])
    conf.insert_json5("connect/retry", json.dumps({"period_init_ms": 20, "period_max_ms": 100}))
    return zenoh.open(conf)


class Rig:
    """Simulator and daemon as processes in a temporary directory (a context manager)."""

    def __init__(self, scenario: str = SCENARIO, config: str = CONFIG):
        self._tmp = tempfile.TemporaryDirectory(prefix="compass-bench-")
        d = Path(self._tmp.name)
        self.dir = d
        self.port = free_port()
        (d / "scenario.toml").write_text(scenario.format(d=d))
        (d / "compass.toml").write_text(config.format(d=d, port=self.port))
        self.sim = self.daemon = None

    def _start(self, *args) -> subprocess.Popen:
        env = {k: v for k, v in os.environ.items() if k not in ("NOTIFY_SOCKET", "WATCHDOG_USEC")}
        return subprocess.Popen([sys.executable, "-m", "service.cli", *args], cwd=REPO, env=env,
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)

    def __enter__(self) -> Rig:
        self.sim = self._start("sim", "--scenario", self.dir / "scenario.toml")
        for line in self.sim.stdout:
            if line.strip() == "ready":
                break
        threading.Thread(target=self.sim.stdout.read, daemon=True).start()
        threading.Thread(target=self.sim.stderr.read, daemon=True).start()
        self.daemon = self._start("run", "--config", self.dir / "compass.toml")
        threading.Thread(target=self.daemon.stdout.read, daemon=True).start()
        threading.Thread(target=self.daemon.stderr.read, daemon=True).start()
        return self

    def stop(self) -> None:
        """SIGTERM to the daemon and the simulator (the directory stays until __exit__)."""
        for p in (self.daemon, self.sim):
            if p is not None and p.poll() is None:
                p.send_signal(signal.SIGTERM)
        for p in (self.daemon, self.sim):
            if p is not None:
                try:
                    p.wait(timeout=10)
                except subprocess.TimeoutExpired:
                    p.kill()
                    p.wait()

    def __exit__(self, *exc) -> None:
        self.stop()
        self._tmp.cleanup()


class Collector:
    """Status messages of one session (the bench's own, always there)."""

    def __init__(self, port: int):
        self.session = connect(port)
        self.status: list[dict] = []
        self._lock = threading.Lock()
        self._sub = self.session.declare_subscriber("compass/bench/status", self._on)

    def _on(self, s) -> None:
        msg = json.loads(s.payload.to_string())
        with self._lock:
            self.status.append(msg)

    def wait(self, pred, timeout_s: float) -> bool:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            with self._lock:
                if pred(self.status):
                    return True
            time.sleep(0.1)
        return False

    def since(self, t_mono_ns: int) -> list[dict]:
        with self._lock:
            return [m for m in self.status if m["t_mono_ns"] >= t_mono_ns]

    def close(self) -> None:
        self._sub.undeclare()
        self.session.close()


def periodic_status(status: list[dict], period_s: float = 1.0) -> list[dict]:
    """The periodic status messages (one per period): a status sent at once for an alarm covers
    only part of a period (its rate and lag are of the period so far), so each one closer than half
    a period to the last kept is left out."""
    out, last = [], None
    for m in sorted(status, key=lambda m: m["t_mono_ns"]):
        if last is None or m["t_mono_ns"] - last >= 0.5 * period_s * 1e9:
            out.append(m)
            last = m["t_mono_ns"]
    return out


def _subscribers(port: int, n: int) -> list:
    out = []
    for _ in range(n):
        s = connect(port)
        out.append((s, s.declare_subscriber("compass/bench/**", lambda sample: None)))
    return out


def measure(n_subscribers: int, span_s: float, settle_s: float = SETTLE_S) -> dict:
    """One run: the daemon's figures over ``span_s`` after READY + ``settle_s``."""
    with Rig() as rig:
        col = Collector(rig.port)
        subs = []
        try:
            if not col.wait(lambda st: st, 120):
                raise RuntimeError("no status from the daemon")
            subs = _subscribers(rig.port, n_subscribers)
            time.sleep(settle_s)
            pid, sim_pid = rig.daemon.pid, rig.sim.pid
            c0, s0, w0, t0 = cpu_s(pid), cpu_s(sim_pid), time.monotonic(), time.monotonic_ns()
            time.sleep(span_s)
            c1, s1, w1 = cpu_s(pid), cpu_s(sim_pid), time.monotonic()
            ps = proc_status(pid)
            status = col.since(t0)
        finally:
            for s, sub in subs:
                sub.undeclare()
                s.close()
            col.close()
    periodic = periodic_status(status)
    rates = [m["loop"]["rate_hz"] for m in periodic]
    lags = [m["loop"]["worst_lag_ms"] for m in periodic]
    wall = w1 - w0
    fusion = status[-1].get("fusion") if status else None
    return {"subscribers": n_subscribers, "span_s": round(wall, 1),
            "cpu_pct": 100.0 * (c1 - c0) / wall, "sim_cpu_pct": 100.0 * (s1 - s0) / wall,
            "rss_mb": ps["VmRSS"], "rss_peak_mb": ps["VmHWM"], "threads": ps["Threads"],
            "rate_hz": statistics.median(rates) if rates else float("nan"),
            "rate_min_hz": min(rates) if rates else float("nan"),
            "lag_ms": statistics.median(lags) if lags else float("nan"),
            "lag_max_ms": max(lags) if lags else float("nan"),
            "fixed_epochs": (fusion or {}).get("gnss", {}).get("epochs", {}).get("fixed_epochs"),
            "load_avg": load_average()}


def run(quick: bool = False) -> list[dict]:
    span = 8.0 if quick else SPAN_S
    rows = []
    for n in ((1,) if quick else SUBSCRIBERS):
        m = measure(n, span, settle_s=5.0 if quick else SETTLE_S)
        extra = {"subscribers": n, "span_s": m["span_s"], "load_avg": round(m["load_avg"], 2)}
        rows += [
            {"name": f"daemon cpu, {n} subscriber(s)", "value": m["cpu_pct"], "unit": "% core",
             "sim_cpu_pct": round(m["sim_cpu_pct"], 1), **extra},
            {"name": f"daemon rss, {n} subscriber(s)", "value": m["rss_mb"], "unit": "MB",
             "peak_mb": round(m["rss_peak_mb"], 1), "threads": m["threads"], **extra},
            {"name": f"loop rate, {n} subscriber(s)", "value": m["rate_hz"], "unit": "Hz",
             "min_hz": m["rate_min_hz"], **extra},
            {"name": f"worst loop lag per s, {n} subscriber(s)", "value": m["lag_ms"], "unit": "ms",
             "max_ms": m["lag_max_ms"], "fixed_epochs": m["fixed_epochs"], **extra},
        ]
    return rows
