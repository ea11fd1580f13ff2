"""``compass bench fixer``: the daemon's whole fixer step (``core.gnss.fixer.GnssFixer.update``:
float filter, primary triple, Extended LAMBDA, acceptance, fixed baseline, integrity) per epoch
on the real Septentrio pair, GPS alone and GPS + Galileo + BeiDou + QZSS at several masks (n =
double differences). Rows: a new fixer at every epoch (the search, ``search``) and one fixer run
through the recording (mostly tracking a fix, ``through``); mean and 99th percentile over the
epochs, microseconds, one thread, wall clock (``value``, ``p99``, ``max``) and the thread's CPU
time (``cpu_*``: on a shared machine the wall clock also counts the time other processes held
the core). The daemon's fixer thread has a 1 Hz slot (1e6 us).
"""

from __future__ import annotations

import math
import time

import numpy as np

from analysis.shared_data import real_data
from core.gnss.dd import DdBuilder, DdParams, pair_epochs
from core.gnss.fix_records import AttitudeHint
from core.gnss.fixer import GnssFixer
from core.gnss.fusion_params import FusionParams
from core.gnss.signals import SYSTEM_LETTERS
from core.gnss.ambiguity import warm_up
from drivers.gnss.rinex import read_nav, read_obs

# GPS alone; all four at 10 deg (n ~ 32), 20 (~29), 25 (~26: the n = 25) and 30 deg (~20)
CASES = ((("gps",), 10.0), (("gps", "galileo", "beidou", "qzss"), 10.0),
         (("gps", "galileo", "beidou", "qzss"), 20.0), (("gps", "galileo", "beidou", "qzss"), 25.0),
         (("gps", "galileo", "beidou", "qzss"), 30.0))


def run(quick: bool = False) -> list[dict]:
    warm_up()
    d = real_data("septentrio_2rx_1m_static_matrtklib")
    store = read_nav(d / "base.nav").ephemeris_store()
    a, b = read_obs(d / "base.obs", "a").epochs, read_obs(d / "rover.obs", "b").epochs
    params = FusionParams(baseline_length_m=0.9902)
    # the datasets' stand-in inertial attitude (datasets/septentrio-1m.toml): priors of 10 deg / 1 deg
    hint = AttitudeHint(0, math.radians(200.0), math.radians(10.0), 0.0, math.radians(1.0))
    rows = []
    for systems, mask in CASES:
        builder = DdBuilder(store, DdParams(systems=systems, elevation_mask_deg=mask))
        dds = [dd for dd in (builder.build(ea, eb) for ea, eb in pair_epochs(a, b)) if dd is not None]
        dds = dds[:40] if quick else dds
        n = int(np.median([dd.n for dd in dds]))
        label = f"{''.join(SYSTEM_LETTERS[s] for s in systems)} mask {mask:g} n={n}"
        search, search_cpu = [], []
        for dd in dds:
            f = GnssFixer(params, constraints="length+pitch+yaw")
            t0, c0 = time.perf_counter_ns(), time.thread_time_ns()
            f.update(dd, hint)
            search.append((time.perf_counter_ns() - t0) / 1e3)
            search_cpu.append((time.thread_time_ns() - c0) / 1e3)
        f, through, through_cpu = GnssFixer(params, constraints="length+pitch+yaw"), [], []
        for dd in dds:
            t0, c0 = time.perf_counter_ns(), time.thread_time_ns()
            f.update(dd, hint)
            through.append((time.perf_counter_ns() - t0) / 1e3)
            through_cpu.append((time.thread_time_ns() - c0) / 1e3)
        # wall time, and the thread's CPU time (what a loaded machine's preemption does not inflate)
        for name, t, c in (("search", search, search_cpu), ("through", through, through_cpu)):
            rows.append({"name": f"{name} {label}", "value": float(np.mean(t)), "unit": "us",
                         "p99": float(np.percentile(t, 99)), "max": float(np.max(t)), "n": n,
                         "cpu_mean": float(np.mean(c)), "cpu_p99": float(np.percentile(c, 99)),
                         "cpu_max": float(np.max(c))})
    return rows
