"""Monte Carlo single-epoch success rates: plain LAMBDA versus the Extended LAMBDA.

Set-up (issue 5): 20 cm baseline, GPS L1, single epoch, undifferenced phase sigma 3 mm and
code sigma 1 m (no elevation weighting), 6 to 10 satellites drawn from the real GPS skies at
the site of shared/data/real/septentrio_2rx_1m_static_matrtklib (broadcast ephemerides of its
base.nav, 10 deg mask, one sky per minute over the ephemerides' fit window). Truth: yaw
uniform in [0, 360) deg, pitch uniform in [-5, 5] deg (a levelled tripod). The inertial
constraint centres are off by up to half their window: pitch0 = pitch + U(-7.5, 7.5) deg
(window +-15 deg), yaw0 = yaw + U(-15, 15) deg (window +-30 deg); length 0.20 +- 0.05 m (the
paper's tolerances). Primaries: the lowest-DOP triple.

Reported per mode and satellite count: the fraction of epochs whose best candidate is the true
integer vector (a "correct fix" before any acceptance test), and, for an acceptance rule
(ratio test with a per-mode threshold), the fraction accepted-and-correct and accepted-but-wrong.

    python -m analysis.montecarlo_lambda --trials 2000 [--seed 1] [--json]
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time

import numpy as np

from analysis.ambiguity_problems import baseline_enu, single_epoch_problem, site_skies
from core.gnss.ambiguity import constrained_search, ils_search, warm_up
from core.gnss.ambiguity.params import AmbiguityParams

DEG = math.pi / 180.0
MODES = ("plain", "length", "length+pitch", "length+pitch+yaw")
SATS = (6, 7, 8, 9, 10)
# acceptance: ratio s2/s1 >= threshold; the constrained thresholds are on their own scale,
# chosen from the measured ratio distributions of wrong fixes (docs/ambiguity.md)
_P = AmbiguityParams()
RATIO_THRESHOLDS = {"plain": _P.ratio_threshold, "length": _P.constrained_ratio_threshold,
                    "length+pitch": _P.constrained_ratio_threshold,
                    "length+pitch+yaw": _P.constrained_ratio_threshold}
SWEEP = (2.0, 3.0, 5.0, 10.0)


def trial(los, el, rng, k: int):
    """One epoch with k satellites: per mode (best correct, ratio, nodes)."""
    idx = rng.choice(len(los), k, replace=False)
    yaw, pitch = rng.uniform(0.0, 2 * math.pi), rng.uniform(-5, 5) * DEG
    pr = single_epoch_problem(los[idx], el[idx], baseline_enu(0.2, yaw, pitch), rng,
                              sigma_phase_m=0.003, sigma_code_m=1.0)
    pitch0 = pitch + rng.uniform(-7.5, 7.5) * DEG
    yaw0 = yaw + rng.uniform(-15, 15) * DEG
    out = {}
    r = ils_search(pr.a_hat, pr.Q, m=2)
    out["plain"] = (bool(np.array_equal(r.candidates[0], pr.N)), r.sqnorm[1] / r.sqnorm[0], r.nodes)
    length = dict(length_m=0.2, dlength_m=0.05)
    pitch_kw = dict(pitch_rad=pitch0, dpitch_rad=15 * DEG)
    yaw_kw = dict(yaw_rad=yaw0, dyaw_rad=30 * DEG)
    for mode, kw in (("length", length), ("length+pitch", {**length, **pitch_kw}),
                     ("length+pitch+yaw", {**length, **pitch_kw, **yaw_kw})):
        c = constrained_search(pr.a_hat, pr.Q, pr.G, pr.phi, pr.primary, m=2, **kw)
        ok = len(c.candidates) > 0 and bool(np.array_equal(c.candidates[0], pr.N))
        if len(c.sqnorm) >= 2:
            ratio = c.sqnorm[1] / c.sqnorm[0]
        else:
            ratio = math.inf if len(c.sqnorm) == 1 else 0.0
        out[mode] = (ok, ratio, c.nodes)
    return out


def run(trials: int, seed: int = 1, sats=SATS) -> dict:

    warm_up()
    skies = site_skies(step_s=60.0)
    rng = np.random.default_rng(seed)
    results = {}
    for k in sats:
        usable = [s for s in skies if len(s[0]) >= k]
        rows = {m: [] for m in MODES}
        for _ in range(trials):
            los, el = usable[rng.integers(len(usable))]
            for mode, v in trial(los, el, rng, k).items():
                rows[mode].append(v)
        results[k] = {m: np.array(v, dtype=float) for m, v in rows.items()}
    return {"skies": len(skies), "sats_per_sky": [len(s[0]) for s in skies], "results": results}


def summarise(res: dict, thresholds=RATIO_THRESHOLDS) -> dict:
    out = {}
    for k, per_mode in res["results"].items():
        out[k] = {}
        for mode, a in per_mode.items():
            ok, ratio, nodes = a[:, 0] > 0, a[:, 1], a[:, 2]
            acc = ratio >= thresholds[mode]
            out[k][mode] = {
                "correct": float(ok.mean()),
                "accepted_correct": float((acc & ok).mean()),
                "accepted_wrong": float((acc & ~ok).mean()),
                "nodes_median": float(np.median(nodes)),
                "nodes_p95": float(np.percentile(nodes, 95)),
                "no_candidate": float((ratio == 0.0).mean()),
                "sweep": {th: (float(((ratio >= th) & ok).mean()), float(((ratio >= th) & ~ok).mean()))
                          for th in SWEEP},
            }
    return out


def markdown(summary: dict, trials: int) -> str:
    lines = [f"Correct single-epoch fixes (best candidate = truth), {trials} epochs per row:", "",
             "| satellites | " + " | ".join(MODES) + " |", "|---|" + "---|" * len(MODES)]
    for k, per in summary.items():
        lines.append(f"| {k} | " + " | ".join(f"{100 * per[m]['correct']:.1f} %" for m in MODES) + " |")
    lines += ["", "Accepted by the ratio test (threshold per mode: "
              + ", ".join(f"{m} {RATIO_THRESHOLDS[m]:g}" for m in MODES)
              + "), correct / wrong:", "",
              "| satellites | " + " | ".join(MODES) + " |", "|---|" + "---|" * len(MODES)]
    for k, per in summary.items():
        lines.append(f"| {k} | " + " | ".join(
            f"{100 * per[m]['accepted_correct']:.1f} / {100 * per[m]['accepted_wrong']:.2f} %" for m in MODES) + " |")
    lines += ["", "Ratio threshold sweep, accepted correct / wrong (%):", "",
              "| satellites | mode | " + " | ".join(f"ratio >= {th:g}" for th in SWEEP) + " |",
              "|---|---|" + "---|" * len(SWEEP)]
    for k, per in summary.items():
        for m in MODES:
            lines.append(f"| {k} | {m} | " + " | ".join(
                f"{100 * per[m]['sweep'][th][0]:.1f} / {100 * per[m]['sweep'][th][1]:.2f}" for th in SWEEP) + " |")
    lines += ["", "Visited nodes, median / 95th percentile:", "",
              "| satellites | " + " | ".join(MODES) + " |", "|---|" + "---|" * len(MODES)]
    for k, per in summary.items():
        lines.append(f"| {k} | " + " | ".join(
            f"{per[m]['nodes_median']:.0f} / {per[m]['nodes_p95']:.0f}" for m in MODES) + " |")
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--trials", type=int, default=2000, help="epochs per satellite count")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)
    t0 = time.perf_counter()
    res = run(args.trials, args.seed)
    summary = summarise(res)
    if args.json:
        print(json.dumps({str(k): v for k, v in summary.items()}))
    else:
        print(f"# {res['skies']} skies, {min(res['sats_per_sky'])}..{max(res['sats_per_sky'])} GPS "
              f"satellites above 10 deg; {time.perf_counter() - t0:.0f} s")
        print(markdown(summary, args.trials))
    return 0


if __name__ == "__main__":
    sys.exit(main())
