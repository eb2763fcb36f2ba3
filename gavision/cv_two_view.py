"""OpenCV-compatible two-view functions backed by gavision (names, argument order, shapes,
return values and dtypes of OpenCV 5's ``calib3d``).

``findEssentialMat``, ``recoverPose``, ``findHomography``, ``decomposeHomographyMat``,
``findFundamentalMat`` and ``triangulatePoints`` accept what OpenCV accepts ((N, 2), (N, 1,
2) or (2, N) point arrays, float32 or float64) and return what OpenCV returns: float64
matrices, (N, 1) uint8 masks (1 = inlier; ``recoverPose`` uses 255 like OpenCV), column
vectors for translations and normals. Every robust ``method`` (RANSAC, LMEDS, USAC_*)
runs gavision's MSAC + LO with OpenCV's threshold, confidence and iteration cap; the
method constants are OpenCV's integer values, so ``cv2.RANSAC`` can be passed directly.

Departures (honest failure): where gavision reports a failed estimate, the functions return
what OpenCV returns for "nothing found": ``None`` matrices and an all-zero mask
(``findHomography``, ``findFundamentalMat``), a zero essential matrix (``findEssentialMat``),
retval 0 (``recoverPose``).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .errors import OptionError, ShapeError
from .robust import RansacOptions
from .two_view import estimate_relative_pose
from .camera import as_camera
from .solvers.triangulate import midpoint, pose_from_essential
from .solvers.triangulate import ray_depths
from .two_view import estimate_homography
from .rotor import Rotor
from .two_view import decompose_homography
from .solvers.fundamental import fundamental_seven_point
from .two_view import estimate_fundamental

__all__ = ["findEssentialMat", "recoverPose", "findHomography", "decomposeHomographyMat",
           "findFundamentalMat", "triangulatePoints", "RANSAC", "LMEDS", "RHO", "USAC_DEFAULT",
           "USAC_MAGSAC", "FM_7POINT", "FM_8POINT", "FM_RANSAC", "FM_LMEDS"]

# OpenCV's constants (cv2.RANSAC == 8, ...), so gavision needs no cv2 import
LMEDS, RANSAC, RHO = 4, 8, 16
USAC_DEFAULT, USAC_PARALLEL, USAC_FM_8PTS, USAC_FAST, USAC_ACCURATE, USAC_PROSAC, USAC_MAGSAC = (
    32, 33, 34, 35, 36, 37, 38)
FM_7POINT, FM_8POINT, FM_LMEDS, FM_RANSAC = 1, 2, 4, 8
_ROBUST = {LMEDS, RANSAC, RHO, USAC_DEFAULT, USAC_PARALLEL, USAC_FM_8PTS, USAC_FAST,
           USAC_ACCURATE, USAC_PROSAC, USAC_MAGSAC}


def _points(p: Any, name: str) -> np.ndarray:
    """(N, 2) float64 from OpenCV's (N, 2), (N, 1, 2), (1, N, 2) or (2, N) layouts, or
    homogeneous (N, 3) / (N, 1, 3) / (1, N, 3) rows (x, y, w) -> (x / w, y / w)."""
    a = np.asarray(p)
    if a.dtype.kind not in "fiu":
        raise ShapeError(f"{name}: expected real numbers, got dtype {a.dtype}")
    a = a.astype(np.float64)
    if a.ndim == 3 and 1 in a.shape[:2] and a.shape[2] in (2, 3):
        a = a.reshape(-1, a.shape[2])
    if a.ndim == 2 and a.shape[1] == 3:  # homogeneous (x, y, w) rows, as OpenCV accepts
        w = a[:, 2:]
        if np.any(w == 0):
            raise ShapeError(f"{name}: homogeneous (N, 3) rows need w != 0 (points at infinity "
                             f"in rows {np.flatnonzero(w[:, 0] == 0)[:5].tolist()}...), or pass (N, 2)")
        a = a[:, :2] / w
    elif a.ndim == 2 and a.shape[1] != 2 and a.shape[0] == 2:
        a = a.T
    if a.ndim != 2 or a.shape[1] != 2:
        raise ShapeError(f"{name}: expected (N, 2), (N, 1, 2) or (2, N) points, got {np.shape(p)}")
    return np.ascontiguousarray(a)


def _matrix(m: Any, name: str) -> np.ndarray:
    a = np.asarray(m, dtype=np.float64)
    if a.shape != (3, 3):
        raise ShapeError(f"{name}: expected a 3x3 matrix, got shape {a.shape}")
    return a


def _mask_in(mask: Any, n: int) -> np.ndarray | None:
    if mask is None:
        return None
    m = np.asarray(mask).reshape(-1)
    if m.size != n:
        raise ShapeError(f"mask: expected {n} entries, got {m.size}")
    return m != 0


def _mask_out(inl: np.ndarray, value: int = 1) -> np.ndarray:
    return (np.asarray(inl, bool).reshape(-1, 1) * value).astype(np.uint8)


def _opts(threshold: float, prob: float, max_iters: int) -> RansacOptions:
    # OpenCV runs no fixed minimum of trials; gavision keeps its default minimum unless the cap is lower
    return RansacOptions(threshold=float(threshold), confidence=min(float(prob), 1.0 - 1e-12),
                         max_iterations=int(max_iters),
                         min_iterations=min(100, int(max_iters)))


def _exact_minimal(opts: RansacOptions, n: int, s: int) -> RansacOptions:
    """OpenCV accepts a fit to exactly the minimal sample (nothing left to verify it): with
    n == s points require s inliers and skip the chance test, which has no data then."""
    return opts.replace(min_inliers=s, significance=0.0) if n <= s else opts


def findEssentialMat(points1: Any, points2: Any, cameraMatrix: Any, method: int = RANSAC,
                     prob: float = 0.999, threshold: float = 1.0, maxIters: int = 1000,
                     mask: Any = None) -> tuple[np.ndarray, np.ndarray]:
    """``cv2.findEssentialMat(points1, points2, cameraMatrix[, method[, prob[, threshold[,
    maxIters[, mask]]]]]) -> retval, mask``: the essential matrix E (x2^T E x1 = 0 on
    normalised points) by five-point RANSAC, (3, 3) float64 (unit Frobenius norm), and the
    (N, 1) uint8 inlier mask.

    ``threshold`` is OpenCV's (pixels; here the Sampson error); ``method`` any of OpenCV's
    robust flags. A failed estimate gives a zero E and a zero mask.
    """

    p1, p2 = _points(points1, "points1"), _points(points2, "points2")
    K = _matrix(cameraMatrix, "cameraMatrix")
    if method not in _ROBUST:
        raise OptionError(f"method: expected one of OpenCV's robust flags (RANSAC, LMEDS, USAC_*), got {method!r}")
    keep = _mask_in(mask, len(p1))
    idx = np.arange(len(p1)) if keep is None else np.flatnonzero(keep)
    est = estimate_relative_pose(p1[idx], p2[idx], K,
                                 ransac=_exact_minimal(_opts(threshold, prob, maxIters), len(idx), 5))
    inl = np.zeros(len(p1), bool)
    if bool(est.success):
        inl[idx] = np.asarray(est.inliers)
        E = np.asarray(est.essential_matrix, np.float64)
        E = E / np.linalg.norm(E)
    else:
        E = np.zeros((3, 3))
    return E, _mask_out(inl)


def recoverPose(E: Any, points1: Any, points2: Any, cameraMatrix: Any, R: Any = None,
                t: Any = None, mask: Any = None) -> tuple[int, np.ndarray, np.ndarray, np.ndarray]:
    """``cv2.recoverPose(E, points1, points2, cameraMatrix[, R[, t[, mask]]]) -> retval, R, t,
    mask``: the decomposition of E with the most (masked) points in front of both cameras.

    Returns the count of those points, R (3, 3) float64 (cam2_from_cam1), the unit t (3, 1)
    and the (N, 1) uint8 mask (the input mask's value, or 255 without one, on the inliers in
    front; 0 elsewhere, as OpenCV), with the points at a
    triangulated distance beyond 50 (|t| = 1) excluded as OpenCV does.
    """

    Em = _matrix(E, "E")
    p1, p2 = _points(points1, "points1"), _points(points2, "points2")
    if len(p1) != len(p2):
        raise ShapeError(f"points1, points2: numbers of points differ ({len(p1)} vs {len(p2)})")
    cam = as_camera(_matrix(cameraMatrix, "cameraMatrix"))
    x1 = np.concatenate([np.asarray(cam.undistort(p1)), np.ones((len(p1), 1))], -1)
    x2 = np.concatenate([np.asarray(cam.undistort(p2)), np.ones((len(p2), 1))], -1)
    keep = _mask_in(mask, len(p1))
    keep = np.ones(len(p1), bool) if keep is None else keep
    w = keep
    Rm, tv, _, depths = pose_from_essential(Em, x1[w], x2[w])

    lam = ray_depths(Rm, tv, x1, x2)
    X = midpoint(Rm, tv, x1, x2)
    front = keep & (lam[:, 0] > 0) & (lam[:, 1] > 0) & (np.linalg.norm(X, axis=-1) < 50.0)
    if mask is None:
        out = _mask_out(front, 255)
    else:  # OpenCV keeps the caller's mask values on the points that pass
        out = np.where(front, np.asarray(mask).reshape(-1), 0).astype(np.uint8).reshape(-1, 1)
    return int(front.sum()), Rm, tv.reshape(3, 1), out


def findHomography(srcPoints: Any, dstPoints: Any, method: int = 0,
                   ransacReprojThreshold: float = 3.0, mask: Any = None, maxIters: int = 2000,
                   confidence: float = 0.995) -> tuple[np.ndarray | None, np.ndarray | None]:
    """``cv2.findHomography(srcPoints, dstPoints[, method[, ransacReprojThreshold[, mask[,
    maxIters[, confidence]]]]]) -> retval, mask``: H (3, 3) float64 with H[2, 2] = 1 and the
    (N, 1) uint8 mask. ``method=0``: least squares on all points (DLT + LM on the symmetric
    transfer error); a robust flag: 4-point RANSAC with the transfer-error threshold. A
    failed estimate gives ``(None, zero mask)`` (OpenCV returns an empty matrix).
    """

    p1, p2 = _points(srcPoints, "srcPoints"), _points(dstPoints, "dstPoints")
    if len(p1) != len(p2):
        raise ShapeError(f"srcPoints, dstPoints: numbers of points differ ({len(p1)} vs {len(p2)})")
    if len(p1) < 4:
        raise ShapeError(f"srcPoints: a homography needs at least 4 points, got {len(p1)}")
    if method != 0 and method not in _ROBUST:
        raise OptionError(f"method: expected 0 or one of OpenCV's robust flags, got {method!r}")
    opts = None if method == 0 else _exact_minimal(
        _opts(ransacReprojThreshold, confidence, maxIters), len(p1), 4)
    est = estimate_homography(p1, p2, ransac=opts)
    if not bool(est.success):
        return None, _mask_out(np.zeros(len(p1), bool))
    return np.asarray(est.matrix, np.float64), _mask_out(np.asarray(est.inliers))


def decomposeHomographyMat(H: Any, K: Any) -> tuple[int, tuple, tuple, tuple]:
    """``cv2.decomposeHomographyMat(H, K) -> retval, rotations, translations, normals``: the
    four (R, t / d, n) of H ~ K (R + t n^T / d) K^-1, as tuples of (3, 3) / (3, 1) float64
    arrays (one solution when H is a pure rotation)."""

    dec = decompose_homography(_matrix(H, "H"), _matrix(K, "K"))
    valid = np.asarray(dec.valid)
    Rs = np.asarray(Rotor(np.asarray(dec.rotors.components)).as_matrix())
    keep = np.flatnonzero(valid)
    rots = tuple(np.ascontiguousarray(Rs[i]) for i in keep)
    trans = tuple(np.asarray(dec.translations)[i].reshape(3, 1).copy() for i in keep)
    norms = tuple(np.asarray(dec.normals)[i].reshape(3, 1).copy() for i in keep)
    return len(keep), rots, trans, norms


def findFundamentalMat(points1: Any, points2: Any, method: int = FM_RANSAC,
                       ransacReprojThreshold: float = 3.0, confidence: float = 0.99,
                       maxIters: int = 1000, mask: Any = None
                       ) -> tuple[np.ndarray | None, np.ndarray | None]:
    """``cv2.findFundamentalMat(points1, points2[, method[, ransacReprojThreshold[,
    confidence[, maxIters[, mask]]]]]) -> retval, mask``: F (3, 3) float64 with F[2, 2] = 1
    (when not near zero) and the (N, 1) uint8 mask. ``FM_8POINT``: normalised eight-point on
    all points; ``FM_7POINT`` (7 points): all solutions stacked (3k, 3); robust flags:
    seven-point RANSAC on the Sampson error. Failure: ``(None, zero mask)``.
    """

    p1, p2 = _points(points1, "points1"), _points(points2, "points2")
    if len(p1) != len(p2):
        raise ShapeError(f"points1, points2: numbers of points differ ({len(p1)} vs {len(p2)})")

    def scaled(F: np.ndarray) -> np.ndarray:
        return F / F[2, 2] if abs(F[2, 2]) > 1e-12 * np.linalg.norm(F) else F / np.linalg.norm(F)

    if method == FM_7POINT:
        if len(p1) != 7:
            raise ShapeError(f"points1: FM_7POINT needs exactly 7 points, got {len(p1)}")
        Fs, v = fundamental_seven_point(p1, p2)
        sols = [scaled(Fs[i]) for i in np.flatnonzero(v)]
        if not sols:
            return None, _mask_out(np.zeros(7, bool))
        return np.concatenate(sols, 0), _mask_out(np.ones(7, bool))
    if method == FM_8POINT:
        if len(p1) < 8:
            raise ShapeError(f"points1: FM_8POINT needs at least 8 points, got {len(p1)}")
        est = estimate_fundamental(p1, p2, ransac=None)
    elif method in _ROBUST:
        est = estimate_fundamental(p1, p2, ransac=_opts(ransacReprojThreshold, confidence, maxIters))
    else:
        raise OptionError(f"method: expected FM_7POINT, FM_8POINT or a robust flag, got {method!r}")
    if not bool(est.success):
        return None, _mask_out(np.zeros(len(p1), bool))
    return scaled(np.asarray(est.matrix, np.float64)), _mask_out(np.asarray(est.inliers))


def triangulatePoints(projMatr1: Any, projMatr2: Any, projPoints1: Any, projPoints2: Any
                      ) -> np.ndarray:
    """``cv2.triangulatePoints(projMatr1, projMatr2, projPoints1, projPoints2) -> points4D``:
    linear (DLT) triangulation x_k ~ P_k X with general 3x4 projection matrices; points
    (2, N) (or (N, 2)); returns homogeneous (4, N) points (unit norm, w >= 0), float32 when
    the points are float32 and float64 otherwise (as OpenCV)."""
    P1 = np.asarray(projMatr1, np.float64)
    P2 = np.asarray(projMatr2, np.float64)
    for name, P in (("projMatr1", P1), ("projMatr2", P2)):
        if P.shape != (3, 4):
            raise ShapeError(f"{name}: expected a 3x4 matrix, got shape {P.shape}")
    f32 = np.asarray(projPoints1).dtype == np.float32
    a, b = _points(projPoints1, "projPoints1"), _points(projPoints2, "projPoints2")
    if len(a) != len(b):
        raise ShapeError(f"projPoints1, projPoints2: numbers of points differ ({len(a)} vs {len(b)})")
    rows = np.stack([a[:, 0, None] * P1[2] - P1[0], a[:, 1, None] * P1[2] - P1[1],
                     b[:, 0, None] * P2[2] - P2[0], b[:, 1, None] * P2[2] - P2[1]], 1)
    _, _, vh = np.linalg.svd(rows)
    X = vh[:, 3, :]
    X = X * np.where(X[:, 3:] < 0, -1.0, 1.0)
    out = np.ascontiguousarray(X.T)
    return out.astype(np.float32) if f32 else out
