"""Where the shared real recordings are: ``shared/`` beside the repository (dataset files name
them: ``sim.dataset``).

The project's real test data (RINEX pair, u-blox log, BROAD IMU trials) is not copied into the
repository; it lives in the ``shared/`` folder laid beside the clone (``../shared`` from the
repository root), as in CI. ``COMPASS_SHARED_DIR`` overrides the location.
"""

from __future__ import annotations

import os
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parents[1]


def shared_dir() -> Path:
    env = os.environ.get("COMPASS_SHARED_DIR")
    return Path(env) if env else (REPO_ROOT.parent / "shared")


def real_data(*parts: str) -> Path:
    """A path below ``shared/data/real`` (it may not exist: callers skip with the reason)."""
    return shared_dir().joinpath("data", "real", *parts)
