"""numba kernels of the lattice tail of the posterior failure probability (``core.gnss.fail_prob``).

The tail bounds the posterior weight of the integer vectors a search did not list: with the
count bound ``N(x) = prod_i (floor(2 sqrt(x d_i)) + 1)`` of the vectors with squared norm
``s <= x`` (``d_i`` the decorrelated conditional variances; Teunissen 1998's bootstrapped
pull-in regions are ``|z_i| <= 1/2`` boxes scaled by ``sqrt(d_i)``), and every unlisted vector at
``s >= x_from``::

    tail = 1/2 int_{x_from}^{x_from + TAIL_SPAN} exp(-(x - x_ref) / 2) (N(x) - listed)^+ dx,

integrated exactly over the steps of N (``x = k^2 / (4 d_i)``). ``core.gnss.fail_prob`` called
the numpy form of this once per feasible primary triple; here one call sums it over all of them
(the same arithmetic, term for term; the sum's rounding order differs by ulps).

Each kernel is cached and calls nothing outside this file (``core.numba_cache``).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

# integration span of the lattice tail beyond its lower limit (exp(-SPAN / 2) is negligible)
TAIL_SPAN = 200.0
# relative margin of the count bound: a vector whose squared norm ties the last listed one
# (rounding) is counted
TIE_RTOL = 1e-9


@njit(nogil=True, cache=True)
def lattice_tail_one(d, x_from, x_ref, listed):
    """The tail above for one search (``d`` (k,), ``listed`` vectors with ``s < x_from`` known)."""
    nd = d.shape[0]
    if not math.isfinite(x_from) or nd == 0:
        return 0.0
    x_end = x_from + TAIL_SPAN
    count = 2
    for i in range(nd):
        k0 = math.floor(2.0 * math.sqrt(max(x_from, 0.0) * d[i]) * (1.0 + TIE_RTOL)) + 1
        k1 = math.floor(2.0 * math.sqrt(x_end * d[i]))
        if k1 >= k0:
            count += k1 - k0 + 1
    x = np.empty(count)
    x[0] = x_from
    x[1] = x_end
    c = 2
    for i in range(nd):
        k0 = math.floor(2.0 * math.sqrt(max(x_from, 0.0) * d[i]) * (1.0 + TIE_RTOL)) + 1
        k1 = math.floor(2.0 * math.sqrt(x_end * d[i]))
        for k in range(k0, k1 + 1):
            kf = float(k)
            x[c] = kf * kf / (4.0 * d[i])
            c += 1
    x.sort()
    total = 0.0
    a = 0.0
    have = False
    for j in range(count):
        b = x[j]
        if b < x_from or b > x_end or (have and b == a):
            continue
        if have:
            # N is constant on [a, b): the count at a
            lc = 0.0
            for i in range(nd):
                lc += math.log(math.floor(2.0 * math.sqrt(max(a, 0.0) * d[i]) * (1.0 + TIE_RTOL))
                               + 1.0)
            n = math.exp(lc) - listed
            if n > 0.0:
                # 1/2 int_a^b exp(-(x - x_ref)/2) dx
                total += n * (math.exp(-(a - x_ref) / 2.0) - math.exp(-(b - x_ref) / 2.0))
        a = b
        have = True
    return total


@njit(nogil=True, cache=True)
def lattice_tail_sum(d, x_from, x_ref, listed):
    """``sum_t lattice_tail_one(d, x_from[t], x_ref, listed)``: every triple's completions
    beyond its ``listed`` best share the variances ``d`` and the reference ``x_ref``."""
    total = 0.0
    for t in range(x_from.shape[0]):
        total += lattice_tail_one(d, x_from[t], x_ref, listed)
    return total
