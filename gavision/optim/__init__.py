"""Unvalidated optimisers (below the entry points, above the kernels).

* :mod:`gavision.optim.lm_pose`: Levenberg-Marquardt on the pixel reprojection error
  (:func:`refine_pose`), used by :func:`gavision.refine_absolute_pose` after validation
  and by the RANSAC pose estimator's local optimisation without re-validation.
"""

from __future__ import annotations

from .lm_pose import refine_pose

__all__ = ["refine_pose"]
