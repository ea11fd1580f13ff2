"""``compass sim``: simulated hardware on pseudo-terminals in real time, or to a recording.

Real time: one pty pair per port of the scenario, slave paths printed (``port NAME PATH
[LINK]``) and linked where the scenario says, then ``ready``; bytes are written when their
time comes (``sim.pacing``: the source generates ahead in a thread, the writer sleeps until
each event's time; its lateness is printed at exit, ``sim pacing: ...`` on stderr, and with
``--pacing-json FILE`` written there); a ``port_unplugged`` fault removes the port's pty and
link and makes a new pty at the same link when it ends; SIGTERM/SIGINT stop it with status 0.
``--record DIR`` instead writes the same bytes as a recording (``drivers.recording``) at full
speed, timed from a fixed origin, so the same scenario always gives the same recording (an
unplugged port has no bytes in its interval).
"""

from __future__ import annotations

import importlib
import json
import signal
import sys
import time
import tomllib
from pathlib import Path

from drivers.recording import RecordingWriter
from service.config import ConfigError
from sim.pacing import Pacer, ProcessProducer
from sim.ports import PtyPort, open_ports
from sim.source import TRUTH

# scenario ``source = NAME`` -> module with from_scenario(data, file)
SOURCES = {"yaw_profile": "sim.yaw_profile", "world": "sim.world"}

RECORD_T0_NS = 1_000_000_000_000        # time origin of --record runs (deterministic)
INPUT_POLL_NS = 100_000_000
START_LEAD_NS = 1_000_000_000


def add_arguments(p):
    p.add_argument("--scenario", default="sim/scenarios/paper-static.toml",
                   help="scenario TOML file (default %(default)s)")
    p.add_argument("--record", metavar="DIR", help="write a recording to DIR at full speed instead")
    p.add_argument("--duration", type=float, help="seconds to run (0 = forever); default: the scenario's")
    p.add_argument("--truth", help="truth file path (default: the scenario's [truth] path)")
    p.add_argument("--pacing-json", metavar="FILE",
                   help="live runs: write the writer's pacing (lateness of its writes) to FILE at exit")


def load_source(path: str, overrides: dict | None = None):
    """The source of a scenario file; ``overrides`` {table: {key: value}} replace its keys
    (``compass ttff --systems`` sets ``{"gnss": {"systems": [...]}}``)."""
    p = Path(path)
    try:
        data = tomllib.loads(p.read_text())
    except OSError as e:
        raise ConfigError(path, "(file)", f"a readable TOML file ({e.strerror})") from None
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(path, "(syntax)", f"valid TOML ({e})") from None
    for table, values in (overrides or {}).items():
        data[table] = {**data.get(table, {}), **values}
    name = data.pop("source", "yaw_profile")
    if name not in SOURCES:
        raise ConfigError(path, "source", "one of " + ", ".join(repr(s) for s in SOURCES))
    return importlib.import_module(SOURCES[name]).from_scenario(data, path)


def _open_truth(path):
    if not path:
        return None
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    return open(path, "wb")


def main(args) -> int:
    try:
        src = load_source(args.scenario)
    except ConfigError as e:
        print(f"compass sim: {e}", file=sys.stderr)
        return 2
    duration = src.duration_s if args.duration is None else args.duration
    truth = _open_truth(args.truth or src.truth_path)
    try:
        if args.record:
            if duration == 0:
                print("compass sim: --record needs a finite --duration", file=sys.stderr)
                return 2
            return _record(src, args.record, duration, truth)
        return _realtime(src, args.scenario, duration, truth, args.pacing_json)
    finally:
        if truth is not None:
            truth.close()


def _record(src, directory, duration, truth) -> int:
    rec = RecordingWriter(directory, max_file_bytes=1 << 30, max_files=1 << 20, session="sim")
    for ev in src.events(RECORD_T0_NS, duration):
        if ev.port == TRUTH:
            if truth is not None:
                truth.write(ev.data)
        else:
            rec.write(ev.port, ev.t_ns, ev.data)
    rec.close()
    print(f"recording {rec.files[0].parent} files {len(rec.files)} records {rec.counters['records']}")
    return 0


def _realtime(src, path, duration, truth, pacing_json=None) -> int:
    stop = []

    def on_signal(signum, frame):
        stop.append(signum)

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    # the generator runs in a child process that loads the same file and builds its models
    producer = ProcessProducer(load_source, path, duration)
    producer.start()
    links = dict(src.ports)
    ports = open_ports(links)
    pacer = Pacer(producer)
    try:
        for name, port in ports.items():
            print(f"port {name} {port.path}" + (f" {port.link}" if port.link else ""))
        if truth is not None:
            print(f"truth {truth.name}")
        print("ready", flush=True)
        # the first block is generated after t0: give the writer that much of a start
        t0 = time.monotonic_ns() + START_LEAD_NS
        producer.begin(t0)
        for name, t_start_s, t_end_s in getattr(src, "unplugged", lambda: [])():
            if name in ports:
                pacer.schedule_control(t0 + round(t_start_s * 1e9), ("unplug", name))
                pacer.schedule_control(t0 + round(t_end_s * 1e9), ("replug", name))

        def deliver(ev):
            if ev.port == TRUTH:
                if truth is not None:
                    truth.write(ev.data)
                    truth.flush()
            elif ports.get(ev.port) is not None:
                ports[ev.port].write(ev.data)

        def control(t_ns, action):
            verb, name = action
            if verb == "unplug" and ports[name] is not None:
                ports[name].close()
                ports[name] = None
                print(f"sim {name}: unplugged", file=sys.stderr, flush=True)
            elif verb == "replug" and ports[name] is None:
                ports[name] = PtyPort(name, links[name])
                print(f"sim {name}: plugged in again at {ports[name].path}", file=sys.stderr, flush=True)

        def poll(t_ns):
            out = []
            for name, port in ports.items():
                data = port.read_input() if port is not None else b""
                if data:
                    out.append((name, data))
            return out

        pacer.run(deliver, control, poll, INPUT_POLL_NS, should_stop=lambda: bool(stop))
    finally:
        producer.close()
        summary = {**pacer.lateness.summary(), "starved": pacer.starved}
        for name, port in ports.items():
            if port is not None:
                print(f"sim {name}: {port.counters}", file=sys.stderr)
                port.close()
        print("sim pacing: " + " ".join(f"{k} {v:.3f}" if isinstance(v, float) else f"{k} {v}"
                                        for k, v in summary.items()), file=sys.stderr)
        if pacing_json:
            Path(pacing_json).write_text(json.dumps(summary) + "\n")
    return 0
