"""Where the shared real recordings are: the import path the tests and the analyses use.

The lookup itself is :mod:`sim.shared_data` (the simulator plays the dataset files that name
those recordings, and sits below analysis).
"""

from sim.shared_data import REPO_ROOT, real_data, shared_dir

__all__ = ["REPO_ROOT", "real_data", "shared_dir"]
