"""The several-systems table of README and docs/gnss-core.md, in one command.

    PYTHONPATH=$PWD .venv/bin/python -m analysis.mask_table datasets/septentrio-1m.toml

runs ``compass ttff`` on a dataset (or scenario) for every elevation mask of ``--masks`` (default
10, 20, 25, 30, 35, 40 deg) and every system set of ``--systems`` (default GPS alone, then GPS +
Galileo + BeiDou + QZSS), each with the four constraint sets, and prints the Markdown table:
per row the satellites in the double differences (mean per epoch, per system) and per
constraint set the starts fixed correctly at their first epoch, the wrong fixes, the mean TTFF
and the starts fixed at all before the data end; then the fixed yaw error (RMS / max over the accepted first fixes, against the truth
baseline) of each constraint set. ``--json FILE`` also writes every ``compass ttff`` row. The
same code as ``compass ttff`` (``analysis.ttff``): every setting at the configuration's and the
dataset's defaults, nothing fitted here. Twelve runs of 301 starts took 52 min on the shared
2-core machine (load ~14); most of it the four-system runs at 10-25 deg, where few starts fix early.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time

from analysis.ttff import load_source, run_set, summarize
from core.gnss.ambiguity import warm_up
from core.gnss.fusion_params import CONSTRAINT_SETS
from core.gnss.signals import SYSTEM_LETTERS

DEFAULT_MASKS_DEG = (10.0, 20.0, 25.0, 30.0, 35.0, 40.0)
DEFAULT_SYSTEMS = ("gps", "gps,galileo,beidou,qzss")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("source", help="dataset TOML (or scenario TOML, recording) as for compass ttff")
    p.add_argument("--masks", default=",".join(f"{m:g}" for m in DEFAULT_MASKS_DEG),
                   help="comma-separated elevation masks, deg (default %(default)s)")
    p.add_argument("--systems", action="append",
                   help="a comma-separated system set; repeat for several (default: gps, then all four)")
    p.add_argument("--config", default="config/sim.toml", help="configuration for a scenario or recording")
    p.add_argument("--max-starts", type=int, help="only the first N starts (quick looks)")
    p.add_argument("--workers", type=int, default=2, help="processes per run (default 2)")
    p.add_argument("--json", metavar="FILE", help="also write every compass ttff row as JSON")


def _cell(row: dict) -> str:
    if not row["fixes"]:
        return f"{row['first_epoch_fixes']}, no fix"
    return (f"{row['first_epoch_fixes']}, {row['wrong_fixes']} wrong, {row['mean_ttff_s']:.2f} s"
            f" ({row['fixes']} fixed)")


def _yaw(row: dict) -> str:
    if row["yaw_error_rms_deg"] is None:
        return "–"
    return f"{row['yaw_error_rms_deg']:.3f}° / {row['yaw_error_max_deg']:.3f}°"


def _satellites(by_system: dict) -> str:
    total = sum(by_system.values())
    parts = ", ".join(f"{SYSTEM_LETTERS[k]} {v:g}" for k, v in by_system.items())
    return f"{total:g}: {parts}"


def markdown(runs: list[dict]) -> str:
    """The table: one line per (mask, system set), the constraint sets in CONSTRAINT_SETS order."""
    sets = list(CONSTRAINT_SETS)
    head = ("| mask | systems (satellites in the DDs) | " + " | ".join(sets)
            + " | yaw error RMS / max: " + ", ".join(sets) + " |")
    lines = [head, "|" + "---|" * (3 + len(sets))]
    for run in runs:
        rows = {r["constraints"]: r for r in run["rows"]}
        lines.append(f"| {run['mask_deg']:g}° | {run['systems']} ({_satellites(run['satellites_by_system'])}) | "
                     + " | ".join(_cell(rows[s]) for s in sets) + " | "
                     + ", ".join(_yaw(rows[s]) for s in sets) + " |")
    return "\n".join(lines)


def _commit() -> str:
    try:
        out = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, timeout=10)
        return out.stdout.strip() or "unknown"
    except OSError:
        return "unknown"


def main(args) -> int:
    masks = [float(x) for x in args.masks.split(",") if x.strip()]
    system_sets = args.systems or list(DEFAULT_SYSTEMS)
    commit = _commit()               # of the code that runs (the tree may move during a long run)
    warm_up()
    runs, t0 = [], time.perf_counter()
    for mask in masks:
        for systems in system_sets:
            over = {"elevation_mask_deg": mask,
                    "systems": tuple(x.strip() for x in systems.split(",") if x.strip())}
            exp = load_source(args.source, None, args.config, None, over)
            starts = list(range(len(exp.epochs)))[:args.max_starts]
            rows = [summarize(c, run_set(exp, c, starts, args.workers), exp) for c in CONSTRAINT_SETS]
            label = "GPS" if over["systems"] == ("gps",) else ("all four" if len(over["systems"]) == 4
                                                              else "+".join(over["systems"]))
            runs.append({"mask_deg": mask, "systems": label, "systems_list": list(over["systems"]),
                         "starts": len(starts), "satellites_by_system": rows[0]["satellites_by_system"],
                         "rows": rows})
            print(f"# mask {mask:g} {systems}: done at {time.perf_counter() - t0:.0f} s", file=sys.stderr)
    print(f"Source {args.source}, {runs[0]['starts'] if runs else 0} starts per run, commit {commit}; "
          "cells: first-epoch correct fixes, wrong fixes, mean TTFF (fixes within the data)")
    print(markdown(runs))
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"source": args.source, "commit": commit, "runs": runs}, f, indent=1)
    return 0


if __name__ == "__main__":
    parser = argparse.ArgumentParser(prog="python -m analysis.mask_table", description=__doc__.splitlines()[0])
    add_arguments(parser)
    sys.exit(main(parser.parse_args()))
