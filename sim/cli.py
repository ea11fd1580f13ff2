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

The hardware is a scenario (``--scenario FILE``: its ``source``, e.g. the world source of
sim/world.py) or a real receiver pair's recording (``--dataset datasets/NAME.toml``:
sim/dataset_source.py, its observations played as the receivers' byte streams, ``--speed N``
times faster, with a simulated IMU). For a dataset the daemon configuration that matches it
(sim/daemon_config.py) is written beside the ports (``--run-dir``, printed as ``config PATH``
before ``ready``) or into the recording (``DIR/compass.toml``, the truth in
``DIR/truth.jsonl``); with ``--wait-start`` nothing is played until SIGUSR1 (start the daemon
on that configuration first, then signal: it hears the recording from its first epoch), and
what the daemon writes meanwhile is answered by the idle devices.
"""

from __future__ import annotations

import functools
import importlib
import json
import signal
import sys
import time
import tomllib
from pathlib import Path

from drivers.recording import RecordingWriter
from service.config import ConfigError
from sim.daemon_config import daemon_config
from sim.dataset import load_dataset
from sim.dataset_source import OUTPUT_LATENCY_S, DatasetSource
from sim.pacing import Pacer, ProcessProducer
from sim.ports import PtyPort, open_ports
from sim.source import TRUTH

# scenario ``source = NAME`` -> module with from_scenario(data, file)
SOURCES = {"yaw_profile": "sim.yaw_profile", "world": "sim.world"}

RECORD_T0_NS = 1_000_000_000_000        # time origin of --record runs (deterministic)
INPUT_POLL_NS = 100_000_000
START_LEAD_NS = 1_000_000_000
DEFAULT_SCENARIO = "sim/scenarios/paper-static.toml"


def add_arguments(p):
    p.add_argument("--scenario", help=f"scenario TOML file (default {DEFAULT_SCENARIO})")
    p.add_argument("--dataset", metavar="FILE", help="play a real recording instead (datasets/*.toml)")
    p.add_argument("--speed", type=float, default=1.0, help="dataset: play N times faster (default 1)")
    p.add_argument("--run-dir", default="run/sim",
                   help="dataset: where the ports, the truth file and compass.toml go (default %(default)s)")
    p.add_argument("--zenoh-port", type=int, default=17447,
                   help="dataset: the loopback port of the daemon configuration written (default %(default)s)")
    p.add_argument("--seed", type=int, default=1, help="dataset: seed of the simulated IMU (default 1)")
    p.add_argument("--wait-start", action="store_true", help="after 'ready', play nothing until SIGUSR1")
    p.add_argument("--record", metavar="DIR", help="write a recording to DIR at full speed instead")
    p.add_argument("--duration", type=float, help="seconds to run (0 = forever); default: the source's")
    p.add_argument("--truth", help="truth file path (default: the scenario's [truth] path; a dataset's "
                                   "in --run-dir, or in the recording)")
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


def dataset_source(path: str, run_dir: str = "run/sim", speed: float = 1.0, seed: int = 1) -> DatasetSource:
    """The source of a dataset file (``--dataset``); also what the generator process loads."""
    return DatasetSource(load_dataset(path), run_dir, speed, seed)


def main(args) -> int:
    config_text = None
    try:
        if args.dataset:
            if args.scenario:
                raise ConfigError("command line", "--scenario", "either --scenario or --dataset")
            src = dataset_source(args.dataset, args.run_dir, args.speed, args.seed)
            config_text = daemon_config(src.ds, args.run_dir, args.zenoh_port, args.speed, OUTPUT_LATENCY_S,
                                        epoch_interval_s=src.epoch_interval_s)
            load, path = functools.partial(dataset_source, run_dir=args.run_dir, speed=args.speed,
                                           seed=args.seed), args.dataset
        else:
            if args.speed != 1.0:
                raise ConfigError("command line", "--speed", "a dataset's option (--dataset)")
            load, path = load_source, args.scenario or DEFAULT_SCENARIO
            src = load(path)
    except (ConfigError, FileNotFoundError, ValueError, OSError) as e:
        print(f"compass sim: {e}", file=sys.stderr)
        return 2
    duration = src.duration_s if args.duration is None else args.duration
    truth_path = args.truth or (str(Path(args.record) / "truth.jsonl") if args.record and config_text
                                else src.truth_path)
    truth = _open_truth(truth_path)
    try:
        if args.record:
            if duration == 0:
                print("compass sim: --record needs a finite --duration", file=sys.stderr)
                return 2
            return _record(src, args.record, duration, truth, config_text)
        return _realtime(src, load, path, duration, truth, args.pacing_json, config_text, args.run_dir,
                         args.wait_start)
    finally:
        if truth is not None:
            truth.close()


def _write_config(directory, text) -> Path:
    path = Path(directory) / "compass.toml"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    return path


def _record(src, directory, duration, truth, config_text=None) -> int:
    rec = RecordingWriter(directory, max_file_bytes=1 << 30, max_files=1 << 20, session="sim")
    if config_text is not None:
        print(f"config {_write_config(directory, config_text)}")
    for ev in src.events(RECORD_T0_NS, duration):
        if ev.port == TRUTH:
            if truth is not None:
                truth.write(ev.data)
        else:
            rec.write(ev.port, ev.t_ns, ev.data)
    rec.close()
    print(f"recording {rec.files[0].parent} files {len(rec.files)} records {rec.counters['records']}")
    return 0


def _answer_idle(src, ports) -> None:
    """Before the run (``--wait-start``): what the daemon wrote goes to the idle devices, their
    answers back at once."""
    for name, port in ports.items():
        data = port.read_input() if port is not None else b""
        if data:
            for ev in src.on_input(name, data, time.monotonic_ns()):
                ports[ev.port].write(ev.data)


def _realtime(src, load, path, duration, truth, pacing_json=None, config_text=None, run_dir=None,
              wait_start=False) -> int:
    stop = []
    go = []

    def on_signal(signum, frame):
        stop.append(signum)

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGUSR1, lambda *a: go.append(1))
    # the generator runs in a child process that loads the same file and builds its models
    producer = ProcessProducer(load, path, duration)
    producer.start()
    links = dict(src.ports)
    ports = open_ports(links)
    pacer = Pacer(producer)
    try:
        for name, port in ports.items():
            print(f"port {name} {port.path}" + (f" {port.link}" if port.link else ""))
        if truth is not None:
            print(f"truth {truth.name}")
        if config_text is not None:
            print(f"config {_write_config(run_dir, config_text)}")
        print("ready", flush=True)
        while wait_start and not go and not stop:
            time.sleep(0.02)
            _answer_idle(src, ports)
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
                                        for k, v in summary.items() if isinstance(v, (int, float))), file=sys.stderr)
        if pacing_json:
            Path(pacing_json).write_text(json.dumps(summary) + "\n")
    return 0
