"""``compass bench latency``: attitude sample -> zenoh subscriber in another process.

The rig of ``compass bench daemon`` (simulator and daemon as processes; the tripod still for
10 s, then turned by hand). A zenoh session in this process, subscribed to
``compass/bench/attitude``, stamps each sample's arrival with ``time.monotonic_ns()`` before
anything else; the latency is that stamp minus the sample's ``t_mono_ns`` (the gyro sample's
time, the bridge clock mapped to the host clock by the daemon). Both are CLOCK_MONOTONIC of
the one host, so the figure covers the simulated bridge's write, the pty, the daemon's read,
parse, loop and publication, and zenoh to another process. Reported over ``SPAN_S`` after READY
and a settling time, split by ``yaw_rate_dps`` into still (|rate| < 1 deg/s) and turning:
p50, p99, p99.9, max, with the 1-minute load average (the machine is shared).

Where the time goes: after the run the daemon's recording is replayed (``service.replay``, the
same parsers and loop, deterministic), which gives for each attitude sample the read time of the
record that produced it; so each latency splits into *sample -> read by the daemon* (the
simulated bridge's write schedule and lateness, the pty, the reader thread's wake-up) and *read
-> subscriber* (parse, decode, loop, JSON, zenoh, the subscriber's process).
"""

from __future__ import annotations

import json
import threading
import time

import numpy as np

from analysis.bench_daemon import SETTLE_S, Collector, Rig, connect, load_average
from drivers.recording import RecordingReader
from service.daemon import load_pipeline
from service.replay import replay

SPAN_S = 60.0


def _quantiles(x) -> dict:
    x = np.asarray(x, float)
    if not len(x):
        return {"n": 0}
    q = np.quantile(x, [0.5, 0.99, 0.999])
    return {"n": len(x), "p50": q[0], "p99": q[1], "p999": q[2], "max": float(x.max())}


def measure(span_s: float, settle_s: float = SETTLE_S) -> dict:
    stamps: list[tuple[int, bytes]] = []
    lock = threading.Lock()
    recording = threading.Event()

    def on_sample(s) -> None:
        t = time.monotonic_ns()
        if recording.is_set():
            data = s.payload.to_bytes()
            with lock:
                stamps.append((t, data))

    with Rig() as rig:
        col = Collector(rig.port)
        session = connect(rig.port)
        sub = session.declare_subscriber("compass/bench/attitude", on_sample)
        try:
            if not col.wait(lambda st: st, 120):
                raise RuntimeError("no status from the daemon")
            time.sleep(settle_s)
            recording.set()
            time.sleep(span_s)
            recording.clear()
            load = load_average()
        finally:
            sub.undeclare()
            session.close()
            col.close()
        rig.stop()                                  # the recording closed
        read_ns = read_times(rig.dir / "compass.toml", rig.dir / "rec")
    still, turning, to_read, from_read = [], [], [], []
    for t, data in stamps:
        msg = json.loads(data)
        lat_ms = (t - msg["t_mono_ns"]) * 1e-6
        rate = msg.get("yaw_rate_dps")
        (still if rate is not None and abs(rate) < 1.0 else turning).append(lat_ms)
        t_read = read_ns.get(msg["t_mono_ns"])
        if t_read is not None:
            to_read.append((t_read - msg["t_mono_ns"]) * 1e-6)
            from_read.append((t - t_read) * 1e-6)
    return {"still": _quantiles(still), "turning": _quantiles(turning),
            "all": _quantiles(still + turning), "sample_to_read": _quantiles(to_read),
            "read_to_subscriber": _quantiles(from_read), "load_avg": load}


def read_times(config, recording) -> dict[int, int]:
    """t_mono_ns of each attitude sample of a replay of RECORDING -> the read time of the record
    after which the loop published it."""
    _, pipeline = load_pipeline(config)
    current = [0]

    def records():
        for rec in RecordingReader(recording):
            current[0] = rec.t_ns
            yield rec

    out: dict[int, int] = {}
    replay(pipeline, records(), lambda payload: out.setdefault(payload["t_mono_ns"], current[0]))
    return out


def run(quick: bool = False) -> list[dict]:
    m = measure(8.0 if quick else SPAN_S, settle_s=5.0 if quick else SETTLE_S)
    rows = []
    names = {"all": "attitude sample -> subscriber, all", "still": "attitude sample -> subscriber, still",
             "turning": "attitude sample -> subscriber, turning",
             "sample_to_read": "  of which sample -> daemon read", "read_to_subscriber": "  of which read -> subscriber"}
    for part, name in names.items():
        q = m[part]
        if not q["n"]:
            continue
        rows.append({"name": name, "value": q["p50"], "unit": "ms p50",
                     "p99": q["p99"], "p999": q["p999"], "max": q["max"], "n": q["n"],
                     "load_avg": round(m["load_avg"], 2)})
    return rows
