"""The compiled entry points of the attitude filter: what :class:`AttitudeFilter` calls.

Why a module of its own: numba's on-disk cache is keyed on the cached function's own source
file only, and these kernels are compiled from a dozen modules (``core.numba_cache``). So:

* only the functions below are cached; every other kernel of the package is a plain ``@njit``
  that is compiled as part of them;
* each entry point closes over :data:`SOURCES_DIGEST`, the ``core.numba_cache.sources_digest``
  of every module the kernels are built from (:data:`KERNEL_MODULES`), so a change to any of
  those files compiles them afresh and an unchanged tree loads them from the cache.

The wrappers only forward their arguments; the compiled code is that of the wrapped functions.
"""

from __future__ import annotations

from numba import njit

from core import rotation
from core.attitude import (aid_accelerometer, aid_gnss, aid_magnetometer, aid_zero_rate, history,
                           layout, params, propagation, record, step, update)
from core.attitude.history import fuse_delayed, run_samples, step_sample
from core.attitude.record import write_output
from core.attitude.update import init_cov
from core.numba_cache import sources_digest

KERNEL_MODULES = (layout, params, record, update, propagation, aid_accelerometer, aid_magnetometer,
                  aid_zero_rate, aid_gnss, step, history, rotation)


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
