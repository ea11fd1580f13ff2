"""Time to detect a wrong held fix (issue 16): ``python -m analysis.time_to_detect SOURCE``.

At random start epochs of SOURCE (a scenario, recording or dataset TOML, as ``compass ttff``)
a fresh fixer runs to its first accepted fix; its integers are then replaced by the search's
runner-up (``FixEvent.runner_up``: the best other integer vector, what a wrong fix would most
likely have been) and the fixer goes on as if it had accepted that. The epochs until the
integrity checks drop it (``core.gnss.fix_monitor`` and the per-epoch checks of
``core.gnss.fixer``) are the time to detect; a forced vector that is still held after
``--horizon`` epochs (or at the end of the data) is "undetected", and the yaw error it held
is reported (a wrong vector whose baseline is within a few degrees of the truth is harmless
but still wrong). Which check caught it is counted by flag.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections import Counter

import numpy as np

from analysis.ttff import judge, load_source
from core.gnss.fixer import GnssFixer


def forced_run(exp, constraints: str, k: int, horizon: int) -> dict | None:
    """One start at epoch k: None if no fix or no runner-up, else what happened to the forced vector."""
    f = GnssFixer(exp.params, exp.float_params, constraints)
    j = k
    ev = None
    while j < len(exp.epochs):
        ep = exp.epochs[j]
        j += 1
        if ep.dd is None:
            continue
        ev = f.update(ep.dd, ep.hint)
        if ev.accepted and ev.fixed:
            break
    else:
        return None
    if not ev.runner_up or len(ev.runner_up) != len(ev.svs):
        return None
    ep = exp.epochs[j - 1]
    wrong, _, _, yaw_err = judge(ep, ev.runner_up, ep.dd)
    if not wrong:
        return None
    f.ints = {q: int(n) for q, n in zip(ev.svs, ev.runner_up)}
    t0 = ep.t_s
    for i in range(j, min(len(exp.epochs), j + horizon)):
        ep = exp.epochs[i]
        if ep.dd is None:
            continue
        ev = f.update(ep.dd, ep.hint)
        if ev.integrity:
            return {"start": k, "detected": True, "epochs": i - j + 1, "s": ep.t_s - t0,
                    "flags": sorted({fl for fl, _ in ev.integrity}), "yaw_err_deg": yaw_err}
    return {"start": k, "detected": False, "epochs": None, "s": None, "flags": [], "yaw_err_deg": yaw_err}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("source")
    ap.add_argument("--config", default="config/sim.toml")
    ap.add_argument("--constraints", default="length+pitch+yaw")
    ap.add_argument("--starts", type=int, default=40, help="random start epochs")
    ap.add_argument("--horizon", type=int, default=300, help="epochs after the forced fix")
    ap.add_argument("--elevation-mask-deg", type=float)
    ap.add_argument("--duration", type=float)
    ap.add_argument("--seed", type=int, default=16)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    dd_over = {"elevation_mask_deg": a.elevation_mask_deg} if a.elevation_mask_deg is not None else {}
    exp = load_source(a.source, None, a.config, a.duration, dd_over)
    rng = np.random.default_rng(a.seed)
    n = len(exp.epochs)
    ks = sorted(rng.choice(max(1, n - 10), size=min(a.starts, max(1, n - 10)), replace=False).tolist())
    runs = [r for r in (forced_run(exp, a.constraints, k, a.horizon) for k in ks) if r is not None]
    det = [r for r in runs if r["detected"]]
    eps = np.array([r["epochs"] for r in det], float)
    flags = Counter(fl for r in det for fl in r["flags"])
    summary = {"source": a.source, "constraints": a.constraints, "forced": len(runs), "detected": len(det),
               "undetected": len(runs) - len(det), "horizon_epochs": a.horizon,
               "epochs_to_detect": {q: (float(np.percentile(eps, p)) if eps.size else None)
                                    for q, p in (("min", 0), ("median", 50), ("p90", 90), ("max", 100))},
               "mean_epochs_to_detect": round(float(eps.mean()), 2) if eps.size else None,
               "by_flag": dict(flags),
               "undetected_yaw_err_deg": [round(r["yaw_err_deg"], 2) for r in runs if not r["detected"]
                                          and math.isfinite(r["yaw_err_deg"])]}
    if a.json:
        print(json.dumps({"summary": summary, "runs": runs}))
    else:
        print(json.dumps(summary, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
