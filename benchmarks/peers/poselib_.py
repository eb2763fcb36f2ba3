"""PoseLib adapter: estimate_absolute_pose (LO-RANSAC P3P + Cauchy-loss refinement).

Conventions: ``CameraPose.q`` is Hamilton wxyz, ``CameraPose.t``; cam_from_world.
PoseLib silently ignores unknown option keys, so the keys used here were checked against
``poselib.RansacOptions()``.
"""

from __future__ import annotations

import numpy as np

from . import Call, Pose, as_f64
from ._convert import rotor_from_wxyz

try:
    import poselib

    AVAILABLE, VERSION, WHY = True, getattr(poselib, "__version__", "unknown"), ""
except ImportError as exc:
    AVAILABLE, VERSION, WHY = False, None, str(exc)

LIBRARY = "poselib"


def camera_from_K(K, dist=None) -> dict:
    K = np.asarray(K, float)
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    w, h = max(int(round(2 * cx)), 1), max(int(round(2 * cy)), 1)
    if dist is None or not np.any(np.asarray(dist)):
        return {"model": "PINHOLE", "width": w, "height": h, "params": [fx, fy, cx, cy]}
    k1, k2, p1, p2 = (list(np.asarray(dist, float).ravel()) + [0.0] * 4)[:4]
    return {"model": "OPENCV", "width": w, "height": h,
            "params": [fx, fy, cx, cy, k1, k2, p1, p2]}


def absolute_pose(points2d, points3d, K, dist=None, *, threshold: float = 12.0,
                  confidence: float = 0.9999, max_iterations: int = 100000,
                  min_iterations: int = 1000, seed: int = 0) -> Call:
    x, X = as_f64(points2d), as_f64(points3d)
    cam = camera_from_K(K, dist)
    ransac = {"max_reproj_error": float(threshold), "success_prob": float(confidence),
              "max_iterations": int(max_iterations), "min_iterations": int(min_iterations),
              "seed": int(seed)}
    unknown = set(ransac) - set(poselib.RansacOptions())  # PoseLib would ignore them silently
    if unknown:
        raise KeyError(f"poselib RansacOptions has no keys {sorted(unknown)}")

    def convert(out) -> Pose:
        pose, info = out
        inl = np.asarray(info.get("inliers", np.ones(len(X), bool)), bool)
        return Pose(rotor=rotor_from_wxyz(np.asarray(pose.q, float)),
                    translation=np.asarray(pose.t, float),
                    success=bool(info.get("num_inliers", 0) > 0), inliers=inl,
                    extra={"iterations": info.get("iterations")})

    return Call(lambda: poselib.estimate_absolute_pose(x, X, cam, ransac, {}), convert)
