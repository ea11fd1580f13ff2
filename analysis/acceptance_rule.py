"""Measured failure rates of the fix acceptance rule (core.integrity.accept_fix), to choose its
thresholds on data that is not the reported data: ``python -m analysis.acceptance_rule``.

Single epochs of a fresh fixer (``core.gnss.fixer.GnssFixer``: float filter, Extended LAMBDA, the
rule), 0.20 m baseline, GPS L1, the real skies at the site of the Septentrio pair (one per 5
minutes over its ephemerides' fit window, 6 to 9 satellites above 10 deg), DD phase and code
noise drawn exactly from the DdBuilder's model (0.004 cycles and 0.3 m at zenith, / sin(el)),
random yaw and pitch within +-5 deg of level. Two kinds of windows:

* ``good``: the inertial centres off by up to half the window (yaw +-15 deg, pitch +-7.5 deg):
  how many epochs fix, and how many of those are wrong;
* ``bad``: the yaw centre 60 to 120 deg off (the truth is outside the +-30 deg window, e.g. an
  uncalibrated magnetometer near iron): every accepted fix is wrong;
* ``none``: no constraint at all (the paper's original LAMBDA, diffuse baseline prior), the same
  rule: single-epoch plain LAMBDA at 20 cm.

For each (max_fail_prob, alpha_fix) the table gives accepted-correct / accepted-wrong in % of
epochs; the window centres enter as the fixer's Gaussian priors (sigma 2 deg yaw, 1 deg pitch).
"""

from __future__ import annotations

import argparse
import math

import numpy as np

from analysis.ambiguity_problems import site_skies
from core.constants import LAMBDA_L1_M
from core.gnss.dd import DdEpoch, dd_covariance
from core.gnss.fix_records import AttitudeHint
from core.gnss.fixer import GnssFixer
from core.gnss.fusion_params import FusionParams

D = math.pi / 180.0


def dd_epoch(los: np.ndarray, el: np.ndarray, r: np.ndarray, rng, sp=0.004, sc=0.3) -> tuple[DdEpoch, np.ndarray]:
    """A DdEpoch against the highest satellite with noise drawn from its own covariance."""
    ref = int(np.argmax(el))
    oth = [i for i in range(len(el)) if i != ref]
    var_p, var_c = 2 * (sp / np.sin(el)) ** 2, 2 * (sc / np.sin(el)) ** 2
    n_sd = rng.integers(-30, 30, len(el))
    sd_p = los @ r / LAMBDA_L1_M + n_sd + rng.normal(0, np.sqrt(var_p))
    sd_c = los @ r + rng.normal(0, np.sqrt(var_c))
    n = len(oth)
    dd = DdEpoch(week=2320, tow_s=0.0, t_gps_s=0.0, refs={"G": "G99"}, prev_refs={}, ref_slips=frozenset(),
                 svs=tuple(f"G{k:02d}" for k in range(1, n + 1)), row_ref=("G99",) * n,
                 wavelength_m=np.full(n, LAMBDA_L1_M),
                 phase_cyc=sd_p[oth] - sd_p[ref], code_m=sd_c[oth] - sd_c[ref],
                 h_cyc_per_m=(los[oth] - los[ref]) / LAMBDA_L1_M,
                 cov_phase_cyc2=dd_covariance(var_p[oth], var_p[ref]), cov_code_m2=dd_covariance(var_c[oth], var_c[ref]),
                 slip=np.ones(n, bool), el_rad=el[oth], az_rad=np.zeros(n), los_enu=los[oth],
                 ref_el_rad={"G99": el[ref]}, ref_los_enu={"G99": los[ref]}, master_ecef_m=np.zeros(3),
                 lat_rad=0.6, lon_rad=2.4, clock_a_s=0.0, clock_b_s=0.0, align_s=0.0)
    return dd, (n_sd[oth] - n_sd[ref])


def run(trials: int, seed: int, grid, sats=(6, 7, 8, 9)):
    rng = np.random.default_rng(seed)
    skies = [(los, el) for los, el in site_skies(300.0) if len(el) >= min(sats)]
    rows = []
    for kind in ("good", "bad", "none"):
        for k in sats:
            cases = []
            while len(cases) < trials:
                los, el = skies[rng.integers(len(skies))]
                if len(el) < k:
                    continue
                pick = rng.choice(len(el), k, replace=False)
                yaw, pitch = rng.uniform(0, 2 * math.pi), rng.uniform(-5 * D, 5 * D)
                r = 0.2 * np.array([math.sin(yaw) * math.cos(pitch), math.cos(yaw) * math.cos(pitch), math.sin(pitch)])
                dd, n_true = dd_epoch(los[pick], el[pick], r, rng)
                dy = rng.uniform(-15, 15) * D if kind == "good" else rng.choice([-1, 1]) * rng.uniform(60, 120) * D
                hint = AttitudeHint(0, yaw + dy, 2 * D, pitch + rng.uniform(-7.5, 7.5) * D, 1 * D)
                cases.append((dd, n_true, hint))
            for pf, alpha in grid:
                p = FusionParams(max_fail_prob=pf, alpha_fix=alpha)
                cons = "none" if kind == "none" else "length+pitch+yaw"
                ok = bad = 0
                for dd, n_true, hint in cases:
                    ev = GnssFixer(p, constraints=cons).update(dd, hint)
                    if ev.accepted:
                        if np.array_equal(ev.candidate, n_true):
                            ok += 1
                        else:
                            bad += 1
                rows.append((kind, k, pf, alpha, 100.0 * ok / trials, 100.0 * bad / trials))
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--trials", type=int, default=1000)
    ap.add_argument("--seed", type=int, default=11)
    a = ap.parse_args(argv)
    grid = [(pf, al) for pf in (1e-2, 1e-4, 1e-6) for al in (1e-2, 1e-3)]
    rows = run(a.trials, a.seed, grid)
    print("| window | satellites | " + " | ".join(f"p_fail {pf:g}, alpha {al:g}" for pf, al in grid) + " |")
    print("|---|---|" + "---|" * len(grid))
    for kind in ("good", "bad", "none"):
        for k in sorted({r[1] for r in rows}):
            cells = [f"{ok:.1f} / {bad:.1f}" for kd, kk, _, _, ok, bad in rows if kd == kind and kk == k]
            print(f"| {kind} | {k} | " + " | ".join(cells) + " |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
