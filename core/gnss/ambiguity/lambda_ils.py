"""LAMBDA integer least squares (unconstrained) and the ratio test.

:func:`lambda_search` returns the same candidates as RTKLIB's ``lambda()`` and cssrlib's
``mlambda`` (LtDL factorisation, Z-transform by integer Gauss transformations and
permutations, MLAMBDA shrinking-ellipsoid search, back-transformation); the tests check this
on RTKLIB's unit-test vectors, the TU Delft LAMBDA toolbox examples and random / GNSS-shaped
covariances. :func:`ils_search` is the same search reporting visited nodes and the status.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from core.gnss.ambiguity import _kernels as K

DEFAULT_MAX_NODES = 1_000_000
# |Q_ij - Q_ji| allowed, relative to sqrt(Q_ii Q_jj): filter covariances are symmetric only
# to rounding; anything larger is a caller's bug.
SYM_RTOL = 1e-8
M_MAX = 1000


class AmbiguityInputError(ValueError):
    """The float solution or covariance cannot be searched (shape, NaN, asymmetric, not PD...)."""


class SearchBudgetExhausted(RuntimeError):
    """The search visited ``max_nodes`` nodes without completing; ``best`` holds what it had."""

    def __init__(self, nodes: int, candidates: np.ndarray, sqnorm: np.ndarray):
        super().__init__(f"integer search stopped after {nodes} nodes (node budget exhausted)")
        self.nodes = nodes
        self.candidates = candidates
        self.sqnorm = sqnorm


_ERRORS = {
    K.ERR_NONFINITE: "a_hat and Q must be finite (|a_hat| < 2**40 cycles)",
    K.ERR_ASYMMETRIC: f"Q must be symmetric (|Q_ij - Q_ji| <= {SYM_RTOL:g} sqrt(Q_ii Q_jj))",
    K.ERR_NOT_PD: "Q must be positive definite",
    K.ERR_ILL_CONDITIONED: "Q is too ill-conditioned to decorrelate exactly",
    K.ERR_DEGENERATE_PRIMARIES: "the three primary DD geometry rows are (nearly) linearly dependent",
}


def raise_for_code(code: int) -> None:
    if code < 0:
        raise AmbiguityInputError(_ERRORS.get(code, f"invalid input (code {code})"))


def _is_f64c(x) -> bool:
    return type(x) is np.ndarray and x.dtype == np.float64 and x.flags.c_contiguous


def as_problem(a_hat, Q, m: int, max_nodes: int) -> tuple[np.ndarray, np.ndarray]:
    """Float64 C-contiguous copies of ``a_hat`` (n,) and ``Q`` (n, n), shapes checked."""
    a = a_hat if _is_f64c(a_hat) else np.ascontiguousarray(a_hat, dtype=np.float64)
    q = Q if _is_f64c(Q) else np.ascontiguousarray(Q, dtype=np.float64)
    if a.ndim != 1 or a.shape[0] == 0:
        raise AmbiguityInputError(f"a_hat must be a non-empty vector, got shape {a.shape}")
    n = a.shape[0]
    if q.shape != (n, n):
        raise AmbiguityInputError(f"Q must have shape ({n}, {n}), got {q.shape}")
    if not (type(m) is int or isinstance(m, np.integer)) or not 1 <= m <= M_MAX:
        raise AmbiguityInputError(f"m must be an integer in 1..{M_MAX}, got {m!r}")
    if not (type(max_nodes) is int or isinstance(max_nodes, np.integer)) or max_nodes < 1:
        raise AmbiguityInputError(f"max_nodes must be a positive integer, got {max_nodes!r}")
    return a, q


@dataclass(frozen=True)
class IlsResult:
    candidates: np.ndarray      # (m, n) int64, best first
    sqnorm: np.ndarray          # (m,) (a_hat - z)^T Q^-1 (a_hat - z)
    nodes: int                  # visited search nodes
    exhausted: bool             # node budget hit: candidates are the best found so far


def ils_search(a_hat, Q, m: int = 2, max_nodes: int = DEFAULT_MAX_NODES) -> IlsResult:
    """LAMBDA search reporting nodes and budget exhaustion instead of raising on it.

    Rows not found before the budget ran out have ``sqnorm = inf`` (their integers are 0).
    """
    a, q = as_problem(a_hat, Q, m, max_nodes)
    code, F, s, nodes = K.lambda_kernel(a, q, int(m), int(max_nodes), SYM_RTOL)
    raise_for_code(code)
    return IlsResult(F, s, int(nodes), code == K.ST_BUDGET)


def lambda_search(a_hat, Q, m: int = 2, max_nodes: int = DEFAULT_MAX_NODES):
    """The m best integer vectors in the metric of Q: ``(candidates (m, n) int64, sqnorm (m,))``.

    ``sqnorm[i] = (a_hat - candidates[i])^T Q^-1 (a_hat - candidates[i])``, ascending.
    Raises :class:`AmbiguityInputError` for a wrongly shaped, non-finite, asymmetric or not
    positive definite Q (or n = 0), and :class:`SearchBudgetExhausted` if the search needs
    more than ``max_nodes`` nodes.
    """
    a, q = as_problem(a_hat, Q, m, max_nodes)
    code, F, s, nodes = K.lambda_kernel(a, q, int(m), int(max_nodes), SYM_RTOL)
    if code != K.ST_OK:
        raise_for_code(code)
        raise SearchBudgetExhausted(int(nodes), F, s)
    return F, s


def ratio_test(sqnorm, threshold: float = 3.0) -> tuple[float, bool]:
    """Ratio ``sqnorm[1] / sqnorm[0]`` and whether it reaches ``threshold`` (RTKLIB convention).

    ``inf`` when the best squared norm is 0 or only one candidate exists. The threshold is on
    the plain-ILS scale; for constrained searches see docs/ambiguity.md (acceptance rule).
    """
    s = np.asarray(sqnorm, dtype=np.float64)
    if s.ndim != 1 or s.shape[0] == 0 or not np.all(np.isfinite(s[:2])) or np.any(s[:2] < 0):
        raise AmbiguityInputError("sqnorm must be a non-empty vector of finite values >= 0")
    if not threshold >= 1.0:
        raise AmbiguityInputError(f"threshold must be >= 1, got {threshold!r}")
    if s.shape[0] < 2 or s[0] <= 0.0:
        return float("inf"), True
    ratio = float(s[1] / s[0])
    return ratio, ratio >= threshold
