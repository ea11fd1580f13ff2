"""Compile (or load from numba's cache) and run every ambiguity kernel (and the posterior's
lattice tail) on tiny problems.

The service calls :func:`warm_up` before it reports ready, so the first real fix in the 1 Hz
fixer thread does not pay the compile time. Returns the seconds it took.
"""

from __future__ import annotations

import math
import time

import numpy as np

from core.gnss.ambiguity.constrained import constrained_search
from core.gnss.ambiguity.lambda_ils import lambda_search
from core.gnss.lattice_tail_kernels import lattice_tail_one, lattice_tail_sum


def warm_up() -> float:
    t0 = time.perf_counter()
    Q = np.array([[6.290, 5.978, 0.544], [5.978, 6.292, 2.340], [0.544, 2.340, 6.288]])
    lambda_search(np.array([5.45, 3.10, 2.97]), Q, m=2)
    # a 0.2 m baseline seen by 5 satellites (4 DDs), all constraints active
    G = np.array([[2.1, -3.0, 1.2], [-4.0, 0.5, 0.8], [0.7, 4.2, 1.9], [3.3, 2.2, -0.4]])
    r = np.array([0.1, 0.17, 0.0])
    N = np.array([3.0, -2.0, 7.0, 1.0])
    phi = G @ r + N
    Qa = 0.02 * np.eye(4) + 0.01
    constrained_search(phi - G @ (r + 0.01), Qa, G, phi, [0, 1, 2], length_m=0.2, dlength_m=0.05,
                       pitch_rad=0.0, dpitch_rad=math.radians(15), yaw_rad=math.atan2(0.1, 0.17),
                       dyaw_rad=math.radians(30), dd_phase_cov_cyc2=Qa)
    # the posterior's lattice tail (core.gnss.fail_prob), run on every search's triples
    lattice_tail_sum(np.array([0.05, 0.2]), np.array([3.0, np.inf]), 0.0, 2)
    lattice_tail_one(np.array([0.05, 0.2]), 3.0, 0.0, 2)
    return time.perf_counter() - t0
