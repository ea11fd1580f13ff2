"""numba kernel of the Extended LAMBDA search (paper eqs. 2-13): primaries first, then the rest.

Structure (exact, see core/gnss/ambiguity/constrained.py for the maths and conventions):

1. Split a = (a_r, a_p), a_p the three primary ambiguities (undecorrelated, because the
   constraints bind them through r_p = H_p^-1 (phi_p - a_p), eq. (2)). Then
   ||a_hat - a||^2_Q = ||a_hat_p - a_p||^2_Qpp + ||a_hat_r|p - a_r||^2_Qr|p with
   a_hat_r|p = a_hat_r - Qrp Qpp^-1 (a_hat_p - a_p) and Qr|p = Qrr - Qrp Qpp^-1 Qpr.
2. Enumerate a_p depth-first (primary 2, then 1, then 0) in Schnorr-Euchner order of the
   conditional ILS term, each level restricted to the integers allowed by the recursive
   bounds of the spherical shell (eq. 4 via the Cholesky factor of H_p^-T H_p^-1) and, at
   the last primary, by the pitch (eqs. 7-10) and yaw (eqs. 11-13) slabs.
3. Check each complete triple exactly (length, pitch, yaw of r_p), then search the n-3
   remaining ambiguities with MLAMBDA on the decorrelated Qr|p (decorrelated once: Qr|p does
   not depend on a_p), all leaves going into one m-best store whose bound shrinks globally.

Caching: the search is compiled with the ILS kernels of ``_kernels`` inside it, so only the
entry point :data:`constrained_kernel` is cached, keyed on the digest of both files
(:data:`KERNEL_MODULES`, ``core.numba_cache``); the functions here are plain ``@njit``.
"""

from __future__ import annotations

import math
import sys

import numpy as np
from numba import njit

from core.gnss.ambiguity import _kernels
from core.gnss.ambiguity._kernels import (ERR_DEGENERATE_PRIMARIES, ERR_NONFINITE, ST_BUDGET,
                                     ST_NONE, ST_OK, check_inputs, ils_search, ils_work_size,
                                     ltdl, reduce_z, sort_store, store_bound, store_insert)
from core.numba_cache import sources_digest

INF = np.inf
EPS_CYC = 1e-6      # outward margin of the pruning intervals; the exact test decides
# cons[] layout (built by constrained.py)
C_USE_LEN, C_R_IN, C_R_OUT, C_USE_PITCH, C_TH_LO, C_TH_HI, C_USE_YAW, C_PSI0, C_DPSI = range(9)
N_CONS = 9


@njit(nogil=True)
def inv3(A, out):
    """3x3 inverse by the adjugate; returns det (0 if singular)."""
    c00 = A[1, 1] * A[2, 2] - A[1, 2] * A[2, 1]
    c01 = A[1, 2] * A[2, 0] - A[1, 0] * A[2, 2]
    c02 = A[1, 0] * A[2, 1] - A[1, 1] * A[2, 0]
    det = A[0, 0] * c00 + A[0, 1] * c01 + A[0, 2] * c02
    if det == 0.0:
        return 0.0
    out[0, 0] = c00 / det
    out[1, 0] = c01 / det
    out[2, 0] = c02 / det
    out[0, 1] = (A[0, 2] * A[2, 1] - A[0, 1] * A[2, 2]) / det
    out[1, 1] = (A[0, 0] * A[2, 2] - A[0, 2] * A[2, 0]) / det
    out[2, 1] = (A[0, 1] * A[2, 0] - A[0, 0] * A[2, 1]) / det
    out[0, 2] = (A[0, 1] * A[1, 2] - A[0, 2] * A[1, 1]) / det
    out[1, 2] = (A[0, 2] * A[1, 0] - A[0, 0] * A[1, 2]) / det
    out[2, 2] = (A[0, 0] * A[1, 1] - A[0, 1] * A[1, 0]) / det
    return det


@njit(nogil=True)
def chol_lower(A, C):
    """A = C C^T (C lower); False if A is not positive definite."""
    n = A.shape[0]
    for j in range(n):
        s = A[j, j]
        for k in range(j):
            s -= C[j, k] * C[j, k]
        if not s > 0.0:
            return False
        C[j, j] = math.sqrt(s)
        for i in range(j + 1, n):
            t = A[i, j]
            for k in range(j):
                t -= C[i, k] * C[j, k]
            C[i, j] = t / C[j, j]
        for i in range(j):
            C[i, j] = 0.0
    return True


@njit(nogil=True)
def snap_down(x, lo1, hi1, lo2, hi2):
    """Largest admissible integer <= x in [lo1, hi1] U [lo2, hi2] (hi1 < lo2), or -inf."""
    if lo2 <= hi2 and x >= lo2:
        return min(x, hi2)
    if lo1 <= hi1 and x >= lo1:
        return min(x, hi1)
    return -INF


@njit(nogil=True)
def snap_up(x, lo1, hi1, lo2, hi2):
    """Smallest admissible integer >= x in [lo1, hi1] U [lo2, hi2] (hi1 < lo2), or +inf."""
    if lo1 <= hi1 and x <= hi1:
        return max(x, lo1)
    if lo2 <= hi2 and x <= hi2:
        return max(x, lo2)
    return INF


@njit(nogil=True)
def x_range(phi, rho_lo, rho_hi):
    """Integers x with rho = phi - x in [rho_lo, rho_hi] (widened by EPS_CYC)."""
    return np.ceil(phi - rho_hi - EPS_CYC), np.floor(phi - rho_lo + EPS_CYC)


@njit(nogil=True)
def triple_ok(r, cons):
    """The exact constraints on the primary baseline r (ENU, m): length, pitch, yaw window."""
    rr = math.sqrt(r[0] * r[0] + r[1] * r[1] + r[2] * r[2])
    if cons[C_USE_LEN] != 0.0 and (rr < cons[C_R_IN] or rr > cons[C_R_OUT]):
        return False
    if cons[C_USE_PITCH] != 0.0:
        if rr == 0.0:
            return False
        th = math.asin(max(-1.0, min(1.0, r[2] / rr)))                   # eq. (5)
        if th < cons[C_TH_LO] or th > cons[C_TH_HI]:
            return False
    if cons[C_USE_YAW] != 0.0:
        if r[0] == 0.0 and r[1] == 0.0:
            return False
        d = math.atan2(r[0], r[1]) - cons[C_PSI0]                        # yaw = atan2(r_e, r_n)
        d = math.atan2(math.sin(d), math.cos(d))
        if abs(d) > cons[C_DPSI]:
            return False
    return True


@njit(nogil=True)
def seed_store(a, G, phip, ahp, B, Hp, Qppi, cons, zr0, Kz, Lr, Dr, cand, s, st, max_nodes,
               work):
    """Without the length constraint the feasible primaries form an unbounded cone and the
    search needs a finite bound from the start: store the best completions of feasible triples
    along the float baseline's direction moved into the pitch / yaw windows, at growing radii.
    (Seeds are ordinary feasible vectors; the exact search that follows skips duplicates.)
    """
    m = s.shape[0]
    nr = zr0.shape[0]
    rf = B @ (phip - ahp)                       # the float baseline the primaries imply
    lf = math.sqrt(rf[0] ** 2 + rf[1] ** 2 + rf[2] ** 2)
    psi = math.atan2(rf[0], rf[1]) if lf > 0.0 else 0.0
    th = math.asin(max(-1.0, min(1.0, rf[2] / lf))) if lf > 0.0 else 0.0
    if cons[C_USE_PITCH] != 0.0:
        w = cons[C_TH_HI] - cons[C_TH_LO]
        th = min(max(th, cons[C_TH_LO] + 0.25 * w), cons[C_TH_HI] - 0.25 * w)
    if cons[C_USE_YAW] != 0.0:
        d = math.atan2(math.sin(psi - cons[C_PSI0]), math.cos(psi - cons[C_PSI0]))
        psi = cons[C_PSI0] + min(max(d, -0.75 * cons[C_DPSI]), 0.75 * cons[C_DPSI])
    u = np.array([math.cos(th) * math.sin(psi), math.cos(th) * math.cos(psi), math.sin(th)])
    R = max(lf, 0.01)
    xp = np.empty(3)
    rvec = np.empty(3)
    zin = np.empty(nr)
    empty = np.empty(0)
    for _ in range(120):
        if st[0] >= m or st[3]:
            return
        R *= 1.25
        for i in range(3):
            xp[i] = np.floor(phip[i] - R * (Hp[i, 0] * u[0] + Hp[i, 1] * u[1] + Hp[i, 2] * u[2]) + 0.5)
        for i in range(3):
            rvec[i] = B[i, 0] * (phip[0] - xp[0]) + B[i, 1] * (phip[1] - xp[1]) + B[i, 2] * (phip[2] - xp[2])
        if not triple_ok(rvec, cons):
            continue
        f = 0.0
        for i in range(3):
            for j in range(3):
                f += (ahp[i] - xp[i]) * Qppi[i, j] * (ahp[j] - xp[j])
        if nr == 0:
            store_insert(cand, s, st, empty, 0, xp, f)
            continue
        for j in range(nr):
            zin[j] = zr0[j] + Kz[j, 0] * xp[0] + Kz[j, 1] * xp[1] + Kz[j, 2] * xp[2]
        ils_search(zin, Lr, Dr, f, xp, cand, s, st, max_nodes, work)


@njit(nogil=True)
def _fail(code, F, s, rp_out, rl_out, n):
    """The kernel's return tuple for an input error (no triples)."""
    return (code, F, s, rp_out, rl_out, 0, 0, 0, np.full(0, INF), np.full(0, INF), np.zeros((0, n)),
            np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0), np.zeros((3, 3)))


@njit(nogil=True)
def back_transform(zrow, Zri, rest, p, r0, B, phi, Cw, Gw, Ni, yw, Frow, rp_row, rl_row):
    """A stored leaf (inner z values, then the three primaries) as DD integers ``Frow`` with the
    primary baseline ``rp_row`` (eq. 2) and the (weighted) LSQ baseline ``rl_row`` it implies."""
    n = Frow.shape[0]
    nr = rest.shape[0]
    for j in range(nr):
        acc = 0.0
        for i in range(nr):
            acc += Zri[i, j] * zrow[i]
        Frow[rest[j]] = acc
    for k2 in range(3):
        Frow[p[k2]] = zrow[nr + k2]
    for i in range(3):
        rp_row[i] = r0[i] - (B[i, 0] * Frow[p[0]] + B[i, 1] * Frow[p[1]] + B[i, 2] * Frow[p[2]])
    weighted = Cw.shape[0] == n
    for i in range(n):
        t = phi[i] - Frow[i]
        if weighted:
            for k2 in range(i):
                t -= Cw[i, k2] * yw[k2]
            t /= Cw[i, i]
        yw[i] = t
    g = Gw.T @ yw
    for i in range(3):
        rl_row[i] = Ni[i, 0] * g[0] + Ni[i, 1] * g[1] + Ni[i, 2] * g[2]


@njit(nogil=True)
def extended_lambda(a, Q, G, phi, p, cons, slabs, Cw, m, max_nodes, sym_rtol):
    """Extended LAMBDA. ``slabs`` (k, 5): rows (c_e, c_n, c_u, lo, hi) of linear bounds
    lo <= c^T r_p <= hi applied at the last primary; ``Cw`` lower Cholesky factor of the DD
    phase covariance for the LSQ baseline, or (0, 0) for unweighted.

    Returns (status, F (m, n), s (m,), r_p (m, 3), r_lsq (m, 3), found, nodes, primary nodes,
    and, when the length constraint collected the feasible triples (else empty): per triple the
    squared norms of its best and second-best completions (inf: not searched, budget), its best
    completion's DD integers (ntri, n) and the LSQ baselines of both (ntri, 3); the decorrelated conditional
    variances of the n-3 non-primaries (nr,) and the LSQ baseline covariance (3, 3) in the DD
    phase metric (m^2 when Cw is given)).
    """
    n = a.shape[0]
    F = np.zeros((m, n))
    s = np.full(m, INF)
    rp_out = np.zeros((m, 3))
    rl_out = np.zeros((m, 3))
    code = check_inputs(a, Q, sym_rtol)
    if code != ST_OK:
        return _fail(code, F, s, rp_out, rl_out, n)
    for i in range(n):
        if not np.isfinite(phi[i]):
            return _fail(ERR_NONFINITE, F, s, rp_out, rl_out, n)
        for j in range(3):
            if not np.isfinite(G[i, j]):
                return _fail(ERR_NONFINITE, F, s, rp_out, rl_out, n)
    nr = n - 3
    rest = np.empty(nr, dtype=np.int64)
    c = 0
    for i in range(n):
        if i != p[0] and i != p[1] and i != p[2]:
            rest[c] = i
            c += 1
    # primary geometry, eq. (2): r_p = B (phi_p - a_p), B = H_p^-1
    Hp = np.empty((3, 3))
    for k in range(3):
        for j in range(3):
            Hp[k, j] = G[p[k], j]
    B = np.empty((3, 3))
    det = inv3(Hp, B)
    rn = 1.0
    for k in range(3):
        rn *= math.sqrt(Hp[k, 0] ** 2 + Hp[k, 1] ** 2 + Hp[k, 2] ** 2)
    if not abs(det) > 1e-9 * rn:
        return _fail(ERR_DEGENERATE_PRIMARIES, F, s, rp_out, rl_out, n)
    phip = np.empty(3)
    ahp = np.empty(3)
    for k in range(3):
        phip[k] = phi[p[k]]
        ahp[k] = a[p[k]]
    r0 = B @ phip
    # ILS of the primaries (marginal Qpp), enumerated 2 -> 1 -> 0
    Qpp = np.empty((3, 3))
    for k in range(3):
        for j in range(3):
            Qpp[k, j] = Q[p[k], p[j]]
    Lp = np.empty((3, 3))
    Dp = np.empty(3)
    code = ltdl(Qpp, Lp, Dp, np.empty((3, 3)))
    if code != ST_OK:
        return _fail(code, F, s, rp_out, rl_out, n)
    Qppi = np.empty((3, 3))
    inv3(Qpp, Qppi)
    # the rest conditioned on the primaries, decorrelated once
    Kg = np.zeros((nr, 3))                       # Qrp Qpp^-1
    for i in range(nr):
        for j in range(3):
            acc = 0.0
            for k in range(3):
                acc += Q[rest[i], p[k]] * Qppi[k, j]
            Kg[i, j] = acc
    Qc = np.empty((nr, nr))
    for i in range(nr):
        for j in range(i + 1):
            acc = Q[rest[i], rest[j]]
            for k in range(3):
                acc -= Kg[i, k] * Q[p[k], rest[j]]
            Qc[i, j] = acc
            Qc[j, i] = acc
    Lr = np.empty((nr, nr))
    Dr = np.empty(nr)
    Zr = np.empty((nr, nr))
    Zri = np.empty((nr, nr))
    if nr > 0:
        code = ltdl(Qc, Lr, Dr, np.empty((nr, nr)))
        if code != ST_OK:
            return _fail(code, F, s, rp_out, rl_out, n)
        code = reduce_z(Lr, Dr, Zr, Zri)
        if code != ST_OK:
            return _fail(code, F, s, rp_out, rl_out, n)
    zr0 = np.zeros(nr)                           # Z^T (a_hat_r - K a_hat_p)
    Kz = np.zeros((nr, 3))                       # Z^T K
    for j in range(nr):
        acc = 0.0
        for i in range(nr):
            t = a[rest[i]]
            for k in range(3):
                t -= Kg[i, k] * ahp[k]
            acc += Zr[i, j] * t
            for k in range(3):
                Kz[j, k] += Zr[i, j] * Kg[i, k]
        zr0[j] = acc
    # shell, eq. (4): ||B rho||^2 = ||C^T rho||^2, C = chol(B^T B); s_k depends on rho_k..rho_2
    M = B.T @ B
    C = np.zeros((3, 3))
    chol_lower(M, C)
    use_len = cons[C_USE_LEN] != 0.0
    r_in = cons[C_R_IN]
    r_out = cons[C_R_OUT]
    ns = slabs.shape[0]
    sa = np.empty((ns, 3))                       # a_i = c^T B_{:,i}, eq. (8)
    for q in range(ns):
        for i in range(3):
            sa[q, i] = slabs[q, 0] * B[0, i] + slabs[q, 1] * B[1, i] + slabs[q, 2] * B[2, i]
    # m-best store: inner z values then (x_0, x_1, x_2)
    cand = np.zeros((m, n))
    st = np.zeros(4, dtype=np.int64)
    n_primary = 0
    xp = np.zeros(3)
    cen = np.zeros(3)
    dist = np.zeros(3)
    lo1 = np.zeros(3)
    hi1 = np.zeros(3)
    lo2 = np.zeros(3)
    hi2 = np.zeros(3)
    nl = np.zeros(3)
    nrp = np.zeros(3)
    rvec = np.empty(3)
    zin = np.empty(nr)
    work = np.empty(ils_work_size(nr))
    empty = np.empty(0)
    # With the length constraint the shell bounds the primaries, so every exactly feasible
    # triple is collected first (no ILS bound needed) and the inner searches then run best
    # candidates first: ordered by how well the other n-3 phases fit the triple's baseline
    # (sum of squared fractional residuals), so the global bound is tight early. Without it the
    # primary region is unbounded and the inner searches run as triples are found, bounded by
    # the shrinking ILS bound. Both are exact.
    collect = use_len
    if not use_len:
        seed_store(a, G, phip, ahp, B, Hp, Qppi, cons, zr0, Kz, Lr, Dr, cand, s, st, max_nodes,
                   work)
    cap = 64
    tri = np.empty((cap, 3))
    tri_f = np.empty(cap)
    ntri = 0
    k = 2
    descend = True
    while True:
        if descend:
            # conditional centre and admissible integers of primary k
            cen[k] = ahp[k]
            for j in range(k + 1, 3):
                cen[k] += (xp[j] - cen[j]) * Lp[j, k]
            lo1[k], hi1[k], lo2[k], hi2[k] = -INF, INF, 1.0, 0.0
            if k == 2:
                if use_len:
                    h = r_out / C[2, 2]
                    lo1[k], hi1[k] = x_range(phip[2], -h, h)
            elif k == 1:
                if use_len:
                    rho2 = phip[2] - xp[2]
                    h2 = r_out * r_out - (C[2, 2] * rho2) ** 2
                    h = math.sqrt(max(h2, 0.0))
                    lo1[k], hi1[k] = x_range(phip[1], (-h - C[2, 1] * rho2) / C[1, 1],
                                             (h - C[2, 1] * rho2) / C[1, 1])
            else:
                rho1 = phip[1] - xp[1]
                rho2 = phip[2] - xp[2]
                # slabs, eqs. (9), (12), (13): an interval of rho_0
                slo = -INF
                shi = INF
                for q in range(ns):
                    w = sa[q, 1] * rho1 + sa[q, 2] * rho2
                    a0 = sa[q, 0]
                    if abs(a0) > 1e-12 * (abs(sa[q, 1]) + abs(sa[q, 2]) + abs(a0)):
                        if a0 > 0.0:
                            slo = max(slo, (slabs[q, 3] - w) / a0)
                            shi = min(shi, (slabs[q, 4] - w) / a0)
                        else:
                            slo = max(slo, (slabs[q, 4] - w) / a0)
                            shi = min(shi, (slabs[q, 3] - w) / a0)
                    elif w < slabs[q, 3] - 1e-9 or w > slabs[q, 4] + 1e-9:
                        shi = -INF
                if use_len:
                    # the shell on rho_0: C00 rho_0 + u in +-[h_in, h_out], eq. (4)
                    u = C[1, 0] * rho1 + C[2, 0] * rho2
                    S = (C[1, 1] * rho1 + C[2, 1] * rho2) ** 2 + (C[2, 2] * rho2) ** 2
                    h_out = math.sqrt(max(r_out * r_out - S, 0.0))
                    h_in = math.sqrt(max(r_in * r_in - S, 0.0))
                    # x = phi - rho reverses the order: the upper rho interval gives range 1
                    ra = max((h_in - u) / C[0, 0], slo)
                    rb = min((h_out - u) / C[0, 0], shi)
                    lo1[k], hi1[k] = x_range(phip[0], ra, rb) if ra <= rb else (1.0, 0.0)
                    ra = max((-h_out - u) / C[0, 0], slo)
                    rb = min((-h_in - u) / C[0, 0], shi)
                    lo2[k], hi2[k] = x_range(phip[0], ra, rb) if ra <= rb else (1.0, 0.0)
                    if lo1[k] > hi1[k]:                             # only range 2
                        lo1[k], hi1[k], lo2[k], hi2[k] = lo2[k], hi2[k], 1.0, 0.0
                    elif lo2[k] <= hi2[k] and hi1[k] >= lo2[k]:    # overlapping: merge
                        hi1[k] = max(hi1[k], hi2[k])
                        lo2[k], hi2[k] = 1.0, 0.0
                elif slo <= shi:
                    lo1[k], hi1[k] = x_range(phip[0], slo, shi)
                else:
                    lo1[k], hi1[k] = 1.0, 0.0
            f = np.floor(cen[k])
            nl[k] = snap_down(f, lo1[k], hi1[k], lo2[k], hi2[k])
            nrp[k] = snap_up(f + 1.0, lo1[k], hi1[k], lo2[k], hi2[k])
            descend = False
        # next admissible integer of level k, closest to the centre first
        left_ok = nl[k] > -INF
        right_ok = nrp[k] < INF
        if left_ok and (not right_ok or cen[k] - nl[k] <= nrp[k] - cen[k]):
            x = nl[k]
            nl[k] = snap_down(x - 1.0, lo1[k], hi1[k], lo2[k], hi2[k])
        elif right_ok:
            x = nrp[k]
            nrp[k] = snap_up(x + 1.0, lo1[k], hi1[k], lo2[k], hi2[k])
        else:
            x = INF
        newdist = INF
        if x < INF:
            if st[2] >= max_nodes:
                st[3] = 1
                break
            st[2] += 1
            n_primary += 1
            newdist = dist[k] + (cen[k] - x) ** 2 / Dp[k]
        if not newdist < (INF if collect else store_bound(s, st)):
            if k == 2:
                break
            k += 1
            continue
        xp[k] = x
        if k > 0:
            k -= 1
            dist[k] = newdist
            descend = True
            continue
        for i in range(3):
            rvec[i] = r0[i] - (B[i, 0] * xp[0] + B[i, 1] * xp[1] + B[i, 2] * xp[2])
        if not triple_ok(rvec, cons):
            continue
        if collect:
            if ntri == cap:
                cap *= 2
                t2 = np.empty((cap, 3))
                t2[:ntri] = tri[:ntri]
                tri = t2
                f2 = np.empty(cap)
                f2[:ntri] = tri_f[:ntri]
                tri_f = f2
            tri[ntri] = xp
            tri_f[ntri] = newdist
            ntri += 1
            continue
        if nr == 0:
            store_insert(cand, s, st, empty, 0, xp, newdist)
            continue
        for j in range(nr):
            zin[j] = zr0[j] + Kz[j, 0] * xp[0] + Kz[j, 1] * xp[1] + Kz[j, 2] * xp[2]
        ils_search(zin, Lr, Dr, newdist, xp, cand, s, st, max_nodes, work)
        if st[3]:
            break
    # Every exactly feasible triple gets its own (unpruned) search of the other n-3 ambiguities:
    # its best and second-best completions (the posterior failure probability of the chosen
    # vector needs every triple's best, core.gnss.fail_prob), all of them offered to the global
    # m-best store, so the m best overall stay exact. Order: best-fitting triples first.
    ntri_out = ntri if collect else 0
    tri_s1 = np.full(ntri_out, INF)
    tri_s2 = np.full(ntri_out, INF)
    tri_z = np.zeros((ntri_out, n))
    tri_z2 = np.zeros((ntri_out, n))
    if collect and not st[3]:
        score = np.empty(ntri)
        for t in range(ntri):
            for i in range(3):
                rvec[i] = r0[i] - (B[i, 0] * tri[t, 0] + B[i, 1] * tri[t, 1] + B[i, 2] * tri[t, 2])
            acc = 0.0
            for j in range(nr):
                v = phi[rest[j]] - (G[rest[j], 0] * rvec[0] + G[rest[j], 1] * rvec[1]
                                    + G[rest[j], 2] * rvec[2])
                v -= np.floor(v + 0.5)
                acc += v * v
            score[t] = acc
        order = np.argsort(score)
        loc = np.zeros((m, n))
        locs = np.full(m, INF)
        lst = np.zeros(4, dtype=np.int64)
        for q in range(ntri):
            t = order[q]
            for i in range(3):
                xp[i] = tri[t, i]
            lst[0] = 0
            lst[1] = 0
            lst[2] = st[2]
            lst[3] = 0
            for i in range(m):
                locs[i] = INF
            if nr == 0:
                store_insert(loc, locs, lst, empty, 0, xp, tri_f[t])
            else:
                for j in range(nr):
                    zin[j] = zr0[j] + Kz[j, 0] * xp[0] + Kz[j, 1] * xp[1] + Kz[j, 2] * xp[2]
                ils_search(zin, Lr, Dr, tri_f[t], xp, loc, locs, lst, max_nodes, work)
            st[2] = lst[2]
            if lst[3]:
                st[3] = 1
                break
            sort_store(loc, locs, lst)
            tri_s1[t] = locs[0]
            if lst[0] > 1:
                tri_s2[t] = locs[1]
                for i in range(n):
                    tri_z2[t, i] = loc[1, i]
            for i in range(n):
                tri_z[t, i] = loc[0, i]
            for r in range(lst[0]):
                if locs[r] < store_bound(s, st):            # store_insert replaces the worst
                    store_insert(cand, s, st, loc[r], n, empty, locs[r])
    sort_store(cand, s, st)
    found = st[0]
    # back-transformation and the baselines each candidate implies
    Gw = np.empty((n, 3))
    yw = np.empty(n)
    weighted = Cw.shape[0] == n
    for j in range(3):
        for i in range(n):
            t = G[i, j]
            if weighted:
                for k2 in range(i):
                    t -= Cw[i, k2] * Gw[k2, j]
                t /= Cw[i, i]
            Gw[i, j] = t
    Nn = Gw.T @ Gw
    Ni = np.empty((3, 3))
    inv3(Nn, Ni)
    for c in range(found):
        back_transform(cand[c], Zri, rest, p, r0, B, phi, Cw, Gw, Ni, yw, F[c], rp_out[c], rl_out[c])
    tri_F = np.zeros((ntri_out, n))
    tri_rl = np.zeros((ntri_out, 3))
    tri_rl2 = np.zeros((ntri_out, 3))
    rp_tmp = np.zeros(3)
    f_tmp = np.zeros(n)
    for t in range(ntri_out):
        if tri_s1[t] < INF:
            back_transform(tri_z[t], Zri, rest, p, r0, B, phi, Cw, Gw, Ni, yw, tri_F[t], rp_tmp, tri_rl[t])
        if tri_s2[t] < INF:
            back_transform(tri_z2[t], Zri, rest, p, r0, B, phi, Cw, Gw, Ni, yw, f_tmp, rp_tmp, tri_rl2[t])
    if st[3]:
        status = ST_BUDGET
    elif found == 0:
        status = ST_NONE
    else:
        status = ST_OK
    return (status, F, s, rp_out, rl_out, found, st[2], n_primary, tri_s1, tri_s2, tri_F, tri_rl,
            tri_rl2, Dr.copy(), Ni)


KERNEL_MODULES = (_kernels, sys.modules[__name__])
SOURCES_DIGEST = sources_digest(KERNEL_MODULES)


def _entry_point(digest: str):
    # `digest` is referenced in the body so that it is in the function's closure (and so in
    # numba's cache key); it compiles to nothing.

    @njit(nogil=True, cache=True)
    def constrained_kernel(a, Q, G, phi, p, cons, slabs, Cw, m, max_nodes, sym_rtol):
        """The Extended LAMBDA (:func:`extended_lambda`), cached."""
        digest
        return extended_lambda(a, Q, G, phi, p, cons, slabs, Cw, m, max_nodes, sym_rtol)

    return constrained_kernel


constrained_kernel = _entry_point(SOURCES_DIGEST)
