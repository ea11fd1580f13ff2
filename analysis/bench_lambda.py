"""``compass bench lambda``: microseconds per ambiguity search, after warm-up.

Problems: single-epoch GPS L1 short-baseline float solutions ("gnss" in
shared/reference/ambiguity-notes.md: phase 3 mm, code 0.3 m, elevation weighting), 20
problems per n with satellites at random azimuth / elevation (n + 1 satellites for n DDs;
a real GPS sky has too few for n = 15, 20; n = 25 is a four-system sky), a 0.2 m baseline. Rows:

* ``lambda n=..`` -- :func:`core.gnss.ambiguity.lambda_search`, m = 2 (goal: within 1.5x of RTKLIB's
  C ``lambda()``: 3.2, 12.7, 37.0, 74.6 us for n = 6, 10, 15, 20 on this kind of machine);
* ``constrained n=..`` -- :func:`core.gnss.ambiguity.constrained_search` with length +- 5 cm,
  pitch +- 15 deg and yaw +- 30 deg around windows containing the truth, m = 2;
* ``cssrlib n=..`` -- cssrlib's pure-Python ``mlambda`` on the same problems, and the speed-up.

Each value is the mean over the problems of the best of ``reps`` timed calls (one thread).
"""

from __future__ import annotations

import math
import time

import numpy as np

from analysis.ambiguity_problems import baseline_enu, random_sky, single_epoch_problem
from core.gnss.ambiguity import constrained_search, ils_search, lambda_search, warm_up

RTKLIB_GNSS_US = {6: 3.2, 10: 12.7, 15: 37.0, 20: 74.6}


def problems(n: int, count: int, seed: int):
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(count):
        los, el = random_sky(n + 1, rng)
        yaw, pitch = rng.uniform(0, 2 * math.pi), rng.uniform(-0.1, 0.1)
        out.append((single_epoch_problem(los, el, baseline_enu(0.2, yaw, pitch), rng,
                                         sigma_code_m=0.3, elevation_weighting=True), yaw, pitch))
    return out


def best_us(fn, reps: int) -> float:
    best = math.inf
    for _ in range(reps):
        t0 = time.perf_counter_ns()
        fn()
        best = min(best, time.perf_counter_ns() - t0)
    return best / 1e3


def run(quick: bool = False) -> list[dict]:

    warm_up()
    try:
        from cssrlib.mlambda import mlambda
    except ImportError:          # test-only dependency
        mlambda = None
    reps, count = (3, 4) if quick else (50, 20)
    rows = []
    for n in (6, 10, 15, 20, 25):
        probs = problems(n, count, seed=n)
        t_plain, t_cons, t_py, nodes_plain, nodes_cons = [], [], [], [], []
        for pr, yaw, pitch in probs:
            t_plain.append(best_us(lambda: lambda_search(pr.a_hat, pr.Q, m=2), reps))
            nodes_plain.append(ils_search(pr.a_hat, pr.Q, m=2).nodes)

            def cons():
                return constrained_search(pr.a_hat, pr.Q, pr.G, pr.phi, pr.primary, m=2,
                                          length_m=0.2, dlength_m=0.05,
                                          pitch_rad=pitch + 0.05, dpitch_rad=math.radians(15),
                                          yaw_rad=yaw - 0.1, dyaw_rad=math.radians(30))
            t_cons.append(best_us(cons, reps))
            nodes_cons.append(cons().nodes)
            if mlambda is not None:
                t_py.append(best_us(lambda: mlambda(pr.a_hat, pr.Q, ncands=2), max(1, reps // 10)))
        plain = float(np.mean(t_plain))
        row = {"name": f"lambda n={n}", "value": plain, "unit": "us"}
        if n in RTKLIB_GNSS_US:
            row.update(rtklib_us=RTKLIB_GNSS_US[n], x_rtklib=plain / RTKLIB_GNSS_US[n])
        rows.append({**row, "nodes_median": float(np.median(nodes_plain))})
        rows.append({"name": f"constrained n={n}", "value": float(np.mean(t_cons)), "unit": "us",
                     "nodes_median": float(np.median(nodes_cons))})
        if t_py:
            py = float(np.mean(t_py))
            rows.append({"name": f"cssrlib mlambda n={n}", "value": py, "unit": "us",
                         "speedup": py / plain})
    return rows


if __name__ == "__main__":
    for row in run():
        print(row)
