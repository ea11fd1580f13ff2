"""Helpers for tests that run `compass sim` and `compass run` as processes (the processes
themselves come from the ``compass`` fixture in conftest.py): the simulator's pseudo-terminals
and truth file in a test's directory, the daemon's receiver sections on them, waiting for the
simulator, a zenoh subscriber collecting the daemon's samples, SIGTERM.

Fault tests (``[[faults]]`` of sim/faults.py): :func:`faults_toml` writes the entries,
:class:`SimDaemon` runs simulator, daemon and a subscriber to everything the daemon publishes
on one scenario, and the judges compare what was published with the truth file: the true yaw
at each sample (:func:`yaw_errors_deg`), when the heading came back after a fault
(:func:`recovery_s`), the first status meeting a condition in a time window
(:func:`first_status`), when an alarm was raised and cleared (:func:`alarm_spans`,
:func:`first_alarm_event`), and the
counters that must not move while no fault is active (:func:`counter_steps`)."""

from __future__ import annotations

import json
import math
import signal
import subprocess
import threading
import time
import textwrap
from collections import defaultdict
from pathlib import Path

import numpy as np
import zenoh

from service.zenoh_io import session_config
from sim.truth import Truth, read_truth

# a scenario's [ports] and [truth] tables: the simulator's pseudo-terminals and truth file in {d}
SIM_PORTS = """\
[ports]
imu = "{d}/imu"
gnss_a = "{d}/gnss_a"
gnss_b = "{d}/gnss_b"
[truth]
path = "{d}/truth.jsonl"
"""


def write_scenario(d: Path, body: str, truth: str = "", name: str = "scenario.toml") -> Path:
    """D/NAME: the scenario BODY (``{d}`` in it stands for D) with SIM_PORTS; TRUTH: more lines
    of its [truth] table."""
    path = d / name
    path.write_text((body + SIM_PORTS).format(d=d) + truth)
    return path


# The daemon's [gnss_dd] for a simulated run: the simulator's GNSS error model, as config/sim.toml
# derives it (with the defaults, 0.004 cycles, the phase check refuses the true integers of a
# simulated sky after a fault has lost the fix).
SIM_GNSS_DD = textwrap.dedent("""\
    [gnss_dd]
    sigma_phase_cyc = 0.012
    sigma_code_m = 0.77
    """)


def ubx_receivers(d: Path) -> str:
    """The daemon's [gnss.a] and [gnss.b]: u-blox receivers on the simulator's ports in D."""
    return textwrap.dedent(f"""\
        [gnss.a]
        type = "ubx"
        port = "{d / 'gnss_a'}"
        [gnss.b]
        type = "ubx"
        port = "{d / 'gnss_b'}"
        """)


def wait_ready(sim: subprocess.Popen) -> list[str]:
    """Read `compass sim`'s stdout up to its "ready" line (its ports are up); the lines read."""
    lines = []
    for line in sim.stdout:
        lines.append(line)
        if line.strip() == "ready":
            break
    return lines


def sigterm(*procs: subprocess.Popen, timeout_s: float = 10.0) -> list[int]:
    """SIGTERM to every process, then wait for each in turn; their exit codes."""
    for p in procs:
        p.send_signal(signal.SIGTERM)
    return [p.wait(timeout=timeout_s) for p in procs]


# zenoh retries a failed connect after 1, 2, 4, 4 ... s by default: a test session opened before
# the daemon listens would connect up to 4 s late and miss the daemon's first output (its first
# fixed epoch, the first paired epoch). The test sessions retry every 20..100 ms instead.
CONNECT_RETRY = {"period_init_ms": 20, "period_max_ms": 100, "period_increase_factor": 1.5}


def client(zenoh_port: int) -> zenoh.Session:
    """A zenoh session that connects to the daemon's loopback endpoint (tcp/127.0.0.1:PORT),
    listens nowhere, and retries the connection quickly (:data:`CONNECT_RETRY`)."""
    conf = session_config("peer", [], [f"tcp/127.0.0.1:{zenoh_port}"])
    conf.insert_json5("connect/retry", json.dumps(CONNECT_RETRY))
    return zenoh.open(conf)


class Subscription:
    """A zenoh client of the daemon's loopback endpoint (:func:`client`) subscribed to
    KEY. Each sample's payload, JSON-decoded (its text with raw=True; with ``keep``, what
    ``keep(kind, payload)`` returns), is appended on zenoh's thread to ``samples[kind]``, kind the key's last segment ("status", "attitude", "fix");
    read ``samples`` under ``lock``. ``on_message(kind, payload)`` runs under the lock after
    each append. Closes the session as a context manager or by close()."""

    def __init__(self, zenoh_port: int, key: str, raw: bool = False, on_message=None, keep=None):
        self.lock = threading.Lock()
        self.samples: defaultdict[str, list] = defaultdict(list)
        self._raw, self._on_message, self._keep = raw, on_message, keep
        self._session = client(zenoh_port)
        self._sub = self._session.declare_subscriber(key, self._on_sample)

    def _on_sample(self, s) -> None:
        kind = str(s.key_expr).rsplit("/", 1)[-1]
        text = s.payload.to_string()
        msg = text if self._raw else json.loads(text)
        if self._keep is not None:
            msg = self._keep(kind, msg)
        with self.lock:
            self.samples[kind].append(msg)
            if self._on_message is not None:
                self._on_message(kind, msg)

    def wait(self, pred, timeout_s: float, poll_s: float = 0.1):
        """Poll pred(samples) under the lock every POLL_S until it is truthy (returned) or
        TIMEOUT_S pass (None)."""
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            with self.lock:
                hit = pred(self.samples)
            if hit:
                return hit
            time.sleep(poll_s)
        return None

    def close(self) -> None:
        self._sub.undeclare()
        self._session.close()

    def __enter__(self) -> Subscription:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


# ---- fault tests ------------------------------------------------------------------------------

def faults_toml(faults) -> str:
    """``[[faults]]`` tables (sim/faults.py) of a list of dicts."""
    out = []
    for f in faults:
        out.append("[[faults]]")
        for k, v in f.items():
            out.append(f"{k} = {json.dumps(v)}")
    return "\n".join(out) + "\n"


def keep_attitude(kind: str, msg: dict):
    """For :class:`Subscription` ``keep``: attitude samples as (t_mono_ns, yaw_deg,
    sigma_yaw_deg, source, seq) tuples (a long run publishes hundreds of thousands); others whole."""
    if kind == "attitude":
        return msg["t_mono_ns"], msg["yaw_deg"], msg["sigma_yaw_deg"], msg["source"], msg["seq"]
    return msg


class SimDaemon:
    """`compass sim` on SCENARIO and `compass run` on CONFIG as processes (the ``compass``
    fixture's), a subscriber to ``compass/<device_id>/**`` (attitude kept as
    :func:`keep_attitude` tuples), both processes' stderr in files of D (a long run would fill a
    pipe). Use as a context manager, or :meth:`start` and :meth:`stop`."""

    def __init__(self, d: Path, compass, zenoh_port: int, scenario: Path, config: Path, device_id: str = "test"):
        self.d, self._compass, self.zenoh_port = Path(d), compass, zenoh_port
        self.scenario, self.config, self.key = scenario, config, f"compass/{device_id}/**"
        self.truth_path = self.d / "truth.jsonl"
        self.sim = self.daemon = self.sub = None
        self.returncodes: tuple[int | None, int | None] = (None, None)

    def start(self) -> SimDaemon:
        self._err = {n: open(self.d / f"{n}.stderr", "w") for n in ("sim", "daemon")}
        self.sim = self._compass("sim", "--scenario", self.scenario, "--truth", self.truth_path,
                                 "--pacing-json", self.d / "pacing.json", stderr=self._err["sim"])
        wait_ready(self.sim)
        self.daemon = self._compass("run", "--config", self.config, stderr=self._err["daemon"])
        self.sub = Subscription(self.zenoh_port, self.key, keep=keep_attitude)
        self._lock, self._samples = self.sub.lock, self.sub.samples        # kept after stop()
        return self

    def t0_ns(self) -> int | None:
        """The simulator's time origin (its truth header), once written."""
        try:
            with open(self.truth_path) as f:
                return json.loads(f.readline())["t_mono_ns"]
        except (OSError, ValueError, KeyError):
            return None

    def scenario_time_s(self) -> float | None:
        t0 = self.t0_ns()
        return None if t0 is None else (time.monotonic_ns() - t0) * 1e-9

    def wait_until(self, t_s: float, timeout_s: float, poll_s: float = 0.5) -> bool:
        """Sleep until the simulator's scenario time T_S; False if either process ended first."""
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            if self.sim.poll() is not None or self.daemon.poll() is not None:
                return False
            now = self.scenario_time_s()
            if now is not None and now >= t_s:
                return True
            time.sleep(poll_s if now is None else min(poll_s, max(0.01, t_s - now)))
        return False

    def alive(self) -> bool:
        return self.sim.poll() is None and self.daemon.poll() is None

    def stop(self) -> tuple[int | None, int | None]:
        """SIGTERM to the daemon, then the simulator; their exit codes (None: killed after 10 s)."""
        if self.sub is not None:
            self.sub.close()
            self.sub = None
        codes = []
        for p in (self.daemon, self.sim):
            if p is None:
                codes.append(None)
                continue
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
            try:
                codes.append(p.wait(timeout=10.0))
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
                codes.append(None)
        for f in self._err.values():
            f.close()
        self.returncodes = tuple(codes)
        return self.returncodes

    def stderr(self, name: str) -> str:
        return (self.d / f"{name}.stderr").read_text()

    def truth(self) -> Truth:
        return read_truth(self.truth_path)

    def pacing(self) -> dict | None:
        """The simulator's own figures of how late its bytes left (sim/pacing.py, written at
        its exit); None if it wrote none."""
        try:
            return json.loads((self.d / "pacing.json").read_text())
        except (OSError, ValueError):
            return None

    def samples(self, kind: str) -> list:
        """What the subscriber received of KIND so far ("status", "attitude", "fix")."""
        with self._lock:
            return list(self._samples[kind])

    def __enter__(self) -> SimDaemon:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()


def wrap_deg(x):
    """Angle differences into [-180, 180)."""
    return (np.asarray(x, float) + 180.0) % 360.0 - 180.0


def yaw_errors_deg(attitude, truth: Truth) -> np.ndarray:
    """(n, 4) array of published attitude samples (:func:`keep_attitude` tuples): t_mono_ns,
    yaw error against the truth at that time (deg, wrapped), sigma_yaw_deg (NaN if null), and
    1.0 where the source is gnss_fixed."""
    if not attitude:
        return np.zeros((0, 4))
    t = np.array([a[0] for a in attitude], float)
    yaw = np.array([a[1] if a[1] is not None else math.nan for a in attitude], float)
    sig = np.array([a[2] if a[2] is not None else math.nan for a in attitude], float)
    fixed = np.array([a[3] == "gnss_fixed" for a in attitude], float)
    return np.column_stack([t, wrap_deg(yaw - truth.yaw_at(t)), sig, fixed])


def recovery_s(errors: np.ndarray, t_end_ns: int, deadline_ns: int, tol_deg: float = 3.0,
               hold_s: float = 5.0) -> float | None:
    """Seconds from T_END_NS until the published yaw is within TOL_DEG of the truth and stays so
    for HOLD_S (or to the deadline); None if that does not begin before DEADLINE_NS."""
    sel = errors[(errors[:, 0] >= t_end_ns) & (errors[:, 0] < deadline_ns)]
    if sel.size == 0:
        return None
    bad = ~(np.abs(sel[:, 1]) <= tol_deg)
    hold_ns = hold_s * 1e9
    i = 0
    while i < len(sel):
        if bad[i]:
            i += 1
            continue
        j = i
        while j < len(sel) and not bad[j]:
            j += 1
        if j == len(sel) or sel[j - 1, 0] - sel[i, 0] >= hold_ns:
            return (sel[i, 0] - t_end_ns) * 1e-9
        i = j
    return None


def first_status(status, t_from_ns: int, t_to_ns: int, pred):
    """The first status with T_FROM_NS <= t_mono_ns < T_TO_NS for which pred(status) holds."""
    for st in status:
        if t_from_ns <= st["t_mono_ns"] < t_to_ns and pred(st):
            return st
    return None


def alarm_events(status) -> list[tuple[int, str, bool]]:
    """(t_mono_ns, alarm, raised) of every raise and clear the statuses list in
    ``alarm_events`` (each once, in time order); empty for a daemon without them."""
    seen = set()
    for st in status:
        for ev in st.get("alarm_events", ()):
            seen.add((ev["t_mono_ns"], ev["alarm"], ev["event"] == "raised"))
    return sorted(seen)


def first_alarm_event(status, name_pred, raised: bool, t_from_ns: int, t_to_ns: int):
    """Time of the first raise (RAISED) or clear of an alarm whose name satisfies NAME_PRED in
    [T_FROM_NS, T_TO_NS), from ``alarm_events`` (catches an alarm shorter than the status
    period); None if there is none."""
    for t, name, up in alarm_events(status):
        if t_from_ns <= t < t_to_ns and up == raised and name_pred(name):
            return t
    return None


def alarm_spans(status, name: str) -> list[tuple[int, int | None]]:
    """(raised, cleared) host times of alarm NAME from the statuses' ``alarms`` lists (the time
    of the first status that shows it and of the first that no longer does; None: still on)."""
    spans, on = [], None
    for st in status:
        active = name in st.get("alarms", ())
        if active and on is None:
            on = st["t_mono_ns"]
        elif not active and on is not None:
            spans.append((on, st["t_mono_ns"]))
            on = None
    if on is not None:
        spans.append((on, None))
    return spans


def counter(st: dict, path: str):
    """A counter of a status by dotted path (``ports.imu.decoder.gaps``); None if absent."""
    v = st
    for part in path.split("."):
        if not isinstance(v, dict) or part not in v:
            return None
        v = v[part]
    return v


def counter_steps(status, t_from_ns: int, t_to_ns: int, paths) -> dict[str, int]:
    """How much each counter of PATHS moved between the first and the last status inside
    [T_FROM_NS, T_TO_NS) (counters absent from a status are skipped)."""
    inside = [st for st in status if t_from_ns <= st["t_mono_ns"] < t_to_ns]
    if len(inside) < 2:
        return {}
    a, b = inside[0], inside[-1]
    out = {}
    for p in paths:
        va, vb = counter(a, p), counter(b, p)
        if isinstance(va, (int, float)) and isinstance(vb, (int, float)):
            out[p] = vb - va
    return out
