"""Differentiable estimators for torch: custom autograd functions with analytic backward.

Each function takes the same arguments and returns the same result type (and values) as
the public entry point of the same name; the forward pass is that entry point run without
autograd (native or fast path, never traced), and the gradient comes from an analytic
backward:

* :func:`estimate_rotation`, :func:`estimate_rigid` (rigid and similarity): the derivative
  of the top eigenvector of Horn's K(H) (:mod:`gavision.autograd._rigid`);
* :func:`refine_rigid`, :func:`refine_absolute_pose`, :func:`estimate_absolute_pose`: the
  implicit function theorem at the optimum, d theta / d x = -H^-1 d g / d x
  (:mod:`gavision.autograd._implicit`); gradients reach pixels, 3D points, weights and the
  intrinsics (pass ``camera`` as a (3, 3) tensor K and/or ``dist`` as a tensor);
* RANSAC (``ransac=``): the inlier selection is not differentiated; the gradient is that of
  the final fit on the selected inliers.

:func:`project` is a pure-torch :meth:`gavision.Camera.project` with tensor intrinsics.
torch is required (import this module only when it is installed).
"""

from __future__ import annotations

from ._pnp import estimate_absolute_pose, project, refine_absolute_pose
from ._rigid import estimate_rigid, estimate_rotation, refine_rigid

__all__ = [
    "estimate_absolute_pose",
    "estimate_rigid",
    "estimate_rotation",
    "project",
    "refine_absolute_pose",
    "refine_rigid",
]
