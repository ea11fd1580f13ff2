"""The compiled entry points of the attitude filter: what :class:`AttitudeFilter` calls.

Why a module of its own: numba's on-disk cache (``cache=True``) is keyed on the source file of
the cached function only. A kernel that calls kernels of other modules has their machine code
inside its own cache entry, so after a change to, say, the magnetometer module it would load the
old code (numba documents this: "Cache invalidation fails to recognize changes in functions
defined in a different file"). Therefore:

* only the functions below are cached; every other kernel of the package is a plain ``@njit``
  that is compiled as part of them;
* each entry point closes over :data:`SOURCES_DIGEST`, a SHA-256 of every module the kernels
  are built from (:data:`KERNEL_MODULES`). numba hashes a cached function's closure variables
  into its cache key, so any change to any of those files compiles the entry points afresh and
  an unchanged tree loads them from the cache.

The wrappers only forward their arguments; the compiled code is that of the wrapped functions.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

from numba import njit

from core import rotation
from core.attitude import (aid_accelerometer, aid_gnss, aid_magnetometer, aid_zero_rate, history,
                           layout, params, propagation, record, step, update)
from core.attitude.history import fuse_delayed, run_samples, step_sample
from core.attitude.record import write_output
from core.attitude.update import init_cov

KERNEL_MODULES = (layout, params, record, update, propagation, aid_accelerometer, aid_magnetometer,
                  aid_zero_rate, aid_gnss, step, history, rotation)


def sources_digest(modules) -> str:
    """SHA-256 over the source files of ``modules``, in order."""
    h = hashlib.sha256()
    for module in modules:
        h.update(Path(module.__file__).read_bytes())
    return h.hexdigest()


SOURCES_DIGEST = sources_digest(KERNEL_MODULES)


def _entry_points(digest: str):
    # `digest` is referenced in every body so that it is in the function's closure (and so in
    # numba's cache key); it compiles to nothing.

    @njit(cache=True)
    def step_kernel(st, mx, xi, pr, hf, hi, g, f, m, t, of, oi) -> int:
        """One gyro sample (core.attitude.history.step_sample)."""
        digest
        return step_sample(st, mx, xi, pr, hf, hi, g, f, m, t, of, oi)

    @njit(cache=True)
    def run_kernel(st, mx, xi, pr, hf, hi, T, G, A, M, of, oi) -> int:
        """A batch of samples (core.attitude.history.run_samples)."""
        digest
        return run_samples(st, mx, xi, pr, hf, hi, T, G, A, M, of, oi)

    @njit(cache=True)
    def fuse_kernel(st, mx, xi, pr, hf, hi, t_meas, kind, z) -> int:
        """A late yaw/pitch measurement (core.attitude.history.fuse_delayed)."""
        digest
        return fuse_delayed(st, mx, xi, pr, hf, hi, t_meas, kind, z)

    @njit(cache=True)
    def output_kernel(st, mx, xi, pr, of, oi):
        """The output record of the current state (core.attitude.record.write_output)."""
        digest
        write_output(st, mx, xi, pr, of, oi)

    @njit(cache=True)
    def init_cov_kernel(st, mx, pr, yaw, tilt_var, yaw_var):
        """The initial covariance (core.attitude.update.init_cov)."""
        digest
        init_cov(st, mx, pr, yaw, tilt_var, yaw_var)

    return step_kernel, run_kernel, fuse_kernel, output_kernel, init_cov_kernel


step_kernel, run_kernel, fuse_kernel, output_kernel, init_cov_kernel = _entry_points(SOURCES_DIGEST)
