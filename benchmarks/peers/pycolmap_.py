"""pycolmap adapter: estimate_rigid3d / estimate_sim3d / estimate_rigid3d_robust /
estimate_and_refine_absolute_pose.

Conventions: ``Rigid3d.params = [qx, qy, qz, qw, tx, ty, tz]`` (Hamilton xyzw) of
tgt_from_src (3D-3D) or cam_from_world (absolute pose) -> rotor (qw, -qx, -qy, -qz).
``Sim3d``: tgt = scale * R src + t.  Estimators return None on failure.
"""

from __future__ import annotations

import numpy as np

from . import Call, Pose, as_f64
from ._convert import rotor_from_xyzw

try:
    import pycolmap

    AVAILABLE, VERSION, WHY = True, pycolmap.__version__, ""
except ImportError as exc:
    AVAILABLE, VERSION, WHY = False, None, str(exc)

LIBRARY = "pycolmap"
_FAIL = np.array([1.0, 0.0, 0.0, 0.0])


def _pose(obj, n=None, mask=None, scale=1.0) -> Pose:
    if obj is None:
        return Pose(rotor=_FAIL.copy(), translation=np.zeros(3), success=False,
                    inliers=None if n is None else np.zeros(n, bool))
    p = np.asarray(obj.params, float) if not hasattr(obj, "scale") else None
    if p is not None:
        q, t = p[:4], p[4:7]
    else:
        q, t = np.asarray(obj.rotation.quat, float), np.asarray(obj.translation, float)
        scale = float(obj.scale)
    return Pose(rotor=rotor_from_xyzw(q), translation=t, scale=scale, success=True,
                inliers=None if mask is None else np.asarray(mask, bool))


def rigid(src, dst) -> Call:
    s, d = as_f64(src), as_f64(dst)
    return Call(lambda: pycolmap.estimate_rigid3d(s, d), lambda out: _pose(out))


def similarity(src, dst) -> Call:
    s, d = as_f64(src), as_f64(dst)
    return Call(lambda: pycolmap.estimate_sim3d(s, d), lambda out: _pose(out))


def ransac_options(*, threshold: float, confidence: float, max_iterations: int,
                   min_iterations: int = 0, seed: int = 0) -> "pycolmap.RANSACOptions":
    o = pycolmap.RANSACOptions()
    o.max_error = float(threshold)
    o.confidence = float(confidence)
    o.max_num_trials = int(max_iterations)
    o.min_num_trials = int(min_iterations)
    o.min_inlier_ratio = 0.01
    o.random_seed = int(seed)
    return o


def rigid_robust(src, dst, **ransac) -> Call:
    """LO-RANSAC rigid (``estimate_rigid3d_robust``), threshold in dst units."""
    s, d = as_f64(src), as_f64(dst)
    o = ransac_options(**ransac)

    def convert(out) -> Pose:
        if out is None:
            return _pose(None, n=len(s))
        return _pose(out["tgt_from_src"], mask=out["inlier_mask"])

    return Call(lambda: pycolmap.estimate_rigid3d_robust(s, d, o), convert)


def camera_from_K(K, dist=None) -> "pycolmap.Camera":
    K = np.asarray(K, float)
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    w, h = max(int(round(2 * cx)), 1), max(int(round(2 * cy)), 1)
    if dist is None or not np.any(np.asarray(dist)):
        return pycolmap.Camera(model="PINHOLE", width=w, height=h, params=[fx, fy, cx, cy])
    k1, k2, p1, p2 = (list(np.asarray(dist, float).ravel()) + [0.0] * 4)[:4]
    return pycolmap.Camera(model="OPENCV", width=w, height=h,
                           params=[fx, fy, cx, cy, k1, k2, p1, p2])


def absolute_pose(points2d, points3d, K, dist=None, *, threshold: float = 12.0,
                  confidence: float = 0.99999, max_iterations: int = 10000,
                  min_iterations: int = 100, seed: int = 0, refine: bool = True) -> Call:
    """LO-RANSAC P3P + (optionally) non-linear refinement; pixels; cam_from_world."""
    x, X = as_f64(points2d), as_f64(points3d)
    cam = camera_from_K(K, dist)
    est = pycolmap.AbsolutePoseEstimationOptions()
    est.ransac = ransac_options(threshold=threshold, confidence=confidence,
                                max_iterations=max_iterations, min_iterations=min_iterations,
                                seed=seed)
    ref = pycolmap.AbsolutePoseRefinementOptions()
    fn = pycolmap.estimate_and_refine_absolute_pose if refine else pycolmap.estimate_absolute_pose

    def run():
        return fn(x, X, cam, est, ref) if refine else fn(x, X, cam, est)

    def convert(out) -> Pose:
        if out is None:
            return _pose(None, n=len(X))
        return _pose(out["cam_from_world"], mask=out["inlier_mask"])

    return Call(run, convert)
