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
  start). Output buffers follow OpenCV: a (3, 1) float32 / float64 ``rvec`` / ``tvec``
  is overwritten with the result and returned (its dtype kept; ``solvePnPRansac`` only
  with ``useExtrinsicGuess`` and float64, as OpenCV); other shapes give new arrays.
* ``solvePnPGeneric`` / ``solveP3P`` list every P3P candidate (3 or 4 points) and, for
  IPPE / IPPE_SQUARE, the least-squares optimum plus the planar-mirror pose, sorted by
  reprojection error (float32 errors for float32 image points, as OpenCV).
* With strong distortion (rational, thin-prism, tilted models, or a coefficient above
  ``tuning.STRONG_DISTORTION_COEFFICIENT``) ``solvePnP`` runs LM from several starts (P3P
  candidates of 8 triplets and the planar mirror) and keeps the lowest RMSE; OpenCV runs
  one LM and can stop in a worse local minimum (left02 of the sample photos under a
  14-coefficient calibration: 1.19 px OpenCV, 1.08 px here).
* ``solvePnPRansac``: ``flags`` also takes OpenCV's ``USAC_*`` methods;
  ``iterationsCount <= 0`` runs one hypothesis; ``min_inliers`` (keyword-only) is the
  support a pose needs, default 4 = P3P's sample + 1 (OpenCV's minimum).
* ``estimateAffine3D(src, dst)`` is OpenCV's 12-dof affine RANSAC overload ``(retval,
  out, inliers)``; ``force_rotation=True`` (keyword) its Umeyama overload ``(T, scale)``.

Requires nothing beyond numpy: OpenCV itself is needed only for ``cv2.UsacParams``
objects passed as ``params=`` (read by attribute).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np

import gavision as gv

from .camera import Camera, camera_from_matrix
from .absolute_pose import _result_from_block
from .kernels.dispatch import native_for
from .optim.native_pose import LOSS_CODES, raise_input_flags
from .kernels.tuning import (
    MULTI_START_KEEP,
    MULTI_START_SCREEN_ITERATIONS,
    MULTI_START_SCREEN_MARGIN,
    POSE_SCALE_BOUNDS,
    STRONG_DISTORTION_COEFFICIENT,
)
from .solvers.p3p import p3p
from .errors import OptionError, ShapeError
from .robust.estimators import robust_estimate_absolute_pose
from .rotor import Rotor
from .cv_two_view import (  # two-view front ends
    findEssentialMat,
    recoverPose,
    findHomography,
    decomposeHomographyMat,
    findFundamentalMat,
    triangulatePoints,
)
from .cv_two_view import (  # OpenCV's robust-method and fundamental-matrix flag values
    FM_7POINT,
    FM_8POINT,
    FM_LMEDS,
    FM_RANSAC,
    LMEDS,
    RANSAC,
    RHO,
    USAC_ACCURATE,
    USAC_DEFAULT,
    USAC_FAST,
    USAC_FM_8PTS,
    USAC_MAGSAC,
    USAC_PARALLEL,
    USAC_PROSAC,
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
    "SOLVEPNP_MAX_COUNT",
    "solveP3P",
    "solvePnPRefineVVS",
    "undistortPoints",
    "UsacParams",
    "RANSAC",
    "LMEDS",
    "RHO",
    "USAC_DEFAULT",
    "USAC_PARALLEL",
    "USAC_FM_8PTS",
    "USAC_FAST",
    "USAC_ACCURATE",
    "USAC_PROSAC",
    "USAC_MAGSAC",
    "FM_7POINT",
    "FM_8POINT",
    "FM_LMEDS",
    "FM_RANSAC",
    "TERM_CRITERIA_COUNT",
    "TERM_CRITERIA_MAX_ITER",
    "TERM_CRITERIA_EPS",
    "SAMPLING_UNIFORM",
    "SAMPLING_PROGRESSIVE_NAPSAC",
    "SAMPLING_NAPSAC",
    "SAMPLING_PROSAC",
    "SCORE_METHOD_RANSAC",
    "SCORE_METHOD_MSAC",
    "SCORE_METHOD_MAGSAC",
    "SCORE_METHOD_LMEDS",
    "LOCAL_OPTIM_NULL",
    "LOCAL_OPTIM_INNER_LO",
    "LOCAL_OPTIM_INNER_AND_ITER_LO",
    "LOCAL_OPTIM_GC",
    "LOCAL_OPTIM_SIGMA",
    "NEIGH_FLANN_KNN",
    "NEIGH_GRID",
    "NEIGH_FLANN_RADIUS",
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
SOLVEPNP_MAX_COUNT = 7

# cv2.TermCriteria types and the UsacParams enums (OpenCV 5's values)
TERM_CRITERIA_COUNT = TERM_CRITERIA_MAX_ITER = 1
TERM_CRITERIA_EPS = 2
SAMPLING_UNIFORM, SAMPLING_PROGRESSIVE_NAPSAC, SAMPLING_NAPSAC, SAMPLING_PROSAC = 0, 1, 2, 3
SCORE_METHOD_RANSAC, SCORE_METHOD_MSAC, SCORE_METHOD_MAGSAC, SCORE_METHOD_LMEDS = 0, 1, 2, 3
(LOCAL_OPTIM_NULL, LOCAL_OPTIM_INNER_LO, LOCAL_OPTIM_INNER_AND_ITER_LO, LOCAL_OPTIM_GC,
 LOCAL_OPTIM_SIGMA) = 0, 1, 2, 3, 4
NEIGH_FLANN_KNN, NEIGH_GRID, NEIGH_FLANN_RADIUS = 0, 1, 2
_USAC_FLAGS = {USAC_DEFAULT, USAC_PARALLEL, USAC_FM_8PTS, USAC_FAST, USAC_ACCURATE, USAC_PROSAC,
               USAC_MAGSAC}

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
def _out_vec(value: np.ndarray, dst: Any, dtypes: tuple = (np.float32, np.float64)) -> np.ndarray:
    """``value`` (3,) as OpenCV returns it: written into ``dst`` in place (and ``dst``
    returned, its dtype kept) when ``dst`` is a writable (3, 1) array of one of ``dtypes``,
    as OpenCV does with such an output buffer; otherwise a new (3, 1) float64 array."""
    if (isinstance(dst, np.ndarray) and dst.shape == (3, 1) and dst.dtype in dtypes
            and dst.flags.writeable):
        dst[...] = np.asarray(value, dtype=np.float64).reshape(3, 1)
        return dst
    return _col(value)


_STRONG: dict[int, tuple[Camera, bool]] = {}  # _strong_distortion's memo by camera identity


def _strong_distortion(cam: Camera) -> bool:
    """:func:`_is_strong_distortion`, memoised per camera object (the cameras of the
    front ends come from ``camera_from_matrix``'s memo: one object per (K, dist))."""
    hit = _STRONG.get(id(cam))
    if hit is not None and hit[0] is cam:
        return hit[1]
    flag = _is_strong_distortion(cam)
    if len(_STRONG) >= 64:
        _STRONG.pop(next(iter(_STRONG)))
    _STRONG[id(cam)] = (cam, flag)
    return flag


def _is_strong_distortion(cam: Camera) -> bool:
    """Whether the LM of ``solvePnP`` starts from several hypotheses: a rational, thin-prism
    or tilted model, or a radial / tangential coefficient above
    ``tuning.STRONG_DISTORTION_COEFFICIENT`` in magnitude."""
    extra = ("k4", "k5", "k6", "s1", "s2", "s3", "s4", "tau_x", "tau_y")
    if any(float(getattr(cam, n)) != 0.0 for n in extra):
        return True
    return any(abs(float(getattr(cam, n))) > STRONG_DISTORTION_COEFFICIENT
               for n in ("k1", "k2", "k3", "p1", "p2"))


def _mirror_start(X: np.ndarray, R: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The planar two-fold ambiguity's other pose: the object's best-fit plane normal n
    (camera frame) reflected about the line of sight v to its centroid c,
    n' = 2 (n . v) v - n, by the rotation Q about the centroid taking n to n':
    R' = Q R, t' = c - R' c_w. (For a non-planar object only a second start.)"""
    cw = X.mean(axis=0)
    c = R @ cw + t
    v = c / max(np.linalg.norm(c), 1e-300)
    nw = np.linalg.svd(X - cw, full_matrices=False)[2][-1]
    n = R @ nw
    n2 = 2.0 * (n @ v) * v - n
    axis = np.cross(n, n2)
    s = np.linalg.norm(axis)
    if s < 1e-12:
        return R, t
    Q, _ = _rodrigues_vec(axis / s * math.atan2(s, float(n @ n2)))
    R2 = Q @ R
    return R2, c - R2 @ cw


_TRIPLETS: dict[tuple[int, int, int], np.ndarray] = {}  # _triplets' memo (bounded)


def _triplets(n: int, count: int = 8, seed: int = 0) -> np.ndarray:
    """``count`` random triplets of distinct indices below ``n`` (``count`` draws of
    ``default_rng(seed).choice(n, 3, replace=False)``), (count, 3) int64, read-only and
    built once per (n, count, seed): the multi-start's triplets depend on nothing else."""
    key = (n, count, seed)
    trips = _TRIPLETS.get(key)
    if trips is None:
        rng = np.random.default_rng(seed)
        trips = np.ascontiguousarray(
            np.stack([rng.choice(n, 3, replace=False) for _ in range(count)]), dtype=np.int64)
        trips.setflags(write=False)
        if len(_TRIPLETS) >= 256:
            _TRIPLETS.pop(next(iter(_TRIPLETS)))
        _TRIPLETS[key] = trips
    return trips


def _p3p_starts(X: np.ndarray, u: np.ndarray, cam: Camera, count: int = 8,
                seed: int = 0) -> list[tuple[np.ndarray, np.ndarray]]:
    """Every valid P3P candidate of the ``count`` triplets of :func:`_triplets` as (R, t)
    pairs."""
    n = len(X)
    if n < 3:
        return []
    trips = _triplets(n, count, seed)
    rows = np.unique(trips)  # unproject only the pixels the triplets use
    y = np.zeros((n, 3))
    y[rows] = np.asarray(cam.unproject(u[rows]), dtype=np.float64)
    Y, P = np.ascontiguousarray(y[trips]), np.ascontiguousarray(X[trips], dtype=np.float64)
    nat = native_for(Y, P)
    lo, hi = POSE_SCALE_BOUNDS
    if nat is not None and lo <= np.abs(P).max() <= hi:  # the kernel solves unscaled triplets
        rot, tr, ok = nat.p3p(Y, P, False, False, False)[:3]
    else:
        rot, tr, ok = p3p(Y, P)
    out = []
    for k in range(len(trips)):
        for j in np.flatnonzero(np.asarray(ok[k])):
            out.append((Rotor(np.asarray(rot[k, j])).as_matrix(), np.asarray(tr[k, j])))
    return out


def _best_of_starts(X: np.ndarray, u: np.ndarray, cam: Camera, est: Any,
                    starts: list[tuple[np.ndarray, np.ndarray]], max_iterations: int = 100) -> Any:
    """LM (l2) from each start, screened: ``tuning.MULTI_START_SCREEN_ITERATIONS``
    iterations from every start in one batched call, then LM from the screened poses of
    the unconverged starts (status NO_CONVERGENCE) whose rmse is within
    ``tuning.MULTI_START_SCREEN_MARGIN`` of the lowest screened rmse (over the starts that
    are OK or unconverged), for the rest of ``max_iterations``. The lowest reprojection
    RMSE among the successful ones and ``est`` is returned (``est`` when none is
    better)."""
    if not starts:
        return est
    B = len(starts)
    Rs = np.stack([r for r, _ in starts])
    ts = np.stack([t for _, t in starts])
    U, W = np.repeat(u[None], B, 0), np.repeat(X[None], B, 0)
    screen = min(MULTI_START_SCREEN_ITERATIONS, max_iterations)
    many = gv.refine_absolute_pose(U, W, cam, (Rotor.from_matrix(Rs), ts), loss="l2",
                                   max_iterations=screen)
    st = np.asarray(many.status)
    rm = np.asarray(many.reprojection_rmse)
    open_ = st == int(gv.Status.NO_CONVERGENCE)
    scr = np.where((st == int(gv.Status.OK)) | open_, rm, np.inf)
    go = np.flatnonzero(open_ & (scr <= MULTI_START_SCREEN_MARGIN * scr.min()))
    results = [many[k] for k in range(B)]
    if go.size and max_iterations > screen:
        more = gv.refine_absolute_pose(U[go], W[go], cam,
                                       (many.rotor.components[go], many.translation[go]),
                                       loss="l2", max_iterations=max_iterations - screen)
        for j, k in enumerate(go.tolist()):
            e = more[j]
            results[k] = dataclasses.replace(e, num_iterations=e.num_iterations + screen)
    err = np.array([float(e.reprojection_rmse) if bool(e.success) else np.inf for e in results])
    k = int(np.argmin(err))
    base = float(est.reprojection_rmse) if bool(est.success) else np.inf
    if np.isfinite(err[k]) and err[k] < base:
        return results[k]
    return est


def _closest_starts(X: np.ndarray, u: np.ndarray, cam: Camera,
                    starts: list[tuple[np.ndarray, np.ndarray]],
                    keep: int = MULTI_START_KEEP) -> list[tuple[np.ndarray, np.ndarray]]:
    """The ``keep`` starts with the lowest reprojection RMSE over all the points (points
    behind the camera count as infinitely far), so LM runs from the few that matter."""
    if len(starts) <= keep:
        return starts
    Rs = np.stack([r for r, _ in starts])
    ts = np.stack([t for _, t in starts])
    xc = np.einsum("bij,nj->bni", Rs, X) + ts[:, None, :]  # (B, N, 3), one projection call
    front = np.all(xc[..., 2] > 0, axis=1)
    xc = np.where(front[:, None, None], xc, np.array([0.0, 0.0, 1.0]))
    pix = np.asarray(cam.project(xc.reshape(-1, 3)), dtype=np.float64).reshape(xc.shape[:2] + (2,))
    errs = np.sqrt(np.mean(np.sum((pix - u) ** 2, axis=-1), axis=-1))
    errs = np.where(front & np.isfinite(errs), errs, np.inf)
    order = np.argsort(errs, kind="stable")[:keep]
    return [starts[i] for i in order if np.isfinite(errs[i])]


def _multi_start(X: np.ndarray, u: np.ndarray, cam: Camera, est: Any) -> Any:
    """Strong distortion (see :func:`_strong_distortion`) has several LM basins: restart
    LM from the ``tuning.MULTI_START_KEEP`` best P3P candidates of 8 random triplets and
    from the planar mirror of the first answer, and keep the lowest reprojection RMSE (a
    least-squares optimum is never replaced by a worse one). LM is screened (see
    :func:`_best_of_starts`): every start gets ``tuning.MULTI_START_SCREEN_ITERATIONS``
    iterations, and only the unconverged starts within ``tuning.MULTI_START_SCREEN_MARGIN``
    of the best screened rmse run on to the full cap (on the 14-coefficient chessboard
    calibration's left02 the winning start leads the others by more than 10 % after 15
    iterations; their full runs took 30-93 iterations).

    One native call (``pnp_multi_start1``, ``cpp/include/gavision/pnp_multistart.h``) on
    numpy float64 points and a one-problem ``est``; :func:`_multi_start_reference` (the
    Python, the oracle of the parity tests) otherwise."""
    if len(X) < 4 or not _strong_distortion(cam):
        return est
    nat = native_for(u, X)
    if nat is not None:
        r = _multi_start_native(nat, X, u, cam, est)
        if r is not None:
            return r
    return _multi_start_reference(X, u, cam, est)


def _multi_start_native(nat: Any, X: np.ndarray, u: np.ndarray, cam: Camera, est: Any) -> Any:
    """:func:`_multi_start` in one native call, O(1) Python around it: the starts, LM from
    each and the ranking run in C++, the chosen optimum comes back in one float64 block
    (``absolute_pose._result_from_block``); None when the arguments do not have that
    structure (a batched ``est``, non-float64 arrays)."""
    rc, tt = est.rotor.components, est.translation
    if type(rc) is not np.ndarray or type(tt) is not np.ndarray:
        return None
    n = len(X)
    base = float(est.reprojection_rmse) if bool(est.success) else math.inf
    out, inl = np.empty(8 + n), np.empty(n, dtype=bool)
    lo, hi = POSE_SCALE_BOUNDS
    r = nat.pnp_multi_start1(u, X, cam._param_block, _triplets(n), MULTI_START_KEEP, rc, tt, base,
                             LOSS_CODES["l2"], 1.0, 100, math.nan, MULTI_START_SCREEN_ITERATIONS,
                             float(MULTI_START_SCREEN_MARGIN), float(lo), float(hi), out, inl)
    if r is None:
        return None
    chosen, st, its, ninl, _, flags = r
    if flags:
        raise_input_flags(flags)
    return _result_from_block(out, inl, n, st, its, ninl, False) if chosen else est


def _multi_start_reference(X: np.ndarray, u: np.ndarray, cam: Camera, est: Any) -> Any:
    """The array-API reference of :func:`_multi_start` (P3P starts, ranking, batched
    :func:`gavision.refine_absolute_pose`)."""
    if len(X) < 4 or not _strong_distortion(cam):
        return est
    R0 = Rotor(np.asarray(est.rotor.components, dtype=np.float64)).as_matrix()
    t0 = np.asarray(est.translation, dtype=np.float64)
    starts = _closest_starts(X, u, cam, _p3p_starts(X, u, cam)) + [_mirror_start(X, R0, t0)]
    return _best_of_starts(X, u, cam, est, starts)


def _solve(X: np.ndarray, u: np.ndarray, cam: Camera, flags: Any, rvec: Any, tvec: Any,
           useExtrinsicGuess: bool) -> Any:
    name, method, refine = _flag(flags)
    if name in ("SOLVEPNP_P3P", "SOLVEPNP_AP3P") and len(X) < 3:
        raise ShapeError(f"objectPoints: {name} needs at least 3 points, got {len(X)}")
    if useExtrinsicGuess:
        return gv.refine_absolute_pose(u, X, cam, _guess(rvec, tvec), loss="l2")
    est = gv.estimate_absolute_pose(u, X, cam, method=method, refine=refine, loss="l2")
    return _multi_start(X, u, cam, est) if refine else est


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
    :func:`gavision.refine_absolute_pose` when ``useExtrinsicGuess``). With strong
    distortion (rational, thin-prism or tilted models, or a coefficient above
    ``tuning.STRONG_DISTORTION_COEFFICIENT``) LM also runs from the P3P candidates of
    several triplets and the planar-mirror pose (screened: see :func:`_multi_start`), and
    the lowest RMSE is kept. See the
    module docstring for the mapping of ``flags``.

    Args:
        objectPoints: (N, 3), (N, 1, 3) or (1, N, 3) points in the object (world) frame.
        imagePoints: (N, 2), (N, 1, 2) or (1, N, 2) observed (distorted) pixels.
        cameraMatrix: 3x3 K. distCoeffs: None / empty / 4, 5, 8, 12 or 14 coefficients.
        rvec, tvec: initial guess (used only with ``useExtrinsicGuess=True``); (3, 1)
            float32 / float64 arrays are overwritten with the result and returned, as
            OpenCV does (other shapes give new (3, 1) float64 arrays).
        flags: a ``SOLVEPNP_*`` value (``cv2.SOLVEPNP_SQPNP`` works) or its name.

    Returns:
        ``(retval, rvec, tvec)``: ``retval`` False where gavision reports failure;
        rvec, tvec (3, 1) (cam_from_world: x_cam = R(rvec) X + tvec).

    Raises:
        ShapeError: unsupported layouts, mismatched N, N < 3. NonFiniteError: NaN / inf
        (without RANSAC nothing may be excluded silently). OptionError: unknown flags.

    Examples
    --------
    >>> import numpy as np
    >>> X = np.array([[0, 0, 5], [1, 0, 5], [0, 1, 6], [1, 1, 5.5], [0.5, 0.2, 6.5]])
    >>> K = np.array([[500.0, 0, 320], [0, 500.0, 240], [0, 0, 1]])
    >>> u = X[:, :2] / X[:, 2:] * 500 + [320, 240]
    >>> rvec, tvec = np.zeros((3, 1)), np.zeros((3, 1))
    >>> ok, r, t = solvePnP(X, u, K, None, rvec, tvec, True)
    >>> ok, r is rvec, bool(np.abs(t).max() < 1e-8)
    (True, True, True)
    """
    X, u = _pair(objectPoints, imagePoints)
    est = _solve(X, u, _camera(cameraMatrix, distCoeffs), flags, rvec, tvec, useExtrinsicGuess)
    r, t = _pose_out(est)
    return bool(est.success), _out_vec(r, rvec), _out_vec(t, tvec)


def _rms_px(X: np.ndarray, u: np.ndarray, cam: Camera, R: np.ndarray, t: np.ndarray) -> float:
    """OpenCV's RMS per coordinate, sqrt(sum_i |e_i|^2 / (2 N)) pixels."""
    pix = np.asarray(cam.project(X @ R.T + t), dtype=np.float64)
    return float(np.sqrt(np.mean((pix - u) ** 2)))


def _distinct(R1: np.ndarray, t1: np.ndarray, R0: np.ndarray, t0: np.ndarray) -> bool:
    dr = np.linalg.norm(_rodrigues_mat(R1 @ R0.T)[0])
    return bool(dr > 1e-6 or np.linalg.norm(t1 - t0) > 1e-6 * max(np.linalg.norm(t0), 1.0))


def _generic_solutions(X: np.ndarray, u: np.ndarray, cam: Camera, name: str,
                       est: Any) -> list[tuple[np.ndarray, np.ndarray]]:
    """The (R, t) solutions of ``solvePnPGeneric``: every P3P candidate of the first three
    points for P3P / AP3P with 3 or 4 points (as OpenCV); for IPPE / IPPE_SQUARE the
    least-squares optimum and the planar mirror pose (LM from the mirror when that
    converges to a second optimum, as IPPE's second solution); otherwise gavision's one
    solution."""
    R0 = Rotor(np.asarray(est.rotor.components, dtype=np.float64)).as_matrix()
    t0 = np.asarray(est.translation, dtype=np.float64)
    sols = [(R0, t0)] if bool(est.success) else []
    if name in ("SOLVEPNP_P3P", "SOLVEPNP_AP3P") and len(X) in (3, 4):
        y = np.asarray(cam.unproject(u[:3]), dtype=np.float64)
        rot, tr, ok = p3p(y, X[:3])
        sols = [(Rotor(np.asarray(rot[j])).as_matrix(), np.asarray(tr[j]))
                for j in np.flatnonzero(np.asarray(ok))]
    elif name in ("SOLVEPNP_IPPE", "SOLVEPNP_IPPE_SQUARE") and sols:
        R2, t2 = _mirror_start(X, R0, t0)
        other = gv.refine_absolute_pose(u, X, cam, (Rotor.from_matrix(R2), t2), loss="l2")
        Ro = Rotor(np.asarray(other.rotor.components, dtype=np.float64)).as_matrix()
        to = np.asarray(other.translation, dtype=np.float64)
        if bool(other.success) and _distinct(Ro, to, R0, t0):
            sols.append((Ro, to))  # a second local optimum
        elif _distinct(R2, t2, R0, t0):
            sols.append((R2, t2))  # no second optimum: the mirror pose (IPPE's 2nd solution)
    return sorted(sols, key=lambda s: _rms_px(X, u, cam, *s))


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

    All solutions, sorted by reprojection error (see :func:`_generic_solutions`): up to
    four P3P candidates for ``SOLVEPNP_P3P`` / ``AP3P`` on 3 or 4 points, the two planar
    optima for ``IPPE`` / ``IPPE_SQUARE`` where the second exists, one solution
    otherwise. ``retval`` is their number; rvecs / tvecs tuples of (3, 1) float64;
    ``reprojectionError`` (retval, 1), OpenCV's RMS per coordinate sqrt(sum_i |e_i|^2 /
    (2 N)) pixels, float32 for float32 ``imagePoints`` and float64 otherwise (as OpenCV).
    On failure ``(0, (), (), None)``. ``rvecs``, ``tvecs``, ``reprojectionError`` in are
    OpenCV's output buffers and ignored.
    """
    X, u = _pair(objectPoints, imagePoints)
    cam = _camera(cameraMatrix, distCoeffs)
    name = _flag(flags)[0]
    est = _solve(X, u, cam, flags, rvec, tvec, useExtrinsicGuess)
    sols = [] if useExtrinsicGuess and not bool(est.success) else (
        _generic_solutions(X, u, cam, name, est) if not useExtrinsicGuess else
        _generic_solutions(X, u, cam, "SOLVEPNP_ITERATIVE", est))
    if not sols:
        return 0, (), (), None
    rv = tuple(_col(Rotor.from_matrix(R).as_rotvec()) for R, _ in sols)
    tv = tuple(_col(t) for _, t in sols)
    dtype = np.float32 if np.asarray(imagePoints).dtype == np.float32 else np.float64
    err = np.array([[_rms_px(X, u, cam, R, t)] for R, t in sols], dtype=dtype)
    return len(sols), rv, tv, err


def solveP3P(
    objectPoints: Array,
    imagePoints: Array,
    cameraMatrix: Array,
    distCoeffs: Array | None,
    flags: int,
    rvecs: Any = None,
    tvecs: Any = None,
) -> tuple[int, tuple, tuple]:
    """``cv2.solveP3P``: every pose of the minimal problem on 3 (or 4) points.

    lambda_k y_k = R X_k + t, k = 0, 1, 2 (gavision's P3P, Ding et al. 2023, on the
    undistorted bearings y_k); the candidates are sorted by OpenCV's RMS over all the
    points given. ``flags`` SOLVEPNP_P3P or SOLVEPNP_AP3P (the same solver here).

    Returns:
        ``(retval, rvecs, tvecs)``: the number of solutions and tuples of (3, 1) float64.

    Raises:
        ShapeError: not 3 or 4 points (OpenCV asserts the same). OptionError: other flags.
    """
    X, u = _pair(objectPoints, imagePoints)
    name = _flag(flags)[0]
    if name not in ("SOLVEPNP_P3P", "SOLVEPNP_AP3P"):
        raise OptionError(f"flags: solveP3P takes SOLVEPNP_P3P or SOLVEPNP_AP3P, got {flags!r}")
    if len(X) not in (3, 4):
        raise ShapeError(f"objectPoints: solveP3P needs 3 or 4 points, got {len(X)}")
    cam = _camera(cameraMatrix, distCoeffs)
    est = gv.estimate_absolute_pose(u, X, cam, method="p3p", refine=False, loss="l2")
    sols = _generic_solutions(X, u, cam, name, est)
    return (len(sols), tuple(_col(Rotor.from_matrix(R).as_rotvec()) for R, _ in sols),
            tuple(_col(t) for _, t in sols))


def _refine_in_place(objectPoints: Array, imagePoints: Array, cameraMatrix: Array,
                     distCoeffs: Array | None, rvec: Array, tvec: Array, count: int,
                     eps: float) -> tuple[np.ndarray, np.ndarray]:
    X, u = _pair(objectPoints, imagePoints)
    cam = _camera(cameraMatrix, distCoeffs)
    est = gv.refine_absolute_pose(u, X, cam, _guess(rvec, tvec), loss="l2",
                                  max_iterations=count, tolerance=eps)
    r, t = _pose_out(est)
    r_out, t_out = _out_vec(r, rvec), _out_vec(t, tvec)
    if r_out is not rvec:
        r_out = r_out.reshape(np.shape(rvec))
    if t_out is not tvec:
        t_out = t_out.reshape(np.shape(tvec))
    return r_out, t_out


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
        ``(rvec, tvec)``: (3, 1) float32 / float64 inputs are overwritten and returned (as
        OpenCV); other accepted shapes give new float64 arrays of the input's shape.
        (OpenCV 5 refines only (3, 1) guesses: given (3,) or (1, 3) arrays it silently
        returns them unchanged; here every accepted shape is refined.)
        OpenCV has no success flag here; a refinement that gavision reports as failed
        (e.g. most points behind the camera) still returns its finite pose.
    """
    count, eps = _criteria(criteria, 20, _FLT_EPSILON)
    return _refine_in_place(objectPoints, imagePoints, cameraMatrix, distCoeffs, rvec, tvec,
                            count, eps)


def solvePnPRefineVVS(
    objectPoints: Array,
    imagePoints: Array,
    cameraMatrix: Array,
    distCoeffs: Array | None,
    rvec: Array,
    tvec: Array,
    criteria: Any = None,
    VVSlambda: float = 1.0,
) -> tuple[np.ndarray, np.ndarray]:
    """``cv2.solvePnPRefineVVS``: refinement of (rvec, tvec) on the reprojection error.

    OpenCV's virtual visual servoing is a damped Gauss-Newton on
    sum_i |project(R X_i + t) - u_i|^2 (gain ``VVSlambda``); gavision runs its LM on the
    same cost, so both converge to the same least-squares optimum and ``VVSlambda`` only
    has to be positive. ``criteria`` and the in-place rule as :func:`solvePnPRefineLM`.
    """
    if not float(VVSlambda) > 0.0:
        raise OptionError(f"VVSlambda: expected a positive gain, got {VVSlambda!r}")
    count, eps = _criteria(criteria, 20, _FLT_EPSILON)
    return _refine_in_place(objectPoints, imagePoints, cameraMatrix, distCoeffs, rvec, tvec,
                            count, eps)


def _finite_rows(X: np.ndarray, u: np.ndarray) -> np.ndarray:
    return np.flatnonzero(np.isfinite(X).all(axis=1) & np.isfinite(u).all(axis=1))


_RANSAC_OPTIONS: dict[tuple, Any] = {}  # solvePnPRansac's memo (RansacOptions are frozen)


def _ransac_options(threshold: float, confidence: float, iters: int, min_inliers: Any) -> Any:
    """``gv.RansacOptions`` of solvePnPRansac's arguments, validated and built once per
    distinct argument tuple (a tracking loop passes the same ones on every call)."""
    key = (threshold, confidence, iters, type(min_inliers), min_inliers)  # True is not 1
    try:
        opts = _RANSAC_OPTIONS.get(key)
    except TypeError:  # unhashable min_inliers: RansacOptions says what is wrong
        return gv.RansacOptions(threshold=threshold, confidence=confidence, max_iterations=iters,
                                min_iterations=1, min_inliers=min_inliers)
    if opts is None:
        opts = gv.RansacOptions(threshold=threshold, confidence=confidence, max_iterations=iters,
                                min_iterations=1, min_inliers=min_inliers)
        if len(_RANSAC_OPTIONS) >= 64:
            _RANSAC_OPTIONS.pop(next(iter(_RANSAC_OPTIONS)))
        _RANSAC_OPTIONS[key] = opts
    return opts


def _ransac_flag(flags: Any) -> None:
    """solvePnPRansac's flags: a SOLVEPNP_* flag or one of OpenCV's USAC_* methods (all run
    gavision's RANSAC with the P3P minimal solver)."""
    if isinstance(flags, (int, np.integer)) and not isinstance(flags, bool) and int(flags) in _USAC_FLAGS:
        return
    _flag(flags)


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
    min_inliers: int | None = None,
) -> tuple:
    """``cv2.solvePnPRansac``: object pose robust to wrong correspondences.

    gavision's RANSAC (:func:`gavision.estimate_absolute_pose` with ``ransac=``
    ``RansacOptions(threshold=reprojectionError, confidence=confidence,
    max_iterations=iterationsCount, min_iterations=1, min_inliers=min_inliers)``) whose
    final refinement is LM on the l2 loss over the inliers, as OpenCV's (one native call;
    ``inliers`` are those of the refined pose); the differences from OpenCV's stopping rule
    and the handling of non-finite rows are in the module docstring.

    ``flags``: any ``SOLVEPNP_*`` flag or ``USAC_*`` method (the minimal solver is always P3P).
    ``iterationsCount <= 0`` runs one hypothesis (OpenCV accepts it). ``min_inliers``
    (gavision's, keyword-only): the support a pose needs; default ``None`` = 4 (P3P's
    sample + 1 verifying point), so 4 clean points are solved as by OpenCV. ``params``: a
    ``cv2.UsacParams`` / :class:`UsacParams` (read by attribute) replaces
    ``iterationsCount``, ``reprojectionError`` and ``confidence``, and the return gains
    the camera matrix, as OpenCV's overload ``(retval, cameraMatrix, rvec, tvec,
    inliers)``. With ``useExtrinsicGuess=True``, (3, 1) float64 rvec / tvec are
    overwritten with the result (as OpenCV; the guess itself is not needed by gavision's
    RANSAC).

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
    _ransac_flag(flags)
    iters = max(int(iterationsCount), 1)
    conf = float(confidence) if 0.0 < float(confidence) < 1.0 else 0.99
    keep = _finite_rows(X, u)
    zero = np.zeros(3)
    if len(keep) < 4:
        ok, r, t, idx = False, zero, zero, None
    else:
        opts = _ransac_options(float(reprojectionError), conf, iters, min_inliers)
        Xk, uk = (X, u) if len(keep) == len(X) else (X[keep], u[keep])
        # one native call: RANSAC + LO and, as OpenCV's final step, least squares on the
        # inliers (the RANSAC's final refinement with loss "l2")
        est = robust_estimate_absolute_pose(uk, Xk, cam, opts, True, loss="l2")
        mask = np.asarray(est.inliers, dtype=bool)
        r, t = (v.reshape(3) for v in _pose_out(est))
        ok = bool(est.success)
        idx = keep[mask].astype(np.int32).reshape(-1, 1) if ok else None
    if useExtrinsicGuess:
        r_out, t_out = _out_vec(r, rvec, (np.float64,)), _out_vec(t, tvec, (np.float64,))
    else:
        r_out, t_out = _col(r), _col(t)
    if params is not None:
        return ok, np.asarray(cameraMatrix, dtype=np.float64), r_out, t_out, idx
    return ok, r_out, t_out, idx


class UsacParams:
    """``cv2.UsacParams`` without OpenCV: the same attributes and defaults (OpenCV 5).

    gavision reads ``threshold``, ``confidence`` and ``maxIterations``; the sampler,
    score, local-optimisation and neighbourhood choices are OpenCV's USAC internals
    (gavision always runs MSAC + LO with its exact stopping rule) and are kept only so that
    scripts setting them run.
    """

    def __init__(self) -> None:
        self.confidence = 0.99
        self.final_polisher = 3
        self.final_polisher_iterations = 3
        self.isParallel = False
        self.loIterations = 5
        self.loMethod = LOCAL_OPTIM_INNER_LO
        self.loSampleSize = 14
        self.maxIterations = 5000
        self.neighborsSearch = NEIGH_GRID
        self.randomGeneratorState = 0
        self.sampler = SAMPLING_UNIFORM
        self.score = SCORE_METHOD_MSAC
        self.threshold = 1.5


def undistortPoints(
    src: Array,
    cameraMatrix: Array,
    distCoeffs: Array | None,
    dst: Any = None,
    R: Array | None = None,
    P: Array | None = None,
) -> np.ndarray:
    """``cv2.undistortPoints``: normalised (or re-projected) undistorted points.

    x = undistort((u - c) / f) (:meth:`gavision.Camera.undistort`, Newton iterated to
    convergence where OpenCV stops after 5 fixed-point iterations: the two agree for mild
    distortion, gavision is the exact inverse for strong), then ``R`` (3x3 rectification)
    applied to (x, y, 1) and ``P`` (3x3 or 3x4 new camera matrix, its left 3x3) projected:
    p ~ P R (x, y, 1). Without ``P`` the output is on the normalised plane.

    Args:
        src: (N, 2), (N, 1, 2) or (1, N, 2) distorted pixels (float32 / float64).

    Returns:
        (N, 1, 2) points, float32 for float32 ``src`` and float64 otherwise (as OpenCV).
        ``dst`` is OpenCV's output buffer and ignored.
    """
    a = _points(src, 2, "src")
    cam = _camera(cameraMatrix, distCoeffs)
    xy = np.asarray(cam.undistort(a), dtype=np.float64)
    h = np.concatenate([xy, np.ones((len(xy), 1))], axis=1)
    if R is not None and np.size(R):
        Rm = np.asarray(R, dtype=np.float64)
        if Rm.shape != (3, 3):
            raise ShapeError(f"R: expected a 3x3 matrix, got shape {Rm.shape}")
        h = h @ Rm.T
    if P is not None and np.size(P):
        Pm = np.asarray(P, dtype=np.float64)
        if Pm.shape not in ((3, 3), (3, 4)):
            raise ShapeError(f"P: expected a 3x3 or 3x4 matrix, got shape {Pm.shape}")
        h = h @ Pm[:, :3].T
    out = h[:, :2] / h[:, 2:]
    dtype = np.float32 if np.asarray(src).dtype == np.float32 else np.float64
    return out.reshape(-1, 1, 2).astype(dtype)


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

    A rotation vector r (3,), (3, 1), (1, 3) or OpenCV's 1x1 3-channel (1, 1, 3) gives
    ``(R (3, 3), J (3, 9))``,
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
    if a.size == 3 and (a.ndim <= 2 and (a.ndim < 2 or 1 in a.shape) or a.shape == (1, 1, 3)):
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
class _Affine3DEstimator:
    """12-dof affine dst ~ A src + b for :func:`gavision.robust.ransac` (numpy): a 4-point
    exact solve, residual |dst - (A src + b)| (dst units), weighted least-squares refit,
    and re-pairing of dst for the chance rate. Models (..., 12) = [A | b] row-major."""

    sample_size = 4
    max_candidates = 1

    @staticmethod
    def _design(src: np.ndarray) -> np.ndarray:
        return np.concatenate([src, np.ones(src.shape[:-1] + (1,))], axis=-1)

    def solve(self, data: tuple, idx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        src, dst = data
        rows = np.arange(src.shape[0])[:, None, None]
        M = self._design(src[rows, idx])  # (A, H, 4, 4)
        Y = dst[rows, idx]  # (A, H, 4, 3)
        scale = np.abs(M).max(axis=(-2, -1), keepdims=True)
        det = np.linalg.det(M / scale)
        ok = np.abs(det) > 1e-9
        Ms = np.where(ok[..., None, None], M, np.eye(4))
        T = np.swapaxes(np.linalg.solve(Ms, Y), -1, -2)  # (A, H, 3, 4)
        ok = ok & np.isfinite(T).all(axis=(-2, -1))
        return T.reshape(T.shape[:-2] + (1, 12)), ok[..., None]

    def residuals(self, data: tuple, models: np.ndarray) -> np.ndarray:
        src, dst = data
        T = models.reshape(models.shape[:-1] + (3, 4))  # (A, M, 3, 4)
        pred = np.einsum("amij,anj->amni", T[..., :3], src) + T[:, :, None, :, 3]
        return np.linalg.norm(pred - dst[:, None], axis=-1)

    def refit(self, data: tuple, weights: np.ndarray, model: np.ndarray) -> np.ndarray:
        src, dst = data
        M = self._design(src) * np.sqrt(weights)[..., None]
        Y = dst * np.sqrt(weights)[..., None]
        out = model.copy()
        for a in range(src.shape[0]):
            if np.count_nonzero(weights[a]) >= 4:
                sol, *_ = np.linalg.lstsq(M[a], Y[a], rcond=None)
                if np.isfinite(sol).all():
                    out[a] = sol.T.reshape(12)
        return out

    refine = refit

    def break_correspondences(self, data: tuple, perm: np.ndarray) -> tuple:
        src, dst = data
        return src, dst[np.arange(dst.shape[0])[:, None], perm]


def estimateAffine3D(
    src: Array,
    dst: Array,
    out: Any = None,
    inliers: Any = None,
    ransacThreshold: float = 3.0,
    confidence: float = 0.99,
    *,
    force_rotation: bool | None = None,
) -> tuple:
    """``cv2.estimateAffine3D``, both of OpenCV's overloads.

    * ``estimateAffine3D(src, dst[, out[, inliers[, ransacThreshold[, confidence]]]])``:
      the 12-dof affine dst_i ~ A src_i + b by RANSAC on 4-point samples (gavision's MSAC +
      LO, threshold on |dst_i - (A src_i + b)| in dst units, NaN / inf rows outliers), then
      least squares on the inliers. Returns ``(retval, out (3, 4) float64 [A | b], inliers
      (N, 1) uint8)``, retval True / False (False and a zero matrix where gavision reports failure:
      coplanar source points, support no better than chance).
    * ``estimateAffine3D(src, dst, force_rotation=...)`` (keyword, as OpenCV's Python
      binding resolves it): Umeyama similarity dst_i ~ s R src_i + t
      (:func:`gavision.estimate_rigid` with ``scale=True``); returns ``(T, scale)`` with
      T = [R | t] (3, 4) float64 (R a rotation, without the scale). Only
      ``force_rotation=True`` is implemented (False is the affine overload above).

    Raises:
        OptionError: ``force_rotation=False``. ShapeError: layouts, mismatched N.
    """
    if force_rotation is not None:
        if not force_rotation:
            raise OptionError(
                "force_rotation: only True (Umeyama similarity) is implemented; the general "
                "12-dof affine estimate is estimateAffine3D(src, dst) without force_rotation"
            )
        ok, T, scale, _ = estimateRigid3D(src, dst, scale=True)
        return T, scale
    a = _points(src, 3, "src")
    b = _points(dst, 3, "dst")
    if len(a) != len(b):
        raise ShapeError(f"src, dst: numbers of points differ ({len(a)} vs {len(b)})")
    n = len(a)
    mask = np.zeros(n, dtype=bool)
    keep = np.flatnonzero(np.isfinite(a).all(axis=1) & np.isfinite(b).all(axis=1))
    zero = np.zeros((3, 4))
    if len(keep) < 4:
        return False, zero, mask.astype(np.uint8).reshape(-1, 1)
    conf = float(confidence) if 0.0 < float(confidence) < 1.0 else 0.99
    # with exactly 4 points nothing is left to test the sample against: accept it, as OpenCV
    opts = gv.RansacOptions(threshold=float(ransacThreshold), confidence=conf,
                            max_iterations=2000, min_iterations=1, min_inliers=4,
                            significance=0.0 if len(keep) == 4 else 0.01)
    res = gv.robust.ransac(_Affine3DEstimator(), (a[keep][None], b[keep][None]), opts)
    if not bool(np.asarray(res.success)[0]):
        return False, zero, mask.astype(np.uint8).reshape(-1, 1)
    mask[keep] = np.asarray(res.inliers)[0]
    T = np.asarray(res.model, dtype=np.float64)[0].reshape(3, 4)
    return True, np.ascontiguousarray(T), mask.astype(np.uint8).reshape(-1, 1)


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
