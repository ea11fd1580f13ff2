"""Whole-system GNSS outage at several seeds and sites (issue "Attitude under disturbance").

    python -m analysis.outage_sites [--json]

Runs ``sim/scenarios/outage.toml`` (200 s of turns by hand under fixed GNSS heading, during
which the magnetometer is calibrated online, then a 300 s outage of both receivers while the
turns go on; the paper's Figure 8) through the whole system — simulated receivers'
observations, the fixer, the inertial filter, the aiding switch (``run_fusion``) — with its
seed, site and start time replaced, and prints the yaw error over the outage.

The sites lie where the shipped navigation file has the satellites in view: it was written by a
receiver near Nagoya (sim/data/SOURCE.txt), so a site far from Japan sees satellites without
ephemerides and may never fix (Europe at 09:00 GPST does not).
"""

from __future__ import annotations

import argparse
import json

from analysis.magcal_scenarios import SCENARIOS, run_fusion, summary_fusion

# (seed, latitude deg, longitude deg, start GPST); the first is outage.toml itself
CASES = (
    (3, 49.0, 137.0, "2024-06-24T09:00:00"),
    (4, 49.0, 137.0, "2024-06-24T09:00:00"),
    (5, 35.7, 139.7, "2024-06-24T09:30:00"),
    (8, 35.1, 137.0, "2024-06-24T08:40:00"),
    (9, 43.1, 141.3, "2024-06-24T09:10:00"),
    (7, 40.0, -105.0, "2024-06-24T09:30:00"),
)


def run_case(seed: int, lat_deg: float, lon_deg: float, start_gpst: str) -> dict:
    r = run_fusion(SCENARIOS["sim-outage"].sim_file,
                   {"scenario": {"seed": seed, "start_gpst": start_gpst},
                    "site": {"lat_deg": lat_deg, "lon_deg": lon_deg}})
    return {"seed": seed, "lat_deg": lat_deg, "lon_deg": lon_deg, "start_gpst": start_gpst,
            **summary_fusion(r)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m analysis.outage_sites", description=__doc__.split("\n")[0])
    ap.add_argument("--json", action="store_true", help="one JSON line per case")
    args = ap.parse_args(argv)
    if not args.json:
        print("| seed | site | start GPST | fixed yaw RMS | outage yaw RMS | outage yaw max | max error / sigma |")
        print("|---|---|---|---|---|---|---|")
    for case in CASES:
        try:
            row = run_case(*case)
        except ValueError as e:          # no fixed heading before the outage: nothing to judge
            row = {"seed": case[0], "lat_deg": case[1], "lon_deg": case[2], "start_gpst": case[3],
                   "error": str(e)}
        if args.json:
            print(json.dumps(row), flush=True)
        elif "error" in row:
            print(f"| {case[0]} | {case[1]}, {case[2]} | {case[3][11:16]} | – | – | – | {row['error']} |", flush=True)
        else:
            print(f"| {case[0]} | {case[1]}, {case[2]} | {case[3][11:16]} | {row['fixed_rms_err_deg']:.2f}° "
                  f"| {row['outage_rms_err_deg']:.2f}° | {row['outage_max_err_deg']:.2f}° "
                  f"| {row['outage_max_err_over_sigma']:.1f} |", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
