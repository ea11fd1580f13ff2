"""``compass bench float``: time per epoch of the GNSS baseline core, after warm-up.

Rows:

* ``float_filter update, 12 sats`` -- :meth:`core.gnss.float_filter.FloatFilter.update` with 11 DDs
  (phase + code, 14 states), on a synthetic sky that drifts slowly (so every epoch is a full,
  steady-state update: no states added or removed);
* ``float_filter ref change, 12 sats`` -- an update that also re-references the ambiguities;
* ``dd_build (spp + dd), Septentrio pair`` -- :meth:`core.gnss.dd.DdBuilder.build` on the real pair
  (point solution of a, clock of b, slip tests, alignment, masks; 9 common satellites);
* ``fixed_baseline + primary triple`` -- :func:`core.gnss.fixed_baseline.solve_fixed` plus
  :func:`core.gnss.fixed_baseline.select_primary` on the same DDs.

Values are microseconds: the median of the per-call times over ``n`` calls (one thread).
"""

from __future__ import annotations

import math
import time

import numpy as np

from core.constants import LAMBDA_L1_M
from core.gnss.dd import DdBuilder, DdEpoch, DdParams, dd_covariance, pair_epochs
from core.gnss.fixed_baseline import select_primary, solve_fixed
from core.gnss.float_filter import FloatFilter, FloatFilterParams
from analysis.shared_data import real_data
from drivers.gnss.rinex import read_nav, read_obs

SEPT = real_data('septentrio_2rx_1m_static_matrtklib')


def _sky_dd(t: float, prns: list[int], ref: int, rng) -> DdEpoch:
    """A DdEpoch of a slowly drifting synthetic sky (12 satellites), 0.2 m baseline."""
    r = np.array([0.05, 0.19, 0.01])
    allp = prns + [ref]
    los, el = {}, {}
    for p in allp:
        az = 0.5 * p + 1e-4 * t
        e = 0.2 + 0.11 * (p % 12) + 1e-4 * t
        los[p] = np.array([math.sin(az) * math.cos(e), math.cos(az) * math.cos(e), math.sin(e)])
        el[p] = e
    var_p = np.array([2 * (0.004 / math.sin(el[p])) ** 2 for p in prns])
    var_c = np.array([2 * (0.3 / math.sin(el[p])) ** 2 for p in prns])
    h = np.array([(los[p] - los[ref]) / LAMBDA_L1_M for p in prns])
    n = len(prns)
    ref_sv = f"G{ref:02d}"
    return DdEpoch(
        week=2320, tow_s=t, t_gps_s=t, refs={"G": ref_sv}, prev_refs={}, ref_slips=frozenset(),
        svs=tuple(f"G{p:02d}" for p in prns), row_ref=(ref_sv,) * n, wavelength_m=np.full(n, LAMBDA_L1_M),
        phase_cyc=h @ r + rng.normal(0, 0.01, n), code_m=LAMBDA_L1_M * h @ r + rng.normal(0, 0.5, n),
        h_cyc_per_m=h, cov_phase_cyc2=dd_covariance(var_p, 2 * (0.004 / math.sin(el[ref])) ** 2),
        cov_code_m2=dd_covariance(var_c, 2 * (0.3 / math.sin(el[ref])) ** 2),
        slip=np.zeros(n, dtype=bool), el_rad=np.array([el[p] for p in prns]),
        az_rad=np.zeros(n), los_enu=np.array([los[p] for p in prns]), ref_el_rad={ref_sv: el[ref]},
        ref_los_enu={ref_sv: los[ref]}, master_ecef_m=np.zeros(3), lat_rad=0.6, lon_rad=2.4,
        clock_a_s=0.0, clock_b_s=0.0, align_s=0.0)


def _median_us(times: list[float]) -> float:
    return float(np.median(times) * 1e6)


def run(quick: bool = False) -> list[dict]:
    n = 50 if quick else 500
    rng = np.random.default_rng(0)
    prns = list(range(1, 12))
    ff = FloatFilter(FloatFilterParams(baseline_length_m=0.2))
    epochs = [_sky_dd(float(k), prns, 12, rng) for k in range(n + 20)]
    for dd in epochs[:20]:                               # warm-up: states created, converged
        ff.update(dd)
    times = []
    for dd in epochs[20:]:
        t0 = time.perf_counter()
        ff.update(dd)
        times.append(time.perf_counter() - t0)
    rows = [{"name": "float_filter update, 12 sats", "value": _median_us(times), "unit": "us",
             "n": len(times), "p99": float(np.percentile(times, 99) * 1e6)}]

    times = []
    for k in range(n // 5):                              # alternate the reference 12 <-> 11
        ref = 11 if k % 2 == 0 else 12
        dd = _sky_dd(1000.0 + k, [p for p in range(1, 13) if p != ref], ref, rng)
        t0 = time.perf_counter()
        ff.update(dd)
        times.append(time.perf_counter() - t0)
    rows.append({"name": "float_filter ref change, 12 sats", "value": _median_us(times), "unit": "us",
                 "n": len(times)})

    if (SEPT / "base.obs").exists():
        store = read_nav(SEPT / "base.nav").ephemeris_store()
        pairs = list(pair_epochs(read_obs(SEPT / "base.obs", "a").epochs,
                                 read_obs(SEPT / "rover.obs", "b").epochs))
        pairs = pairs[: (60 if quick else len(pairs))]
        builder = DdBuilder(store, DdParams())
        times, dds = [], []
        for ea, eb in pairs:
            t0 = time.perf_counter()
            dds.append(builder.build(ea, eb))
            times.append(time.perf_counter() - t0)
        rows.append({"name": "dd_build (spp + dd), Septentrio pair", "value": _median_us(times[1:]),
                     "unit": "us", "n": len(times) - 1})
        dd = dds[-1]
        n_int = np.round(dd.phase_cyc - dd.h_cyc_per_m @ np.array([-0.2232, -0.9647, 0.0096]))
        times = []
        for _ in range(n):
            t0 = time.perf_counter()
            solve_fixed(dd, n_int)
            select_primary(dd.h_cyc_per_m, dd.cov_phase_cyc2)
            times.append(time.perf_counter() - t0)
        rows.append({"name": "fixed_baseline + primary triple", "value": _median_us(times), "unit": "us",
                     "n": len(times), "dds": dd.n})
    return rows
