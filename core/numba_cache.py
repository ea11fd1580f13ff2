"""numba's on-disk cache (``cache=True``) for kernels compiled from more than one module.

numba keys a cached function on its own source file only: a cached kernel that calls ``@njit``
functions of other modules holds their machine code in its own cache entry, and after one of
those modules is edited it loads the old code ("Cache invalidation fails to recognize changes in
functions defined in a different file", numba's notes on caching). The remedy, wherever a
cached kernel calls into another file (``core.attitude.kernels``,
``core.gnss.ambiguity._kernels_constrained``):

* the module lists the modules its cached kernels are compiled from in ``KERNEL_MODULES``;
* its cached entry points are made in a factory function and name :func:`sources_digest` of
  those modules in their body, so the digest is a closure variable; numba hashes closure
  variables into the cache key, so any change to any of those files compiles the entry points
  afresh and an unchanged tree loads them from the cache;
* every other ``@njit`` function they reach is either not cached, or cached and calling nothing
  outside its own file (then numba's own key is right for it).

``tests/test_numba_cache.py`` checks every cached kernel of the project for this and that the
premise holds on the installed numba.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

__all__ = ["sources_digest"]


def sources_digest(modules) -> str:
    """SHA-256 over the source files of ``modules``, in order."""
    h = hashlib.sha256()
    for module in modules:
        h.update(Path(module.__file__).read_bytes())
    return h.hexdigest()
