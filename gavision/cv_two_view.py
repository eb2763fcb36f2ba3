"""OpenCV-compatible two-view functions backed by gavision (names, argument order, shapes,
return values and dtypes of OpenCV 5's ``calib3d``).

``findEssentialMat``, ``recoverPose``, ``findHomography``, ``decomposeHomographyMat``,
``findFundamentalMat`` and ``triangulatePoints`` accept what OpenCV accepts ((N, 2), (N, 1,
2), (1, N, 2) or (2, N) point arrays, homogeneous (N, 3) rows or (3, N) columns, float32
or float64) and return what OpenCV returns: float64 matrices (homographies and fundamental
matrices with h33 = 1), (N, 1) uint8 masks (1 = inlier; ``recoverPose`` uses 255 like
OpenCV), column vectors for translations and normals. Every robust ``method`` (RANSAC,
LMEDS, RHO, ``USAC_*``) and a ``UsacParams`` (``cv2.UsacParams`` or
``gavision.cv.UsacParams``, read by attribute) runs gavision's MSAC + LO with OpenCV's
threshold, confidence and iteration cap; the method constants are OpenCV's integer
values, so ``cv2.RANSAC`` can be passed directly. As in OpenCV: a confidence outside (0,
1) becomes 0.99, a ``mask`` argument of the ``find*`` functions is output-only,
preallocated outputs of the right type and size are written in place and returned,
RANSAC accepts the minimal sizes (4 matches for H, 5 for E, 7 for F) and ``maxIters=1``
(the model of that one sample), and the homography is refined on the forward transfer
error |x2 - pi(H x1)| that OpenCV minimises. Masks are the matches within the threshold of
the returned model (forward error for H, Sampson distance for F; E: RANSAC's inliers,
Sampson error in pixels of the mean focal length).

Departures (honest failure): where gavision reports a failed estimate, the functions return
what OpenCV returns for "nothing found": ``None`` matrices and an all-zero mask
(``findHomography``, ``findFundamentalMat``), a zero essential matrix (``findEssentialMat``),
retval 0 (``recoverPose``); OpenCV returns models for some of these (pure noise, pure
rotations). ``LMEDS`` runs the same MSAC search with the given threshold (OpenCV's
least-median search ignores it). ``findEssentialMat`` returns one E where OpenCV stacks
every five-point solution when given exactly 5 matches.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .errors import OptionError, ShapeError
from .status import Status
from .robust import RansacOptions
from .two_view import estimate_relative_pose
from .camera import as_camera
from .two_view import estimate_homography
from .rotor import Rotor
from .two_view import decompose_homography
from .solvers.fundamental import fundamental_seven_point, hartley_normalisation
from .two_view import estimate_fundamental, sampson_errors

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
    homogeneous (N, 3) / (N, 1, 3) / (1, N, 3) rows or (3, N) columns (x, y, w) -> (x / w,
    y / w) (a (3, 3) array is read as three rows, as OpenCV reads it)."""
    a = np.asarray(p)
    if a.dtype.kind not in "fiu":
        raise ShapeError(f"{name}: expected real numbers, got dtype {a.dtype}")
    a = a.astype(np.float64)
    if a.ndim == 3 and 1 in a.shape[:2] and a.shape[2] in (2, 3):
        a = a.reshape(-1, a.shape[2])
    if a.ndim == 2 and a.shape[0] == 3 and a.shape[1] not in (2, 3):  # 3 x N homogeneous columns
        a = a.T
    if a.ndim == 2 and a.shape[1] == 3:  # homogeneous (x, y, w) rows, as OpenCV accepts
        w = a[:, 2:]
        if np.any(w == 0):
            raise ShapeError(f"{name}: homogeneous (N, 3) rows need w != 0 (points at infinity "
                             f"in rows {np.flatnonzero(w[:, 0] == 0)[:5].tolist()}...), or pass (N, 2)")
        a = a[:, :2] / w
    elif a.ndim == 2 and a.shape[1] != 2 and a.shape[0] == 2:
        a = a.T
    if a.ndim != 2 or a.shape[1] != 2:
        raise ShapeError(f"{name}: expected (N, 2), (N, 1, 2), (2, N) or homogeneous (N, 3) / (3, N) points, "
                         f"got {np.shape(p)}")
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


def _mask_out(inl: np.ndarray, value: int = 1, dst: Any = None, rows: bool = True) -> np.ndarray:
    """The (N, 1) uint8 mask OpenCV returns; a preallocated uint8 ``dst`` of shape (N, 1)
    (or (1, N) where ``rows``, as cv2 keeps it for findEssentialMat / findFundamentalMat) is
    overwritten and returned, as cv2 does with an output array of the right type and size."""
    m = (np.asarray(inl, bool).reshape(-1, 1) * value).astype(np.uint8)
    n = len(m)
    if (isinstance(dst, np.ndarray) and dst.dtype == np.uint8 and dst.flags.writeable
            and dst.flags.c_contiguous and (dst.shape == (n, 1) or (rows and dst.shape == (1, n)))):
        dst.reshape(-1)[:] = m.reshape(-1)
        return dst
    return m


def _confidence(prob: Any) -> float:
    """OpenCV's rule (``findFundamentalMat``): a confidence outside (DBL_EPSILON, 1 -
    DBL_EPSILON), e.g. 0 or 1, is replaced by 0.99."""
    c = float(prob)
    eps = float(np.finfo(np.float64).eps)
    return c if eps <= c <= 1.0 - eps else 0.99


def _opts(threshold: float, prob: float, max_iters: int) -> RansacOptions:
    # OpenCV runs no fixed minimum of trials; gavision keeps its default minimum unless the cap is lower
    iters = max(int(max_iters), 1)
    return RansacOptions(threshold=float(threshold), confidence=_confidence(prob),
                         max_iterations=iters, min_iterations=min(100, iters))


def _is_params(x: Any) -> bool:
    """A ``cv2.UsacParams`` / ``gavision.cv.UsacParams`` (read by attribute)."""
    return (x is not None and not isinstance(x, (np.ndarray, list, tuple, int, float, np.number))
            and all(hasattr(x, a) for a in ("threshold", "confidence", "maxIterations")))


def _params_opts(params: Any) -> tuple[float, float, int]:
    return float(params.threshold), float(params.confidence), int(params.maxIterations)


def _params_form(method: Any, params: Any, third: Any, mask: Any
                 ) -> tuple[int, float, float, int, Any]:
    """The ``(p1, p2, params[, mask])`` form of findHomography / findFundamentalMat (``params``
    passed as ``method``, the mask then in the third slot) or ``params=``: (USAC_DEFAULT,
    threshold, confidence, maxIters, mask) from the ``UsacParams``."""
    if params is None:
        params = method
        if isinstance(third, np.ndarray):  # f(p1, p2, params, mask)
            mask = third
    if not _is_params(params):
        raise OptionError(f"params: expected a UsacParams, got {type(params).__name__}")
    thr, confidence, max_iters = _params_opts(params)
    return USAC_DEFAULT, thr, confidence, max_iters, mask


def _is_matrix3(x: Any) -> bool:
    return x is not None and not np.isscalar(x) and np.shape(x) == (3, 3)


def _exact_minimal(opts: RansacOptions, n: int, s: int) -> RansacOptions:
    """OpenCV accepts a fit to exactly the minimal sample (nothing left to verify it): with
    n == s points require s inliers and skip the chance test, which has no data then."""
    return opts.replace(min_inliers=s, significance=0.0) if n <= s else opts


def _focal_pp(focal: Any, pp: Any) -> np.ndarray:
    """K = [[f, 0, ppx], [0, f, ppy], [0, 0, 1]] of OpenCV's ``focal=, pp=`` overloads."""
    if np.ndim(focal) != 0:
        raise OptionError(f"focal: expected a number, got shape {np.shape(focal)}")
    f = float(focal)
    c = np.asarray(pp, np.float64).reshape(-1)
    if c.size != 2:
        raise ShapeError(f"pp: expected a point (x, y), got shape {np.shape(pp)}")
    if not (np.isfinite(f) and f != 0):
        raise OptionError(f"focal: expected a finite non-zero focal length, got {focal!r}")
    return np.array([[f, 0.0, c[0]], [0.0, f, c[1]], [0.0, 0.0, 1.0]])


def _dist(d: Any, name: str) -> np.ndarray | None:
    if d is None:
        return None
    a = np.asarray(d, np.float64).reshape(-1)
    if a.size not in (0, 4, 5, 8, 12, 14):
        raise ShapeError(f"{name}: expected 4, 5, 8, 12 or 14 distortion coefficients, got {a.size}")
    return a if a.size else None


def _essential(p1: np.ndarray, p2: np.ndarray, cam1: Any, cam2: Any, method: int, prob: float,
               threshold: float, maxIters: int, mask: Any) -> tuple[np.ndarray, np.ndarray]:
    """E by five-point RANSAC on every point; ``mask`` is output-only (OpenCV ignores its
    values) and, when a preallocated uint8 array of the right size, is written in place."""
    if method not in _ROBUST:
        raise OptionError(f"method: expected one of OpenCV's robust flags (RANSAC, LMEDS, USAC_*), got {method!r}")
    if len(p1) != len(p2):
        raise ShapeError(f"points1, points2: numbers of points differ ({len(p1)} vs {len(p2)})")
    if len(p1) < 5:
        raise ShapeError(f"points1: an essential matrix needs at least 5 points, got {len(p1)}")
    opts = _exact_minimal(_opts(threshold, prob, maxIters), len(p1), 5)
    est = estimate_relative_pose(p1, p2, cam1, cam2, ransac=opts)
    inl = np.zeros(len(p1), bool)
    # a planar scene with two visible decompositions (status DEGENERATE) still has the
    # search's model: OpenCV returns its model there too
    if bool(est.success) or (int(est.status) == int(Status.DEGENERATE) and np.linalg.norm(est.translation) > 0):
        inl = np.asarray(est.inliers, bool).copy()
        E = np.asarray(est.essential_matrix, np.float64)
        E = E / np.linalg.norm(E)
    else:
        E = np.zeros((3, 3))
    return E, _mask_out(inl, 1, mask)


def findEssentialMat(points1: Any, points2: Any, *args: Any, **kwargs: Any) -> tuple[np.ndarray, np.ndarray]:
    """OpenCV 5's ``findEssentialMat`` overloads, E (x2^T E x1 = 0 on normalised points) by
    five-point RANSAC: (3, 3) float64 with unit Frobenius norm, and the (N, 1) uint8 mask.

    * ``findEssentialMat(points1, points2, cameraMatrix[, method[, prob[, threshold[,
      maxIters[, mask]]]]]) -> retval, mask``;
    * ``findEssentialMat(points1, points2[, focal[, pp[, method[, prob[, threshold[,
      maxIters[, mask]]]]]]])``: K = [[focal, 0, pp_x], [0, focal, pp_y], [0, 0, 1]]
      (defaults focal = 1, pp = (0, 0), as OpenCV);
    * ``findEssentialMat(points1, points2, cameraMatrix1, distCoeffs1, cameraMatrix2,
      distCoeffs2[, method[, prob[, threshold[, mask]]]])``: two cameras with OpenCV
      distortion; the points are undistorted and the threshold is the Sampson error in
      pixels of the mean focal length;
    * ``findEssentialMat(points1, points2, cameraMatrix1, cameraMatrix2, dist_coeff1,
      dist_coeff2, params[, mask])``: the same with a ``UsacParams`` (``cv2.UsacParams`` or
      :class:`gavision.cv.UsacParams`; its threshold, confidence and maxIterations are used).

    ``mask`` is output-only, as in OpenCV (its values are ignored; a preallocated (N, 1) or
    (1, N) uint8 array is written in place). A ``prob`` outside (0, 1) becomes 0.99.

    ``threshold`` is OpenCV's (pixels; here the Sampson error); ``method`` any of OpenCV's
    robust flags. A failed estimate gives a zero E and a zero mask; a planar scene whose
    homography has two visible decompositions (gavision's ``DEGENERATE``) returns the
    search's E, as OpenCV does.
    """

    p1, p2 = _points(points1, "points1"), _points(points2, "points2")
    if "params" in kwargs or any(_is_params(a) for a in args):
        names = ("cameraMatrix1", "cameraMatrix2", "dist_coeff1", "dist_coeff2", "params", "mask")
        v = _bind(names, (None, None, None, None, None, None), args, kwargs, "findEssentialMat")
        if not _is_params(v["params"]):
            raise OptionError(f"params: expected a UsacParams, got {type(v['params']).__name__}")
        cam1 = as_camera(_matrix(v["cameraMatrix1"], "cameraMatrix1"), _dist(v["dist_coeff1"], "dist_coeff1"))
        cam2 = as_camera(_matrix(v["cameraMatrix2"], "cameraMatrix2"), _dist(v["dist_coeff2"], "dist_coeff2"))
        thr, conf, iters = _params_opts(v["params"])
        return _essential(p1, p2, cam1, cam2, USAC_DEFAULT, conf, thr, iters, v["mask"])
    two = ("cameraMatrix1" in kwargs or "distCoeffs1" in kwargs
           or (len(args) >= 4 and _is_matrix3(args[0]) and _is_matrix3(args[2])))
    if two:
        names = ("cameraMatrix1", "distCoeffs1", "cameraMatrix2", "distCoeffs2", "method", "prob",
                 "threshold", "mask")
        defaults = (None, None, None, None, RANSAC, 0.999, 1.0, None)
        v = _bind(names, defaults, args, kwargs, "findEssentialMat")
        cam1 = as_camera(_matrix(v["cameraMatrix1"], "cameraMatrix1"), _dist(v["distCoeffs1"], "distCoeffs1"))
        cam2 = as_camera(_matrix(v["cameraMatrix2"], "cameraMatrix2"), _dist(v["distCoeffs2"], "distCoeffs2"))
        return _essential(p1, p2, cam1, cam2, v["method"], v["prob"], v["threshold"], 1000, v["mask"])
    if (args and np.ndim(args[0]) >= 2) or "cameraMatrix" in kwargs:
        names = ("cameraMatrix", "method", "prob", "threshold", "maxIters", "mask")
        defaults = (None, RANSAC, 0.999, 1.0, 1000, None)
        v = _bind(names, defaults, args, kwargs, "findEssentialMat")
        K = _matrix(v["cameraMatrix"], "cameraMatrix")
    else:
        names = ("focal", "pp", "method", "prob", "threshold", "maxIters", "mask")
        defaults = (1.0, (0.0, 0.0), RANSAC, 0.999, 1.0, 1000, None)
        v = _bind(names, defaults, args, kwargs, "findEssentialMat")
        K = _focal_pp(v["focal"], v["pp"])
    return _essential(p1, p2, K, None, v["method"], v["prob"], v["threshold"], v["maxIters"], v["mask"])


def _bind(names: tuple, defaults: tuple, args: tuple, kwargs: dict, fn: str) -> dict:
    """OpenCV-style positional-or-keyword binding of one overload's arguments."""
    if len(args) > len(names):
        raise OptionError(f"{fn}: at most {len(names)} arguments after the points, got {len(args)}")
    v = dict(zip(names, defaults))
    v.update(zip(names, args))
    for k, x in kwargs.items():
        if k not in v:
            raise OptionError(f"{fn}: unknown argument {k!r} for this overload (expected one of {names})")
        if names.index(k) < len(args):
            raise OptionError(f"{fn}: argument {k!r} given twice")
        v[k] = x
    return v


def _recover(Em: np.ndarray, x1: np.ndarray, x2: np.ndarray, mask: Any, dist: float
             ) -> tuple[int, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """recoverPose on normalised homogeneous points, OpenCV's rule: of the four (R, t) of
    E = U diag(1, 1, 0) V^T ((R1, t), (R2, t), (R1, -t), (R2, -t)), the one with the most
    masked points whose linear (DLT) triangulation has 0 < depth < dist in both cameras.
    Returns (count, R, t (3, 1), mask (N, 1) uint8, good (N,), Q (4, N) homogeneous points)."""
    n = len(x1)
    keep = _mask_in(mask, n)
    keep = np.ones(n, bool) if keep is None else keep
    if not np.linalg.norm(Em) > 0:  # no essential matrix (a failed estimate): nothing in front
        return 0, np.eye(3), np.zeros((3, 1)), np.zeros((n, 1), np.uint8), np.zeros(n, bool), np.zeros((4, n))
    U, _, Vt = np.linalg.svd(Em)
    U = U * np.sign(np.linalg.det(U))
    Vt = Vt * np.sign(np.linalg.det(Vt))
    W = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    R1, R2, u3 = U @ W @ Vt, U @ W.T @ Vt, U[:, 2]
    P0 = np.concatenate([np.eye(3), np.zeros((3, 1))], 1)
    best = None
    # the DLT point of (R, -t) is that of (R, t) with w negated ([R | -t] (X, -w) = [R | t]
    # (X, w)), then signed to w >= 0 as triangulatePoints: two SVD passes for four candidates
    flip = np.array([1.0, 1.0, 1.0, -1.0])[:, None]
    Qs = [triangulatePoints(P0, np.concatenate([Rm, u3.reshape(3, 1)], 1), x1[:, :2].T, x2[:, :2].T)
          for Rm in (R1, R2)]
    Qs += [np.where(Q[3] > 0, -1.0, 1.0) * (Q * flip) for Q in Qs]
    for Rm, tv, Q in ((R1, u3, Qs[0]), (R2, u3, Qs[1]), (R1, -u3, Qs[2]), (R2, -u3, Qs[3])):
        with np.errstate(all="ignore"):
            X = Q[:3] / Q[3]
        z2 = Rm[2] @ X + tv[2]
        good = keep & (Q[2] * Q[3] > 0) & (X[2] < dist) & (z2 > 0) & (z2 < dist)
        if best is None or good.sum() > best[0].sum():
            best = (good, Rm, tv, Q)
    good, Rm, tv, Q = best
    if mask is None:
        out = _mask_out(good, 255)
    else:  # OpenCV keeps the caller's mask values on the points that pass (in place for (N, 1) uint8)
        vals = np.where(good, np.asarray(mask).reshape(-1), 0).astype(np.uint8)
        out = _mask_out(vals != 0, 1, mask, rows=False)
        out.reshape(-1)[:] = vals
    return int(good.sum()), Rm, tv.reshape(3, 1).copy(), out, good, Q


def _into(value: np.ndarray, dst: Any) -> np.ndarray:
    """``value`` written into a preallocated float64 output of its shape (cv2 writes such
    an R / t / E argument in place and returns it), else ``value`` itself."""
    if (isinstance(dst, np.ndarray) and dst.shape == value.shape and dst.dtype == np.float64
            and dst.flags.writeable):
        dst[...] = value
        return dst
    return value


def recoverPose(*args: Any, **kwargs: Any) -> tuple:
    """OpenCV 5's ``recoverPose`` overloads: the decomposition of E (cam2_from_cam1) with
    the most (masked) points in front of both cameras.

    * ``recoverPose(E, points1, points2, cameraMatrix[, R[, t[, mask]]]) -> retval, R, t, mask``;
    * ``recoverPose(E, points1, points2[, R[, t[, focal[, pp[, mask]]]]])``: K from focal, pp;
    * ``recoverPose(E, points1, points2, cameraMatrix, distanceThresh=d[, R[, t[, mask[,
      triangulatedPoints]]]]) -> retval, R, t, mask, triangulatedPoints`` (4 x N float64
      homogeneous points in camera 1, linear triangulation on the normalised points); as
      with cv2, a lone positional fifth argument selects the first form, not this one;
    * ``recoverPose(points1, points2, cameraMatrix1, distCoeffs1, cameraMatrix2, distCoeffs2[,
      E[, R[, t[, method[, prob[, threshold[, mask]]]]]]]) -> retval, E, R, t, mask``: E by
      :func:`findEssentialMat` (two cameras with distortion), then the decomposition.

    retval counts the points in front of both cameras and closer than distanceThresh (50
    in the overloads without it, in units of |t| = 1, as OpenCV) in both; R (3, 3) and the
    unit t (3, 1) are float64; the (N, 1) uint8 mask holds the input mask's value (255
    without one) on those points and 0 elsewhere, as OpenCV. Preallocated outputs are
    written in place as by cv2: float64 ``R`` (3, 3), ``t`` (3, 1), ``E`` (3, 3),
    ``triangulatedPoints`` (4, N) and a (N, 1) uint8 ``mask``.
    """
    if not args:
        raise OptionError("recoverPose: expected E, points1, points2, ... or points1, points2, cameraMatrix1, ...")
    if not _is_matrix3(args[0]) and "E" not in kwargs:
        # recoverPose(points1, points2, cameraMatrix1, distCoeffs1, cameraMatrix2, distCoeffs2, ...)
        if len(args) < 2:
            raise OptionError("recoverPose: expected points1, points2, cameraMatrix1, distCoeffs1, ...")
        names = ("cameraMatrix1", "distCoeffs1", "cameraMatrix2", "distCoeffs2", "E", "R", "t", "method",
                 "prob", "threshold", "mask")
        defaults = (None, None, None, None, None, None, None, RANSAC, 0.999, 1.0, None)
        v = _bind(names, defaults, args[2:], kwargs, "recoverPose")
        p1, p2 = _points(args[0], "points1"), _points(args[1], "points2")
        cam1 = as_camera(_matrix(v["cameraMatrix1"], "cameraMatrix1"), _dist(v["distCoeffs1"], "distCoeffs1"))
        cam2 = as_camera(_matrix(v["cameraMatrix2"], "cameraMatrix2"), _dist(v["distCoeffs2"], "distCoeffs2"))
        E, emask = _essential(p1, p2, cam1, cam2, v["method"], v["prob"], v["threshold"], 1000, v["mask"])
        x1 = np.concatenate([np.asarray(cam1.undistort(p1)), np.ones((len(p1), 1))], -1)
        x2 = np.concatenate([np.asarray(cam2.undistort(p2)), np.ones((len(p2), 1))], -1)
        cnt, Rm, tv, out, _, _ = _recover(E, x1, x2, emask, 50.0)
        return cnt, _into(E, v["E"]), _into(Rm, v["R"]), _into(tv, v["t"]), out
    names3 = ("E", "points1", "points2")
    head = dict(zip(names3, args[:3]))
    for k in names3:
        if k in kwargs:
            head[k] = kwargs.pop(k)
    if len(head) < 3:
        raise OptionError("recoverPose: expected E, points1, points2")
    rest = args[3:]
    Em = _matrix(head["E"], "E")
    p1, p2 = _points(head["points1"], "points1"), _points(head["points2"], "points2")
    if len(p1) != len(p2):
        raise ShapeError(f"points1, points2: numbers of points differ ({len(p1)} vs {len(p2)})")
    # as cv2's overload resolution: the distanceThresh form by keyword, or positionally
    # only with more arguments than (cameraMatrix, R, t, mask)
    with_thresh = "distanceThresh" in kwargs or len(rest) > 4
    if with_thresh:
        names = ("cameraMatrix", "distanceThresh", "R", "t", "mask", "triangulatedPoints")
        v = _bind(names, (None, 50.0, None, None, None, None), rest, kwargs, "recoverPose")
        K = _matrix(v["cameraMatrix"], "cameraMatrix")
    elif (rest and np.ndim(rest[0]) >= 2 and "focal" not in kwargs and "pp" not in kwargs) or "cameraMatrix" in kwargs:
        names = ("cameraMatrix", "R", "t", "mask")
        v = _bind(names, (None, None, None, None), rest, kwargs, "recoverPose")
        K = _matrix(v["cameraMatrix"], "cameraMatrix")
    else:
        names = ("R", "t", "focal", "pp", "mask")
        v = _bind(names, (None, None, 1.0, (0.0, 0.0), None), rest, kwargs, "recoverPose")
        K = _focal_pp(v["focal"], v["pp"])
    cam = as_camera(K)
    x1 = np.concatenate([np.asarray(cam.undistort(p1)), np.ones((len(p1), 1))], -1)
    x2 = np.concatenate([np.asarray(cam.undistort(p2)), np.ones((len(p2), 1))], -1)
    dist = float(v["distanceThresh"]) if with_thresh else 50.0
    cnt, Rm, tv, out, _, Q = _recover(Em, x1, x2, v["mask"], dist)
    Rm, tv = _into(Rm, v["R"]), _into(tv, v["t"])
    if with_thresh:
        return cnt, Rm, tv, out, _into(Q, v["triangulatedPoints"])
    return cnt, Rm, tv, out


def findHomography(srcPoints: Any, dstPoints: Any, method: Any = 0,
                   ransacReprojThreshold: Any = 3.0, mask: Any = None, maxIters: int = 2000,
                   confidence: float = 0.995, *, params: Any = None
                   ) -> tuple[np.ndarray | None, np.ndarray | None]:
    """``cv2.findHomography(srcPoints, dstPoints[, method[, ransacReprojThreshold[, mask[,
    maxIters[, confidence]]]]]) -> retval, mask`` and ``cv2.findHomography(srcPoints,
    dstPoints, params[, mask])`` (a ``UsacParams``): H (3, 3) float64 with H[2, 2] = 1 and
    the (N, 1) uint8 mask, x2 ~ H x1 in pixels.

    ``method=0``: DLT on all points, then OpenCV's refinement: Levenberg-Marquardt on the
    forward transfer error sum |x2 - pi(H x1)|^2; the mask, as cv2's, marks the points whose
    forward error under H is at most ``ransacReprojThreshold``. A robust flag (``RANSAC``, ``LMEDS``, ``RHO``,
    ``USAC_*``): gavision's 4-point RANSAC (MSAC + LO) with the transfer-error threshold, the
    same forward refinement on its inliers, and the mask of the points whose forward error
    under the returned H is at most the threshold. ``mask`` is output-only (a
    preallocated (N, 1) uint8 array is written in place); a ``confidence`` outside (0, 1)
    becomes 0.99. Points: (N, 2) / (N, 1, 2) / (1, N, 2) / (2, N), or homogeneous (N, 3)
    / (3, N). A failed estimate gives ``(None, zero mask)`` (OpenCV returns an empty
    matrix).
    """

    if _is_params(method) or params is not None:
        method, ransacReprojThreshold, confidence, maxIters, mask = _params_form(
            method, params, ransacReprojThreshold, mask)
    p1, p2 = _points(srcPoints, "srcPoints"), _points(dstPoints, "dstPoints")
    if len(p1) != len(p2):
        raise ShapeError(f"srcPoints, dstPoints: numbers of points differ ({len(p1)} vs {len(p2)})")
    if len(p1) < 4:
        raise ShapeError(f"srcPoints: a homography needs at least 4 points, got {len(p1)}")
    if method != 0 and method not in _ROBUST:
        raise OptionError(f"method: expected 0 or one of OpenCV's robust flags, got {method!r}")
    thr = float(ransacReprojThreshold)
    if not thr > 0:
        thr = 3.0  # OpenCV's rule for a non-positive threshold (method 0's mask too)
    opts = None if method == 0 else _exact_minimal(_opts(thr, confidence, maxIters), len(p1), 4)
    # OpenCV's refinement: LM on the forward transfer error, in the core; the inliers are
    # the points whose forward error under the returned H is within the threshold
    est = estimate_homography(p1, p2, ransac=opts, refine_error="forward")
    if not bool(est.success):
        return None, _mask_out(np.zeros(len(p1), bool), 1, mask, rows=False)
    H = np.asarray(est.matrix, np.float64)
    inl = np.asarray(est.inliers, bool)
    if method == 0:  # as cv2: the mask of the points within the threshold under H, not all ones
        q = np.concatenate([p1, np.ones((len(p1), 1))], 1) @ H.T
        with np.errstate(all="ignore"):
            inl = np.linalg.norm(q[:, :2] / q[:, 2:] - p2, axis=1) <= thr
    return H, _mask_out(inl, 1, mask, rows=False)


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


def _sampson_distance(F: np.ndarray, p1: np.ndarray, p2: np.ndarray) -> np.ndarray:
    """|Sampson error| of x2^T F x1 = 0 in pixels (:func:`gavision.two_view.sampson_errors`
    on the homogeneous points); inf where it is not finite."""
    with np.errstate(all="ignore"):
        d = np.abs(sampson_errors(F, np.column_stack([p1, np.ones(len(p1))]),
                                  np.column_stack([p2, np.ones(len(p2))])))
    return np.where(np.isfinite(d), d, np.inf)


def _seven_point_degenerate(p1: np.ndarray, p2: np.ndarray) -> bool:
    """True when seven matches do not determine F: the 7 x 9 system x2^T F x1 = 0 (on
    Hartley-normalised points) has a null space of dimension > 2, or det(a F1 + b F2)
    vanishes on the whole pencil of its two null vectors (e.g. three matches sharing one
    point of an image, which must then be the epipole, or x2 = x1 everywhere). OpenCV
    returns no matrix for such data; gavision's seven-point solver would return roots of a
    cubic that is zero up to rounding."""
    T1, T2 = hartley_normalisation(p1), hartley_normalisation(p2)
    a = p1 @ T1[:2, :2].T + T1[:2, 2]
    b = p2 @ T2[:2, :2].T + T2[:2, 2]
    h1 = np.column_stack([a, np.ones(len(a))])
    h2 = np.column_stack([b, np.ones(len(b))])
    A = (h2[:, :, None] * h1[:, None, :]).reshape(len(a), 9)
    _, sv, vt = np.linalg.svd(A)
    if not np.isfinite(sv).all() or sv[min(6, len(sv) - 1)] <= 1e-10 * sv[0]:
        return True
    F1, F2 = vt[-1].reshape(3, 3), vt[-2].reshape(3, 3)
    th = np.linspace(0.0, np.pi, 7, endpoint=False)
    dets = [abs(np.linalg.det(np.cos(t) * F1 + np.sin(t) * F2)) for t in th]
    return max(dets) <= 1e-10


def _scaled_f(F: np.ndarray) -> np.ndarray:
    return F / F[2, 2] if abs(F[2, 2]) > 1e-12 * np.linalg.norm(F) else F / np.linalg.norm(F)


def findFundamentalMat(points1: Any, points2: Any, method: Any = FM_RANSAC,
                       ransacReprojThreshold: Any = 3.0, confidence: float = 0.99,
                       maxIters: Any = 1000, mask: Any = None, *, params: Any = None
                       ) -> tuple[np.ndarray | None, np.ndarray | None]:
    """``cv2.findFundamentalMat(points1, points2, method, ransacReprojThreshold, confidence,
    maxIters[, mask])``, ``(points1, points2[, method[, ransacReprojThreshold[, confidence[,
    mask]]]])`` and ``(points1, points2, params[, mask])`` (a ``UsacParams``) -> retval,
    mask: F (x2^T F x1 = 0, pixels), (3, 3) float64 with F[2, 2] = 1 (when not near zero),
    and the (N, 1) uint8 mask.

    OpenCV's method rules: ``FM_8POINT`` (exactly): normalised eight-point on all points
    (linear: neither the Sampson-reweighted refit nor the plane check of
    :func:`gavision.estimate_fundamental`, as cv2), mask all ones; 7 points with any non-USAC method: the seven-point solver, every real
    solution stacked (3k, 3) (none when the seven matches do not determine F, e.g. three
    of them share one point of an image, as OpenCV); otherwise (``FM_RANSAC``, ``FM_LMEDS``, either or-ed with
    ``FM_7POINT`` / ``FM_8POINT``, ``FM_7POINT`` with N != 7, ``USAC_*``): seven-point
    RANSAC on the Sampson distance in pixels (gavision's MSAC + LO for every robust flag),
    the mask being the points within the threshold of the returned F. A threshold <= 0
    becomes 3 and a confidence outside (0, 1) 0.99, as in OpenCV. ``mask`` is output-only
    (a preallocated (N, 1) or (1, N) uint8 array is written in place). Points: (N, 2) /
    (N, 1, 2) / (1, N, 2) / (2, N), or homogeneous (N, 3) / (3, N). Failure: ``(None,
    zero mask)`` (OpenCV: an empty matrix). The robust flags run gavision's DEGENSAC plane
    check: on a scene whose inliers one homography explains (a plane, F undefined) the
    result is that failure where cv2's ``FM_RANSAC`` / ``FM_LMEDS`` return an arbitrary F
    (3 of OpenCV's 13 chessboard stereo pairs at 3 px); ``FM_8POINT`` never checks, as cv2.
    """

    if _is_params(method) or params is not None:
        method, ransacReprojThreshold, confidence, maxIters, mask = _params_form(
            method, params, ransacReprojThreshold, mask)
    if maxIters is not None and not np.isscalar(maxIters):  # (p1, p2, method, thr, confidence, mask)
        mask, maxIters = maxIters, 1000
    p1, p2 = _points(points1, "points1"), _points(points2, "points2")
    n = len(p1)
    if n != len(p2):
        raise ShapeError(f"points1, points2: numbers of points differ ({n} vs {len(p2)})")
    if n < 7:
        raise ShapeError(f"points1: a fundamental matrix needs at least 7 points, got {n}")
    if isinstance(method, bool) or not isinstance(method, (int, np.integer)):
        raise OptionError(f"method: expected an OpenCV flag (FM_*, RANSAC, LMEDS, USAC_*), got {method!r}")
    method = int(method)
    usac = method in _ROBUST and method >= USAC_DEFAULT
    if not usac and (method <= 0 or method & ~(FM_7POINT | FM_8POINT | FM_LMEDS | FM_RANSAC)
                     or (method & FM_LMEDS and method & FM_RANSAC)):
        raise OptionError(f"method: expected FM_7POINT, FM_8POINT, FM_LMEDS, FM_RANSAC (or-ed with "
                          f"FM_8POINT) or a USAC_* flag, got {method!r}")
    if n == 7 and _seven_point_degenerate(p1, p2):
        return None, _mask_out(np.zeros(7, bool), 1, mask)
    if not usac and n == 7:
        Fs, v = fundamental_seven_point(p1, p2)
        sols = [_scaled_f(Fs[i]) for i in np.flatnonzero(v)]
        if not sols:
            return None, _mask_out(np.zeros(7, bool), 1, mask)
        return np.concatenate(sols, 0), _mask_out(np.ones(7, bool), 1, mask)
    if method == FM_8POINT:  # cv2's: the linear eight-point alone (no Sampson refit, no plane test)
        est = estimate_fundamental(p1, p2, ransac=None, refine=False, plane_check=False)
        if not bool(est.success):
            return None, _mask_out(np.zeros(n, bool), 1, mask)
        return _scaled_f(np.asarray(est.matrix, np.float64)), _mask_out(np.ones(n, bool), 1, mask)
    thr = float(ransacReprojThreshold)
    thr = thr if thr > 0 else 3.0
    est = estimate_fundamental(p1, p2, ransac=_exact_minimal(_opts(thr, confidence, maxIters), n, 7))
    if not bool(est.success):
        return None, _mask_out(np.zeros(n, bool), 1, mask)
    F = _scaled_f(np.asarray(est.matrix, np.float64))
    return F, _mask_out(_sampson_distance(F, p1, p2) <= thr, 1, mask)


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
