r"""Extended LAMBDA: ILS with baseline-length, pitch and yaw constraints inside the search.

Model (paper eq. 1 and eq. 24): DD phases ``phi = G r + a`` in cycles, ``G`` (n, 3) with rows
``(e_i - e_M)^T / lambda`` (cycles per metre, ENU), ``r`` the ENU baseline in metres and ``a``
the DD integer ambiguities. Three primary measurements ``p`` (chosen by the caller, lowest DOP)
fix the baseline an integer vector implies, eq. (2)::

    r_p(a) = H_p^-1 (phi_p - a_p),      H_p = G[p, :]

The search returns the m integer vectors with the smallest ``(a_hat - a)^T Q^-1 (a_hat - a)``
among those whose ``r_p`` satisfies every *active* constraint exactly:

* length: ``l - dl <= |r_p| <= l + dl`` (eqs. 3, 4);
* pitch:  ``theta0 - dtheta <= asin(r_u / |r_p|) <= theta0 + dtheta`` (eq. 5), the window
  clipped to [-90 deg, 90 deg];
* yaw:    ``|wrap(atan2(r_e, r_n) - psi0)| <= dpsi`` (DESIGN.md: yaw = atan2(r_e, r_n)).

The paper's inequalities are used as *pruning bounds* (relaxations that never exclude a
feasible vector); each complete primary triple is then tested exactly, so the result equals a
brute-force enumeration filtered by the three windows above (tests/test_ambiguity_constrained).

Pruning, in the order the three primaries are enumerated (index 2, then 1, then 0):

* eq. (4): ``||B rho||^2`` with ``B = H_p^-1`` and ``rho = phi_p - a_p`` is written as
  ``s_0^2 + s_1^2 + s_2^2`` with ``s = C^T rho``, ``C`` the lower Cholesky factor of
  ``H_p^-T H_p^-1``; ``s_2`` depends on ``rho_2`` only, ``s_1`` on ``rho_1, rho_2``. Partial
  sums bound ``rho_2`` and ``rho_1`` by the outer radius; at ``rho_0`` the shell gives two
  intervals ``|s_0| in [sqrt(R_in^2 - S), sqrt(R_out^2 - S)]``.
* eqs. (6)-(10): pitch slab ``u_lo <= e_up^T r <= u_hi`` with ``u_lo = R_1 sin(theta_lo)``,
  ``u_hi = R_2 sin(theta_hi)`` and R_1, R_2 the radii of eq. (10). (The paper's eq. (9) puts
  absolute values on both ends; without them the slab is the tight one for windows that do not
  contain 0 and the same otherwise.) With ``a_i = e^T B[:, i]`` (eq. 8) the slab is an interval
  of ``rho_0`` given ``rho_1, rho_2`` (eq. 9, both signs of a_0).
* eqs. (11)-(13), yaw. The paper writes the unit vector of eq. (11) as
  ``(sin psi0, cos psi0, 0)``. In our ENU ordering (east, north, up) with yaw clockwise from
  north, the horizontal direction of a baseline with yaw psi is ``u(psi) = (sin psi, cos psi, 0)``
  (psi = 0: north (0, 1, 0); psi = 90 deg: east (1, 0, 0)), so the paper's vector is, for us, the
  *along*-baseline direction ``e_x``, not the body-y direction. Body y (right of x, z down) is
  ``u(psi0 + 90 deg) = (cos psi0, -sin psi0, 0) = e_perp``; check: psi0 = 0 gives east, the
  right-hand side when facing north. For a horizontal direction u(psi),
  ``e_perp^T u(psi) = cos psi0 sin psi - sin psi0 cos psi = sin(psi - psi0)`` and
  ``e_x^T u(psi) = cos(psi - psi0)``. Hence a baseline within +-dpsi of psi0 satisfies
  eq. (12) ``|e_perp^T r| <= |r| sin(dpsi) <= (l + dl) sin(dpsi)`` and the mirror rejection
  eq. (13) ``e_x^T r >= 0`` (valid for dpsi <= 90 deg; the slab needs dpsi < 90 deg and the
  length constraint for its radius). Both are intervals of ``rho_0`` exactly like the pitch.

Search structure (exact): ``||a_hat - a||^2_Q = ||a_hat_p - a_p||^2_Qpp
+ ||a_hat_r|p - a_r||^2_Qr|p``. The primaries are enumerated undecorrelated (the constraints
bind them) in Schnorr-Euchner order of their conditional ILS terms, within the bounds above;
each exactly feasible triple opens an MLAMBDA search of the other n - 3 ambiguities on the
Z-decorrelated conditional covariance ``Qr|p`` (decorrelated once per call: it does not depend
on a_p; only its centre does). All leaves go into one m-best store whose bound shrinks for the
whole tree, so a triple is abandoned as soon as its primary term alone exceeds the bound.

Visited nodes are counted (one per evaluated (level, integer)); the search stops at
``max_nodes`` and reports :attr:`SearchStatus.BUDGET` with the best candidates found so far.

The squared norms returned are plain ILS norms, but of the best *feasible* vectors: the
second-best feasible vector is usually much farther than the unconstrained second best, so a
ratio test on these norms is not on the plain-ILS scale (docs/ambiguity.md gives the
acceptance rule measured for this).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum

import numpy as np

from core.gnss.ambiguity import _kernels as K
from core.gnss.ambiguity import _kernels_constrained as KC
from core.gnss.ambiguity.lambda_ils import (DEFAULT_MAX_NODES, SYM_RTOL, AmbiguityInputError,
                                       as_problem, raise_for_code)


class SearchStatus(IntEnum):
    OK = 0        # search complete; candidates are the best feasible ones
    BUDGET = 1    # node budget exhausted; candidates are the best found so far (maybe none)
    NONE = 2      # search complete; no integer vector satisfies the constraints


@dataclass(frozen=True)
class ConstrainedResult:
    candidates: np.ndarray          # (k, n) int64, best first, k <= m feasible vectors found
    sqnorm: np.ndarray              # (k,) (a_hat - a)^T Q^-1 (a_hat - a)
    baseline_primary_m: np.ndarray  # (k, 3) ENU r_p of eq. (2) from the three primaries
    baseline_lsq_m: np.ndarray      # (k, 3) ENU least-squares baseline from all n DD phases
    nodes: int                      # visited search nodes (all levels)
    status: SearchStatus
    nodes_primary: int = 0          # of which on the three primary levels
    triples: TripleSet | None = None   # every feasible primary triple (length constraint active)


@dataclass(frozen=True)
class TripleSet:
    """Every exactly feasible primary triple of a length-constrained search with its own best
    completion (the data ``core.gnss.fail_prob`` needs for the posterior failure probability).

    With the length constraint the feasible triples are finite and each gets an unpruned search
    of the other n - 3 ambiguities; a triple whose completion was not searched (node budget) has
    ``sqnorm = inf``."""

    sqnorm: np.ndarray              # (t,) squared norm of each triple's best completion
    sqnorm_second: np.ndarray       # (t,) of its second best (inf: none)
    candidates: np.ndarray          # (t, n) int64 the best completion's DD integers
    baseline_lsq_m: np.ndarray      # (t, 3) ENU LSQ baseline of that completion
    baseline_lsq_second_m: np.ndarray   # (t, 3) of the second best completion
    inner_variances: np.ndarray     # (n - 3,) decorrelated conditional variances of the completions
    cov_lsq_m2: np.ndarray          # (3, 3) covariance of the LSQ baseline (m^2; DD phase weights)


def _window(value, tol, name_value: str, name_tol: str, tol_max: float):
    if (value is None) != (tol is None):
        raise AmbiguityInputError(f"{name_value} and {name_tol} must be given together")
    if value is None:
        return None
    value, tol = float(value), float(tol)
    if not (math.isfinite(value) and math.isfinite(tol) and 0.0 < tol <= tol_max):
        raise AmbiguityInputError(f"{name_value} must be finite and 0 < {name_tol} <= {tol_max:g}")
    return value, tol


def constraint_vector(length=None, pitch=None, yaw=None) -> tuple[np.ndarray, np.ndarray]:
    """The kernel's constraint parameters and pruning slabs from (value, tolerance) pairs."""
    cons = np.zeros(KC.N_CONS)
    slabs = []
    r_in, r_out = 0.0, math.inf
    if length is not None:
        l_m, dl_m = length
        if not l_m > 0.0:
            raise AmbiguityInputError("length_m must be > 0")
        r_in, r_out = max(l_m - dl_m, 0.0), l_m + dl_m
        cons[KC.C_USE_LEN], cons[KC.C_R_IN], cons[KC.C_R_OUT] = 1.0, r_in, r_out
    if pitch is not None:
        th0, dth = pitch
        th_lo, th_hi = max(th0 - dth, -math.pi / 2), min(th0 + dth, math.pi / 2)
        if th_lo > th_hi:
            raise AmbiguityInputError("the pitch window lies outside [-90 deg, 90 deg]")
        if th_lo > -math.pi / 2 or th_hi < math.pi / 2:
            cons[KC.C_USE_PITCH], cons[KC.C_TH_LO], cons[KC.C_TH_HI] = 1.0, th_lo, th_hi
            # eq. (10): the radius that makes each end of the slab loosest
            s_lo, s_hi = math.sin(th_lo), math.sin(th_hi)
            u_lo = s_lo * (r_out if s_lo < 0.0 else r_in)
            u_hi = s_hi * (r_in if s_hi < 0.0 else r_out)
            if math.isnan(u_lo):
                u_lo = -math.inf
            if math.isnan(u_hi):
                u_hi = math.inf
            if math.isfinite(u_lo) or math.isfinite(u_hi):
                slabs.append((0.0, 0.0, 1.0, u_lo, u_hi))                 # eqs. (6)-(9)
    if yaw is not None:
        psi0, dpsi = yaw
        if dpsi < math.pi:
            cons[KC.C_USE_YAW], cons[KC.C_PSI0], cons[KC.C_DPSI] = 1.0, psi0, dpsi
            e_x = (math.sin(psi0), math.cos(psi0), 0.0)                   # along, eq. (11)
            e_perp = (math.cos(psi0), -math.sin(psi0), 0.0)               # body y (see above)
            if dpsi < math.pi / 2 and length is not None:
                h = r_out * math.sin(dpsi)
                slabs.append((*e_perp, -h, h))                            # eq. (12)
            if dpsi <= math.pi / 2:
                slabs.append((*e_x, 0.0, math.inf))                       # eq. (13)
    return cons, np.array(slabs, dtype=np.float64).reshape(-1, 5)


def constrained_search(a_hat, Q, G_cyc_per_m, phi_dd_cyc, primary, *,
                       length_m=None, dlength_m=None, pitch_rad=None, dpitch_rad=None,
                       yaw_rad=None, dyaw_rad=None, m: int = 2,
                       max_nodes: int = DEFAULT_MAX_NODES,
                       dd_phase_cov_cyc2=None) -> ConstrainedResult:
    """The m best integer vectors whose primary baseline satisfies the active constraints.

    ``a_hat`` (n,) float DD ambiguities and ``Q`` (n, n) their covariance (cycles, cycles^2);
    ``G_cyc_per_m`` (n, 3) DD geometry rows (e_i - e_M)^T / lambda in ENU; ``phi_dd_cyc`` (n,)
    measured DD phases; ``primary`` three distinct indices into 0..n-1 (``primary[2]`` is
    enumerated first, ``primary[0]`` last). A constraint is active when its value and
    tolerance are given: ``length_m +- dlength_m``, ``pitch_rad +- dpitch_rad``,
    ``yaw_rad +- dyaw_rad`` (radians). ``dd_phase_cov_cyc2`` (n, n) weights the LSQ baseline
    (unweighted if None). With no constraint active this is plain LAMBDA.
    """
    a, q = as_problem(a_hat, Q, m, max_nodes)
    n = a.shape[0]
    if n < 3:
        raise AmbiguityInputError(f"the constrained search needs n >= 3 DD ambiguities, got {n}")
    G = np.ascontiguousarray(G_cyc_per_m, dtype=np.float64)
    phi = np.ascontiguousarray(phi_dd_cyc, dtype=np.float64)
    if G.shape != (n, 3):
        raise AmbiguityInputError(f"G must have shape ({n}, 3), got {G.shape}")
    if phi.shape != (n,):
        raise AmbiguityInputError(f"phi_dd must have shape ({n},), got {phi.shape}")
    p = np.asarray(primary)
    if (p.shape != (3,) or not np.issubdtype(p.dtype, np.integer) or len(set(p.tolist())) != 3
            or p.min() < 0 or p.max() >= n):
        raise AmbiguityInputError(f"primary must be 3 distinct indices in 0..{n - 1}, got {primary!r}")
    p = p.astype(np.int64)
    length = _window(length_m, dlength_m, "length_m", "dlength_m", math.inf)
    pitch = _window(pitch_rad, dpitch_rad, "pitch_rad", "dpitch_rad", math.pi)
    yaw = _window(yaw_rad, dyaw_rad, "yaw_rad", "dyaw_rad", math.pi)
    cons, slabs = constraint_vector(length, pitch, yaw)
    if dd_phase_cov_cyc2 is None:
        Cw = np.zeros((0, 0))
    else:
        W = np.asarray(dd_phase_cov_cyc2, dtype=np.float64)
        if W.shape != (n, n) or not np.all(np.isfinite(W)):
            raise AmbiguityInputError(f"dd_phase_cov_cyc2 must be a finite ({n}, {n}) matrix")
        try:
            Cw = np.ascontiguousarray(np.linalg.cholesky(0.5 * (W + W.T)))
        except np.linalg.LinAlgError:
            raise AmbiguityInputError("dd_phase_cov_cyc2 must be positive definite") from None
    if not (cons[KC.C_USE_LEN] or cons[KC.C_USE_PITCH] or cons[KC.C_USE_YAW]):
        # plain LAMBDA (fully decorrelated) is the fast exact answer; baselines added after
        if not (np.all(np.isfinite(G)) and np.all(np.isfinite(phi))):
            raise_for_code(K.ERR_NONFINITE)
        Hp = G[p]
        if not abs(np.linalg.det(Hp)) > 1e-9 * np.prod(np.linalg.norm(Hp, axis=1)):
            raise_for_code(K.ERR_DEGENERATE_PRIMARIES)
        code, F, s, nodes = K.lambda_kernel(a, q, int(m), int(max_nodes), SYM_RTOL)
        raise_for_code(code)
        found = int(np.sum(np.isfinite(s)))
        rp, rl = _baselines(G, phi, p, F[:found].astype(np.float64), Cw)
        status = SearchStatus.BUDGET if code == K.ST_BUDGET else SearchStatus.OK
        return ConstrainedResult(F[:found], s[:found], rp, rl, int(nodes), status)
    code, F, s, rp, rl, found, nodes, nodes_p, t1, t2, tF, trl, trl2, d_in, n_inv = KC.constrained_kernel(
        a, q, G, phi, p, cons, slabs, Cw, int(m), int(max_nodes), SYM_RTOL)
    raise_for_code(code)
    triples = None
    if cons[KC.C_USE_LEN]:
        triples = TripleSet(t1, t2, np.rint(tF).astype(np.int64), trl, trl2, d_in, n_inv)
    return ConstrainedResult(np.rint(F[:found]).astype(np.int64), s[:found], rp[:found],
                             rl[:found], int(nodes), SearchStatus(code), int(nodes_p), triples)


def _baselines(G, phi, p, F, Cw):
    """r_p (eq. 2) and the (weighted) LSQ baseline for each row of F."""
    B = np.linalg.inv(G[p])
    rp = (phi[p] - F[:, p]) @ B.T
    y = phi - F
    if Cw.shape[0]:
        Gw = np.linalg.solve(Cw, G)
        y = np.linalg.solve(Cw, y.T).T
    else:
        Gw = G
    rl = np.linalg.lstsq(Gw, y.T, rcond=None)[0].T
    return rp, rl
