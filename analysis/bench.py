"""``compass bench``: speed benchmarks of the hot paths, after warm-up.

Each entry of :data:`BENCHES` is a module with ``run(quick: bool) -> list[dict]``; a row is
``{"name": str, "value": float, "unit": str}`` plus optional extra keys (``p99``, ``n`` ...).
Benchmarks report; they never assert (speed goals live here, not in the test suite).
"""

from __future__ import annotations

import importlib
import json
import platform
import sys

# name -> module
BENCHES: dict[str, str] = {
    "lambda": "analysis.bench_lambda",
    "float": "analysis.bench_float",
    "parsers": "analysis.bench_parsers",
    "imu": "analysis.bench_imu",
    "attitude": "analysis.bench_attitude",
    "fixer": "analysis.bench_fixer",
    "daemon": "analysis.bench_daemon",
    "latency": "analysis.bench_latency",
    "sim": "analysis.bench_sim",
}


def add_arguments(p):
    p.add_argument("names", nargs="*", help=f"which benchmarks (default all): {', '.join(BENCHES)}")
    p.add_argument("--quick", action="store_true", help="fewer repetitions (for smoke tests)")
    p.add_argument("--json", action="store_true", help="JSON lines instead of a table")


def main(args) -> int:
    names = args.names or list(BENCHES)
    unknown = [n for n in names if n not in BENCHES]
    if unknown:
        print(f"compass bench: unknown benchmark(s) {', '.join(unknown)}; known: {', '.join(BENCHES)}",
              file=sys.stderr)
        return 2
    if not args.json:
        print(f"# {platform.processor() or platform.machine()}, Python {platform.python_version()}")
    for name in names:
        rows = importlib.import_module(BENCHES[name]).run(quick=args.quick)
        for row in rows:
            row = {"bench": name, **row}
            if args.json:
                print(json.dumps(row), flush=True)
            else:
                extra = "  ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}"
                                  for k, v in row.items() if k not in ("bench", "name", "value", "unit"))
                print(f"{name:<10} {row['name']:<48} {row['value']:>12.4g} {row['unit']:<8} {extra}", flush=True)
    return 0
