"""OpenCV adapter: Umeyama, affine RANSAC, solvePnP, solvePnPRansac (classic and USAC).

Conventions: rvec (3, 1) is axis-angle theta n (= scipy rotvec) of cam_from_world:
x_cam = R(rvec) X + tvec.  ``estimateAffine3D(src, dst, force_rotation=True)`` returns
([R | t], s) with dst ~ s R src + t (Umeyama 1991).  Without ``force_rotation`` it is a
12-dof affine RANSAC: its linear part is not a rotation, so we report the rotation of its
polar decomposition and label the method "affine".  OpenCV needs contiguous float64 arrays
(anything else fails with a misleading assertion).
"""

from __future__ import annotations

import numpy as np

from . import Call, Pose, as_f64
from ._convert import rotor_from_matrix, rotor_from_rotvec

try:
    import cv2

    AVAILABLE, VERSION, WHY = True, cv2.__version__, ""
    PNP_FLAGS = {"SQPNP": cv2.SOLVEPNP_SQPNP, "EPNP": cv2.SOLVEPNP_EPNP,
                 "ITERATIVE": cv2.SOLVEPNP_ITERATIVE}
except ImportError as exc:
    AVAILABLE, VERSION, WHY = False, None, str(exc)
    PNP_FLAGS = {}

LIBRARY = "opencv"


def umeyama(src, dst) -> Call:
    """Similarity dst ~ s R src + t (Umeyama), ``estimateAffine3D(force_rotation=True)``."""
    s, d = as_f64(src), as_f64(dst)
    return Call(lambda: cv2.estimateAffine3D(s, d, force_rotation=True),
                lambda out: Pose(rotor=rotor_from_matrix(out[0][:, :3]),
                                 translation=np.asarray(out[0][:, 3], float),
                                 scale=float(out[1])))


def _polar_rotation(a: np.ndarray) -> np.ndarray:
    u, _, vt = np.linalg.svd(a)
    d = np.sign(np.linalg.det(u @ vt))
    return u @ np.diag([1.0, 1.0, d]) @ vt


def affine_ransac(src, dst, *, threshold: float, confidence: float) -> Call:
    """12-dof affine RANSAC (``estimateAffine3D``); rotation = polar factor of the affine part.

    OpenCV exposes no iteration cap for this estimator (it is fixed inside).
    """
    s, d = as_f64(src), as_f64(dst)

    def convert(out) -> Pose:
        ok, m, inl = out
        if m is None or not ok:
            return Pose(rotor=np.array([1.0, 0, 0, 0]), translation=np.zeros(3), success=False,
                        inliers=np.zeros(len(s), bool))
        return Pose(rotor=rotor_from_matrix(_polar_rotation(m[:, :3])),
                    translation=np.asarray(m[:, 3], float), success=bool(ok),
                    inliers=np.asarray(inl).ravel().astype(bool))

    return Call(lambda: cv2.estimateAffine3D(s, d, ransacThreshold=threshold,
                                             confidence=confidence), convert)


def _pnp_pose(ok, rvec, tvec, n: int, inliers=None) -> Pose:
    if rvec is None or tvec is None:
        return Pose(rotor=np.array([1.0, 0, 0, 0]), translation=np.zeros(3), success=False,
                    inliers=np.zeros(n, bool) if inliers is not None else None)
    mask = None
    if inliers is not None:
        mask = np.zeros(n, bool)
        if len(inliers):
            mask[np.asarray(inliers).ravel()] = True
    return Pose(rotor=rotor_from_rotvec(np.asarray(rvec, float).ravel()),
                translation=np.asarray(tvec, float).ravel(), success=bool(ok), inliers=mask)


def pnp(points2d, points3d, K, dist=None, *, method: str = "SQPNP") -> Call:
    """``solvePnP`` with flag ``SOLVEPNP_<method>`` (SQPNP, EPNP, ITERATIVE)."""
    x, X, k = as_f64(points2d), as_f64(points3d), as_f64(K)
    dc = None if dist is None else as_f64(dist)
    flag = PNP_FLAGS[method]
    return Call(lambda: cv2.solvePnP(X, x, k, dc, flags=flag),
                lambda out: _pnp_pose(out[0], out[1], out[2], len(X)))


def pnp_ransac(points2d, points3d, K, dist=None, *, threshold: float, confidence: float,
               max_iterations: int, method: str = "classic", seed: int = 0) -> Call:
    """``solvePnPRansac``: "classic" (EPnP minimal/final, OpenCV's RANSAC) or "magsac"
    (USAC_MAGSAC through ``UsacParams``, with its default local optimisation)."""
    x, X, k = as_f64(points2d), as_f64(points3d), as_f64(K)
    dc = np.zeros(5) if dist is None else as_f64(dist)
    n = len(X)
    if method == "classic":
        def run():
            cv2.setRNGSeed(seed)
            return cv2.solvePnPRansac(X, x, k, dc, iterationsCount=int(max_iterations),
                                      reprojectionError=float(threshold),
                                      confidence=float(confidence), flags=cv2.SOLVEPNP_EPNP)

        def conv(out):
            return _pnp_pose(out[0], out[1], out[2], n, [] if out[3] is None else out[3])
    elif method == "magsac":
        p = cv2.UsacParams()
        p.sampler = cv2.SAMPLING_UNIFORM
        p.score = cv2.SCORE_METHOD_MAGSAC
        p.loMethod = cv2.LOCAL_OPTIM_SIGMA
        p.threshold = float(threshold)
        p.confidence = float(confidence)
        p.maxIterations = int(max_iterations)
        p.randomGeneratorState = int(seed)

        def run():
            return cv2.solvePnPRansac(X, x, k.copy(), dc, params=p)

        def conv(out):  # USAC returns (ok, K, rvec, tvec, inliers)
            return _pnp_pose(out[0], out[2], out[3], n, [] if out[4] is None else out[4])
    else:
        raise ValueError(f"method: expected 'classic' or 'magsac', got {method!r}")
    return Call(run, conv)
