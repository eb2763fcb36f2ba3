"""OpenCV-compatible front ends: switch a pipeline by changing ``cv2.solvePnP`` to
``gavision.cv.solvePnP``.

Same names, argument order, defaults, input layouts and return values as OpenCV 5's
``calib3d`` functions, computed by gavision's estimators:

* points: ``(N, 2)`` / ``(N, 3)``, OpenCV's channel layouts ``(N, 1, k)`` and ``(1, N, k)``,
  float32 or float64 arrays or nested lists (any real dtype; OpenCV itself refuses int);
* ``cameraMatrix`` 3x3 (a skew below ``camera.SKEW_TOLERANCE`` is dropped) and
  ``distCoeffs`` ``None``, empty, or 4, 5, 8, 12 or 14 coefficients in any of OpenCV's
  shapes (rational, thin-prism and tilted models; see :mod:`gavision.camera`);
* rvec / tvec in as ``(3,)``, ``(3, 1)`` or ``(1, 3)``; out as OpenCV gives them:
  ``(3, 1)`` float64 (``solvePnPRefineLM`` keeps the input's shape, as OpenCV does);
  inliers ``(M, 1)`` int32, or ``None`` when RANSAC fails.

Pose convention (OpenCV's, gavision's cam_from_world): ``x_cam = R(rvec) X + tvec`` with
``R(rvec)`` the Rodrigues matrix, i.e. the rotor ``exp(-I rvec / 2)``.

Where gavision differs, on purpose:

* ``retval`` is ``False`` wherever gavision's honesty checks fail (status not OK:
  degenerate or ambiguous data, points behind the camera, no convergence, too few
  inliers, support no better than chance); OpenCV returns ``True`` with a garbage pose
  in several such cases (e.g. SQPNP on 3 points, RANSAC on pure noise). The returned
  rvec / tvec are then gavision's finite best effort.
* ``flags`` choose OpenCV's solver; gavision has one global solver for N >= 4 (P3P
  hypotheses on spread triplets, then Levenberg-Marquardt on the pixel error), so
  SOLVEPNP_ITERATIVE, EPNP, SQPNP, IPPE and IPPE_SQUARE all give the least-squares
  reprojection optimum (OpenCV's EPNP / SQPNP / IPPE stop at their own closed forms,
  which are not the optimum under noise; ITERATIVE converges to the same optimum).
  SOLVEPNP_P3P and SOLVEPNP_AP3P run gavision's minimal solver without refinement
  (method="p3p", ``refine=False``). The accepted flags are the names in ``SOLVEPNP``.
* ``solvePnPRansac`` uses gavision's RANSAC (P3P minimal samples, MSAC score, local
  optimisation, significance test) with ``threshold = reprojectionError``,
  ``confidence`` and ``max_iterations = iterationsCount``. Its stopping rule is the exact
  one of Schoenberger, Larsson & Pollefeys 2025, 3 x log(1 - confidence) /
  log(1 - prod_{i<3} (I - i) / (N - i)) for I inliers of N (with a 3-point sample),
  where OpenCV uses log(1 - confidence) / log(1 - w^5) for the inlier ratio w and a
  5-point EPnP sample (4-point P3P for flags P3P / AP3P); both never exceed
  ``iterationsCount``. As in OpenCV, the returned pose is then re-estimated by least
  squares on the inliers (OpenCV: the ``flags`` solver; here LM on the l2 loss), and
  ``inliers`` is RANSAC's set. Correspondences with NaN or infinite coordinates are
  excluded up front and counted as outliers (OpenCV and pycolmap treat a missing depth
  this way); the returned indices refer to the caller's arrays.
* ``useExtrinsicGuess`` is honoured by ``solvePnP`` / ``solvePnPGeneric`` (LM from the
  guess, for every flag) and ignored by ``solvePnPRansac`` (gavision's RANSAC needs no
  start).
* ``solvePnPGeneric`` returns gavision's single solution (OpenCV lists up to four for
  P3P / AP3P / IPPE); ``retval`` is the number of solutions, 0 on failure.

Requires nothing beyond numpy: OpenCV itself is needed only for ``cv2.UsacParams``
objects passed as ``params=`` (read by attribute).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

import gavision as gv

from .camera import Camera, camera_from_matrix
from .errors import OptionError, ShapeError
from .rotor import Rotor
from .cv_two_view import (  # two-view front ends
    findEssentialMat,
    recoverPose,
    findHomography,
    decomposeHomographyMat,
    findFundamentalMat,
    triangulatePoints,
)

Array = Any

__all__ = [
    "solvePnP",
    "solvePnPRansac",
    "solvePnPRefineLM",
    "solvePnPGeneric",
    "Rodrigues",
    "projectPoints",
    "estimateAffine3D",
    "estimateRigid3D",
    "SOLVEPNP",
    "SOLVEPNP_ITERATIVE",
    "SOLVEPNP_EPNP",
    "SOLVEPNP_P3P",
    "SOLVEPNP_AP3P",
    "SOLVEPNP_IPPE",
    "SOLVEPNP_IPPE_SQUARE",
    "SOLVEPNP_SQPNP",
    "findEssentialMat",
    "recoverPose",
    "findHomography",
    "decomposeHomographyMat",
    "findFundamentalMat",
    "triangulatePoints",
]

# OpenCV 5's values (renumbered from 4.x: DLS and UPnP were removed); names are the contract
SOLVEPNP_ITERATIVE = 0
SOLVEPNP_EPNP = 1
SOLVEPNP_P3P = 2
SOLVEPNP_AP3P = 3
SOLVEPNP_IPPE = 4
SOLVEPNP_IPPE_SQUARE = 5
SOLVEPNP_SQPNP = 6

#: flag name -> (value, gavision method, refine): what each OpenCV flag runs here
SOLVEPNP: dict[str, tuple[int, str, bool]] = {
    "SOLVEPNP_ITERATIVE": (SOLVEPNP_ITERATIVE, "auto", True),
    "SOLVEPNP_EPNP": (SOLVEPNP_EPNP, "auto", True),
    "SOLVEPNP_P3P": (SOLVEPNP_P3P, "p3p", False),
    "SOLVEPNP_AP3P": (SOLVEPNP_AP3P, "p3p", False),
    "SOLVEPNP_IPPE": (SOLVEPNP_IPPE, "auto", True),
    "SOLVEPNP_IPPE_SQUARE": (SOLVEPNP_IPPE_SQUARE, "auto", True),
    "SOLVEPNP_SQPNP": (SOLVEPNP_SQPNP, "auto", True),
}
_BY_VALUE = {v[0]: (k, v[1], v[2]) for k, v in SOLVEPNP.items()}

_TERM_COUNT, _TERM_EPS = 1, 2  # cv2.TERM_CRITERIA_COUNT / _EPS
_FLT_EPSILON = float(np.finfo(np.float32).eps)


# --------------------------------------------------------------------------------------------
# input conversion (OpenCV layouts -> gavision shapes)
# --------------------------------------------------------------------------------------------
def _points(x: Any, k: int, name: str) -> np.ndarray:
    """(N, k) float64 from OpenCV's (N, k), (N, 1, k), (1, N, k) layouts or nested lists."""
    try:
        a = np.asarray(x)
    except (TypeError, ValueError) as exc:
        raise ShapeError(f"{name}: cannot convert to an array ({exc})") from None
    if a.dtype.kind not in "biuf":
        raise ShapeError(f"{name}: expected real numbers, got dtype {a.dtype}")
    if a.ndim == 3 and a.shape[-1] == k and 1 in a.shape[:2]:
        a = a.reshape(-1, k)
    if a.ndim != 2 or a.shape[-1] != k:
        raise ShapeError(
            f"{name}: expected shape (N, {k}), (N, 1, {k}) or (1, N, {k}), got {a.shape}"
        )
    return a.astype(np.float64)


def _pair(objectPoints: Any, imagePoints: Any) -> tuple[np.ndarray, np.ndarray]:
    X = _points(objectPoints, 3, "objectPoints")
    u = _points(imagePoints, 2, "imagePoints")
    if len(X) != len(u):
        raise ShapeError(
            f"objectPoints, imagePoints: numbers of points differ ({len(X)} vs {len(u)})"
        )
    return X, u


def _vec3(v: Any, name: str) -> np.ndarray:
    """(3,) float64 from (3,), (3, 1), (1, 3) or a list."""
    a = np.asarray(v, dtype=np.float64)
    if a.size != 3 or (a.ndim == 2 and 1 not in a.shape) or a.ndim > 2:
        raise ShapeError(f"{name}: expected 3 values, shape (3,), (3, 1) or (1, 3), got {a.shape}")
    return a.reshape(3)


def _camera(cameraMatrix: Any, distCoeffs: Any) -> Camera:
    if distCoeffs is not None and np.size(distCoeffs) == 0:
        distCoeffs = None
    return camera_from_matrix(cameraMatrix, distCoeffs)  # parsed once per (K, dist) values


def _flag(flags: Any) -> tuple[str, str, bool]:
    if isinstance(flags, str):
        key = flags.upper()
        key = key if key.startswith("SOLVEPNP_") else "SOLVEPNP_" + key
        if key in SOLVEPNP:
            v = SOLVEPNP[key]
            return key, v[1], v[2]
    elif isinstance(flags, (int, np.integer)) and int(flags) in _BY_VALUE:
        return _BY_VALUE[int(flags)]
    raise OptionError(
        f"flags: expected one of OpenCV 5's SOLVEPNP_* flags {sorted(SOLVEPNP)} (values "
        f"{sorted(_BY_VALUE)}), got {flags!r}"
    )


def _col(v: Any) -> np.ndarray:
    return np.ascontiguousarray(np.asarray(v, dtype=np.float64).reshape(3, 1))


def _pose_out(est: Any) -> tuple[np.ndarray, np.ndarray]:
    rvec = Rotor(np.asarray(est.rotor.components, dtype=np.float64)).as_rotvec()
    return _col(rvec), _col(est.translation)


def _guess(rvec: Any, tvec: Any) -> tuple[Rotor, np.ndarray]:
    if rvec is None or tvec is None:
        raise OptionError("rvec, tvec: useExtrinsicGuess=True needs both an rvec and a tvec")
    return Rotor.from_rotvec(_vec3(rvec, "rvec")), _vec3(tvec, "tvec")


def _criteria(criteria: Any, default_count: int, default_eps: float) -> tuple[int, float]:
    if criteria is None:
        return default_count, default_eps
    try:
        kind, count, eps = criteria
    except (TypeError, ValueError):
        raise OptionError(
            f"criteria: expected (type, maxCount, epsilon) as cv2.TermCriteria, got {criteria!r}"
        ) from None
    count = int(count) if int(kind) & _TERM_COUNT else default_count
    eps = float(eps) if int(kind) & _TERM_EPS else default_eps
    if count < 1:
        raise OptionError(f"criteria: maxCount must be >= 1, got {count}")
    return count, eps


# --------------------------------------------------------------------------------------------
# PnP
# --------------------------------------------------------------------------------------------
def _solve(X: np.ndarray, u: np.ndarray, cam: Camera, flags: Any, rvec: Any, tvec: Any,
           useExtrinsicGuess: bool) -> Any:
    name, method, refine = _flag(flags)
    if name in ("SOLVEPNP_P3P", "SOLVEPNP_AP3P") and len(X) < 3:
        raise ShapeError(f"objectPoints: {name} needs at least 3 points, got {len(X)}")
    if useExtrinsicGuess:
        return gv.refine_absolute_pose(u, X, cam, _guess(rvec, tvec), loss="l2")
    return gv.estimate_absolute_pose(u, X, cam, method=method, refine=refine, loss="l2")


def solvePnP(
    objectPoints: Array,
    imagePoints: Array,
    cameraMatrix: Array,
    distCoeffs: Array | None,
    rvec: Array | None = None,
    tvec: Array | None = None,
    useExtrinsicGuess: bool = False,
    flags: int = SOLVEPNP_ITERATIVE,
) -> tuple[bool, np.ndarray, np.ndarray]:
    """Object pose from N >= 3 3D-2D correspondences, as ``cv2.solvePnP``.

    Minimises sum_i |project(R(rvec) X_i + tvec) - u_i|^2 (pixels, distortion included)
    with gavision's global initialisation and Levenberg-Marquardt
    (:func:`gavision.estimate_absolute_pose` with ``loss="l2"``; from the guess with
    :func:`gavision.refine_absolute_pose` when ``useExtrinsicGuess``). See the module
    docstring for the mapping of ``flags``.

    Args:
        objectPoints: (N, 3), (N, 1, 3) or (1, N, 3) points in the object (world) frame.
        imagePoints: (N, 2), (N, 1, 2) or (1, N, 2) observed (distorted) pixels.
        cameraMatrix: 3x3 K. distCoeffs: None / empty / 4, 5, 8, 12 or 14 coefficients.
        rvec, tvec: initial guess (used only with ``useExtrinsicGuess=True``).
        flags: a ``SOLVEPNP_*`` value (``cv2.SOLVEPNP_SQPNP`` works) or its name.

    Returns:
        ``(retval, rvec, tvec)``: ``retval`` False where gavision reports failure;
        rvec, tvec (3, 1) float64 (cam_from_world: x_cam = R(rvec) X + tvec).

    Raises:
        ShapeError: unsupported layouts, mismatched N, N < 3. NonFiniteError: NaN / inf
        (without RANSAC nothing may be excluded silently). OptionError: unknown flags.
    """
    X, u = _pair(objectPoints, imagePoints)
    est = _solve(X, u, _camera(cameraMatrix, distCoeffs), flags, rvec, tvec, useExtrinsicGuess)
    r, t = _pose_out(est)
    return bool(est.success), r, t


def solvePnPGeneric(
    objectPoints: Array,
    imagePoints: Array,
    cameraMatrix: Array,
    distCoeffs: Array | None,
    rvecs: Any = None,
    tvecs: Any = None,
    useExtrinsicGuess: bool = False,
    flags: int = SOLVEPNP_ITERATIVE,
    rvec: Array | None = None,
    tvec: Array | None = None,
    reprojectionError: Any = None,
) -> tuple[int, tuple, tuple, np.ndarray | None]:
    """``cv2.solvePnPGeneric``: ``(retval, rvecs, tvecs, reprojectionError)``.

    gavision returns its single solution (:func:`solvePnP`), so ``retval`` is 1 with
    tuples of one (3, 1) float64 rvec / tvec and ``reprojectionError`` (1, 1) float64
    (OpenCV's definition, RMS per coordinate: sqrt(sum_i |e_i|^2 / (2 N)) pixels), or
    ``(0, (), (), None)`` on failure.
    ``rvecs``, ``tvecs``, ``reprojectionError`` in are output buffers in OpenCV and
    ignored here.
    """
    X, u = _pair(objectPoints, imagePoints)
    est = _solve(X, u, _camera(cameraMatrix, distCoeffs), flags, rvec, tvec, useExtrinsicGuess)
    if not bool(est.success):
        return 0, (), (), None
    r, t = _pose_out(est)
    # OpenCV's RMS is per coordinate, sqrt(sum |e_i|^2 / (2 N)); gavision's is per point
    err = np.array([[float(est.reprojection_rmse) / math.sqrt(2.0)]], dtype=np.float64)
    return 1, (r,), (t,), err


def solvePnPRefineLM(
    objectPoints: Array,
    imagePoints: Array,
    cameraMatrix: Array,
    distCoeffs: Array | None,
    rvec: Array,
    tvec: Array,
    criteria: Any = None,
) -> tuple[np.ndarray, np.ndarray]:
    """``cv2.solvePnPRefineLM``: least-squares LM refinement from (rvec, tvec).

    :func:`gavision.refine_absolute_pose` with ``loss="l2"``; ``criteria`` =
    ``(type, maxCount, epsilon)`` as OpenCV's (default ``(COUNT + EPS, 20, FLT_EPSILON)``):
    maxCount caps the iterations, epsilon is the step tolerance.

    Returns:
        ``(rvec, tvec)`` float64 in the shapes they came in. (OpenCV 5 refines only (3, 1)
        guesses: given (3,) or (1, 3) arrays it silently returns them unchanged; here every
        accepted shape is refined.)
        OpenCV has no success flag here; a refinement that gavision reports as failed
        (e.g. most points behind the camera) still returns its finite pose.
    """
    X, u = _pair(objectPoints, imagePoints)
    count, eps = _criteria(criteria, 20, _FLT_EPSILON)
    cam = _camera(cameraMatrix, distCoeffs)
    est = gv.refine_absolute_pose(u, X, cam, _guess(rvec, tvec), loss="l2",
                                  max_iterations=count, tolerance=eps)
    r, t = _pose_out(est)
    return r.reshape(np.shape(rvec)), t.reshape(np.shape(tvec))


def _finite_rows(X: np.ndarray, u: np.ndarray) -> np.ndarray:
    return np.flatnonzero(np.isfinite(X).all(axis=1) & np.isfinite(u).all(axis=1))


def solvePnPRansac(
    objectPoints: Array,
    imagePoints: Array,
    cameraMatrix: Array,
    distCoeffs: Array | None,
    rvec: Array | None = None,
    tvec: Array | None = None,
    useExtrinsicGuess: bool = False,
    iterationsCount: int = 100,
    reprojectionError: float = 8.0,
    confidence: float = 0.99,
    inliers: Any = None,
    flags: int = SOLVEPNP_ITERATIVE,
    *,
    params: Any = None,
) -> tuple:
    """``cv2.solvePnPRansac``: object pose robust to wrong correspondences.

    gavision's RANSAC (:func:`gavision.estimate_absolute_pose` with ``ransac=``
    ``RansacOptions(threshold=reprojectionError, confidence=confidence,
    max_iterations=iterationsCount, min_iterations=1)``), then LM on the l2 loss over the
    inliers; the differences from OpenCV's stopping rule and the handling of
    non-finite correspondences (excluded, reported as outliers) are in the module
    docstring. ``rvec``, ``tvec``, ``useExtrinsicGuess`` and ``inliers`` are accepted
    for OpenCV's signature; the guess is not used.

    ``params``: a ``cv2.UsacParams`` selects OpenCV's USAC overload (``threshold``,
    ``confidence``, ``maxIterations`` are read from it); the return value then has
    OpenCV's USAC form ``(retval, cameraMatrix, rvec, tvec, inliers)``.

    Returns:
        ``(retval, rvec, tvec, inliers)``: rvec, tvec (3, 1) float64; ``inliers`` (M, 1)
        int32 indices into the caller's arrays, ``None`` when ``retval`` is False (as
        OpenCV); rvec / tvec are then gavision's finite best effort (zeros when fewer
        than 4 finite correspondences remain).
    """
    X, u = _pair(objectPoints, imagePoints)
    if params is not None:
        iterationsCount = int(params.maxIterations)
        reprojectionError = float(params.threshold)
        confidence = float(params.confidence)
    cam = _camera(cameraMatrix, distCoeffs)
    _flag(flags)  # validated; the minimal solver is always P3P
    if int(iterationsCount) < 1:
        raise OptionError(f"iterationsCount: expected >= 1, got {iterationsCount}")
    keep = _finite_rows(X, u)
    zero = np.zeros((3, 1))
    if len(keep) < 4:
        out: tuple = (False, zero, zero.copy(), None)
    else:
        opts = gv.RansacOptions(threshold=float(reprojectionError), confidence=float(confidence),
                                max_iterations=int(iterationsCount), min_iterations=1)
        Xk, uk = X[keep], u[keep]
        est = gv.estimate_absolute_pose(uk, Xk, cam, ransac=opts)
        mask = np.asarray(est.inliers, dtype=bool)
        if bool(est.success):
            # OpenCV's final step: least squares on the inliers
            fin = gv.refine_absolute_pose(uk, Xk, cam, est, weights=mask.astype(np.float64),
                                          loss="l2")
            if bool(fin.success):
                est = fin
        r, t = _pose_out(est)
        ok = bool(est.success)
        idx = keep[mask].astype(np.int32).reshape(-1, 1) if ok else None
        out = (ok, r, t, idx)
    if params is not None:
        return out[0], np.asarray(cameraMatrix, dtype=np.float64), out[1], out[2], out[3]
    return out


# --------------------------------------------------------------------------------------------
# Rodrigues
# --------------------------------------------------------------------------------------------
def _skew(v: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def _rodrigues_vec(r: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """R = I + a [r]x + b [r]x^2 (a = sin t / t, b = (1 - cos t) / t^2) and dR / dr as
    OpenCV's 3x9 layout (row i = d vec(R) / d r_i, vec row-major)."""
    t2 = float(r @ r)
    t = math.sqrt(t2)
    if t < 1e-3:  # series: the closed forms cancel catastrophically
        a = 1.0 - t2 / 6.0 + t2 * t2 / 120.0
        b = 0.5 - t2 / 24.0 + t2 * t2 / 720.0
        da = -1.0 / 3.0 + t2 / 30.0  # (da/dt) / t
        db = -1.0 / 12.0 + t2 / 180.0  # (db/dt) / t
    else:
        s, c = math.sin(t), math.cos(t)
        a, b = s / t, (1.0 - c) / t2
        da = (t * c - s) / (t2 * t)
        db = (t * s - 2.0 * (1.0 - c)) / (t2 * t2)
    S = _skew(r)
    S2 = S @ S
    R = np.eye(3) + a * S + b * S2
    J = np.empty((3, 9))
    for i in range(3):
        E = _skew(np.eye(3)[i])
        dR = a * E + b * (E @ S + S @ E) + r[i] * (da * S + db * S2)
        J[i] = dR.reshape(9)
    return R, J


def _rodrigues_mat(M: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """OpenCV's matrix -> vector conversion and its 9x3 Jacobian (OpenCV's formula: the
    input is first projected onto SO(3) by SVD, which the Jacobian does not differentiate)."""
    U, _, Vt = np.linalg.svd(M)
    R = U @ Vt
    rx, ry, rz = R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]
    s = math.sqrt((rx * rx + ry * ry + rz * rz) * 0.25)
    c = min(max((np.trace(R) - 1.0) * 0.5, -1.0), 1.0)
    theta = math.acos(c)
    J = np.zeros((3, 9))
    if s < 1e-5:
        if c > 0:  # rotation by a small angle: r = (R - R^T)^v / 2 to first order
            r = np.zeros(3)
            J.flat[[5, 15, 19]] = -0.5
            J.flat[[7, 11, 21]] = 0.5
        else:  # near pi: axis from the diagonal of (R + I) / 2, signs from the off-diagonal
            d = np.sqrt(np.maximum((np.diag(R) + 1.0) * 0.5, 0.0))
            if R[0, 1] < 0:
                d[1] = -d[1]
            if R[0, 2] < 0:
                d[2] = -d[2]
            smallest_x = abs(d[0]) < abs(d[1]) and abs(d[0]) < abs(d[2])
            if smallest_x and (R[1, 2] > 0) != (d[1] * d[2] > 0):
                d[2] = -d[2]
            r = d / np.linalg.norm(d) * theta
        return r, J.T.copy()
    vth = 1.0 / (2.0 * s)
    dtheta_dtr = -1.0 / s
    dvth_dtheta = -vth * c / s
    d1 = 0.5 * dvth_dtheta * dtheta_dtr
    d2 = 0.5 * dtheta_dtr
    dvardR = np.array([
        [0, 0, 0, 0, 0, -1, 0, 1, 0],
        [0, 0, 1, 0, 0, 0, -1, 0, 0],
        [0, -1, 0, 1, 0, 0, 0, 0, 0],
        [d1, 0, 0, 0, d1, 0, 0, 0, d1],
        [d2, 0, 0, 0, d2, 0, 0, 0, d2],
    ], dtype=np.float64)
    dvar2dvar = np.array([
        [vth, 0, 0, rx, 0],
        [0, vth, 0, ry, 0],
        [0, 0, vth, rz, 0],
        [0, 0, 0, 0, 1],
    ])
    domegadvar2 = np.array([
        [theta, 0, 0, rx * vth],
        [0, theta, 0, ry * vth],
        [0, 0, theta, rz * vth],
    ])
    J = domegadvar2 @ dvar2dvar @ dvardR
    r = np.array([rx, ry, rz]) * (vth * theta)
    return r, J.T.copy()


def Rodrigues(src: Array, dst: Any = None, jacobian: Any = None) -> tuple[np.ndarray, np.ndarray]:
    """``cv2.Rodrigues``: rotation vector <-> rotation matrix, with OpenCV's Jacobian.

    A rotation vector r (3,), (3, 1) or (1, 3) gives ``(R (3, 3), J (3, 9))``,
    R = exp([r]x) (the rotor exp(-I r / 2)), J[i] = d vec(R) / d r_i with vec row-major.
    A 3x3 matrix gives ``(r (3, 1), J (9, 3))`` with OpenCV's formula (the matrix is first
    projected onto SO(3)). The output dtype is the input's (float32 or float64); ``dst``
    and ``jacobian`` are OpenCV's output buffers and ignored.

    Raises:
        ShapeError: neither 3 values nor a 3x3 matrix.
    """
    a = np.asarray(src)
    dtype = np.float32 if a.dtype == np.float32 else np.float64
    if a.shape == (3, 3):
        r, J = _rodrigues_mat(a.astype(np.float64))
        return r.reshape(3, 1).astype(dtype), J.astype(dtype)
    if a.size == 3 and a.ndim <= 2 and (a.ndim < 2 or 1 in a.shape):
        R, J = _rodrigues_vec(a.astype(np.float64).reshape(3))
        return R.astype(dtype), J.astype(dtype)
    raise ShapeError(f"src: expected a rotation vector (3,) / (3, 1) / (1, 3) or a 3x3 matrix, "
                     f"got shape {a.shape}")


# --------------------------------------------------------------------------------------------
# projection
# --------------------------------------------------------------------------------------------
def _tilt_derivatives(cam: Camera) -> tuple[np.ndarray, np.ndarray]:
    """dT / d tau_x and dT / d tau_y of the tilt homography T = P_z(R) R, R = R_y R_x."""
    cx, sx = math.cos(cam.tau_x), math.sin(cam.tau_x)
    cy, sy = math.cos(cam.tau_y), math.sin(cam.tau_y)
    rx = np.array([[1.0, 0.0, 0.0], [0.0, cx, sx], [0.0, -sx, cx]])
    drx = np.array([[0.0, 0.0, 0.0], [0.0, -sx, cx], [0.0, -cx, -sx]])
    ry = np.array([[cy, 0.0, -sy], [0.0, 1.0, 0.0], [sy, 0.0, cy]])
    dry = np.array([[-sy, 0.0, -cy], [0.0, 0.0, 0.0], [cy, 0.0, -sy]])

    def pz(r: np.ndarray, const: float) -> np.ndarray:
        return np.array([[r[2, 2], 0.0, -r[0, 2]], [0.0, r[2, 2], -r[1, 2]], [0.0, 0.0, const]])

    r = ry @ rx
    out = []
    for dr in (ry @ drx, dry @ rx):
        out.append(pz(dr, 0.0) @ r + pz(r, 1.0) @ dr)
    return out[0], out[1]


def _dist_jacobian(cam: Camera, X: np.ndarray) -> np.ndarray:
    """d (x_out, y_out) / d (k1, k2, p1, p2, k3, k4, k5, k6, s1, s2, s3, s4, tau_x, tau_y),
    (N, 2, 14), for camera-frame points X (N, 3) (normalised output coordinates: pixels are
    fx x_out + cx, fy y_out + cy)."""
    z = np.where(np.abs(X[:, 2]) > 1e-150, X[:, 2], 1.0)
    xn, yn = X[:, 0] / z, X[:, 1] / z
    r2 = xn * xn + yn * yn
    r4, r6 = r2 * r2, r2 * r2 * r2
    a = 1.0 + r2 * (cam.k1 + r2 * (cam.k2 + r2 * cam.k3))
    b = 1.0 + r2 * (cam.k4 + r2 * (cam.k5 + r2 * cam.k6))
    b = np.where(b == 0, 1e-150, b)
    zero = np.zeros_like(xn)
    # columns of d (xd, yd) / d coefficient, before the tilt
    dxd = [xn * r2 / b, xn * r4 / b, 2 * xn * yn, r2 + 2 * xn * xn, xn * r6 / b,
           -xn * a * r2 / b**2, -xn * a * r4 / b**2, -xn * a * r6 / b**2, r2, r4, zero, zero]
    dyd = [yn * r2 / b, yn * r4 / b, r2 + 2 * yn * yn, 2 * xn * yn, yn * r6 / b,
           -yn * a * r2 / b**2, -yn * a * r4 / b**2, -yn * a * r6 / b**2, zero, zero, r2, r4]
    Dx, Dy = np.stack(dxd, -1), np.stack(dyd, -1)  # (N, 12)
    J = np.zeros((len(X), 2, 14))
    if not cam.is_tilted:
        J[:, 0, :12], J[:, 1, :12] = Dx, Dy
        return J
    xd, yd, _ = Camera(fx=1.0, fy=1.0, cx=0.0, cy=0.0, **{
        n: getattr(cam, n) for n in ("k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6", "s1", "s2",
                                     "s3", "s4")})._distort(xn, yn, derivatives=False)
    xt, yt, inv_w, T = cam._tilt(xd, yd)
    t00 = ((T[0][0] - xt * T[2][0]) * inv_w)[:, None]
    t01 = ((T[0][1] - xt * T[2][1]) * inv_w)[:, None]
    t10 = ((T[1][0] - yt * T[2][0]) * inv_w)[:, None]
    t11 = ((T[1][1] - yt * T[2][1]) * inv_w)[:, None]
    J[:, 0, :12] = t00 * Dx + t01 * Dy
    J[:, 1, :12] = t10 * Dx + t11 * Dy
    p = np.stack([xd, yd, np.ones_like(xd)], -1)  # (N, 3)
    for k, dT in enumerate(_tilt_derivatives(cam)):
        dp = p @ dT.T  # (N, 3)
        J[:, 0, 12 + k] = (dp[:, 0] - xt * dp[:, 2]) * inv_w
        J[:, 1, 12 + k] = (dp[:, 1] - yt * dp[:, 2]) * inv_w
    return J


def projectPoints(
    objectPoints: Array,
    rvec: Array,
    tvec: Array,
    cameraMatrix: Array,
    distCoeffs: Array | None,
    imagePoints: Any = None,
    jacobian: Any = None,
    aspectRatio: float = 0,
) -> tuple[np.ndarray, np.ndarray]:
    """``cv2.projectPoints``: pixels of object points at the pose (rvec, tvec).

    u = Camera.project(R(rvec) X + tvec) (see :mod:`gavision.camera`).

    Returns:
        ``(imagePoints (N, 1, 2), jacobian (2N, 10 + D) float64)``, imagePoints float32 for
        float32 objectPoints and float64 otherwise (as OpenCV). The Jacobian is OpenCV's
        layout: rows u0, v0, u1, v1, ...; columns d / d (rvec (3), tvec (3), fx, fy, cx,
        cy, the D distortion coefficients), D = the number given (5 when none), all
        analytic. ``aspectRatio`` must be 0 (OpenCV's default: fx, fy independent).
    """
    if aspectRatio:
        raise OptionError(
            f"aspectRatio: only 0 (fx and fy independent) is supported, got {aspectRatio}"
        )
    X = _points(objectPoints, 3, "objectPoints")
    cam = _camera(cameraMatrix, distCoeffs)
    n_dist = 5 if distCoeffs is None or np.size(distCoeffs) == 0 else int(np.size(distCoeffs))
    R, dR = _rodrigues_vec(_vec3(rvec, "rvec"))
    xc = X @ R.T + _vec3(tvec, "tvec")
    pix, Jc = cam.project(xc, jacobian=True)  # (N, 2), (N, 2, 3)
    # d x_cam / d r_i = (dR / d r_i) X
    dxdr = np.einsum("iab,nb->nai", dR.reshape(3, 3, 3), X)  # (N, 3 (a), 3 (i))
    n = len(X)
    out = np.zeros((n, 2, 10 + n_dist))
    out[..., :3] = Jc @ dxdr
    out[..., 3:6] = Jc
    xo = (pix[:, 0] - cam.cx) / cam.fx  # normalised output coordinates
    yo = (pix[:, 1] - cam.cy) / cam.fy
    out[:, 0, 6], out[:, 1, 7] = xo, yo
    out[:, 0, 8], out[:, 1, 9] = 1.0, 1.0
    Jd = _dist_jacobian(cam, xc)[..., :n_dist]
    out[:, 0, 10:] = cam.fx * Jd[:, 0]
    out[:, 1, 10:] = cam.fy * Jd[:, 1]
    dtype = np.float32 if np.asarray(objectPoints).dtype == np.float32 else np.float64
    return pix.reshape(-1, 1, 2).astype(dtype), out.reshape(2 * n, 10 + n_dist)


# --------------------------------------------------------------------------------------------
# 3D-3D
# --------------------------------------------------------------------------------------------
def estimateAffine3D(
    src: Array, dst: Array, force_rotation: bool = True
) -> tuple[np.ndarray, float]:
    """``cv2.estimateAffine3D(src, dst, force_rotation=True)``: Umeyama similarity.

    Least squares dst_i ~ s R src_i + t (:func:`gavision.estimate_rigid` with
    ``scale=True``). Returns ``(T, scale)`` with T = [R | t] (3, 4) float64 (R a rotation,
    without the scale), as OpenCV.

    Only ``force_rotation=True`` is implemented (the 12-dof affine RANSAC overload is not a
    rotation problem; use OpenCV for it). Degenerate input (collinear points) returns
    gavision's finite estimate; call :func:`estimateRigid3D` for a success flag.

    Raises:
        OptionError: ``force_rotation=False``. ShapeError: layouts, mismatched N, N < 3.
    """
    if not force_rotation:
        raise OptionError(
            "force_rotation: only True (Umeyama similarity) is implemented; the general "
            "12-dof affine estimate is OpenCV's cv2.estimateAffine3D"
        )
    ok, T, scale, _ = estimateRigid3D(src, dst, scale=True)
    return T, scale


def estimateRigid3D(
    src: Array,
    dst: Array,
    scale: bool = False,
    ransacThreshold: float | None = None,
    confidence: float = 0.99,
    maxIters: int = 1000,
) -> tuple[bool, np.ndarray, float, np.ndarray]:
    """Rigid motion (or similarity) dst_i ~ s R src_i + t in OpenCV's style.

    Not an OpenCV function (OpenCV has only the Umeyama overload of
    :func:`estimateAffine3D`): the same layouts and return types as its RANSAC overload.
    Least squares (:func:`gavision.estimate_rigid`), or RANSAC with ``ransacThreshold``
    (distance in dst units; non-finite correspondences are excluded as outliers).

    Returns:
        ``(retval, T (3, 4) float64 [R | t], scale (1.0 unless ``scale``), inliers (N, 1)
        uint8 mask as OpenCV's estimateAffine3D)``; retval False where gavision reports
        failure (collinear points, reflection, too few inliers).
    """
    a = _points(src, 3, "src")
    b = _points(dst, 3, "dst")
    if len(a) != len(b):
        raise ShapeError(f"src, dst: numbers of points differ ({len(a)} vs {len(b)})")
    n = len(a)
    mask = np.zeros(n, dtype=bool)
    if ransacThreshold is None:
        est = gv.estimate_rigid(a, b, scale=bool(scale))
        mask[:] = np.asarray(est.inliers, dtype=bool)
    else:
        keep = np.flatnonzero(np.isfinite(a).all(axis=1) & np.isfinite(b).all(axis=1))
        opts = gv.RansacOptions(threshold=float(ransacThreshold), confidence=float(confidence),
                                max_iterations=int(maxIters), min_iterations=1)
        if len(keep) < 3:
            return False, np.zeros((3, 4)), 1.0, mask.astype(np.uint8).reshape(-1, 1)
        est = gv.estimate_rigid(a[keep], b[keep], scale=bool(scale), ransac=opts)
        mask[keep] = np.asarray(est.inliers, dtype=bool)
    R = Rotor(np.asarray(est.rotor.components, dtype=np.float64)).as_matrix()
    T = np.concatenate([R, np.asarray(est.translation, dtype=np.float64).reshape(3, 1)], axis=1)
    s = float(est.scale) if scale else 1.0
    return bool(est.success), T, s, mask.astype(np.uint8).reshape(-1, 1)
