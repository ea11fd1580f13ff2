"""``compass bench sim``: how punctually the live simulator writes its bytes.

Runs ``compass sim`` on ptys as its own process (``paper-static`` and ``paper-dynamic``, 60 s;
``--quick`` 15 s) with a reader draining every port in this process, as a daemon would, and
reports the runner's own measurement (``--pacing-json``, ``sim.pacing.Lateness``): for every
write, the time it left minus the time it was due, on ``CLOCK_MONOTONIC``; p50, p99, p99.9 and
the maximum, in ms. The whole run counts, its start included. A loaded machine shows its
scheduling delays here: compare with another quiet-time run before reading a tail as the
simulator's.
"""

from __future__ import annotations

import json
import os
import select
import subprocess
import sys
import tempfile
import threading
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
SCENARIOS = ("paper-static", "paper-dynamic")


def _drain(paths: list[str], stop: threading.Event) -> None:
    fds = [os.open(p, os.O_RDONLY | os.O_NONBLOCK | os.O_NOCTTY) for p in paths]
    try:
        while not stop.is_set():
            for fd in select.select(fds, [], [], 0.1)[0]:
                try:
                    os.read(fd, 65536)
                except OSError:
                    pass
    finally:
        for fd in fds:
            os.close(fd)


def _one(name: str, duration_s: float) -> dict:
    with tempfile.TemporaryDirectory() as d:
        # run in the temporary directory: the scenario's relative port links and truth file land there
        scen = REPO / "sim" / "scenarios" / f"{name}.toml"
        out = Path(d) / "pacing.json"
        env = {**os.environ, "PYTHONPATH": str(REPO)}
        p = subprocess.Popen([sys.executable, "-m", "service.cli", "sim", "--scenario", str(scen), "--duration",
                              str(duration_s), "--pacing-json", str(out)], cwd=d, env=env, text=True,
                             stdout=subprocess.PIPE, stderr=subprocess.DEVNULL)
        paths = []
        for line in p.stdout:
            if line.startswith("port "):
                paths.append(line.split()[2])
            if line.strip() == "ready":
                break
        stop = threading.Event()
        t = threading.Thread(target=_drain, args=(paths, stop), daemon=True)
        t.start()
        p.wait()
        stop.set()
        t.join()
        return json.loads(out.read_text())


def run(quick: bool = False) -> list[dict]:
    duration_s = 15.0 if quick else 60.0
    rows = []
    for name in SCENARIOS:
        s = _one(name, duration_s)
        rows.append({"name": f"write lateness p99, {name} {duration_s:.0f} s", "value": s["late_p99_ms"], "unit": "ms",
                     "p50": s["late_p50_ms"], "p999": s["late_p999_ms"], "max": s["late_max_ms"],
                     "writes": s["writes"], "over_5ms": s["late_over_5ms"], "starved": s["starved"]})
    return rows
