"""Helpers for tests that run `compass sim` and `compass run` as processes (the processes
themselves come from the ``compass`` fixture in conftest.py): the simulator's pseudo-terminals
and truth file in a test's directory, the daemon's receiver sections on them, waiting for the
simulator, a zenoh subscriber collecting the daemon's samples, SIGTERM."""

from __future__ import annotations

import json
import signal
import subprocess
import threading
import time
import textwrap
from collections import defaultdict
from pathlib import Path

import zenoh

from service.zenoh_io import session_config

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
    KEY. Each sample's payload, JSON-decoded (its text with raw=True), is appended on zenoh's
    thread to ``samples[kind]``, kind the key's last segment ("status", "attitude", "fix");
    read ``samples`` under ``lock``. ``on_message(kind, payload)`` runs under the lock after
    each append. Closes the session as a context manager or by close()."""

    def __init__(self, zenoh_port: int, key: str, raw: bool = False, on_message=None):
        self.lock = threading.Lock()
        self.samples: defaultdict[str, list] = defaultdict(list)
        self._raw, self._on_message = raw, on_message
        self._session = client(zenoh_port)
        self._sub = self._session.declare_subscriber(key, self._on_sample)

    def _on_sample(self, s) -> None:
        kind = str(s.key_expr).rsplit("/", 1)[-1]
        text = s.payload.to_string()
        msg = text if self._raw else json.loads(text)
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
