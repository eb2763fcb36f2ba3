"""Differentiable estimators for torch: custom autograd functions with analytic backward.

The public entry points are differentiable themselves: given torch tensors that require
grad, :func:`gavision.estimate_rotation`, :func:`gavision.estimate_rigid` (rigid and
similarity), :func:`gavision.refine_rigid`, :func:`gavision.estimate_absolute_pose` and
:func:`gavision.refine_absolute_pose` run their ordinary forward without autograd (native
or fast path, never traced; values unchanged) and attach an analytic backward
(:mod:`gavision.optim.implicit`):

* closed forms: the derivative of the top eigenvector of Horn's K(H);
* iterative optima (IRLS, LM, the exact P3P for N = 3): the implicit function theorem,
  d theta / d x = -H^-1 d g / d x, so gradients reach pixels, world points, weights and,
  when ``camera`` is a (3, 3) tensor K (fx, fy, cx, cy), the intrinsics;
* RANSAC: the inlier selection is not differentiated; the gradient is that of the final
  fit on the selected inliers.

This module re-exports them and adds what the plain entry points cannot take: ``dist`` as a
tensor (differentiable distortion coefficients) for the PnP functions, and :func:`project`,
a pure-torch :meth:`gavision.Camera.project` with tensor intrinsics. It needs torch only
when called.
"""

from __future__ import annotations

from typing import Any

from ..absolute_pose import estimate_absolute_pose as _estimate_absolute_pose
from ..absolute_pose import refine_absolute_pose as _refine_absolute_pose
from ..optim import implicit as _implicit
from ..optim.implicit import project
from ..registration import estimate_rigid, estimate_rotation, refine_rigid

__all__ = [
    "estimate_absolute_pose",
    "estimate_rigid",
    "estimate_rotation",
    "project",
    "refine_absolute_pose",
    "refine_rigid",
]


def estimate_absolute_pose(points2d: Any, points3d: Any, camera: Any, *, dist: Any = None,
                           **kwargs: Any) -> Any:
    """:func:`gavision.estimate_absolute_pose` (same keyword arguments and result), with
    ``dist``: OpenCV distortion coefficients (4, 5 or 8; a tensor to differentiate them)
    applied to the camera ``camera`` (then a 3x3 K, tensor or array)."""
    if dist is None:
        return _estimate_absolute_pose(points2d, points3d, camera, **kwargs)
    return _implicit.pose_with_grad(_estimate_absolute_pose, _refine_absolute_pose, points2d,
                                    points3d, camera, dist=dist, **kwargs)


def refine_absolute_pose(points2d: Any, points3d: Any, camera: Any, init: Any, *,
                         dist: Any = None, **kwargs: Any) -> Any:
    """:func:`gavision.refine_absolute_pose` (same keyword arguments and result), with
    ``dist`` as in :func:`estimate_absolute_pose`."""
    if dist is None:
        return _refine_absolute_pose(points2d, points3d, camera, init, **kwargs)
    return _implicit.refine_pose_with_grad(_refine_absolute_pose, points2d, points3d, camera,
                                           init, dist=dist, **kwargs)
