"""Robust estimation: a generic vectorised RANSAC core and geometric adapters.

* :func:`ransac` with an :class:`Estimator` (core.py, no geometry);
* :class:`RansacOptions` (options.py);
* adapters for rotation, rigid, similarity and absolute pose (estimators.py).
"""

from __future__ import annotations

from ..results import RansacReport, RansacResult
from .core import Estimator, ransac, required_iterations, sample_indices
from .options import RansacOptions

__all__ = [
    "Estimator",
    "RansacOptions",
    "RansacReport",
    "RansacResult",
    "ransac",
    "required_iterations",
    "sample_indices",
]
