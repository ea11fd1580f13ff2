"""numba kernels of the integer least-squares (ILS) search: LtDL, Z-transform, MLAMBDA search.

All kernels are ``nogil=True, cache=True`` and take float64 / int64 arrays only, so each has a
single specialisation (the Python wrappers convert their inputs). Integers are carried as
float64 holding exact integer values (|value| < 2**52) and converted to int64 at the end. They
call nothing outside this file, so numba's own cache key (this file) is right for them
(``core.numba_cache``); the Extended LAMBDA of ``_kernels_constrained``, which calls them, is
keyed on both files.

Notation (Teunissen 1995; Chang, Yang & Zhou 2005 "MLAMBDA"):

* ``Q = L^T diag(D) L`` with ``L`` unit lower triangular, factorised from the last index up,
  so ``D[n-1] = Q[n-1, n-1]`` and ``D[k]`` is the variance of element k conditioned on the
  elements k+1..n-1. The search enumerates element n-1 first.
* The Z-transform ``z = Z^T a`` (``Z`` unimodular) is built from integer Gauss
  transformations and permutations; ``Zi = Z^-1`` is tracked exactly alongside it, so the
  back-transformation ``a = Zi^T z`` needs no matrix solve and stays integer.
* The squared norm ``(a_hat - a)^T Q^-1 (a_hat - a) = sum_k (acond_k - z_k)^2 / D_k`` with the
  conditional estimates ``acond_k = zhat_k + sum_{j>k} (z_j - acond_j) L[j, k]``.

Status codes returned by the kernels (mapped to exceptions by the wrappers): see ``ST_*``.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

ST_OK = 0
ST_BUDGET = 1          # node budget exhausted; best-so-far returned
ST_NONE = 2            # (constrained) no integer vector satisfies the constraints
ERR_NONFINITE = -1
ERR_ASYMMETRIC = -2
ERR_NOT_PD = -3
ERR_ILL_CONDITIONED = -4
ERR_DEGENERATE_PRIMARIES = -5

# A conditional variance D[k] below this fraction of the variance Q[k, k] means Q is singular
# to working precision (float64, n <= a few tens): the search would be meaningless.
PD_RTOL = 1e-13
# Integer Gauss multipliers beyond this mean a matrix so ill-conditioned that the unimodular
# Z (entries held as float64) would lose exactness.
MU_MAX = 2.0 ** 31
INF = np.inf


@njit(nogil=True, cache=True)
def check_inputs(a, Q, sym_rtol):
    """0, or an ERR_* code: non-finite entries, asymmetry beyond ``sym_rtol``, bad diagonal."""
    n = a.shape[0]
    for i in range(n):
        if not np.isfinite(a[i]) or abs(a[i]) > 2.0 ** 40:
            return ERR_NONFINITE
        for j in range(n):
            if not np.isfinite(Q[i, j]):
                return ERR_NONFINITE
    for i in range(n):
        if not Q[i, i] > 0.0:
            return ERR_NOT_PD
    for i in range(n):
        for j in range(i):
            if abs(Q[i, j] - Q[j, i]) > sym_rtol * math.sqrt(Q[i, i] * Q[j, j]):
                return ERR_ASYMMETRIC
    return ST_OK


@njit(nogil=True, cache=True)
def ltdl(Q, L, D, A):
    """Q = L^T diag(D) L from the lower triangle of Q (index n-1 first), ``A`` (n, n) scratch.
    0 or ERR_NOT_PD."""
    n = Q.shape[0]
    for i in range(n):
        for j in range(i + 1):
            A[i, j] = Q[i, j]
        for j in range(n):
            L[i, j] = 0.0
    for i in range(n - 1, -1, -1):
        d = A[i, i]
        if not d > PD_RTOL * Q[i, i]:
            return ERR_NOT_PD
        D[i] = d
        s = math.sqrt(d)
        for j in range(i + 1):
            L[i, j] = A[i, j] / s
        for j in range(i):
            lij = L[i, j]
            for k in range(j + 1):
                A[j, k] -= L[i, k] * lij
        lii = L[i, i]
        for j in range(i + 1):
            L[i, j] /= lii
    return ST_OK


@njit(nogil=True, cache=True)
def reduce_z(L, D, Z, Zi):
    """Decorrelate in place: integer Gauss transformations and permutations (MLAMBDA).

    On return ``Z^T Q Z = L^T diag(D) L`` (the new L, D) and ``Zi = Z^-1``. The loop restarts
    after every permutation (as LAMBDA/MLAMBDA do); it is bounded, and exceeding the bound or
    a Gauss multiplier beyond MU_MAX returns ERR_ILL_CONDITIONED instead of hanging.
    """
    n = D.shape[0]
    for i in range(n):
        for j in range(n):
            Z[i, j] = 0.0
            Zi[i, j] = 0.0
        Z[i, i] = 1.0
        Zi[i, i] = 1.0
    if n < 2:
        return ST_OK
    j = n - 2
    k = n - 2
    it = 0
    it_max = 200 * n * n + 1000
    while j >= 0:
        it += 1
        if it > it_max:
            return ERR_ILL_CONDITIONED
        if j <= k:
            for i in range(j + 1, n):
                mu = math.floor(L[i, j] + 0.5)
                if mu != 0.0:
                    if abs(mu) > MU_MAX:
                        return ERR_ILL_CONDITIONED
                    for r in range(i, n):
                        L[r, j] -= mu * L[r, i]
                    for r in range(n):
                        Z[r, j] -= mu * Z[r, i]        # Z <- Z (I - mu e_i e_j^T)
                        Zi[i, r] += mu * Zi[j, r]      # Zi <- (I + mu e_i e_j^T) Zi
        delta = D[j] + L[j + 1, j] * L[j + 1, j] * D[j + 1]
        if delta + 1e-6 < D[j + 1]:
            eta = D[j] / delta
            lam = D[j + 1] * L[j + 1, j] / delta
            D[j] = eta * D[j + 1]
            D[j + 1] = delta
            l10 = L[j + 1, j]
            for c in range(j):
                a0 = L[j, c]
                a1 = L[j + 1, c]
                L[j, c] = -l10 * a0 + a1
                L[j + 1, c] = eta * a0 + lam * a1
            L[j + 1, j] = lam
            for r in range(j + 2, n):
                t = L[r, j]
                L[r, j] = L[r, j + 1]
                L[r, j + 1] = t
            for r in range(n):
                t = Z[r, j]
                Z[r, j] = Z[r, j + 1]
                Z[r, j + 1] = t
                t = Zi[j, r]
                Zi[j, r] = Zi[j + 1, r]
                Zi[j + 1, r] = t
            k = j
            j = n - 2
        else:
            j -= 1
    return ST_OK


@njit(nogil=True, cache=True)
def store_bound(cands, st):
    if st[0] < cands.shape[0]:
        return INF
    return cands[st[1]]


@njit(nogil=True, cache=True)
def store_insert(cand, cands, st, zvec, nz, tail, dist):
    """Put a leaf (z values, then ``tail``) with squared norm ``dist`` into the m-best store.

    ``st[0]`` = number stored, ``st[1]`` = index of the worst stored. A vector already stored
    is not stored again. Returns the store's bound: the worst stored squared norm once the
    store is full, else +inf.
    """
    m = cands.shape[0]
    nn = st[0]
    w = nz + tail.shape[0]
    for r in range(nn):                          # already stored (constrained seeding)
        same = True
        for i in range(w):
            v = zvec[i] if i < nz else tail[i - nz]
            if cand[r, i] != v:
                same = False
                break
        if same:
            return store_bound(cands, st)
    if nn < m:
        slot = nn
        st[0] = nn + 1
    else:
        slot = st[1]
    for i in range(nz):
        cand[slot, i] = zvec[i]
    for i in range(tail.shape[0]):
        cand[slot, nz + i] = tail[i]
    cands[slot] = dist
    if st[0] < m:
        return INF
    imax = 0
    for i in range(1, m):
        if cands[i] > cands[imax]:
            imax = i
    st[1] = imax
    return cands[imax]


@njit(nogil=True, cache=True)
def ils_work_size(n):
    return (n + 1) * n + 5 * n


@njit(nogil=True, cache=True)
def ils_search(zhat, L, D, base, tail, cand, cands, st, max_nodes, work):
    """MLAMBDA depth-first search with a shrinking ellipsoid, into a shared m-best store.

    Finds every z with ``base + ||zhat - z||^2 < bound`` where ``bound`` is the store's bound
    (it shrinks as leaves are stored). Schnorr-Euchner zig-zag order at each level; the
    partial sums of the conditional estimates are updated lazily per column (the path trick
    of Ghasemmehdi & Agrell 2011), so a descent costs O(levels changed), not O(k).
    ``st[2]`` counts visited nodes (one per evaluated (level, integer)); when it would exceed
    ``max_nodes`` the search stops and sets ``st[3] = 1``. ``work``: float64 scratch of
    at least ``ils_work_size(n)``.
    """
    n = zhat.shape[0]
    maxdist = store_bound(cands, st) - base
    if not maxdist > 0.0:
        return
    o = (n + 1) * n
    T = work[:o].reshape((n + 1, n))   # T[j, k] = sum_{l >= j} (z_l - acond_l) L[l, k], j > k
    acond = work[o:o + n]
    z = work[o + n:o + 2 * n]
    step = work[o + 2 * n:o + 3 * n]
    dist = work[o + 3 * n:o + 4 * n]
    stale = work[o + 4 * n:o + 5 * n]  # T[j, k] must be recomputed for k < j <= stale[k]
    for i in range(n):
        T[n, i] = 0.0
        stale[i] = n - 1
    nodes = st[2]
    k = n - 1
    dist[k] = 0.0
    acond[k] = zhat[k]
    z[k] = math.floor(acond[k] + 0.5)
    y = acond[k] - z[k]
    step[k] = -1.0 if y <= 0.0 else 1.0
    while True:
        if nodes >= max_nodes:
            st[3] = 1
            break
        nodes += 1
        newdist = dist[k] + y * y / D[k]
        if newdist < maxdist:
            if k != 0:
                k -= 1
                dist[k] = newdist
                for j in range(int(stale[k]), k, -1):
                    T[j, k] = T[j + 1, k] + (z[j] - acond[j]) * L[j, k]
                stale[k] = k
                acond[k] = zhat[k] + T[k + 1, k]
                z[k] = math.floor(acond[k] + 0.5)
                y = acond[k] - z[k]
                step[k] = -1.0 if y <= 0.0 else 1.0
            else:
                maxdist = store_insert(cand, cands, st, z, n, tail, base + newdist) - base
                z[0] += step[0]
                y = acond[0] - z[0]
                step[0] = -step[0] - (1.0 if step[0] > 0.0 else -1.0)
        else:
            if k == n - 1:
                break
            k += 1
            z[k] += step[k]
            y = acond[k] - z[k]
            step[k] = -step[k] - (1.0 if step[k] > 0.0 else -1.0)
            # levels below k now depend on a changed z[k]; stale[] is non-increasing downwards
            i = k - 1
            while i >= 0 and stale[i] < k:
                stale[i] = k
                i -= 1
    st[2] = nodes


@njit(nogil=True, cache=True)
def sort_store(cand, cands, st):
    """Sort the first st[0] entries by squared norm, ascending (stable insertion sort)."""
    nn = st[0]
    w = cand.shape[1]
    row = np.empty(w)
    for i in range(1, nn):
        s = cands[i]
        for c in range(w):
            row[c] = cand[i, c]
        j = i - 1
        while j >= 0 and cands[j] > s:
            cands[j + 1] = cands[j]
            for c in range(w):
                cand[j + 1, c] = cand[j, c]
            j -= 1
        cands[j + 1] = s
        for c in range(w):
            cand[j + 1, c] = row[c]


@njit(nogil=True, cache=True)
def lambda_kernel(a, Q, m, max_nodes, sym_rtol):
    """LAMBDA: LtDL, Z-transform, MLAMBDA search, back-transformation.

    Returns ``(status, F (m, n) int64, s (m,), nodes)``.
    """
    n = a.shape[0]
    F = np.zeros((m, n), dtype=np.int64)
    s = np.full(m, INF)
    code = check_inputs(a, Q, sym_rtol)
    if code != ST_OK:
        return code, F, s, 0
    nn = n * n
    buf = np.empty(4 * nn + 2 * n + ils_work_size(n))     # one allocation for all scratch
    L = buf[:nn].reshape((n, n))
    Z = buf[nn:2 * nn].reshape((n, n))
    Zi = buf[2 * nn:3 * nn].reshape((n, n))
    A = buf[3 * nn:4 * nn].reshape((n, n))
    D = buf[4 * nn:4 * nn + n]
    zhat = buf[4 * nn + n:4 * nn + 2 * n]
    work = buf[4 * nn + 2 * n:]
    code = ltdl(Q, L, D, A)
    if code != ST_OK:
        return code, F, s, 0
    code = reduce_z(L, D, Z, Zi)
    if code != ST_OK:
        return code, F, s, 0
    for j in range(n):
        acc = 0.0
        for i in range(n):
            acc += Z[i, j] * a[i]
        zhat[j] = acc
    E = np.zeros((m, n))
    st = np.zeros(4, dtype=np.int64)
    ils_search(zhat, L, D, 0.0, zhat[:0], E, s, st, max_nodes, work)
    sort_store(E, s, st)
    for c in range(st[0]):
        for j in range(n):
            acc = 0.0
            for i in range(n):
                acc += Zi[i, j] * E[c, i]
            F[c, j] = np.int64(np.floor(acc + 0.5))
    return (ST_BUDGET if st[3] else ST_OK), F, s, st[2]
