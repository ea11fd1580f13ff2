"""Integer ambiguity resolution: LAMBDA and the Extended LAMBDA (paper eqs. 1-13).

* :func:`lambda_search` / :func:`ils_search` -- plain LAMBDA (as RTKLIB ``lambda()``);
* :func:`constrained_search` -- the Extended LAMBDA with length, pitch and yaw constraints;
* :func:`ratio_test`;
* :func:`warm_up` -- compile and run every kernel on tiny problems (call before "ready").
"""

from core.gnss.ambiguity.constrained import ConstrainedResult, SearchStatus, TripleSet, constrained_search
from core.gnss.ambiguity.params import AmbiguityParams
from core.gnss.ambiguity.lambda_ils import (AmbiguityInputError, IlsResult, SearchBudgetExhausted,
                                            ils_search, lambda_search, ratio_test)
from core.gnss.ambiguity.warmup import warm_up

__all__ = [
    "AmbiguityInputError",
    "AmbiguityParams",
    "ConstrainedResult",
    "IlsResult",
    "SearchBudgetExhausted",
    "SearchStatus",
    "TripleSet",
    "constrained_search",
    "ils_search",
    "lambda_search",
    "ratio_test",
    "warm_up",
]
