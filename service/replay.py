"""``compass replay RECORDING``: a recording through the same parsers and loop, faster than
real time and deterministically.

Each record's bytes go to the parser of its port with the record's receive time, the frames
to the same sinks as live, and the loop steps after each record, exactly as
:class:`service.pipeline.Pipeline` does in the daemon, with the record's read time as the
loop's clock (what lets GNSS frames through while the gyro is silent); nothing reads a clock,
so the output depends only on the recording (and the configuration, which must be the live
run's for the output to match it).

``--fixes`` prints each GNSS epoch's outcome as the fix payload the daemon publishes on
``compass/<device_id>/fix`` (docs/protocol.md), one JSON line each, as the attitude side of the
fusion receives it; with ``--json`` too, both kinds interleave in loop order (told apart by
their ``schema``).
"""

from __future__ import annotations

import sys

from core.fusion import Fusion
from drivers.recording import RecordingError, RecordingReader
from service.config import ConfigError
from service.daemon import load_pipeline
from service.payloads import fix_payload, to_json
from service.zenoh_io import Publishers, daemon_session


def add_arguments(p):
    p.add_argument("recording", help="a .crec file or a directory of them")
    p.add_argument("--config", default="config/sim.toml",
                   help="the configuration of the run that recorded it (default %(default)s)")
    p.add_argument("--json", action="store_true", help="every attitude payload as a JSON line")
    p.add_argument("--fixes", action="store_true", help="every fix payload (each GNSS epoch) as a JSON line")
    p.add_argument("--publish", action="store_true", help="also publish the payloads over zenoh (listens on the configuration's endpoint: not while that daemon runs)")


def replay(pipeline, records, emit) -> dict:
    """Feed ``records`` (``drivers.recording.Record``) through ``pipeline``; ``emit(payload)``."""
    unknown: dict[str, int] = {}
    n = 0
    for rec in records:
        spec = pipeline.ports.get(rec.port)
        if spec is None:
            unknown[rec.port] = unknown.get(rec.port, 0) + 1
            continue
        n += 1
        for frame in spec.parser.feed(rec.data, rec.t_ns):
            spec.sink(frame, rec.t_ns)
        for payload in pipeline.step(rec.t_ns):        # the record's read time is the loop's clock
            emit(payload)
    return {"records": n, "unknown_ports": unknown}


def main(args) -> int:
    try:
        cfg, pipeline = load_pipeline(args.config)
        reader = RecordingReader(args.recording)
    except (ConfigError, RecordingError) as e:
        print(f"compass replay: {e}", file=sys.stderr)
        return 2
    pubs = session = None
    if args.publish:
        session = daemon_session(cfg.zenoh)
        pubs = Publishers(session, cfg.device_id)
    last = {}
    out = sys.stdout
    if args.fixes and isinstance(pipeline.estimator, Fusion):
        pipeline.estimator.on_fix = lambda ev: out.write(to_json(fix_payload(ev)) + "\n")

    def emit(payload):
        text = to_json(payload)
        if pubs is not None:
            pubs.attitude(text)
        if args.json:
            out.write(text + "\n")
        elif args.fixes:
            pass
        elif not last or payload["t_mono_ns"] - last["t_mono_ns"] >= 1_000_000_000:
            last.update(payload)
            out.write(f"t={payload['t_mono_ns'] * 1e-9:.3f}s yaw={payload['yaw_deg']:8.3f} deg "
                      f"source={payload['source']} seq={payload['seq']}\n")

    try:
        summary = replay(pipeline, reader, emit)
    except RecordingError as e:
        print(f"compass replay: {e}", file=sys.stderr)
        return 2
    finally:
        if pubs is not None:
            pubs.close()
            session.close()
    ports = {name: spec.parser.counters for name, spec in pipeline.ports.items()}
    print(f"replay: {summary['records']} records, {pipeline.steps} loop steps, ports {ports}"
          + (f", unknown ports {summary['unknown_ports']}" if summary["unknown_ports"] else "")
          + (f", truncated {[str(p) for p in reader.truncated]}" if reader.truncated else ""),
          file=sys.stderr)
    return 0
