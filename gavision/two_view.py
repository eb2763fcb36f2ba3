"""Two-view geometry: relative pose, homography, fundamental matrix, triangulation.

Conventions (cam2_from_cam1, as the rest of gavision): a point X1 in camera 1's frame is
X2 = R X1 R~ + t in camera 2's frame; R is a :class:`Rotor`, t has unit length (the scale
of a relative pose is unobservable). Image points are pixels (..., N, 2) seen through a
:class:`Camera` (or 3x3 K), or bearings (..., N, 3) when ``camera1`` is None.

* :func:`estimate_relative_pose`: the essential matrix E = [t]x R with x2^T E x1 = 0 on
  normalised points, from the five-point solver (:mod:`gavision.solvers.essential5`)
  inside :func:`gavision.robust.ransac` (MSAC, LO, exact stopping rule), or without
  RANSAC from the five-point solver on spread subsets and the eight-point solver; the
  cheirality test picks one of E's four decompositions; Levenberg-Marquardt minimises the
  Sampson error on the rotor manifold x unit sphere (5 dof:
  R <- exp(-I w / 2) R, t <- normalise(t + B b) with B a basis of t's tangent plane).
* :func:`estimate_homography`: x2 ~ H x1, normalised 4-point / DLT in RANSAC, LM on the
  symmetric transfer error |x2 - pi(H x1)|^2 + |x1 - pi(H^-1 x2)|^2.
* :func:`decompose_homography`: H = R + t n^T / d (calibrated), four solutions, the
  physically valid ones selected when points are given.
* :func:`estimate_fundamental`: x2^T F x1 = 0 in pixels, 7-point RANSAC / 8-point.
* :func:`triangulate_points`: optimal (Lindstrom), midpoint or linear-eigen.

Honest failure of the relative pose (per problem, never an exception; finite numbers):

* ``TOO_FEW_INLIERS`` / ``INSUFFICIENT_WEIGHT``: from RANSAC (support too small, not
  significant against chance), or fewer than five usable points;
* ``PURE_ROTATION``: a rotation alone explains >= 80 % of the inliers at the data's own
  residual scale (that of the full model's Sampson errors, not the caller's threshold,
  so exact data with a generous threshold keeps its baseline; the planar test below too;
  zero baseline):
  the rotor is the rotation-only fit and is right, the translation is unobservable and
  reported as zero (``success`` is False because the relative pose is not defined);
* ``DEGENERATE``: a planar scene whose homography has two physically valid (visible)
  decompositions: two relative poses fit every point of the plane exactly (the planar
  two-fold ambiguity, Longuet-Higgins 1986), so no data term can choose; the pose
  returned is the visible decomposition nearest to the five-point RANSAC pose. A planar
  scene with one visible decomposition is solved (``OK``) with the pose of that
  decomposition of the homography refined on its inliers;
* ``BEHIND_CAMERA``: fewer than half of the inliers triangulate in front of both cameras.

Backends: on the CPU (numpy, CPU torch without gradients) :func:`estimate_relative_pose`
is one native call (``tv_relpose_estimate``, cpp/include/gavision/relpose_finish.h: the
input pass and unprojection, the search, the degeneracy tests, cheirality, cost,
triangulation and covariance per problem); the numpy reference below it (``_run_ransac``,
``_initial_pose``, ``_finish``) is the oracle and the path with native kernels off. The
two-view solvers of the reference run in float64 numpy (the five-point solver needs a
non-symmetric eigen-decomposition, outside the array API); torch inputs are converted
and the results come back in the input's library, dtype and device.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from .kernels import rotor as K
from ._backend import as_float, check_finite, is_torch, to_numpy
from .errors import NonFiniteError, OptionError, ShapeError
from .losses import check_loss, robust_cost, robust_weights
from .robust import RansacOptions
from .robust import ransac as _run_ransac
from .robust.options import as_ransac_options
from .rotor import Rotor
from .solvers.essential5 import relative_pose_five_point
from .solvers.fundamental import essential_eight_point, fundamental_eight_point, fundamental_seven_point
from .solvers.homography import decompose_homography as _decompose_h
from .solvers.homography import homography_dlt, visible_solutions
from .solvers.triangulate import METHODS as TRIANGULATION_METHODS
from .solvers.triangulate import linear_eigen, midpoint, optimal, pose_from_essential, ray_depths, skew
from .status import Status
from .camera import Camera, as_camera, param_block
from .solvers.fundamental import hartley_normalisation
from .registration import estimate_rotation
from .kernels.dispatch import native_for
from .kernels.tuning import (COVARIANCE_MAX_CONDITION, HOMOGRAPHY_COLLINEAR_TOL, DATA_SCALE_FACTOR, DATA_SCALE_FLOOR,
                             FUNDAMENTAL_PARALLAX_HYPOTHESES, FUNDAMENTAL_PARALLAX_LO_ITERATIONS,
                             FUNDAMENTAL_PARALLAX_MIN_POINTS,
                             FUNDAMENTAL_PLANE_H_FACTOR, FUNDAMENTAL_PLANE_RATIO,
                             FUNDAMENTAL_PLANE_SCALE_FLOOR, FUNDAMENTAL_PLANE_ALL_INLIER_SIGMAS,
                             RELPOSE_FINAL_RESTART_MARGIN,
                             FUNDAMENTAL_PLANE_GRIC_H_SIGMAS, FUNDAMENTAL_PLANE_GRIC_LAMBDA3,
                             FUNDAMENTAL_PLANE_GRIC_MARGIN)
from .robust.sampling import sample_indices
from .robust.stopping import required_iterations
from .results import (FundamentalEstimate, HomographyDecomposition, HomographyEstimate, RelativePoseEstimate,
                      Triangulation, TwoViewGeometry)
from .validation import follow_torch
from .optim import implicit_two_view
from .optim.native_pose import LOSS_CODES

Array = Any

__all__ = [
    "RelativePoseEstimate",
    "HomographyEstimate",
    "HomographyDecomposition",
    "FundamentalEstimate",
    "Triangulation",
    "estimate_relative_pose",
    "refine_relative_pose",
    "estimate_homography",
    "decompose_homography",
    "estimate_fundamental",
    "triangulate_points",
    "RelativePoseEstimator",
    "HomographyEstimator",
    "FundamentalEstimator",
    "sampson_errors",
    "estimate_two_view_geometry",
    "TwoViewGeometry",
    "CONFIGURATIONS",
    "PURE_ROTATION_RATIO",
    "PLANAR_RATIO",
    "REFINE_SUPPORT",
]

# a rotation (homography) explaining at least this share of the epipolar inliers marks a
# pure rotation (planar scene): COLMAP's max_H_inlier_ratio
PURE_ROTATION_RATIO = 0.8
PLANAR_RATIO = 0.8
# the final refinement uses the points within this many thresholds of the RANSAC model
REFINE_SUPPORT = 2.0
# pycolmap's TwoViewGeometryConfiguration codes (the subset estimate_two_view_geometry reports)
CONFIGURATIONS = {"UNDEFINED": 0, "DEGENERATE": 1, "CALIBRATED": 2, "UNCALIBRATED": 3, "PLANAR": 4,
                  "PANORAMIC": 5, "PLANAR_OR_PANORAMIC": 6}
_DEFAULT_PX = 1.0  # default thresholds: 1 px (OpenCV, PoseLib)
_DEFAULT_NORMALISED = 1e-3  # normalised-plane units (bearings / K = I input)
# the internal RANSAC runs of the degeneracy tests (threshold set per problem):
# PURE_ROTATION needs >= PURE_ROTATION_RATIO of the inliers: a 2-point sample is all
# inliers with probability >= 0.64, 50 samples miss one with probability < 1e-22
_ROTATION_ONLY_OPTIONS: dict[str, Any] = dict(min_iterations=20, max_iterations=50, significance=0.0, min_inliers=3)
# the planar test needs a plane holding >= PLANAR_RATIO of the inliers: then a 4-point
# sample is all-plane with probability >= 0.8^4 = 0.41, and 100 samples miss one with
# probability < 1e-22 (a cap of 1000 cost up to 30 % of a call at N = 1000)
_PLANE_OPTIONS: dict[str, Any] = dict(min_iterations=50, max_iterations=100, significance=0.0, min_inliers=4)


# --------------------------------------------------------------------------------------------
# input handling
# --------------------------------------------------------------------------------------------
class _Out:
    """Converts numpy float64 results back to the inputs' library, dtype and device."""

    def __init__(self, *inputs: Any):
        self.like = next((x for x in inputs if is_torch(x)), None)

    def __call__(self, x: np.ndarray) -> Array:
        if self.like is None:
            return x
        import torch

        if x.dtype == np.bool_ or x.dtype.kind in "iu":
            return torch.as_tensor(x, device=self.like.device)
        return torch.as_tensor(x, dtype=self.like.dtype, device=self.like.device)

    def rotor(self, comps: np.ndarray) -> Rotor:
        return Rotor(self(comps))


def _np64(x: Array, name: str, finite: bool = True) -> np.ndarray:
    a = as_float(x, name)
    if finite:
        check_finite(a, name)
    return np.asarray(to_numpy(a), dtype=np.float64)


def _camera(camera: Any, name: str) -> Any:

    if isinstance(camera, Camera):
        return camera
    try:
        return as_camera(camera)
    except ShapeError as exc:
        raise ShapeError(f"{name}: {exc}") from None


def _normalised(points: np.ndarray, camera: Any, name: str) -> tuple[np.ndarray, np.ndarray]:
    """Homogeneous normalised points (z = 1) (..., N, 3) and a validity mask (..., N)."""
    if camera is not None:
        if points.shape[-1] != 2:
            raise ShapeError(f"{name}: pixels with a camera must have shape (..., N, 2), got {points.shape}")
        xy = np.asarray(to_numpy(camera.undistort(points)), dtype=np.float64)
        x = np.concatenate([xy, np.ones(xy.shape[:-1] + (1,))], -1)
        return x, np.isfinite(x).all(-1)
    if points.shape[-1] == 2:
        return np.concatenate([points, np.ones(points.shape[:-1] + (1,))], -1), np.ones(points.shape[:-1], bool)
    if points.shape[-1] == 3:
        z = points[..., 2]
        ok = z > 1e-12 * np.linalg.norm(points, axis=-1)
        x = points / np.where(ok, z, 1.0)[..., None]
        return np.where(ok[..., None], x, 0.0), ok
    raise ShapeError(f"{name}: expected shape (..., N, 2) (pixels or normalised) or (..., N, 3) "
                     f"(bearings), got {points.shape}")


def _focal(cam1: Any, cam2: Any) -> float:
    if cam1 is None:
        return 1.0
    return 0.25 * (abs(cam1.fx) + abs(cam1.fy) + abs(cam2.fx) + abs(cam2.fy))


def _pair(points1: Any, points2: Any, min_points: int, what: str, finite: bool = True
          ) -> tuple[np.ndarray, np.ndarray, tuple]:
    """The two point arrays checked and broadcast; ``finite=False`` leaves the NaN /
    infinity check to the native call's input pass (:func:`_raise_non_finite`)."""
    p1 = _np64(points1, "points1", finite)
    p2 = _np64(points2, "points2", finite)
    for nm, p in (("points1", p1), ("points2", p2)):
        if p.ndim < 2 or p.shape[-1] not in (2, 3):
            raise ShapeError(f"{nm}: expected shape (..., N, 2) or (..., N, 3), got {p.shape}")
    if p1.shape[-1] != p2.shape[-1]:
        raise ShapeError(f"points1, points2: last dimensions differ ({p1.shape[-1]} vs {p2.shape[-1]})")
    if p1.shape[-2] != p2.shape[-2]:
        raise ShapeError(f"points1, points2: numbers of points differ ({p1.shape[-2]} vs {p2.shape[-2]})")
    n = p1.shape[-2]
    if n < min_points:
        raise ShapeError(f"points1, points2: {what} needs N >= {min_points} points, got N = {n}")
    try:
        batch = tuple(np.broadcast_shapes(p1.shape[:-2], p2.shape[:-2]))
    except ValueError:
        raise ShapeError(f"batch shapes do not broadcast: points1 {p1.shape[:-2]}, "
                         f"points2 {p2.shape[:-2]}") from None
    full = batch + (n, p1.shape[-1])
    bc = lambda p: p if p.shape == full else np.broadcast_to(p, full)  # noqa: E731
    return bc(p1), bc(p2), batch


def _raise_non_finite(bad: np.ndarray) -> None:
    """NonFiniteError naming the argument flagged by a native pair binding's input pass
    (``bad`` (B,): 1 points1, 2 points2, 3 both; O(B))."""
    if bad.any():
        name = "points1" if (bad & 1).any() else "points2"
        raise NonFiniteError(f"{name}: contains NaN or infinite values")


def _ransac_options(ransac_opt: Any) -> RansacOptions | None:
    return as_ransac_options(ransac_opt)  # the one rule of every estimator


def _gather(x: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """x (A, N, d), idx (A, H, s) -> (A, H, s, d)."""
    return x[np.arange(x.shape[0])[:, None, None], idx]


def _permute(x: np.ndarray, perm: np.ndarray) -> np.ndarray:
    return x[np.arange(x.shape[0])[:, None], perm]


def _native_path(*inputs: Any) -> Any:
    """The native module for the solvers of one call, or None (the numpy reference).

    The solvers run in float64 on the converted arrays; the reference path stays for
    inputs the native module must not see (torch with gradients or off the CPU) and when
    native kernels are disabled (``GAVISION_NATIVE=off``, ``set_native_enabled(False)``)."""
    for x in inputs:
        if is_torch(x) and native_for(x) is None:
            return None
    return native_for(np.zeros(1))


def _native_ransac_args(opts: RansacOptions, tau: float) -> tuple:
    """The RansacOptions fields of the native two-view RANSAC calls (cpp/bind/two_view.cpp)."""
    return (float(tau), float(opts.confidence), int(opts.min_iterations), int(opts.max_iterations),
            int(opts.seed), int(opts.problem_offset), opts.score == "msac", bool(opts.local_optimization),
            int(opts.local_optimization_iterations), -1 if opts.min_inliers is None else int(opts.min_inliers),
            float(opts.significance), int(opts.hypotheses_per_round), int(opts.max_round_elements))


def _five_point(nat: Any, s1: np.ndarray, s2: np.ndarray, polish: int):
    """relative_pose_five_point on samples (..., 5, 3), natively when ``nat`` is given."""
    if nat is None:
        return relative_pose_five_point(s1, s2, polish=polish)
    lead = s1.shape[:-2]
    R, t, v = nat.tv_essential5(np.ascontiguousarray(s1.reshape(-1, 5, 3)),
                                np.ascontiguousarray(s2.reshape(-1, 5, 3)), True, polish)
    return R.reshape(lead + (10, 3, 3)), t.reshape(lead + (10, 3)), v.reshape(lead + (10,))


def _seven_point(nat: Any, s1: np.ndarray, s2: np.ndarray):
    """fundamental_seven_point on samples (..., 7, 2), natively when ``nat`` is given."""
    if nat is None:
        return fundamental_seven_point(s1, s2)
    lead = s1.shape[:-2]
    F, v = nat.tv_fundamental7(np.ascontiguousarray(s1.reshape(-1, 7, 2)), np.ascontiguousarray(s2.reshape(-1, 7, 2)))
    return F.reshape(lead + (3, 3, 3)), v.reshape(lead + (3,))


def _dlt(nat: Any, s1: np.ndarray, s2: np.ndarray, w: np.ndarray | None = None) -> np.ndarray:
    """homography_dlt on (..., N, 2), natively when ``nat`` is given."""
    if nat is None:
        return homography_dlt(s1, s2, w)
    lead, n = s1.shape[:-2], s1.shape[-2]
    ww = None if w is None else np.ascontiguousarray(np.broadcast_to(w, lead + (n,)).reshape(-1, n))
    H, ok = nat.tv_linear_fit(np.ascontiguousarray(s1.reshape(-1, n, 2)), np.ascontiguousarray(s2.reshape(-1, n, 2)),
                              ww, 2)
    H = np.where(ok[:, None, None], H, np.nan)
    return H.reshape(lead + (3, 3))


# --------------------------------------------------------------------------------------------
# Sampson error and its LM refinement on the rotor manifold x unit sphere
# --------------------------------------------------------------------------------------------
def sampson_errors(E: Array, x1: Array, x2: Array) -> Array:
    """Signed Sampson errors (..., N) of x2^T E x1 = 0 for homogeneous points (z = 1):

        r = x2^T E x1 / sqrt((E x1)_1^2 + (E x1)_2^2 + (E^T x2)_1^2 + (E^T x2)_2^2).
    """
    ex1 = np.einsum("...ij,...nj->...ni", E, x1)
    etx2 = np.einsum("...ji,...nj->...ni", E, x2)
    c = np.sum(x2 * ex1, -1)
    d2 = ex1[..., 0] ** 2 + ex1[..., 1] ** 2 + etx2[..., 0] ** 2 + etx2[..., 1] ** 2
    return c / np.sqrt(np.where(d2 > 0, d2, 1.0))


def _sampson_jac(R: np.ndarray, t: np.ndarray, x1: np.ndarray, x2: np.ndarray, jac: bool):
    """Sampson residuals (A, N) and, with ``jac``, d r / d (w, b) (A, N, 5)."""
    E = skew(t) @ R
    ex1 = x1 @ np.swapaxes(E, -1, -2)
    etx2 = x2 @ E
    c = np.sum(x2 * ex1, -1)
    d2 = ex1[..., 0] ** 2 + ex1[..., 1] ** 2 + etx2[..., 0] ** 2 + etx2[..., 1] ** 2
    d2 = np.where(d2 > 1e-300, d2, 1e-300)
    s = np.sqrt(d2)
    r = c / s
    if not jac:
        return r, None, None
    k = c / (s * d2)
    # dr / dE_ij = x2_i x1_j / s - k (ex1_i [i < 2] x1_j + x2_i etx2_j [j < 2])
    g = x2[..., :, None] * x1[..., None, :] / s[..., None, None]
    a = np.concatenate([ex1[..., :2], np.zeros_like(ex1[..., :1])], -1)
    b = np.concatenate([etx2[..., :2], np.zeros_like(etx2[..., :1])], -1)
    g = g - k[..., None, None] * (a[..., :, None] * x1[..., None, :] + x2[..., :, None] * b[..., None, :])
    # tangent basis of t
    ax = np.where(np.abs(t[..., :1]) < 0.9, np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0]))
    b1 = np.cross(ax, t)
    b1 = b1 / np.linalg.norm(b1, axis=-1, keepdims=True)
    b2 = np.cross(t, b1)
    eye = np.eye(3)
    tx = skew(t)
    dE = [tx @ skew(np.broadcast_to(eye[j], t.shape)) @ R for j in range(3)]
    dE += [skew(b1) @ R, skew(b2) @ R]
    D = np.stack([m.reshape(m.shape[:-2] + (9,)) for m in dE], -1)  # (A, 9, 5)
    J = g.reshape(g.shape[:-2] + (9,)) @ D
    return r, J, np.stack([b1, b2], -1)


def _relpose_covariance(R: np.ndarray, t: np.ndarray, x1: np.ndarray, x2: np.ndarray,
                        w: np.ndarray) -> np.ndarray:
    """Covariance (B, 6, 6) of cam2_from_cam1 over (d theta, d t) from the Sampson residuals.

    C = T (sigma^2 (J^T W J)^-1) T^T with J (N, 5) the Jacobian of the Sampson residuals
    r_i in the LM's tangent coordinates (R <- exp([d theta]x) R, t <- normalise(t + b1 d1 +
    b2 d2)), T = diag(I_3, [b1 b2]) (6 x 5) and sigma^2 = sum w r^2 / (n - 5) over the n
    points of positive weight. The translation block lies in t's tangent plane: C (0, t) = 0
    (|t| = 1 is a convention, not observed), so C has rank 5. Zeros where undefined
    (n <= 5, a singular J^T W J, t = 0)."""
    B = R.shape[0]
    good = np.linalg.norm(t, axis=-1) > 0.5
    ts = np.where(good[:, None], t, np.array([1.0, 0.0, 0.0]))
    r, J, Bt = _sampson_jac(R, ts, x1, x2, True)
    r = np.where(np.isfinite(r), r, 0.0)
    J = np.where(np.isfinite(J), J, 0.0)
    H = np.swapaxes(J, -1, -2) @ (w[..., None] * J)
    n = np.sum(w > 0, -1)
    s2 = np.sum(w * r * r, -1) / np.maximum(n - 5, 1)
    ok = good & (n > 5) & np.isfinite(H).all((-2, -1))
    Hs = np.where(ok[:, None, None], H, np.eye(5))
    with np.errstate(all="ignore"):
        ok &= np.linalg.cond(Hs) < COVARIANCE_MAX_CONDITION
        Hi = np.linalg.inv(np.where(ok[:, None, None], Hs, np.eye(5)))
    T = np.zeros((B, 6, 5))
    T[:, :3, :3] = np.eye(3)
    T[:, 3:, 3:] = Bt
    C = s2[:, None, None] * (T @ Hi @ np.swapaxes(T, -1, -2))
    C = 0.5 * (C + np.swapaxes(C, -1, -2))
    return np.where((ok & np.isfinite(C).all((-2, -1)))[:, None, None], C, 0.0)


def _rodrigues(w: np.ndarray) -> np.ndarray:
    th2 = np.sum(w * w, -1)
    th = np.sqrt(th2)
    small = th < 1e-4
    ths = np.where(small, 1.0, th)
    a = np.where(small, 1.0 - th2 / 6.0, np.sin(ths) / ths)
    b = np.where(small, 0.5 - th2 / 24.0, (1.0 - np.cos(ths)) / (ths * ths))
    Kw = skew(w)
    return np.eye(3) + a[..., None, None] * Kw + b[..., None, None] * (Kw @ Kw)


def _lm_relpose(R: np.ndarray, t: np.ndarray, x1: np.ndarray, x2: np.ndarray, w: np.ndarray,
                loss: str, scale: float, iterations: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Levenberg-Marquardt on sum w rho(r_sampson^2) over (R, t in S^2); batched (A, ...).

    Returns (R, t, iterations used (A,)).
    """
    A = R.shape[0]
    lam = np.full(A, 1e-4)
    active = np.ones(A, bool)
    used = np.zeros(A, np.int64)

    def cost_of(r: np.ndarray) -> np.ndarray:
        return np.sum(w * robust_cost(r * r, loss, scale), -1)

    r, J, B = _sampson_jac(R, t, x1, x2, True)
    cost = cost_of(r)
    for _ in range(iterations):
        if not active.any():
            break
        wr = w * robust_weights(r * r, loss, scale)
        H = np.swapaxes(J, -1, -2) @ (wr[..., None] * J)
        g = np.einsum("anp,an->ap", J, wr * r)
        dg = np.diagonal(H, axis1=-2, axis2=-1)
        Hd = H + (lam[:, None] * np.maximum(dg, 1e-12 * (1.0 + dg.max(-1, keepdims=True))))[..., None] * np.eye(5)
        with np.errstate(all="ignore"):
            ok = np.isfinite(Hd).all((-2, -1)) & (np.abs(np.linalg.det(Hd)) > 1e-300)
            step = -np.linalg.solve(np.where(ok[:, None, None], Hd, np.eye(5)), np.where(ok[:, None], g, 0.0)[..., None])[..., 0]
        Rn = _rodrigues(step[:, :3]) @ R
        tn = t + (B @ step[:, 3:, None])[..., 0]
        tn = tn / np.linalg.norm(tn, axis=-1, keepdims=True)
        rn, Jn, Bn = _sampson_jac(Rn, tn, x1, x2, True)
        cn = cost_of(rn)
        acc = active & ok & np.isfinite(cn) & (cn < cost)
        R = np.where(acc[:, None, None], Rn, R)
        t = np.where(acc[:, None], tn, t)
        r = np.where(acc[:, None], rn, r)
        J = np.where(acc[:, None, None], Jn, J)
        B = np.where(acc[:, None, None], Bn, B)
        rel = (cost - np.where(acc, cn, cost)) / np.maximum(cost, 1e-300)
        cost = np.where(acc, cn, cost)
        lam = np.where(acc, np.maximum(lam * 0.1, 1e-10), np.minimum(lam * 10.0, 1e10))
        used += active
        small_step = np.linalg.norm(step, axis=-1) < 1e-12
        active = active & ~((acc & (rel < 1e-12)) | small_step | (lam >= 1e10) | ~ok | (cost <= 1e-30))
    return R, t, used


# --------------------------------------------------------------------------------------------
# RANSAC estimators (adapters of gavision.robust.Estimator)
# --------------------------------------------------------------------------------------------
def _sampson_features(x1: np.ndarray, x2: np.ndarray) -> np.ndarray:
    """(A, 15, N): [x2_i x1_j (9), x1 (3), x2 (3)], the per-point factors of the Sampson GEMM."""
    outer = (x2[..., :, None] * x1[..., None, :]).reshape(x1.shape[:-1] + (9,))
    return np.ascontiguousarray(np.swapaxes(np.concatenate([outer, x1, x2], -1), -1, -2))


def _sq_sampson_gemm(E: np.ndarray, feats: np.ndarray) -> np.ndarray:
    """Squared Sampson errors of matrices E (A, M, 3, 3) on features (A, 15, N): (A, M, N).

    x2^T E x1, (E x1)_{1,2} and (E^T x2)_{1,2} are linear in the features: one batched GEMM.
    """
    A, M = E.shape[:2]
    z3 = np.zeros((A, M, 3))
    z9 = np.zeros((A, M, 9))
    rows = [np.concatenate([E.reshape(A, M, 9), z3, z3], -1),
            np.concatenate([z9, E[..., 0, :], z3], -1),
            np.concatenate([z9, E[..., 1, :], z3], -1),
            np.concatenate([z9, z3, E[..., :, 0]], -1),
            np.concatenate([z9, z3, E[..., :, 1]], -1)]
    coef = np.concatenate(rows, 1)  # (A, 5M, 15)
    out = coef @ feats  # (A, 5M, N)
    c, a0, a1, b0, b1 = (out[:, i * M:(i + 1) * M] for i in range(5))
    d2 = a0 * a0 + a1 * a1 + b0 * b0 + b1 * b1
    with np.errstate(all="ignore"):
        r2 = c * c / d2
    return np.where(d2 > 0, r2, np.inf)


class _Cache:
    def __init__(self) -> None:
        self.key: tuple = ()
        self.val: Any = None
        self.on = False

    def get(self, arrays: tuple, build: Any) -> Any:
        if not self.on:
            return build()
        if len(arrays) == len(self.key) and all(a is b for a, b in zip(arrays, self.key)):
            return self.val
        self.key, self.val = tuple(arrays), build()
        return self.val


class RelativePoseEstimator:
    """Essential matrix / relative pose for :func:`gavision.robust.ransac`.

    data = (x1, x2) normalised homogeneous points (A, N, 3) (z = 1); models (A, ..., 12) =
    (R row-major (9), unit t (3)); five-point minimal samples (up to 10 candidates, each
    with the cheirality-selected decomposition); residual the Sampson error times
    ``scale`` (the focal length: pixels); LO = 4 LM steps (least squares) on the inliers;
    final refinement = LM with ``loss`` / ``loss_scale`` (residual units) on the inliers.
    """

    sample_size = 5
    max_candidates = 10

    def __init__(self, scale: float = 1.0, *, refine: bool = True, loss: str = "cauchy",
                 loss_scale: float | None = None, default_threshold: float = _DEFAULT_PX,
                 lo_iterations: int = 4, max_iterations: int = 100, native: Any = None):
        self.native = native
        self.scale = float(scale)
        self.default_threshold = float(default_threshold)
        self.loss = loss
        self.loss_scale = self.default_threshold if loss_scale is None else float(loss_scale)
        check_loss(self.loss, self.loss_scale)
        self.lo_iterations, self.max_iterations = int(lo_iterations), int(max_iterations)
        self._cache = _Cache()
        if not refine:
            self.refine = None  # type: ignore[assignment]

    def cache_features(self, on: bool) -> None:
        self._cache.on = bool(on)
        self._cache.key, self._cache.val = (), None

    def solve(self, data: tuple, idx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        x1, x2 = data
        # unpolished roots (~1e-10 relative) are ample for hypotheses; LO and the final
        # refinement polish the winner
        R, t, valid = _five_point(self.native, _gather(x1, idx), _gather(x2, idx), 0)
        models = np.concatenate([R.reshape(R.shape[:-2] + (9,)), t], -1)
        return models, valid

    def squared_residuals(self, data: tuple, models: np.ndarray) -> np.ndarray:
        x1, x2 = data
        feats = self._cache.get((x1, x2), lambda: _sampson_features(x1, x2))
        R = models[..., :9].reshape(models.shape[:-1] + (3, 3))
        E = skew(models[..., 9:]) @ R
        return _sq_sampson_gemm(E, feats) * (self.scale * self.scale)

    def residuals(self, data: tuple, models: np.ndarray) -> np.ndarray:
        return np.sqrt(self.squared_residuals(data, models))

    def _lm(self, data: tuple, w: np.ndarray, model: np.ndarray, loss: str, ls: float, it: int):
        x1, x2 = data
        R = model[..., :9].reshape(model.shape[:-1] + (3, 3))
        R, t, _ = _lm_relpose(R, model[..., 9:], x1, x2, w, loss, ls / self.scale, it)
        return np.concatenate([R.reshape(R.shape[:-2] + (9,)), t], -1)

    def refit(self, data: tuple, w: np.ndarray, model: np.ndarray) -> np.ndarray:
        return self._lm(data, w, model, "l2", 1.0, self.lo_iterations)

    def refine(self, data: tuple, w: np.ndarray, model: np.ndarray) -> np.ndarray:
        return self._lm(data, w, model, self.loss, self.loss_scale, self.max_iterations)

    def break_correspondences(self, data: tuple, perm: np.ndarray) -> tuple:
        return (data[0], _permute(data[1], perm))


def _pi(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    z = q[..., 2]
    ok = np.abs(z) > 1e-300
    return q[..., :2] / np.where(ok, z, 1.0)[..., None], ok


def _sq_transfer(H: np.ndarray, p1: np.ndarray, p2: np.ndarray) -> np.ndarray:
    """|p2 - pi(H p1)|^2 for H (A, M, 3, 3), points (A, N, 2): (A, M, N)."""
    q = np.einsum("amij,anj->amni", H[..., :2, :2], p1) + H[:, :, None, :2, 2]
    z = np.einsum("amj,anj->amn", H[..., 2, :2], p1) + H[:, :, None, 2, 2]
    ok = z != 0
    zs = np.where(ok, z, 1.0)
    du = q[..., 0] / zs - p2[:, None, :, 0]
    dv = q[..., 1] / zs - p2[:, None, :, 1]
    return np.where(ok, du * du + dv * dv, np.inf)


class HomographyEstimator:
    """Homography x2 ~ H x1 (pixels) for :func:`gavision.robust.ransac`.

    data = (p1, p2) (A, N, 2); models (A, ..., 9) (H row-major, unit norm); 4-point
    normalised DLT minimal samples (invalid when three sample points are collinear in
    either image); residual the transfer error |p2 - pi(H p1)| (pixels, as OpenCV); LO =
    weighted normalised DLT on the inliers; final refinement = LM on the symmetric transfer
    error over the inliers.
    """

    sample_size = 4
    max_candidates = 1
    default_threshold = 3.0

    def __init__(self, *, refine: bool = True, max_iterations: int = 50, native: Any = None):
        self.native = native
        self.max_iterations = int(max_iterations)
        if not refine:
            self.refine = None  # type: ignore[assignment]

    def solve(self, data: tuple, idx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        p1, p2 = data
        s1, s2 = _gather(p1, idx), _gather(p2, idx)
        H = _dlt(self.native, s1, s2)
        valid = _not_collinear(s1) & _not_collinear(s2) & np.isfinite(H).all((-2, -1))
        return H.reshape(H.shape[:-2] + (1, 9)), valid[..., None]

    def squared_residuals(self, data: tuple, models: np.ndarray) -> np.ndarray:
        p1, p2 = data
        return _sq_transfer(models.reshape(models.shape[:-1] + (3, 3)), p1, p2)

    def residuals(self, data: tuple, models: np.ndarray) -> np.ndarray:
        return np.sqrt(self.squared_residuals(data, models))

    def refit(self, data: tuple, w: np.ndarray, model: np.ndarray) -> np.ndarray:
        p1, p2 = data
        H = _dlt(self.native, p1, p2, w)
        return H.reshape(H.shape[:-2] + (9,))

    def refine(self, data: tuple, w: np.ndarray, model: np.ndarray) -> np.ndarray:
        p1, p2 = data
        H = _lm_homography(model.reshape(model.shape[:-1] + (3, 3)), p1, p2, w, self.max_iterations)
        return H.reshape(H.shape[:-2] + (9,))

    def break_correspondences(self, data: tuple, perm: np.ndarray) -> tuple:
        return (data[0], _permute(data[1], perm))


def _refine_homography(H: np.ndarray, p1: np.ndarray, p2: np.ndarray, inl: np.ndarray,
                       tau: float, nat: Any = None, symmetric: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """The final refinement after a homography RANSAC (as two_view_ransac.h
    homography_ransac): symmetric- (or, ``symmetric=False``, forward-) transfer LM on the
    inliers, twice (50 then 20 iterations), the inliers re-evaluated at tau in between,
    each pass kept only with >= 4 inliers. The LM runs natively when ``nat`` is given.
    Returns (H (B, 3, 3), inliers (B, N))."""
    p1, p2 = np.ascontiguousarray(p1, np.float64), np.ascontiguousarray(p2, np.float64)
    for it in (50, 20):
        ok_h = (inl.sum(-1) >= 4) & np.isfinite(H).all((-2, -1))
        H0 = np.ascontiguousarray(np.where(ok_h[:, None, None], H, np.eye(3)))
        w = np.ascontiguousarray(inl, np.float64)
        Hn = (nat.tv_lm_homography(H0, p1, p2, w, it, symmetric) if nat is not None
              else _lm_homography(H0, p1, p2, w, it, symmetric))
        new = _sq_transfer(Hn[:, None], p1, p2)[:, 0] <= tau * tau
        keep = ok_h & np.isfinite(Hn).all((-2, -1)) & (new.sum(-1) >= 4)
        H = np.where(keep[:, None, None], Hn, H)
        inl = np.where(keep[:, None], new, inl)
    return H, inl


def _not_collinear(s: np.ndarray) -> np.ndarray:
    """(..., 4, 2) samples: no three of the four points collinear (relative area test)."""
    ok = np.ones(s.shape[:-2], bool)
    span = np.max(np.ptp(s, axis=-2), axis=-1)
    tol = 1e-8 * np.where(span > 0, span, 1.0) ** 2
    for i, j, k in ((0, 1, 2), (0, 1, 3), (0, 2, 3), (1, 2, 3)):
        a, b = s[..., j, :] - s[..., i, :], s[..., k, :] - s[..., i, :]
        ok &= np.abs(a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]) > tol
    return ok


def _collinear_set(p: np.ndarray) -> np.ndarray:
    """(B, N, 2) points -> (B,) all on one line (or one point): the centred scatter's
    lambda_min <= HOMOGRAPHY_COLLINEAR_TOL lambda_max (two_view_fit.h collinear_set)."""
    c = p - p.mean(-2, keepdims=True)
    sxx, syy, sxy = (c[..., 0] ** 2).sum(-1), (c[..., 1] ** 2).sum(-1), (c[..., 0] * c[..., 1]).sum(-1)
    lmax = 0.5 * (sxx + syy) + np.sqrt(0.25 * (sxx - syy) ** 2 + sxy ** 2)
    det = sxx * syy - sxy * sxy
    return ~(det > HOMOGRAPHY_COLLINEAR_TOL * lmax * lmax)


def _sym_transfer(H: np.ndarray, p1: np.ndarray, p2: np.ndarray, jac: bool):
    """Residuals (A, 4N) [p2 - pi(H p1); p1 - pi(H^-1 p2)] and d r / d vec(H) (A, 4N, 9)."""
    A, N = p1.shape[:2]
    q1 = np.concatenate([p1, np.ones((A, N, 1))], -1)
    q2 = np.concatenate([p2, np.ones((A, N, 1))], -1)
    Hi = np.linalg.inv(H)
    f = q1 @ np.swapaxes(H, -1, -2)  # H p1
    b = q2 @ np.swapaxes(Hi, -1, -2)  # H^-1 p2
    fz = np.where(np.abs(f[..., 2]) > 1e-300, f[..., 2], 1e-300)
    bz = np.where(np.abs(b[..., 2]) > 1e-300, b[..., 2], 1e-300)
    pf = f[..., :2] / fz[..., None]
    pb = b[..., :2] / bz[..., None]
    r = np.concatenate([(pf - p2).reshape(A, 2 * N), (pb - p1).reshape(A, 2 * N)], -1)
    if not jac:
        return r, None
    # forward: d pi(f)_a / d H_ij = (delta_ai - pi_a delta_2i) q1_j / f_z
    Jf = np.zeros((A, N, 2, 3, 3))
    for a in range(2):
        Jf[:, :, a, a, :] = q1 / fz[..., None]
        Jf[:, :, a, 2, :] = -pf[..., a, None] * q1 / fz[..., None]
    # backward: d b = -H^-1 dH b, so d b / d H_ij = -Hi[:, i] b_j
    db = -Hi[:, None, :, :, None] * b[:, :, None, None, :]  # (A, N, 3 (comp k), 3 (i), 3 (j))
    Jb = (db[:, :, :2] - pb[..., :, None, None] * db[:, :, 2:3]) / bz[..., None, None, None]
    J = np.concatenate([Jf.reshape(A, 2 * N, 9), Jb.reshape(A, 2 * N, 9)], 1)
    return r, J


def _lm_homography(H: np.ndarray, p1: np.ndarray, p2: np.ndarray, w: np.ndarray, iterations: int,
                   symmetric: bool = True) -> np.ndarray:
    """LM on sum w (|p2 - pi(H p1)|^2 + |p1 - pi(H^-1 p2)|^2) over H (unit norm), batched;
    with ``symmetric=False`` on the forward transfer error sum w |p2 - pi(H p1)|^2 alone
    (OpenCV's ``findHomography`` refinement): the backward residuals get weight 0."""
    A = H.shape[0]
    # Hartley-normalise both images so that the 9 parameters are commensurate

    T1 = hartley_normalisation(p1, w)
    T2 = hartley_normalisation(p2, w)
    s1, s2 = T1[:, 0, 0], T2[:, 0, 0]
    n1 = p1 * s1[:, None, None] + T1[:, None, :2, 2]
    n2 = p2 * s2[:, None, None] + T2[:, None, :2, 2]
    Hn = T2 @ H @ np.linalg.inv(T1)
    Hn = Hn / np.linalg.norm(Hn, axis=(-2, -1), keepdims=True)
    # residual weights that turn normalised errors back into pixels
    N = p1.shape[1]
    pw = np.concatenate([np.repeat(w / (s2[:, None] ** 2), 2, axis=-1),
                         np.repeat(w / (s1[:, None] ** 2) * float(symmetric), 2, axis=-1)], -1)
    ok0 = np.abs(np.linalg.det(Hn)) > 1e-12
    Hn = np.where(ok0[:, None, None], Hn, np.eye(3) / np.sqrt(3.0))

    def residuals(M: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        r, J = _sym_transfer(M, n1, n2, True)
        if not symmetric:  # the backward terms do not enter (nor their overflow)
            r[:, 2 * N:], J[:, 2 * N:] = 0.0, 0.0
        return r, J

    r, J = residuals(Hn)
    cost = np.sum(pw * r * r, -1)
    lam = np.full(A, 1e-4)
    active = ok0.copy()
    for _ in range(iterations):
        if not active.any():
            break
        Hm = np.swapaxes(J, -1, -2) @ (pw[..., None] * J)
        g = np.einsum("anp,an->ap", J, pw * r)
        h = Hn.reshape(A, 9)
        # gauge: no step along h itself (|H| = 1)
        Hm = Hm + h[:, :, None] * h[:, None, :] * np.trace(Hm, axis1=-2, axis2=-1)[:, None, None]
        dg = np.diagonal(Hm, axis1=-2, axis2=-1)
        Hd = Hm + (lam[:, None] * np.maximum(dg, 1e-12))[..., None] * np.eye(9)
        with np.errstate(all="ignore"):
            ok = np.isfinite(Hd).all((-2, -1)) & (np.abs(np.linalg.det(Hd)) > 1e-300)
            step = -np.linalg.solve(np.where(ok[:, None, None], Hd, np.eye(9)), np.where(ok[:, None], g, 0.0)[..., None])[..., 0]
        hn = h + step
        hn = hn / np.linalg.norm(hn, axis=-1, keepdims=True)
        Hnew = hn.reshape(A, 3, 3)
        good = np.abs(np.linalg.det(Hnew)) > 1e-12
        Hsafe = np.where(good[:, None, None], Hnew, Hn)
        rn, Jn = residuals(Hsafe)
        cn = np.sum(pw * rn * rn, -1)
        acc = active & ok & good & np.isfinite(cn) & (cn < cost)
        Hn = np.where(acc[:, None, None], Hnew, Hn)
        r = np.where(acc[:, None], rn, r)
        J = np.where(acc[:, None, None], Jn, J)
        rel = (cost - np.where(acc, cn, cost)) / np.maximum(cost, 1e-300)
        cost = np.where(acc, cn, cost)
        lam = np.where(acc, np.maximum(lam * 0.1, 1e-12), np.minimum(lam * 10.0, 1e10))
        active = active & ~((acc & (rel < 1e-12)) | (lam >= 1e10) | ~ok | (cost <= 1e-30))
    out = np.linalg.solve(T2, Hn @ T1)
    out = out / np.linalg.norm(out, axis=(-2, -1), keepdims=True)
    return np.where(ok0[:, None, None], out, H)


class FundamentalEstimator:
    """Fundamental matrix x2^T F x1 = 0 (pixels) for :func:`gavision.robust.ransac`.

    data = (p1, p2) (A, N, 2); models (A, ..., 9); seven-point minimal samples (up to 3
    candidates); residual the Sampson error in pixels; LO / final refinement = the
    eight-point solution reweighted by the Sampson denominators (3 rounds), which
    minimises the Sampson error on the inliers.
    """

    sample_size = 7
    max_candidates = 3
    default_threshold = 1.0

    def __init__(self, *, refine: bool = True, native: Any = None):
        self.native = native
        self._cache = _Cache()
        if not refine:
            self.refine = None  # type: ignore[assignment]

    def cache_features(self, on: bool) -> None:
        self._cache.on = bool(on)
        self._cache.key, self._cache.val = (), None

    @staticmethod
    def _h(p: np.ndarray) -> np.ndarray:
        return np.concatenate([p, np.ones(p.shape[:-1] + (1,))], -1)

    def solve(self, data: tuple, idx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        p1, p2 = data
        F, valid = _seven_point(self.native, _gather(p1, idx), _gather(p2, idx))
        return F.reshape(F.shape[:-2] + (9,)), valid

    def squared_residuals(self, data: tuple, models: np.ndarray) -> np.ndarray:
        p1, p2 = data
        feats = self._cache.get((p1, p2), lambda: _sampson_features(self._h(p1), self._h(p2)))
        return _sq_sampson_gemm(models.reshape(models.shape[:-1] + (3, 3)), feats)

    def residuals(self, data: tuple, models: np.ndarray) -> np.ndarray:
        return np.sqrt(self.squared_residuals(data, models))

    def refit(self, data: tuple, w: np.ndarray, model: np.ndarray) -> np.ndarray:
        p1, p2 = data
        q1, q2 = self._h(p1), self._h(p2)
        F = model.reshape(model.shape[:-1] + (3, 3))
        for _ in range(3):
            ex1 = q1 @ np.swapaxes(F, -1, -2)
            etx2 = q2 @ F
            d2 = ex1[..., 0] ** 2 + ex1[..., 1] ** 2 + etx2[..., 0] ** 2 + etx2[..., 1] ** 2
            wk = w / np.where(d2 > 0, d2, np.inf)
            wk = wk / np.maximum(wk.max(-1, keepdims=True), 1e-300)
            Fn = fundamental_eight_point(p1, p2, wk)
            F = np.where(np.isfinite(Fn).all((-2, -1))[:, None, None], Fn, F)
        return F.reshape(F.shape[:-2] + (9,))

    refine = refit

    def break_correspondences(self, data: tuple, perm: np.ndarray) -> tuple:
        return (data[0], _permute(data[1], perm))


# --------------------------------------------------------------------------------------------
# relative pose
# --------------------------------------------------------------------------------------------
def _spread_subsets(n: int, count: int, size: int) -> np.ndarray:
    """Deterministic, well-spread index subsets (count, size) of range(n)."""
    if math.comb(n, size) <= count:
        import itertools

        return np.array(list(itertools.combinations(range(n), size)), np.int64)
    rng = np.random.default_rng(12345)
    out = [np.linspace(0, n - 1, size).round().astype(np.int64)]
    while len(out) < count:
        out.append(np.sort(rng.choice(n, size, replace=False)))
    return np.stack(out)


def _initial_pose(x1: np.ndarray, x2: np.ndarray, w: np.ndarray, nat: Any = None
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """All-inlier initialisation: five-point on spread subsets + eight-point, best Sampson cost.

    Returns (R (B, 3, 3), t (B, 3), unique (B,) bool: False when N = 5 leaves several
    cheirality-valid exact solutions).
    """
    B, N = x1.shape[:2]
    subs = _spread_subsets(N, 20, 5)
    idx = np.broadcast_to(subs, (B,) + subs.shape)
    R5, t5, v5 = _five_point(nat, _gather(x1, idx), _gather(x2, idx), 1)  # (B, S, 10, ...)
    Rc = R5.reshape(B, -1, 3, 3)
    tc = t5.reshape(B, -1, 3)
    vc = v5.reshape(B, -1)
    if N >= 8:
        E8 = essential_eight_point(x1[..., :2], x2[..., :2], w)
        R8, t8, _, _ = pose_from_essential(E8, x1, x2)
        Rc = np.concatenate([Rc, R8[:, None]], 1)
        tc = np.concatenate([tc, t8[:, None]], 1)
        vc = np.concatenate([vc, np.isfinite(R8).all((-2, -1))[:, None]], 1)
    E = skew(tc) @ Rc
    r = sampson_errors(E, x1[:, None], x2[:, None])
    cost = np.sum(w[:, None] * r * r, -1)
    cost = np.where(vc & np.isfinite(cost), cost, np.inf)
    k = np.argmin(cost, -1)
    R = np.take_along_axis(Rc, k[:, None, None, None], 1)[:, 0]
    t = np.take_along_axis(tc, k[:, None, None], 1)[:, 0]
    found = np.isfinite(np.take_along_axis(cost, k[:, None], 1)[:, 0])
    unique = found & ((N > 5) | (vc.sum(-1) == 1))
    R = np.where(found[:, None, None], R, np.eye(3))
    t = np.where(found[:, None], t, np.array([1.0, 0.0, 0.0]))
    return R, t, unique


def _rotation_only(x1: np.ndarray, x2: np.ndarray, w: np.ndarray, thr: float, seed: int = 0,
                   offset: int = 0) -> np.ndarray:
    """Rotation R with x2 ~ R x1 on unit bearings, (B, 3, 3): rotation RANSAC
    (:func:`gavision.estimate_rotation`) at threshold ``thr`` on the points of positive
    weight, since the epipolar inliers of a wrong E hold outliers that would bias a
    least-squares fit."""

    b1 = x1 / np.linalg.norm(x1, axis=-1, keepdims=True)
    b2 = x2 / np.linalg.norm(x2, axis=-1, keepdims=True)
    opts = RansacOptions(threshold=float(thr), seed=seed, problem_offset=offset, **_ROTATION_ONLY_OPTIONS)
    est = estimate_rotation(b1, b2, w, ransac=opts)
    return np.asarray(K.rotor_to_matrix(np.asarray(est.rotor.components)))


def _masked_median(r: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Median of r (B, N) over mask per row (the mean of the two middle values for an even
    count, as np.median; inf for an empty row), one sort for the batch."""
    k = mask.sum(-1)
    srt = np.sort(np.where(mask, r, np.inf), -1)
    lo = np.take_along_axis(srt, np.maximum((k - 1) // 2, 0)[:, None], -1)[:, 0]
    hi = np.take_along_axis(srt, np.minimum(k // 2, r.shape[-1] - 1)[:, None], -1)[:, 0]
    with np.errstate(invalid="ignore"):
        return np.where(k > 0, 0.5 * (lo + hi), np.inf)


def _data_scale(R: np.ndarray, t: np.ndarray, x1: np.ndarray, x2: np.ndarray, inl: np.ndarray,
                tau_n: float) -> np.ndarray:
    """The threshold (B,) at which the degeneracy tests measure the rotation-only and the
    homography models against the full one: the data's own residual scale under (R, t),
    DATA_SCALE_FACTOR x 1.4826 median |Sampson error| over the inliers, rounded down to a
    power of two, at least DATA_SCALE_FLOOR and at most 2 tau_n (normalised units). Exact
    data with a generous threshold is then measured at its own (tiny) scale, where any
    baseline and any depth relief show."""
    r = np.abs(sampson_errors(skew(t) @ R, x1, x2))
    med = _masked_median(r, inl & np.isfinite(r))
    s = DATA_SCALE_FACTOR * 1.4826 * np.where(np.isfinite(med), med, np.inf)
    s = np.minimum(np.maximum(s, DATA_SCALE_FLOOR), 2.0 * tau_n)
    return np.exp2(np.floor(np.log2(s)))


def _transfer_norm(M: np.ndarray, x1: np.ndarray, x2: np.ndarray) -> np.ndarray:
    """|x2 - pi(M x1)| on the normalised plane (B, N) (inf where M x1 is at infinity / behind)."""
    q = x1 @ np.swapaxes(M, -1, -2)
    ok = q[..., 2] > 1e-12
    p = q[..., :2] / np.where(ok, q[..., 2], 1.0)[..., None]
    return np.where(ok, np.linalg.norm(p - x2[..., :2], axis=-1), np.inf)


def _degeneracy(x1, x2, inl, R, t, tau_n, nat=None, seed=0, offset=0):
    """(pure_rotation (B,), planar_R (B,3,3), planar_t (B,3), planar_status (B,) int,
    rotation-only R (B,3,3)): planar_status 0 = not planar, 1 = planar with one visible
    decomposition (given), 2 = planar and ambiguous (given: the visible decomposition
    nearest to R in rotation).

    Both tests run at the data's own scale (:func:`_data_scale`, one pass per distinct
    scale, over the whole batch with the other problems' inliers cleared, so that every
    problem keeps its sampler stream), not at the caller's threshold: a rotation alone, or
    one homography, explains every match of a generous threshold. The rotation reported
    for a pure rotation is fitted within the caller's threshold (2 tau_n), as its inliers
    are."""
    tau_d = _data_scale(R, t, x1, x2, inl, tau_n)
    B = x1.shape[0]
    pure, pstat = np.zeros(B, bool), np.zeros(B, np.int64)
    Rp, tp, Rr = R.copy(), t.copy(), np.empty_like(R)
    for td in np.unique(tau_d):
        g = tau_d == td
        out = _degeneracy_at(x1, x2, inl & g[:, None], R, t, float(td), nat, seed, offset)
        for dst, src in zip((pure, Rp, tp, pstat, Rr), out):
            dst[g] = src[g]
    wide = pure & (tau_d < 2.0 * tau_n)
    if wide.any():
        Rw = _rotation_only(x1, x2, (inl & wide[:, None]).astype(np.float64), 2.0 * tau_n, seed, offset)
        Rr[wide] = Rw[wide]
    return pure, Rp, tp, pstat, Rr


def _degeneracy_at(x1, x2, inl, R, t, thr, nat=None, seed=0, offset=0):
    """:func:`_degeneracy` at one threshold ``thr`` (normalised units).

    The planar pose comes from the decomposition of the homography refined on its inliers
    (symmetric transfer LM): on a plane the Sampson cost of E is weakly conditioned along
    the path between the two planar interpretations, H is not. Two visible
    decompositions are the planar two-fold ambiguity (Longuet-Higgins 1986; Negahdaripour
    1990): both E fit every point of the plane, no data term can choose."""
    w = inl.astype(np.float64)
    cnt = np.maximum(w.sum(-1), 1.0)
    Rr = _rotation_only(x1, x2, w, thr, seed, offset)
    rot_frac = np.sum(inl & (_transfer_norm(Rr, x1, x2) <= thr), -1) / cnt
    pure = rot_frac >= PURE_ROTATION_RATIO
    B = x1.shape[0]
    pstat = np.zeros(B, np.int64)
    Rp, tp = R.copy(), t.copy()
    w = np.where(inl, 1.0, 0.0)
    enough = inl.sum(-1) >= 8
    if enough.any():
        # a robust fit: the epipolar inliers of a wrong (planar-ambiguous) E hold a few
        # outliers that would spoil a least-squares DLT
        opts = RansacOptions(threshold=thr, seed=seed, problem_offset=offset, **_PLANE_OPTIONS)
        h1, h2 = np.ascontiguousarray(x1[..., :2]), np.ascontiguousarray(x2[..., :2])
        if nat is not None:
            H, _, hstat, hinl, *_ = nat.tv_homography_ransac(h1, h2, np.ascontiguousarray(w),
                                                             *_native_ransac_args(opts, opts.threshold), False)
            hsucc = hstat == int(Status.OK)
        else:
            hres = _run_ransac(HomographyEstimator(refine=False), (h1, h2), opts, weights=w)
            H = np.asarray(hres.model).reshape(B, 3, 3) if hres.model is not None else np.tile(np.eye(3), (B, 1, 1))
            hinl, hsucc = np.asarray(hres.inliers, bool), np.asarray(hres.success, bool)
        H = np.where(np.isfinite(H).all((-2, -1))[:, None, None], H, np.eye(3))
        hin = inl & hinl
        h_frac = hin.sum(-1) / cnt
        planar = enough & (h_frac >= PLANAR_RATIO) & ~pure & hsucc
        if planar.any():
            pi = np.nonzero(planar)[0]
            Hr, hr = _refine_homography(H[pi], h1[pi], h2[pi], hinl[pi], opts.threshold, nat)
            H, hinl = H.copy(), hinl.copy()
            H[pi], hinl[pi] = Hr, hr
            hin = inl & hinl
            Rs, ts, ns, rot_only = _decompose_h(H)
            vis = visible_solutions(Rs, ns, x1, x2, hin.astype(np.float64))
            tn = np.linalg.norm(ts, axis=-1)
            vis &= tn > 1e-9
            nv = vis.sum(-1)
            # the visible decomposition nearest to R (the only one where nv == 1)
            near = np.trace(Rs @ np.swapaxes(R, -1, -2)[:, None], axis1=-2, axis2=-1)
            k = np.argmax(np.where(vis, near, -np.inf), -1)
            Rk = np.take_along_axis(Rs, k[:, None, None, None], 1)[:, 0]
            tk = np.take_along_axis(ts, k[:, None, None], 1)[:, 0]
            tk = tk / np.maximum(np.linalg.norm(tk, axis=-1, keepdims=True), 1e-300)
            one = planar & (nv == 1) & ~rot_only
            given = planar & (nv >= 1) & ~rot_only
            Rp = np.where(given[:, None, None], Rk, Rp)
            tp = np.where(given[:, None], tk, tp)
            pstat = np.where(one, 1, np.where(planar & (nv >= 2), 2, 0))
    return pure, Rp, tp, pstat, Rr


def _refine_on_inliers(R, t, x1, x2, valid, inl, tau_n):
    """Cauchy-loss LM (scale tau) on the points within REFINE_SUPPORT x tau of the RANSAC
    model, twice, the support re-evaluated in between, then a second start (least squares
    on the support, then the Cauchy LM) kept when its Cauchy cost is lower: (R, t,
    inliers at tau).

    A support wider than the inlier threshold keeps the tails of the true inliers' noise:
    refining on the points within tau only would bias the pose towards the model that
    selected them (at 0.5 px noise a 1 px threshold drops ~16 % of the true inliers).
    Problems without inliers are left as they are."""
    r = np.abs(sampson_errors(skew(t) @ R, x1, x2))
    sup = valid & (r <= REFINE_SUPPORT * tau_n) & (inl.sum(-1) >= 5)[:, None]
    for it in (100, 50):
        w = sup.astype(np.float64)
        Rn, tn, _ = _lm_relpose(R, t, x1, x2, w, "cauchy", tau_n, it)
        r = np.abs(sampson_errors(skew(tn) @ Rn, x1, x2))
        new = valid & (r <= tau_n)
        keep = (inl.sum(-1) >= 5) & np.isfinite(Rn).all((-2, -1)) & (new.sum(-1) >= 5)
        R = np.where(keep[:, None, None], Rn, R)
        t = np.where(keep[:, None], tn, t)
        inl = np.where(keep[:, None], new, inl)
        sup = np.where(keep[:, None], valid & (r <= REFINE_SUPPORT * tau_n), sup)
    # a second start of the final loss: least squares on the support, then the Cauchy LM,
    # kept when its Cauchy cost over the same support is lower by more than
    # RELPOSE_FINAL_RESTART_MARGIN relative
    # (another basin of the final objective; a flat valley, forward motion at 2 px noise,
    # can hold the search's model in a local minimum that least squares leaves)
    w = sup.astype(np.float64)
    Rl, tl, _ = _lm_relpose(R, t, x1, x2, w, "l2", tau_n, 100)
    Rl, tl, _ = _lm_relpose(Rl, tl, x1, x2, w, "cauchy", tau_n, 100)
    with np.errstate(all="ignore"):
        rl = np.abs(sampson_errors(skew(tl) @ Rl, x1, x2))
        r0 = np.abs(sampson_errors(skew(t) @ R, x1, x2))
        cl = np.sum(w * robust_cost(np.where(np.isfinite(rl), rl, 1e150) ** 2, "cauchy", tau_n), -1)
        c0 = np.sum(w * robust_cost(np.where(np.isfinite(r0), r0, 1e150) ** 2, "cauchy", tau_n), -1)
    new = valid & (rl <= tau_n)
    take = ((inl.sum(-1) >= 5) & np.isfinite(Rl).all((-2, -1)) & np.isfinite(tl).all(-1)
            & (new.sum(-1) >= 5) & (cl < (1.0 - RELPOSE_FINAL_RESTART_MARGIN) * c0))
    R = np.where(take[:, None, None], Rl, R)
    t = np.where(take[:, None], tl, t)
    inl = np.where(take[:, None], new, inl)
    return R, t, inl


def estimate_relative_pose(
    points1: Any,
    points2: Any,
    camera1: Any,
    camera2: Any = None,
    *,
    ransac: RansacOptions | dict | bool | None = None,
    refine: bool = True,
) -> RelativePoseEstimate:
    """Relative pose (cam2_from_cam1) of two calibrated views from point correspondences.

    Model: X2 = R X1 R~ + t with |t| = 1; the normalised points x = (x / z, y / z, 1)
    satisfy x2^T E x1 = 0 with E = [t]x R.

    Args:
        points1, points2: (..., N, 2) pixels seen through ``camera1`` / ``camera2``, or,
            with ``camera1=None``, (..., N, 3) bearings (z > 0; others are ignored) or
            (..., N, 2) normalised image coordinates. Batch dims broadcast. N >= 5.
        camera1: :class:`Camera`, 3x3 K or ``pycolmap.Camera``, or None (see above).
        camera2: camera of the second view; None = ``camera1``.
        ransac: None (all points are inliers: five-point on spread subsets and the
            eight-point solver initialise), True / :class:`RansacOptions` / dict: five-point
            RANSAC (MSAC + LO) through :func:`gavision.robust.ransac`. ``threshold`` is the
            Sampson error in pixels (the normalised error times the mean focal length);
            default 1 px (1e-3 in normalised units without a camera).
        refine: Levenberg-Marquardt on the Sampson error over the inliers (Cauchy loss at
            the threshold with RANSAC, least squares without), 5 dof on the rotor x unit
            sphere.

    Returns:
        :class:`RelativePoseEstimate`. Failure is per problem (see the module docstring);
        without any model the rotor is the identity and the translation zero. With torch
        points that require grad, ``rotor``, ``translation``, ``essential_matrix`` and
        ``cost`` are differentiable in the points (implicit function theorem at the
        Sampson refinement's optimum, :mod:`gavision.optim.implicit_two_view`; needs
        ``refine=True``).

    Raises:
        ShapeError, DTypeError, NonFiniteError, OptionError: structural misuse, naming the
        argument.

    References: Nister 2004; Stewenius, Engels & Nister 2006 (five-point); Hartley &
    Zisserman 2004, sec. 9.6 and 11.4 (decomposition, Sampson error).

    Example:
        >>> import numpy as np, gavision as gv
        >>> rng = np.random.default_rng(0)
        >>> X1 = rng.uniform(-1, 1, (50, 3)) + [0, 0, 6]
        >>> R = gv.Rotor.from_rotvec([0.0, 0.2, 0.0])
        >>> t = np.array([1.0, 0.0, 0.0])
        >>> X2 = R.apply(X1) + t
        >>> est = estimate_relative_pose(X1 / X1[:, 2:], X2 / X2[:, 2:], None)
        >>> bool(est.success), round(float(np.degrees(2 * np.arccos(min(1, abs(float(
        ...     (R.components * est.rotor.components).sum())))))), 6)
        (True, 0.0)
    """
    # mixed inputs: a torch K with numpy points gives torch results (gavision._backend)
    points1, points2 = follow_torch(("points1", "points2"), (points1, points2), camera1, camera2)
    if implicit_two_view.wants_grad(points1, points2):  # implicit-function backward (torch)
        gopts = _ransac_options(ransac)
        gtau = (_DEFAULT_PX if camera1 is not None else _DEFAULT_NORMALISED) \
            if gopts is None or gopts.threshold is None else gopts.threshold
        return implicit_two_view.relative_pose_with_grad(
            estimate_relative_pose, _lm_relpose, points1, points2, camera1, camera2,
            ransac=gopts, refine=refine, threshold=gtau, support=REFINE_SUPPORT)
    out = _Out(points1, points2)
    nat = _native_path(points1, points2)
    opts = _ransac_options(ransac)
    if nat is not None and (opts is None or opts.sampler == "uniform"):
        return _relpose_native(nat, out, points1, points2, camera1, camera2, opts, refine)
    p1, p2, batch = _pair(points1, points2, 5, "relative pose")
    cam1 = None if camera1 is None else _camera(camera1, "camera1")
    cam2 = cam1 if camera2 is None else _camera(camera2, "camera2")
    if cam1 is None and camera2 is not None:
        raise OptionError("camera2: given without camera1 (bearings need no cameras)")
    if cam1 is not None and p1.shape[-1] != 2:
        raise ShapeError(f"points1: pixels with a camera must have shape (..., N, 2), got {p1.shape}")
    x1, ok1 = _normalised(p1, cam1, "points1")
    x2, ok2 = _normalised(p2, cam2, "points2")
    n = p1.shape[-2]
    B = int(np.prod(batch)) if batch else 1
    x1 = np.ascontiguousarray(x1.reshape(B, n, 3))
    x2 = np.ascontiguousarray(x2.reshape(B, n, 3))
    valid = (ok1 & ok2).reshape(B, n)
    x1 = np.where(valid[..., None], x1, np.array([0.0, 0.0, 1.0]))
    x2 = np.where(valid[..., None], x2, np.array([0.0, 0.0, 1.0]))
    f = _focal(cam1, cam2)
    default_tau = _DEFAULT_PX if cam1 is not None else _DEFAULT_NORMALISED
    tau = default_tau if opts is None or opts.threshold is None else opts.threshold
    wv = valid.astype(np.float64)
    status = np.full(B, int(Status.OK), np.int64)
    if opts is not None:
        # the final refinement runs below, not inside the core, whose rule "keep a refinement
        # only if it loses no inlier" rejects most robust polishes of a noisy inlier set
        est = RelativePoseEstimator(f, refine=False, default_threshold=default_tau, loss_scale=tau, native=nat)
        res = _run_ransac(est, (x1, x2), opts, weights=None if valid.all() else wv)
        inl = np.asarray(res.inliers, bool)
        n_it = np.asarray(res.num_iterations, np.int64).reshape(B)
        status = np.asarray(res.status, np.int64).reshape(B)
        inl = inl.reshape(B, n)
        if res.model is None:
            R, t = np.broadcast_to(np.eye(3), (B, 3, 3)).copy(), np.zeros((B, 3))
        else:
            m = np.asarray(res.model).reshape(B, 12)
            R, t = m[:, :9].reshape(B, 3, 3), m[:, 9:]
        have = np.isfinite(R).all((-2, -1)) & np.isfinite(t).all(-1) & (np.linalg.norm(t, axis=-1) > 0.5)
        if refine and have.any():
            R, t, inl = _refine_on_inliers(R, t, x1, x2, valid, inl & have[:, None], tau / f)
    else:
        n_it = np.zeros(B, np.int64)
        inl = valid.copy()
        enough = inl.sum(-1) >= 5
        R, t, unique = _initial_pose(x1, x2, wv, nat)
        if refine:
            R, t, _ = _lm_relpose(R, t, x1, x2, wv, "l2", 1.0, 100)
        have = enough & np.isfinite(R).all((-2, -1))
        status = np.where(~enough, int(Status.INSUFFICIENT_WEIGHT),
                          np.where(unique, int(Status.OK), int(Status.DEGENERATE)))
    return _finish(out, batch, x1, x2, inl, R, t, have, status, n_it, tau / f, f, nat,
                   0 if opts is None else opts.seed, 0 if opts is None else opts.problem_offset)


def _finish(out: _Out, batch: tuple, x1: np.ndarray, x2: np.ndarray, inl: np.ndarray, R: np.ndarray,
            t: np.ndarray, have: np.ndarray, status: np.ndarray, n_it: np.ndarray, tau_n: float, f: float,
            nat: Any, seed: int = 0, offset: int = 0) -> RelativePoseEstimate:
    """The reference of everything after the search (relpose_finish.h natively): the
    degeneracy tests, cheirality, cost, triangulation and covariance of (B, ...) problems
    (x1, x2 (B, N, 3) normalised, invalid points (0, 0, 1) outside ``inl``). The internal
    RANSAC runs of the degeneracy tests draw from the caller's ``seed`` and
    ``problem_offset`` (problem b hashes b + offset), so Dask chunkings agree."""
    n = x1.shape[-2]
    R = np.where(have[:, None, None], R, np.eye(3))
    t = np.where(have[:, None], t, 0.0)
    ok = status == int(Status.OK)
    # degeneracies of the inlier set
    if ok.any():
        pure, Rp, tp, pstat, Rr = _degeneracy(x1, x2, inl, R, t, tau_n, nat, seed, offset)
        repl = ok & (pstat >= 1)
        R = np.where(repl[:, None, None], Rp, R)
        t = np.where(repl[:, None], tp, t)
        status = np.where(ok & pure, int(Status.PURE_ROTATION),
                          np.where(ok & (pstat == 2), int(Status.DEGENERATE), status))
        # pure rotation: the rotation-only fit is the best rotation; t is unobservable (0)
        pure_ok = ok & pure
        R = np.where(pure_ok[:, None, None], Rr, R)
        t = np.where(pure_ok[:, None], 0.0, t)
    # cheirality of the final pose on the inliers
    depths = ray_depths(R, t, x1, x2)
    front = (depths[..., 0] > 0) & (depths[..., 1] > 0)
    ninl = inl.sum(-1)
    behind = np.sum(front & inl, -1) < 0.5 * ninl
    status = np.where((status == int(Status.OK)) & behind, int(Status.BEHIND_CAMERA), status)
    fin = np.isfinite(R).all((-2, -1)) & np.isfinite(t).all(-1)
    status = np.where(~fin, int(Status.NON_FINITE), status)
    R = np.where(fin[:, None, None], R, np.eye(3))
    t = np.where(fin[:, None], t, 0.0)
    E = skew(t) @ R
    r = sampson_errors(E, x1, x2) * f
    cost = np.sqrt(np.sum(np.where(inl, r * r, 0.0), -1) / np.maximum(ninl, 1))
    with np.errstate(all="ignore"):  # optimal where t != 0, midpoint (depth 0) for t = 0
        moving = (np.linalg.norm(t, axis=-1) > 0)[:, None, None]
        pts = np.where(moving, optimal(R, t, x1, x2), midpoint(R, t, x1, x2))
    pts = np.where(np.isfinite(pts), pts, 0.0)
    depths = np.where(np.isfinite(depths), depths, 0.0)
    cov = _relpose_covariance(R, t, x1, x2, inl.astype(np.float64))
    cov = np.where((status == int(Status.OK))[:, None, None], cov, 0.0)
    comps = K.matrix_to_rotor(R)
    shape = lambda a, tail=(): a.reshape(batch + tail)
    return RelativePoseEstimate(
        rotor=out.rotor(shape(comps, (4,))),
        translation=out(shape(t, (3,))),
        essential_matrix=out(shape(E, (3, 3))),
        success=out(shape(status == int(Status.OK))),
        status=out(shape(status)),
        inliers=out(shape(inl, (n,))),
        num_inliers=out(shape(ninl.astype(np.int64))),
        num_iterations=out(shape(n_it)),
        points3d=out(shape(pts, (n, 3))),
        depths=out(shape(depths, (n, 2))),
        cost=out(shape(cost)),
        covariance=out(shape(cov, (6, 6))),
    )


def _native_rows(p: np.ndarray, B: int, n: int) -> np.ndarray:
    """(B or 1, N, d) rows of a checked, broadcast point array for the native call: a view
    when the batch is not broadcast or is one problem seen B times (a copy only for a
    partial broadcast)."""
    lead = p.ndim - 2
    if lead and B > 1 and not any(p.strides[:lead]):
        return p[(0,) * lead][None]
    return p.reshape(B, n, p.shape[-1])


def _camera_block(camera: Any, name: str) -> np.ndarray:
    """camera.param_block of a camera argument, errors naming it."""
    try:
        return param_block(camera)
    except ShapeError as exc:
        raise ShapeError(f"{name}: {exc}") from None


# the finish constants and the internal RANSAC runs' fields of the native relative pose
_FINISH = [PURE_ROTATION_RATIO, PLANAR_RATIO, DATA_SCALE_FACTOR, DATA_SCALE_FLOOR, COVARIANCE_MAX_CONDITION]


def _fields(extra: dict) -> list[float]:
    return [float(v) for v in _native_ransac_args(RansacOptions(threshold=1.0, **extra), 1.0)[1:]]


_ROTATION_FIELDS = _fields(_ROTATION_ONLY_OPTIONS)
_NO_RANSAC = RansacOptions()  # the option fields the binding parses when it runs no RANSAC
_PLANE_FIELDS = _fields(_PLANE_OPTIONS)
_NO_RANSAC_FIELDS = _fields({})  # RansacOptions() (the all-inlier F plane check's own options)
# estimate_fundamental(ransac=None)'s constants (tv_fundamental_fit): the default Sampson
# threshold, the all-inlier sigmas, GRIC's H sigmas, lambda3 and margin
_FIT_CONSTANTS = [FundamentalEstimator.default_threshold, FUNDAMENTAL_PLANE_ALL_INLIER_SIGMAS, FUNDAMENTAL_PLANE_GRIC_H_SIGMAS,
                  FUNDAMENTAL_PLANE_GRIC_LAMBDA3, FUNDAMENTAL_PLANE_GRIC_MARGIN]


def _subsets(n: int) -> np.ndarray:
    """_spread_subsets(n, 20, 5) of the all-inlier start, once per n (read-only)."""
    s = _SUBSETS.get(n)
    if s is None:
        s = np.ascontiguousarray(_spread_subsets(n, 20, 5), np.int64)
        s.setflags(write=False)
        if len(_SUBSETS) >= 64:
            _SUBSETS.pop(next(iter(_SUBSETS)))
        _SUBSETS[n] = s
    return s


_SUBSETS: dict[int, np.ndarray] = {}


def _native_cameras(p1: np.ndarray, camera1: Any, camera2: Any) -> tuple[int, Any, Any, float]:
    """(input mode, camera1 block, camera2 block, focal) of the native relative-pose calls
    (cpp/include/gavision/relpose_finish.h InputMode; focal as :func:`_focal`); O(1)."""
    if camera1 is None and camera2 is not None:
        raise OptionError("camera2: given without camera1 (bearings need no cameras)")
    if camera1 is None:
        return (1 if p1.shape[-1] == 2 else 2), None, None, 1.0
    if p1.shape[-1] != 2:
        raise ShapeError(f"points1: pixels with a camera must have shape (..., N, 2), got {p1.shape}")
    k1 = _camera_block(camera1, "camera1")
    k2 = k1 if camera2 is None else _camera_block(camera2, "camera2")
    f = 0.25 * (abs(float(k1[0])) + abs(float(k1[1])) + abs(float(k2[0])) + abs(float(k2[1])))
    return 0, k1, k2, f


def _relpose_native(nat: Any, out: _Out, points1: Any, points2: Any, camera1: Any, camera2: Any,
                    opts: RansacOptions | None, refine: bool) -> RelativePoseEstimate:
    """estimate_relative_pose as one native call (cpp/include/gavision/relpose_finish.h):
    the input pass (finiteness, unprojection), the search (RANSAC and the final
    refinement, or without RANSAC the all-inlier start and LM), the degeneracy tests,
    cheirality, cost, triangulation and covariance per problem; O(1) Python around it
    (the reference: the rest of estimate_relative_pose)."""
    p1, p2, batch = _pair(points1, points2, 5, "relative pose", finite=False)
    mode, k1, k2, f = _native_cameras(p1, camera1, camera2)
    tau = _DEFAULT_PX if mode == 0 else _DEFAULT_NORMALISED
    tau = tau if opts is None or opts.threshold is None else opts.threshold
    n = p1.shape[-2]
    B = math.prod(batch)
    (rot, t, E, ok, status, inl, ninl, n_it, pts, depths, cost, cov, bad) = nat.tv_relpose_estimate(
        _native_rows(p1, B, n), _native_rows(p2, B, n), mode, k1, k2, float(f),
        *_native_ransac_args(_NO_RANSAC if opts is None else opts, tau), bool(refine), REFINE_SUPPORT, 4, _FINISH,
        _ROTATION_FIELDS, _PLANE_FIELDS, None if opts is not None else _subsets(n))
    _raise_non_finite(bad)
    shape = lambda a, tail=(): a.reshape(batch + tail)  # noqa: E731
    return RelativePoseEstimate(
        rotor=Rotor._unit(out(shape(rot, (4,)))),
        translation=out(shape(t, (3,))),
        essential_matrix=out(shape(E, (3, 3))),
        success=out(shape(ok)),
        status=out(shape(status)),
        inliers=out(shape(inl, (n,))),
        num_inliers=out(shape(ninl)),
        num_iterations=out(shape(n_it)),
        points3d=out(shape(pts, (n, 3))),
        depths=out(shape(depths, (n, 2))),
        cost=out(shape(cost)),
        covariance=out(shape(cov, (6, 6))),
    )


def refine_relative_pose(points1: Any, points2: Any, camera1: Any, init: Any, camera2: Any = None,
                         *, loss: str = "l2", loss_scale: float = 1.0,
                         max_iterations: int = 100) -> tuple[Rotor, Array]:
    """LM refinement of a relative pose on the Sampson error (5 dof), batched.

    Minimises sum_i w_i rho(r_i^2) over (R, t) in SO(3) x S^2, r_i the Sampson error of
    E = [t]x R at the normalised points x1_i, x2_i (cam2_from_cam1: X2 = R X1 R~ + t);
    w_i = 0 for points that do not unproject (or bearings with z <= 0).

    Args:
        points1, points2, camera1, camera2: as :func:`estimate_relative_pose`.
        init: (rotor, translation): :class:`Rotor` / components (..., 4) and (..., 3),
            broadcasting against the points' batch; the translation is normalised.
        loss, loss_scale: robust loss on the Sampson error (scale in pixels, or normalised
            units without a camera).
        max_iterations: LM iterations at most.

    Returns:
        (rotor (..., 4), unit translation (..., 3)) of the refined pose.

    Raises:
        ShapeError, DTypeError, NonFiniteError, OptionError: structural misuse, naming the
        argument.

    On the CPU (numpy, torch without gradients) this is one native call
    (``tv_relpose_refine``: relpose_finish.h ``load_points`` and ``refine``, the
    Sampson LM of two_view_ransac.h); the array-API code below is the reference.

    Examples:
        >>> import numpy as np, gavision as gv
        >>> rng = np.random.default_rng(0)
        >>> X1 = rng.uniform(-1, 1, (50, 3)) + [0, 0, 6]
        >>> R = gv.Rotor.from_rotvec([0.0, 0.2, 0.0])
        >>> X2 = R.apply(X1) + [1.0, 0.0, 0.0]
        >>> init = (gv.Rotor.from_rotvec([0.02, 0.18, 0.0]), np.array([1.0, 0.1, 0.0]))
        >>> rot, t = refine_relative_pose(X1 / X1[:, 2:], X2 / X2[:, 2:], None, init)
        >>> bool(np.allclose(t, [1, 0, 0], atol=1e-9)), bool(abs(float(
        ...     (rot.components * R.components).sum())) > 1 - 1e-12)
        (True, True)
    """
    check_loss(loss, loss_scale)
    out = _Out(points1, points2)
    rot, tr = init
    rc = _np64(rot.components if isinstance(rot, Rotor) else rot, "init")
    tv = _np64(tr, "init")
    nat = _native_path(points1, points2)
    if nat is not None:
        return _refine_native(nat, out, points1, points2, camera1, camera2, rc, tv, loss, float(loss_scale),
                              int(max_iterations))
    p1, p2, batch = _pair(points1, points2, 5, "relative pose")
    if camera1 is None and camera2 is not None:
        raise OptionError("camera2: given without camera1 (bearings need no cameras)")
    cam1 = None if camera1 is None else _camera(camera1, "camera1")
    cam2 = cam1 if camera2 is None else _camera(camera2, "camera2")
    x1, ok1 = _normalised(p1, cam1, "points1")
    x2, ok2 = _normalised(p2, cam2, "points2")
    n = p1.shape[-2]
    B = int(np.prod(batch)) if batch else 1
    R = np.broadcast_to(K.rotor_to_matrix(_init_rows(rc, batch, 4)), batch + (3, 3)).reshape(B, 3, 3)
    t = np.broadcast_to(_init_rows(tv, batch, 3), batch + (3,)).reshape(B, 3)
    t = t / np.maximum(np.linalg.norm(t, axis=-1, keepdims=True), 1e-300)
    valid = (ok1 & ok2).reshape(B, n)
    w = valid.astype(np.float64)
    # invalid points (0, 0, 1), as the estimate (their weight is zero)
    x1 = np.where(valid[..., None], x1.reshape(B, n, 3), np.array([0.0, 0.0, 1.0]))
    x2 = np.where(valid[..., None], x2.reshape(B, n, 3), np.array([0.0, 0.0, 1.0]))
    f = _focal(cam1, cam2)
    R, t, _ = _lm_relpose(R, t, x1, x2, w, loss, loss_scale / f, int(max_iterations))
    return out.rotor(K.matrix_to_rotor(R).reshape(batch + (4,))), out(t.reshape(batch + (3,)))


def _init_rows(a: np.ndarray, batch: tuple, k: int) -> np.ndarray:
    """An init array (..., k) checked against the points' batch shape (ShapeError naming init)."""
    if a.ndim < 1 or a.shape[-1] != k:
        raise ShapeError(f"init: expected a rotor (..., 4) and a translation (..., 3), got shape {a.shape}")
    if a.ndim == 1 or a.shape[:-1] == batch:
        return a
    try:
        if tuple(np.broadcast_shapes(a.shape[:-1], batch)) != batch:
            raise ValueError
    except ValueError:
        raise ShapeError(f"init: shape {a.shape} does not broadcast to the points' batch {batch}") from None
    return a


def _refine_native(nat: Any, out: _Out, points1: Any, points2: Any, camera1: Any, camera2: Any,
                   rc: np.ndarray, tv: np.ndarray, loss: str, loss_scale: float,
                   iterations: int) -> tuple[Rotor, Array]:
    """refine_relative_pose as one native call (``tv_relpose_refine``): the input pass
    (finiteness, unprojection through the cameras' parameter blocks), the init and the
    Sampson LM per problem; O(1) Python (O(B) for a broadcast init) around it."""
    p1, p2, batch = _pair(points1, points2, 5, "relative pose", finite=False)
    mode, k1, k2, f = _native_cameras(p1, camera1, camera2)
    n = p1.shape[-2]
    B = math.prod(batch)
    rows = lambda a, k: (a.reshape(1, k) if a.ndim == 1 else  # noqa: E731
                         a.reshape(B, k) if a.shape[:-1] == batch else
                         np.broadcast_to(a, batch + (k,)).reshape(B, k))
    rot, t, bad = nat.tv_relpose_refine(
        _native_rows(p1, B, n), _native_rows(p2, B, n), mode, k1, k2,
        rows(_init_rows(rc, batch, 4), 4), rows(_init_rows(tv, batch, 3), 3),
        LOSS_CODES[loss], loss_scale / f, iterations)
    _raise_non_finite(bad)
    return Rotor._unit(out(rot.reshape(batch + (4,)))), out(t.reshape(batch + (3,)))


# --------------------------------------------------------------------------------------------
# homography
# --------------------------------------------------------------------------------------------
def estimate_homography(
    points1: Any,
    points2: Any,
    *,
    ransac: RansacOptions | dict | bool | None = None,
    refine: bool = True,
    refine_error: str = "symmetric",
) -> HomographyEstimate:
    """Homography x2 ~ H x1 between two images (pixels), batched.

    Args:
        points1, points2: (..., N, 2), N >= 4 (batch dims broadcast).
        ransac: None (all points inliers: normalised DLT), or True / :class:`RansacOptions` /
            dict: 4-point RANSAC (MSAC + LO) on the transfer error |x2 - pi(H x1)| in
            pixels (default threshold 3 px, as OpenCV's ``findHomography``).
        refine: Levenberg-Marquardt over the inliers on the error ``refine_error``.
        refine_error: ``"symmetric"`` (default): sum |x2 - pi(H x1)|^2 + |x1 - pi(H^-1 x2)|^2,
            both images alike; ``"forward"``: sum |x2 - pi(H x1)|^2, the error in the second
            image only (OpenCV's ``findHomography`` refinement, and the RANSAC residual).
            ``cost`` is the RMS of that error over the inliers, per image coordinate pair.

    Returns:
        :class:`HomographyEstimate`; failure (``TOO_FEW_INLIERS``, ``DEGENERATE``: the DLT
        is singular / the points are collinear) gives the identity and success False. With
        torch points that require grad, ``matrix`` and ``cost`` are differentiable in the
        points (implicit function theorem at the transfer-error refinement's optimum,
        :mod:`gavision.optim.implicit_two_view`, at the optimum of the ``refine_error``
        cost; needs ``refine=True``).

    Raises:
        ShapeError, DTypeError, NonFiniteError, OptionError: structural misuse, naming the
        argument (e.g. an unknown ``refine_error``).

    Reference: Hartley & Zisserman, "Multiple View Geometry", 2nd ed., sec. 4.1-4.2, 4.8.

    Examples:
        >>> import numpy as np
        >>> rng = np.random.default_rng(0)
        >>> H = np.array([[1.1, 0.05, 3.0], [-0.02, 0.95, -2.0], [1e-4, 2e-4, 1.0]])
        >>> p1 = rng.uniform(0, 500, (40, 2))
        >>> q = np.column_stack([p1, np.ones(40)]) @ H.T
        >>> p2 = q[:, :2] / q[:, 2:] + rng.normal(0, 0.3, (40, 2))
        >>> est = estimate_homography(p1, p2, ransac=True, refine_error="forward")
        >>> bool(est.success), int(est.num_inliers), round(float(est.cost), 1)  # RMS |x2 - pi(H x1)|, px
        (True, 40, 0.4)
    """
    if refine_error not in ("symmetric", "forward"):
        raise OptionError(f"refine_error: expected 'symmetric' or 'forward', got {refine_error!r}")
    symmetric = refine_error == "symmetric"
    if implicit_two_view.wants_grad(points1, points2):  # implicit-function backward (torch)
        return implicit_two_view.homography_with_grad(
            estimate_homography, _lm_homography, points1, points2,
            ransac=_ransac_options(ransac), refine=refine, symmetric=symmetric)
    out = _Out(points1, points2)
    nat = _native_path(points1, points2)
    opts = _ransac_options(ransac)
    in_native = nat is not None and (opts is None or opts.sampler == "uniform")
    p1, p2, batch = _pair(points1, points2, 4, "a homography", finite=not in_native)
    if p1.shape[-1] != 2:
        raise ShapeError(f"points1: expected shape (..., N, 2), got {p1.shape}")
    n = p1.shape[-2]
    B = int(np.prod(batch)) if batch else 1
    a1 = np.ascontiguousarray(p1.reshape(B, n, 2))
    a2 = np.ascontiguousarray(p2.reshape(B, n, 2))
    cost_nat = ninl_nat = None
    if opts is not None:
        est = HomographyEstimator(refine=False, native=nat)  # refined below (see estimate_relative_pose)
        tau = est.default_threshold if opts.threshold is None else opts.threshold
        if in_native:
            # the input check, the search (ransac.h), the two LM passes below, the cost and
            # the counts in one native call
            H, have, status, inl, n_it, _, _, _, cost_nat, ninl_nat, bad = nat.tv_homography_ransac(
                a1, a2, None, *_native_ransac_args(opts, tau), bool(refine), symmetric=symmetric)
            _raise_non_finite(bad)
            H = np.where(have[:, None, None], H, np.eye(3))
        else:
            res = _run_ransac(est, (a1, a2), opts)
            status = np.asarray(res.status, np.int64).reshape(B)
            inl = np.asarray(res.inliers, bool).reshape(B, n)
            n_it = np.asarray(res.num_iterations, np.int64).reshape(B)
            H = np.eye(3)[None].repeat(B, 0) if res.model is None else np.asarray(res.model).reshape(B, 3, 3)
        if refine and (nat is None or opts.sampler != "uniform"):
            H, inl = _refine_homography(H, a1, a2, inl, tau, symmetric=symmetric)
    elif in_native:
        # the input check, the DLT, the LM, the cost and the counts in one native call
        # (two_view_fit.h homography_fit): no pass over the points here
        H, _, status, inl, n_it, _, _, _, cost_nat, ninl_nat, bad = nat.tv_homography_fit(
            a1, a2, bool(refine), symmetric, HOMOGRAPHY_COLLINEAR_TOL)
        _raise_non_finite(bad)
    else:
        inl = np.ones((B, n), bool)
        n_it = np.zeros(B, np.int64)
        H = _dlt(nat, a1, a2)
        if refine:
            w1 = np.ones((B, n))
            H = (nat.tv_lm_homography(np.ascontiguousarray(H), a1, a2, w1, 50, symmetric) if nat is not None
                 else _lm_homography(H, a1, a2, w1, 50, symmetric))
        line = _collinear_set(a1) | _collinear_set(a2)  # H undetermined
        status = np.where(line, int(Status.DEGENERATE), int(Status.OK)).astype(np.int64)
        H = np.where(line[:, None, None], np.eye(3), H)
    with np.errstate(all="ignore"):
        sv = np.linalg.svd(H, compute_uv=False)
    bad = ~np.isfinite(H).all((-2, -1)) | ~(sv[:, 2] > 1e-12 * sv[:, 0])
    status = np.where((status == int(Status.OK)) & bad, int(Status.DEGENERATE), status)
    ok = status == int(Status.OK)
    H = np.where(ok[:, None, None], H, np.eye(3))
    h22 = H[:, 2, 2]
    big = np.abs(h22) > 1e-8 * np.linalg.norm(H, axis=(-2, -1))
    H = H / np.where(big, h22, 1.0)[:, None, None]
    if cost_nat is not None and ok.all():  # the native call measured both (no pass here)
        ninl, cost = ninl_nat, cost_nat
    else:
        r, _ = _sym_transfer(H, a1, a2, False)
        r2 = (r * r).reshape(B, 2, n, 2).sum(-1)
        r2 = r2.sum(1) if symmetric else r2[:, 0]
        ninl = inl.sum(-1)
        cost = np.sqrt(np.sum(np.where(inl, r2, 0.0), -1) / np.maximum((2 if symmetric else 1) * ninl, 1))
    cost = np.where(np.isfinite(cost), cost, np.inf)
    shape = lambda a, tail=(): a.reshape(batch + tail)
    return HomographyEstimate(
        matrix=out(shape(H, (3, 3))),
        success=out(shape(ok)),
        status=out(shape(status)),
        inliers=out(shape(inl, (n,))),
        num_inliers=out(shape(ninl.astype(np.int64))),
        num_iterations=out(shape(n_it)),
        cost=out(shape(cost)),
    )


def decompose_homography(
    H: Any,
    camera1: Any = None,
    camera2: Any = None,
    points1: Any = None,
    points2: Any = None,
) -> HomographyDecomposition:
    """Decompose a plane-induced homography into rotation, translation and plane normal.

    Model: with x2 ~ H x1 in pixels and K1, K2 the intrinsics, the calibrated
    Hc = K2^-1 H K1 ~ R + t n^T / d (X2 = R X1 R~ + t; the plane n^T X1 = d, d > 0).

    Args:
        H: (..., 3, 3) homography (any scale).
        camera1, camera2: cameras / 3x3 K (None = identity: H is already calibrated);
            camera2 None = camera1.
        points1, points2: optional (..., N, 2) pixel correspondences: keep only the
            solutions with the plane in front of both cameras for every point (as
            ``cv2.filterHomographyDecompByVisibleRefpoints``).

    Returns:
        :class:`HomographyDecomposition` with the four solutions of
        ``cv2.decomposeHomographyMat`` (same set; the order may differ).
    """
    like = [x for x in (H, points1, points2) if x is not None]
    out = _Out(*like)
    Hm = _np64(H, "H")
    if Hm.ndim < 2 or Hm.shape[-2:] != (3, 3):
        raise ShapeError(f"H: expected shape (..., 3, 3), got {Hm.shape}")
    cam1 = None if camera1 is None else _camera(camera1, "camera1")
    cam2 = cam1 if camera2 is None else _camera(camera2, "camera2")
    if cam1 is not None:
        Hm = np.linalg.inv(cam2.K) @ Hm @ cam1.K
    if not np.all(np.abs(np.linalg.det(Hm)) > 0):
        raise ShapeError("H: singular homography (det = 0)")
    Rs, ts, ns, rot_only = _decompose_h(Hm)
    batch = Hm.shape[:-2]
    valid = np.ones(batch + (4,), bool)
    valid = np.where(rot_only[..., None], np.arange(4) == 0, valid)
    if (points1 is None) != (points2 is None):
        raise OptionError("points1, points2: give both or neither")
    if points1 is not None:
        p1, p2, pb = _pair(points1, points2, 1, "the visibility test")
        x1, _ = _normalised(p1, cam1, "points1")
        x2, _ = _normalised(p2, cam2, "points2")
        try:
            bb = tuple(np.broadcast_shapes(batch, pb))
        except ValueError:
            raise ShapeError(f"batch shapes do not broadcast: H {batch}, points1 {pb}") from None
        vis = visible_solutions(np.broadcast_to(Rs, bb + (4, 3, 3)), np.broadcast_to(ns, bb + (4, 3)),
                                np.broadcast_to(x1, bb + x1.shape[-2:]), np.broadcast_to(x2, bb + x2.shape[-2:]))
        valid = np.broadcast_to(valid, bb + (4,)) & vis
        Rs, ts, ns = (np.broadcast_to(a, bb + a.shape[len(batch):]) for a in (Rs, ts, ns))
        rot_only = np.broadcast_to(rot_only, bb)
    comps = K.matrix_to_rotor(np.ascontiguousarray(Rs))
    return HomographyDecomposition(
        rotors=out.rotor(comps),
        translations=out(np.ascontiguousarray(ts)),
        normals=out(np.ascontiguousarray(ns)),
        valid=out(np.ascontiguousarray(valid)),
        num_valid=out(np.sum(valid, -1).astype(np.int64)),
        rotation_only=out(np.ascontiguousarray(rot_only)),
    )


# --------------------------------------------------------------------------------------------
# fundamental matrix
# --------------------------------------------------------------------------------------------
def _plane_args(on: bool) -> dict:
    """The plane-check constants of the native fundamental RANSAC (kernels/tuning.py)."""
    return dict(plane_ratio=FUNDAMENTAL_PLANE_RATIO if on else 0.0, plane_h_factor=FUNDAMENTAL_PLANE_H_FACTOR,
                plane_min_hypotheses=FUNDAMENTAL_PARALLAX_HYPOTHESES[0],
                plane_max_hypotheses=FUNDAMENTAL_PARALLAX_HYPOTHESES[1],
                plane_min_parallax=FUNDAMENTAL_PARALLAX_MIN_POINTS,
                plane_lo_iterations=FUNDAMENTAL_PARALLAX_LO_ITERATIONS,
                plane_scale_factor=DATA_SCALE_FACTOR, plane_scale_floor=FUNDAMENTAL_PLANE_SCALE_FLOOR)


def _plane_check(est: FundamentalEstimator, a1: np.ndarray, a2: np.ndarray, F: np.ndarray, inl: np.ndarray,
                 status: np.ndarray, tau: float, opts: RansacOptions
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The plane check after the seven-point search, the reference of two_view_ransac.h
    ``plane_check`` (DEGENSAC, Chum, Werner & Matas 2005), on (B, N, 2) pixels, F (B, 3, 3),
    inliers (B, N), status (B,).

    When one homography H (four-point RANSAC among the F inliers, transfer threshold at the
    data's own scale as :func:`_data_scale`: DATA_SCALE_FACTOR x 1.4826 x the median
    Sampson error of F over its inliers, rounded down to a power of two, in
    [FUNDAMENTAL_PLANE_SCALE_FLOOR, FUNDAMENTAL_PLANE_H_FACTOR x tau]; exact data is
    measured at its own scale, where the depth relief shows) holds at least
    FUNDAMENTAL_PLANE_RATIO of them, most
    seven-point samples held 5 of 7 points on H and their F is arbitrary off the plane. F
    is then recovered by plane and parallax: F = [e']x H with e' = l_i x l_j, l = (H x) x
    x' (the line through the transferred point and its match), for two points H does not
    explain (the counter-based sampler, the exact stopping rule on their support), MSAC on
    the Sampson error over all points, each new best refined by the least-squares epipole
    of its off-plane inliers' lines (LO), the Sampson-reweighted eight-point refit kept when
    it keeps at least as many inliers; the larger support of this F and the search's wins (the MSAC cost
    on ties: on a noisy plane the arbitrary F overfits the plane's noise). With fewer
    than FUNDAMENTAL_PARALLAX_MIN_POINTS off-plane inliers the scene is a plane and F is
    undefined: ``DEGENERATE``. Returns (F, inliers, status)."""
    B, n = inl.shape
    run = (status == int(Status.OK)) & (inl.sum(-1) >= 8)
    if not run.any():
        return F, inl, status
    # the homography threshold at the data's own scale (as _data_scale, in pixels)
    r = np.sqrt(est.squared_residuals((a1, a2), F.reshape(B, 1, 9))[:, 0])
    med = _masked_median(r, inl)
    hs = DATA_SCALE_FACTOR * 1.4826 * np.where(np.isfinite(med), med, np.inf)
    hs = np.minimum(np.maximum(hs, FUNDAMENTAL_PLANE_SCALE_FLOOR), FUNDAMENTAL_PLANE_H_FACTOR * tau)
    hs = np.exp2(np.floor(np.log2(hs)))
    H, hinl, hok = np.tile(np.eye(3), (B, 1, 1)), np.zeros((B, n), bool), np.zeros(B, bool)
    for thr in np.unique(hs[run]):  # the whole batch each time: every problem keeps its stream
        g = run & (hs == thr)
        hopts = opts.replace(threshold=float(thr), min_iterations=50, max_iterations=100,
                             significance=0.0, min_inliers=4, sampler="uniform")
        hres = _run_ransac(HomographyEstimator(refine=False), (a1, a2), hopts,
                           weights=(inl & g[:, None]).astype(np.float64))
        if hres.model is None:
            continue
        Hg = np.asarray(hres.model).reshape(B, 3, 3)
        H[g], hinl[g] = Hg[g], np.asarray(hres.inliers, bool).reshape(B, n)[g]
        hok[g] = ((np.asarray(hres.status).reshape(B) == int(Status.OK)) & np.isfinite(Hg).all((-2, -1)))[g]
    dom = run & hok & (np.sum(inl & hinl, -1) >= FUNDAMENTAL_PLANE_RATIO * inl.sum(-1))
    F, inl, status = F.copy(), inl.copy(), status.copy()
    tau2 = tau * tau
    t_min, t_max = FUNDAMENTAL_PARALLAX_HYPOTHESES
    ones = np.ones((n, 1))

    def msac(b: int, M: np.ndarray) -> tuple[np.ndarray, np.ndarray]:  # M (T, 3, 3) -> cost (T,), r2 (T, N)
        r2 = est.squared_residuals((a1[b:b + 1], a2[b:b + 1]), M.reshape(1, -1, 9))[0]
        c = np.fmin(r2, tau2).sum(-1)
        return np.where(np.isnan(c), np.inf, c), r2

    for b in map(int, np.flatnonzero(dom)):
        off = ~hinl[b]
        M_off = int(off.sum())
        search_cost = float(msac(b, F[b][None])[0][0])
        best, best_cost = F[b], search_cost
        if M_off >= 2:
            order = np.argsort(~off, kind="stable")
            idx = sample_indices(opts.seed, np.array([b + opts.problem_offset]), np.arange(t_max)[None],
                                 order[None], np.array([M_off]), 2)[0]
            q = np.hstack([a1[b], ones]) @ H[b].T  # pi(H x_i) and l_i = q_i x x'_i (0 at infinity)
            qok = q[:, 2] != 0
            q = np.where(qok[:, None], q / np.where(qok, q[:, 2], 1.0)[:, None], 0.0)
            lines = np.cross(q, np.hstack([a2[b], ones]))
            e = np.cross(lines[idx[:, 0]], lines[idx[:, 1]])
            en = np.linalg.norm(e, axis=-1)
            good = (en > 0) & np.isfinite(en)
            Fc = skew(e / np.where(good, en, 1.0)[:, None]) @ H[b]
            fn = np.linalg.norm(Fc, axis=(-2, -1), keepdims=True)
            Fc = Fc / np.where(fn > 0, fn, 1.0)
            good &= np.isfinite(Fc).all((-2, -1))
            cost, r2 = msac(b, np.where(good[:, None, None], Fc, 0.0))
            cost = np.where(good, cost, np.inf)
            eu = e / np.where(good, en, 1.0)[:, None]
            Fpp, pp_cost, pp_supp = None, np.inf, 0
            for t in range(t_max):  # the sequential rule of the C++ loop
                if cost[t] < pp_cost:
                    Fl, c, rl, ue = Fc[t], float(cost[t]), r2[t], eu[t]
                    # LO: the epipole by reweighted least squares, the distance of x'_i to
                    # the line through q_i and e': (l_i . e')^2 / |e'_xy - q_i e'_z|^2
                    for _ in range(FUNDAMENTAL_PARALLAX_LO_ITERATIONS):
                        d = ue[None, :2] - q[:, :2] * ue[2]
                        d2 = np.sum(d * d, -1)
                        use = off & (rl <= tau2) & qok & (d2 > 0) & np.isfinite(d2)
                        if use.sum() < 2:
                            break
                        lu = lines[use]
                        ev = np.linalg.eigh((lu / d2[use, None]).T @ lu)[1][:, 0]
                        Fn = skew(ev) @ H[b]
                        Fn = Fn / np.linalg.norm(Fn)
                        if not np.isfinite(Fn).all():
                            break
                        cn, rn = msac(b, Fn[None])
                        if not cn[0] < c:
                            break
                        Fl, c, rl, ue = Fn, float(cn[0]), rn[0], ev
                    Fpp, pp_cost, pp_supp = Fl, c, int(np.sum(off & (rl <= tau2)))
                need = (float(required_iterations(pp_supp, M_off, 2, opts.confidence)) if Fpp is not None
                        else np.inf)
                if t + 1 >= max(t_min, min(need, t_max)):
                    break
            if Fpp is not None:
                _, rt = msac(b, Fpp[None])
                kp = int(np.sum(rt[0] <= tau2))
                wf = (rt[0] <= tau2).astype(np.float64)
                Fr = est.refit((a1[b:b + 1], a2[b:b + 1]), wf[None], Fpp.reshape(1, 9)).reshape(3, 3)
                if np.isfinite(Fr).all():  # kept when it keeps at least as many inliers
                    cr, rr = msac(b, Fr[None])
                    kr = int(np.sum(rr[0] <= tau2))
                    if kr >= kp:
                        Fpp, pp_cost, kp = Fr, float(cr[0]), kr
                # the larger support wins (the MSAC cost on ties): on a noisy plane the
                # arbitrary F of a degenerate sample overfits the plane's noise
                ks = int(np.sum(msac(b, F[b][None])[1][0] <= tau2))
                if kp > ks or (kp == ks and pp_cost < search_cost):
                    best, best_cost = Fpp, pp_cost
        F[b] = best
        inl[b] = msac(b, best[None])[1][0] <= tau2
        if np.sum(inl[b] & off) < FUNDAMENTAL_PARALLAX_MIN_POINTS:
            status[b] = int(Status.DEGENERATE)
    return F, inl, status


def _gric_prefers_f(a1: np.ndarray, a2: np.ndarray, rF: np.ndarray, sigma: np.ndarray,
                    test: np.ndarray) -> np.ndarray:
    """(B,) bool: F explains the (B, N, 2) pixels better than any plane at the noise scale
    sigma (B,) px, by GRIC (FUNDAMENTAL_PLANE_GRIC_LAMBDA3; Torr 1998), for the problems
    ``test``; rF (B, N) the Sampson errors of F.

    GRIC(M) = sum_i min(e_i^2 / sigma^2, lambda3 (r - d)) + ln(r) d n + ln(r n) k with r = 4,
    (d, k) = (3, 7) for F (e = its Sampson error) and (2, 8) for H, H the four-point RANSAC
    homography at FUNDAMENTAL_PLANE_GRIC_H_SIGMAS x sigma of transfer error (the problem's
    sampler stream), refined by the symmetric-transfer
    LM on its inliers (:func:`_refine_homography`); e^2 = (|x2 - pi(H x1)|^2 + |x1 -
    pi(H^-1 x2)|^2) / 4, the first-order geometric error of a near-Euclidean H. F wins when
    GRIC(F) < GRIC(H) - FUNDAMENTAL_PLANE_GRIC_MARGIN sqrt(n). On a plane the difference
    GRIC(F) - GRIC(H) has mean (ln 4 - 0.93) n - ln(4 n) (E min(chi^2_1, 2) = 0.80, E
    min(chi^2_2, 4) = 1.73) and standard deviation about 1.45 sqrt(n), so the margin keeps
    a plane DEGENERATE beyond 4 standard deviations at n = 80; with depth relief above the
    noise most points cost H its cap, and F wins by O(n)."""
    B, n = a1.shape[:2]
    out = np.zeros(B, bool)
    lam = FUNDAMENTAL_PLANE_GRIC_LAMBDA3
    h1, h2 = np.ascontiguousarray(a1, np.float64), np.ascontiguousarray(a2, np.float64)
    for b in map(int, np.flatnonzero(test)):
        s2 = float(sigma[b]) ** 2
        thr = FUNDAMENTAL_PLANE_GRIC_H_SIGMAS * float(sigma[b])
        opts = RansacOptions(threshold=thr, problem_offset=b, **_PLANE_OPTIONS)
        w = np.ones((1, n))
        hres = _run_ransac(HomographyEstimator(refine=False), (h1[b:b + 1], h2[b:b + 1]), opts, weights=w)
        H = (np.asarray(hres.model).reshape(1, 3, 3) if hres.model is not None else np.eye(3)[None])
        hinl = np.asarray(hres.inliers, bool).reshape(1, n)
        H = np.where(np.isfinite(H).all((-2, -1))[:, None, None], H, np.eye(3))
        H, _ = _refine_homography(H, h1[b:b + 1], h2[b:b + 1], hinl, thr)
        with np.errstate(all="ignore"):
            ef = _sq_transfer(H[:, None], h1[b:b + 1], h2[b:b + 1])[0, 0]
            Hi = np.linalg.inv(H[0]) if abs(np.linalg.det(H[0])) > 0 else np.eye(3)
            eb = _sq_transfer(Hi[None, None], h2[b:b + 1], h1[b:b + 1])[0, 0]
            eh = np.where(np.isfinite(ef + eb), (ef + eb) / 4.0, np.inf)
            g_h = np.sum(np.minimum(eh / s2, lam * 2.0)) + np.log(4.0) * 2 * n + np.log(4.0 * n) * 8
            g_f = np.sum(np.minimum(np.where(np.isfinite(rF[b]), rF[b] ** 2, np.inf) / s2, lam * 1.0))
            g_f += np.log(4.0) * 3 * n + np.log(4.0 * n) * 7
        out[b] = bool(g_f < g_h - FUNDAMENTAL_PLANE_GRIC_MARGIN * np.sqrt(n))
    return out


def _plane_check_all(est: FundamentalEstimator, a1: np.ndarray, a2: np.ndarray, F: np.ndarray,
                     status: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The plane check of the all-inlier F (``estimate_fundamental(ransac=None)``): every
    point an inlier of the eight-point F (B, 3, 3) on (B, N, 2) pixels, the check of
    :func:`_plane_check` at the Sampson threshold tau = max(the default 1 px, FUNDAMENTAL_PLANE_ALL_INLIER_SIGMAS
    x 1.4826 x the median Sampson error of F), rounded up to a power of two, with the
    default :class:`RansacOptions` (seed 0) for its homography and epipole samples. On a
    dominant plane (one homography holds >= FUNDAMENTAL_PLANE_RATIO of the points) F is
    recovered by plane and parallax when at least FUNDAMENTAL_PARALLAX_MIN_POINTS points
    off the plane confirm it, else the status is ``DEGENERATE``. That DEGENERATE is decided at
    the data's noise scale: it stands only when a homography explains the points as well as
    F by GRIC (:func:`_gric_prefers_f`, sigma = 1.4826 x the median Sampson error of F, at
    least FUNDAMENTAL_PLANE_SCALE_FLOOR); otherwise (depth relief above the noise, e.g. a
    general scene at 4 px noise, where a generous homography threshold holds most points)
    the eight-point F is kept with its status. Returns (F, status). The reference of
    two_view_fit.h ``fundamental_fit`` (the CPU path)."""
    B, n = a1.shape[:2]
    run = (status == int(Status.OK)) & np.isfinite(F).all((-2, -1))
    if not run.any():
        return F, status
    with np.errstate(all="ignore"):
        r = np.sqrt(est.squared_residuals((a1, a2), np.where(run[:, None, None], F, 0.0).reshape(B, 1, 9))[:, 0])
        med = _masked_median(r, np.isfinite(r))
        tau = np.maximum(est.default_threshold,
                         FUNDAMENTAL_PLANE_ALL_INLIER_SIGMAS * 1.4826 * np.where(np.isfinite(med), med, 0.0))
        tau = np.exp2(np.ceil(np.log2(tau)))
    opts = RansacOptions()
    F0, status0 = F, status
    F, status = F.copy(), status.copy()
    every = np.ones((B, n), bool)
    for thr in np.unique(tau[run]):  # the whole batch each time: every problem keeps its stream
        g = run & (tau == thr)
        Fg, _, sg = _plane_check(est, a1, a2, F, every, np.where(g, status, int(Status.DEGENERATE)),
                                 float(thr), opts)
        F[g], status[g] = Fg[g], sg[g]
    # the DEGENERATE decided at the noise scale (GRIC): F kept where it beats every plane
    test = run & (status == int(Status.DEGENERATE))
    if test.any():
        sigma = np.maximum(1.4826 * np.where(np.isfinite(med), med, 0.0), FUNDAMENTAL_PLANE_SCALE_FLOOR)
        keep = _gric_prefers_f(a1, a2, r, sigma, test)
        F = np.where(keep[:, None, None], F0, F)
        status = np.where(keep, status0, status)
    return F, status


def estimate_fundamental(
    points1: Any,
    points2: Any,
    *,
    ransac: RansacOptions | dict | bool | None = None,
    refine: bool = True,
    plane_check: bool = True,
) -> FundamentalEstimate:
    """Fundamental matrix x2^T F x1 = 0 (pixels, uncalibrated), batched.

    Args:
        points1, points2: (..., N, 2) pixels; N >= 7 (N = 7 without RANSAC: the seven-point
            solver, ``DEGENERATE`` when it has several real solutions).
        ransac: None (normalised eight-point on all points, N >= 8), or True /
            :class:`RansacOptions` / dict: seven-point RANSAC on the Sampson error in pixels
            (default 1 px).
        refine: Sampson-reweighted eight-point on the inliers (minimises the Sampson error).
        plane_check: the DEGENSAC plane check (Chum, Werner & Matas 2005): when one
            homography holds >= 5/7 of the inliers, F is recovered by plane and
            parallax, F = [e']x H with the epipole from the points off the plane; with
            fewer than ``FUNDAMENTAL_PARALLAX_MIN_POINTS`` (8) off-plane inliers the status
            is ``DEGENERATE`` (a plane leaves F undefined). Without RANSAC (N >= 8) every
            point is an inlier of the eight-point F and the check runs at the Sampson
            threshold max(1 px, 3 x 1.4826 x its median Sampson error), rounded up to a
            power of two (``FUNDAMENTAL_PLANE_ALL_INLIER_SIGMAS``), its homography and
            epipole samples drawn with the default :class:`RansacOptions` (seed 0); the
            inliers stay all True. There its ``DEGENERATE`` is decided at the data's noise
            scale: it stands only when a homography explains the points as well as F by
            GRIC (Torr 1998; ``FUNDAMENTAL_PLANE_GRIC_*``), else the eight-point F is kept.

    Returns:
        :class:`FundamentalEstimate` (failure: zero matrix, success False).

    On the CPU (numpy, torch without gradients; uniform sampler) the RANSAC search, LO and
    the final refit run in one native call for the whole batch (``two_view_ransac.h``
    ``FundamentalEstimator`` through ``ransac.h``); elsewhere the array-API reference path
    (:mod:`gavision.robust`) runs the same algorithm on the same samples.

    Reference: Hartley 1997; Hartley & Zisserman 2004, sec. 11.1-11.6.

    Examples:
        >>> import numpy as np
        >>> rng = np.random.default_rng(0)
        >>> X = rng.uniform(-1, 1, (60, 3)) + [0, 0, 5]
        >>> K = np.array([[500.0, 0, 320], [0, 500, 240], [0, 0, 1]])
        >>> u1 = X @ K.T; u1 = u1[:, :2] / u1[:, 2:]
        >>> u2 = (X + [0.5, 0, 0]) @ K.T; u2 = u2[:, :2] / u2[:, 2:]
        >>> est = estimate_fundamental(u1, u2, ransac=True)
        >>> bool(est.success), int(est.num_inliers), float(est.cost) < 1e-6
        (True, 60, True)
    """
    out = _Out(points1, points2)
    nat = _native_path(points1, points2)
    opts = _ransac_options(ransac)
    in_native = nat is not None and (opts is None or opts.sampler == "uniform")
    p1, p2, batch = _pair(points1, points2, 7, "a fundamental matrix", finite=not in_native)
    if p1.shape[-1] != 2:
        raise ShapeError(f"points1: expected shape (..., N, 2), got {p1.shape}")
    n = p1.shape[-2]
    B = int(np.prod(batch)) if batch else 1
    a1 = np.ascontiguousarray(p1.reshape(B, n, 2))
    a2 = np.ascontiguousarray(p2.reshape(B, n, 2))
    est = FundamentalEstimator(refine=refine, native=nat)
    cost_nat = ninl_nat = None
    if in_native and opts is not None:
        # the input check, the search, LO, the final refit, the cost and the counts
        # (ransac.h, two_view_ransac.h) in one native call: no pass over the points here
        tau = est.default_threshold if opts.threshold is None else opts.threshold
        F, have, status, inl, n_it, _, _, _, cost_nat, ninl_nat, bad = nat.tv_fundamental_ransac(
            a1, a2, None, *_native_ransac_args(opts, tau), bool(refine), **_plane_args(plane_check))
        _raise_non_finite(bad)
        F = np.where(have[:, None, None], F, 0.0)
    elif opts is not None:
        tau = est.default_threshold if opts.threshold is None else opts.threshold
        res = _run_ransac(est, (a1, a2), opts)
        status = np.asarray(res.status, np.int64).reshape(B)
        inl = np.asarray(res.inliers, bool).reshape(B, n)
        n_it = np.asarray(res.num_iterations, np.int64).reshape(B)
        F = np.zeros((B, 3, 3)) if res.model is None else np.asarray(res.model).reshape(B, 3, 3)
        if plane_check:
            F, inl, status = _plane_check(est, a1, a2, F, inl, status, tau, opts)
    elif in_native and n >= 8:
        # the input check, the eight-point fit, the refit, the plane check and its GRIC
        # decision, the cost and the counts in one native call (two_view_fit.h)
        F, _, status, inl, n_it, _, _, _, cost_nat, ninl_nat, bad = nat.tv_fundamental_fit(
            a1, a2, bool(refine), bool(plane_check), _NO_RANSAC_FIELDS, _PLANE_FIELDS, _FIT_CONSTANTS,
            **_plane_args(True))
        _raise_non_finite(bad)
    else:
        inl = np.ones((B, n), bool)
        n_it = np.zeros(B, np.int64)
        if in_native:  # the seven-point path reads the points in numpy: check them here
            check_finite(a1, "points1")
            check_finite(a2, "points2")
        if n == 7:
            Fs, v = _seven_point(nat, a1, a2)
            k = np.argmax(v, -1)
            F = np.take_along_axis(Fs, k[:, None, None, None], 1)[:, 0]
            status = np.where(v.sum(-1) == 1, int(Status.OK), int(Status.DEGENERATE))
        else:
            F = fundamental_eight_point(a1, a2)
            if refine:
                F = est.refit((a1, a2), np.ones((B, n)), F.reshape(B, 9)).reshape(B, 3, 3)
            status = np.full(B, int(Status.OK), np.int64)
            if plane_check:  # a dominant plane: plane and parallax, or DEGENERATE
                F, status = _plane_check_all(est, a1, a2, F, status)
    fin = np.isfinite(F).all((-2, -1)) & (np.linalg.norm(F, axis=(-2, -1)) > 0)
    status = np.where((status == int(Status.OK)) & ~fin, int(Status.DEGENERATE), status)
    ok = status == int(Status.OK)
    F = np.where(ok[:, None, None] & fin[:, None, None], F, 0.0)
    F = F / np.maximum(np.linalg.norm(F, axis=(-2, -1), keepdims=True), 1e-300)
    ninl = inl.sum(-1) if ninl_nat is None else ninl_nat
    if cost_nat is None:
        r2 = est.squared_residuals((a1, a2), F.reshape(B, 1, 9))[:, 0]
        cost = np.sqrt(np.sum(np.where(inl, r2, 0.0), -1) / np.maximum(ninl, 1))
    else:  # the Sampson error is scale-free; a zeroed F has infinite residuals
        cost = np.where(ok & fin, cost_nat, np.where(ninl > 0, np.inf, 0.0))
    cost = np.where(np.isfinite(cost), cost, np.inf)
    shape = lambda a, tail=(): a.reshape(batch + tail)
    return FundamentalEstimate(
        matrix=out(shape(F, (3, 3))),
        success=out(shape(ok)),
        status=out(shape(status)),
        inliers=out(shape(inl, (n,))),
        num_inliers=out(shape(ninl.astype(np.int64))),
        num_iterations=out(shape(n_it)),
        cost=out(shape(cost)),
    )


# --------------------------------------------------------------------------------------------
# triangulation
# --------------------------------------------------------------------------------------------
def _pose_arrays(comps: Any, translation: Any) -> tuple[np.ndarray, np.ndarray]:
    """triangulate_points' rotor components (..., 4) and translation (..., 3), checked."""
    rc = _np64(comps, "rotor")
    tv = _np64(translation, "translation")
    if rc.shape[-1] != 4:
        raise ShapeError(f"rotor: expected shape (..., 4), got {rc.shape}")
    if tv.shape[-1] != 3:
        raise ShapeError(f"translation: expected shape (..., 3), got {tv.shape}")
    return rc, tv


def _triangulate_native(nat: Any, out: _Out, points1: Any, points2: Any, comps: Any, translation: Any,
                        camera1: Any, camera2: Any, method: str) -> Triangulation:
    """:func:`triangulate_points` as one native call (``tv_triangulate_points``: the input
    pass, the unprojection of :func:`_normalised`, the triangulation, depths, in_front and
    parallax), O(1) Python around it (structure checks, the rotor's matrix per problem)."""
    p1, p2, batch = _pair(points1, points2, 1, "triangulation", finite=False)
    rc, tv = _pose_arrays(comps, translation)
    if camera1 is not None:
        if p1.shape[-1] != 2:
            raise ShapeError(f"points1: pixels with a camera must have shape (..., N, 2), got {p1.shape}")
        mode, k1 = 0, _camera_block(camera1, "camera1")
        k2 = k1 if camera2 is None else _camera_block(camera2, "camera2")
    else:
        mode, k1, k2 = (1 if p1.shape[-1] == 2 else 2 if method == "optimal" else 3), None, None
    try:
        bb = tuple(np.broadcast_shapes(batch, rc.shape[:-1], tv.shape[:-1]))
    except ValueError:
        raise ShapeError(f"batch shapes do not broadcast: points1 {batch}, rotor {rc.shape[:-1]}, "
                         f"translation {tv.shape[:-1]}") from None
    n, d = p1.shape[-2], p1.shape[-1]

    def rows(x: np.ndarray, lead: tuple, tail: tuple) -> np.ndarray:  # (B or 1, *tail), views where possible
        if lead == bb or math.prod(lead) == 1:
            return np.ascontiguousarray(x).reshape((-1,) + tail)
        return np.ascontiguousarray(np.broadcast_to(x, bb + tail)).reshape((-1,) + tail)

    R = K.rotor_to_matrix(rc)
    X, depths, front, par, bad = nat.tv_triangulate_points(
        rows(p1, batch, (n, d)), rows(p2, batch, (n, d)), mode, k1, k2, rows(R, rc.shape[:-1], (3, 3)),
        rows(tv, tv.shape[:-1], (3,)), TRIANGULATION_METHODS.index(method))
    _raise_non_finite(bad)
    return Triangulation(points3d=out(X.reshape(bb + (n, 3))), depths=out(depths.reshape(bb + (n, 2))),
                         in_front=out(front.reshape(bb + (n,))), parallax=out(par.reshape(bb + (n,))))


def triangulate_points(
    points1: Any,
    points2: Any,
    rotor: Any,
    translation: Any,
    camera1: Any = None,
    camera2: Any = None,
    *,
    method: str = "optimal",
) -> Triangulation:
    """Triangulate correspondences seen from two posed views (camera 1 at the origin).

    Model: X2 = R X1 R~ + t (cam2_from_cam1); the result X1 is in camera 1's frame.

    Args:
        points1, points2: (..., N, 2) pixels through ``camera1`` / ``camera2`` (or, without
            cameras, normalised coordinates (..., N, 2) / bearings (..., N, 3)).
        rotor: :class:`Rotor` or components (..., 4); translation: (..., 3) (any length:
            the points come out in its units).
        method: ``"optimal"`` (Lindstrom niter2: the Hartley-Sturm optimum of the image
            errors, needs points with positive z), ``"midpoint"`` or ``"linear"``
            (linear-eigen DLT).

    Returns:
        :class:`Triangulation` (points, depths in both cameras, in_front, parallax).
    """
    if method not in TRIANGULATION_METHODS:
        raise OptionError(f"method: expected one of {TRIANGULATION_METHODS}, got {method!r}")
    comps = rotor.components if isinstance(rotor, Rotor) else rotor
    out = _Out(points1, points2, comps, translation)
    nat = _native_path(points1, points2, comps, translation)
    if nat is not None and not (camera1 is None and camera2 is not None):
        # one native call: the input pass, unprojection, triangulation, depths
        return _triangulate_native(nat, out, points1, points2, comps, translation, camera1, camera2, method)
    p1, p2, batch = _pair(points1, points2, 1, "triangulation")
    cam1 = None if camera1 is None else _camera(camera1, "camera1")
    cam2 = cam1 if camera2 is None else _camera(camera2, "camera2")
    rc, tv = _pose_arrays(comps, translation)
    if method == "optimal" or cam1 is not None or p1.shape[-1] == 2:
        x1, _ = _normalised(p1, cam1, "points1")
        x2, _ = _normalised(p2, cam2, "points2")
    else:
        x1, x2 = p1, p2
    try:
        bb = tuple(np.broadcast_shapes(batch, rc.shape[:-1], tv.shape[:-1]))
    except ValueError:
        raise ShapeError(f"batch shapes do not broadcast: points1 {batch}, rotor {rc.shape[:-1]}, "
                         f"translation {tv.shape[:-1]}") from None
    R = np.broadcast_to(K.rotor_to_matrix(rc), bb + (3, 3))
    t = np.broadcast_to(tv, bb + (3,))
    fn = {"optimal": optimal, "midpoint": midpoint, "linear": linear_eigen}[method]
    with np.errstate(all="ignore"):
        X = fn(R, t, x1, x2)
    X = np.where(np.isfinite(X), X, 0.0)
    X2 = X @ np.swapaxes(R, -1, -2) + t[..., None, :]
    depths = np.stack([X[..., 2], X2[..., 2]], -1)
    c2 = -(t[..., None, :] @ R)[..., 0, :]  # camera 2's centre in camera 1: -R^T t
    d1 = X
    d2 = X - c2[..., None, :]
    cosang = np.sum(d1 * d2, -1) / np.maximum(np.linalg.norm(d1, axis=-1) * np.linalg.norm(d2, axis=-1), 1e-300)
    parallax = np.arccos(np.clip(cosang, -1.0, 1.0))
    return Triangulation(points3d=out(X), depths=out(depths),
                         in_front=out((depths[..., 0] > 0) & (depths[..., 1] > 0)),
                         parallax=out(parallax))


# --------------------------------------------------------------------------------------------
# model selection
# --------------------------------------------------------------------------------------------
def estimate_two_view_geometry(
    points1: Any,
    points2: Any,
    camera1: Any = None,
    camera2: Any = None,
    *,
    ransac: RansacOptions | dict | bool | None = True,
    homography_threshold: float = 3.0,
) -> TwoViewGeometry:
    """Fit the epipolar model (E with cameras, F without) and a homography, and decide which
    two-view configuration holds (as pycolmap's ``estimate_two_view_geometry``).

    Model selection (COLMAP's rule, ``max_H_inlier_ratio`` = :data:`PLANAR_RATIO`):

    * with cameras, E from :func:`estimate_relative_pose` (five-point RANSAC, which also
      tests for a pure rotation) and H from :func:`estimate_homography`:
      ``PANORAMIC`` when the views differ by a rotation alone (status ``PURE_ROTATION``, or
      no epipolar model and a calibrated H = K2^-1 H K1 that is a rotation); ``PLANAR`` when
      H explains at least ``PLANAR_RATIO`` of the E inliers and the pose has parallax;
      ``CALIBRATED`` otherwise; ``PLANAR`` from the decomposition of H when E failed on a
      plane; ``DEGENERATE`` when no model has support;
    * without cameras, F from :func:`estimate_fundamental` (seven-point RANSAC):
      ``UNCALIBRATED``, or ``PLANAR_OR_PANORAMIC`` when H explains ``PLANAR_RATIO`` of the
      F inliers (a plane and a pure rotation cannot be told apart without intrinsics).

    Args:
        points1, points2: (..., N, 2) pixels (N >= 8), batch dims broadcast.
        camera1, camera2: :class:`Camera` / 3x3 K (camera2 None = camera1), or both None.
        ransac: options of the E / F search (True: defaults; thresholds in pixels).
        homography_threshold: transfer-error threshold (pixels) of the homography search.

    Returns:
        :class:`TwoViewGeometry`: ``config`` (codes of :data:`CONFIGURATIONS`), the models,
        their inliers and the relative pose where it is defined.

    Example:
        >>> import numpy as np, gavision as gv
        >>> rng = np.random.default_rng(0)
        >>> K = np.array([[500.0, 0, 320], [0, 500, 240], [0, 0, 1]])
        >>> X = rng.uniform(-1, 1, (100, 3)) + [0, 0, 5]
        >>> R = gv.Rotor.from_rotvec([0.0, 0.1, 0.0])
        >>> u1 = X @ K.T; u1 = u1[:, :2] / u1[:, 2:]
        >>> u2 = R.apply(X) @ K.T; u2 = u2[:, :2] / u2[:, 2:]          # no translation
        >>> geo = estimate_two_view_geometry(u1, u2, K)
        >>> int(geo.config) == CONFIGURATIONS["PANORAMIC"], bool(geo.pose_defined)
        (True, False)
    """
    opts = _ransac_options(ransac) or RansacOptions()
    hopts = RansacOptions(**{**{f: getattr(opts, f) for f in opts.__dataclass_fields__},
                             "threshold": float(homography_threshold)})
    out = _Out(points1, points2)
    # NaN / inf: raised by the estimators below (their native input pass names the argument)
    p1, p2, batch = _pair(points1, points2, 8, "two-view geometry", finite=False)
    if p1.shape[-1] != 2:
        raise ShapeError(f"points1: expected pixels of shape (..., N, 2), got {p1.shape}")
    if camera1 is None and camera2 is not None:
        raise OptionError("camera2: given without camera1")
    n = p1.shape[-2]
    B = int(np.prod(batch)) if batch else 1
    hm = estimate_homography(p1, p2, ransac=hopts)
    Hm = np.asarray(hm.matrix).reshape(B, 3, 3)
    hin = np.asarray(hm.inliers, bool).reshape(B, n)
    hok = np.asarray(hm.success, bool).reshape(B)
    nH = np.asarray(hm.num_inliers, np.int64).reshape(B)
    code = CONFIGURATIONS
    config = np.full(B, code["DEGENERATE"], np.int64)
    R = np.broadcast_to(np.eye(3), (B, 3, 3)).copy()
    t = np.zeros((B, 3))
    defined = np.zeros(B, bool)
    if camera1 is not None:
        cam1 = _camera(camera1, "camera1")
        cam2 = cam1 if camera2 is None else _camera(camera2, "camera2")
        rp = estimate_relative_pose(p1, p2, cam1, cam2, ransac=opts)
        st = np.asarray(rp.status, np.int64).reshape(B)
        ein = np.asarray(rp.inliers, bool).reshape(B, n)
        nE = np.asarray(rp.num_inliers, np.int64).reshape(B)
        E = np.asarray(rp.essential_matrix).reshape(B, 3, 3)
        Rr = np.asarray(K.rotor_to_matrix(np.asarray(rp.rotor.components))).reshape(B, 3, 3)
        tr = np.asarray(rp.translation).reshape(B, 3)
        K1i, K2i = np.linalg.inv(cam1.K), np.linalg.inv(cam2.K)
        F = K2i.T @ E @ K1i
        ok = st == int(Status.OK)
        pure = st == int(Status.PURE_ROTATION)
        planar_amb = st == int(Status.DEGENERATE)
        # a calibrated H that is a rotation (no parallax at all): panoramic
        Hc = K2i @ Hm @ cam1.K
        sv = np.linalg.svd(Hc, compute_uv=False)
        h_rot = hok & (sv[:, 0] - sv[:, 2] <= 1e-2 * sv[:, 1])
        h_dom = nH >= PLANAR_RATIO * np.maximum(nE, 1)
        config = np.where(ok, np.where(h_dom & hok, code["PLANAR"], code["CALIBRATED"]), config)
        config = np.where(pure | (~ok & ~planar_amb & h_rot), code["PANORAMIC"], config)
        config = np.where(planar_amb | (~ok & ~pure & hok & ~h_rot), code["PLANAR"], config)
        R = np.where((ok | pure | planar_amb)[:, None, None], Rr, R)
        t = np.where(ok[:, None], tr, 0.0)
        defined = ok
        if (~ok & ~pure & hok & ~h_rot & ~planar_amb).any() or (~ok & h_rot & ~pure).any():
            # E failed, H holds: the rotation of H (panoramic) or its visible decomposition
            dec = decompose_homography(Hm, cam1, cam2, p1.reshape(B, n, 2), p2.reshape(B, n, 2))
            Rd = np.asarray(K.rotor_to_matrix(np.asarray(dec.rotors.components))).reshape(B, 4, 3, 3)
            vd = np.asarray(dec.valid, bool).reshape(B, 4)
            k = np.argmax(vd, -1)
            Rk = np.take_along_axis(Rd, k[:, None, None, None], 1)[:, 0]
            use = ~ok & ~pure & ~planar_amb & hok & vd.any(-1)
            R = np.where(use[:, None, None], Rk, R)
        deg = config == code["DEGENERATE"]
        if deg.any():  # rows of the degenerate problems only
            ein = ein.copy()
            ein[deg] = False
            nE = np.where(deg, 0, nE)
    else:
        fm = estimate_fundamental(p1, p2, ransac=opts)
        F = np.asarray(fm.matrix).reshape(B, 3, 3)
        ein = np.asarray(fm.inliers, bool).reshape(B, n)
        fok = np.asarray(fm.success, bool).reshape(B)
        E = np.zeros((B, 3, 3))
        nE = np.asarray(fm.num_inliers, np.int64).reshape(B)
        h_dom = hok & (nH >= PLANAR_RATIO * np.maximum(nE, 1))
        config = np.where(fok, code["UNCALIBRATED"], config)
        config = np.where(h_dom | (~fok & hok), code["PLANAR_OR_PANORAMIC"], config)
    comps = K.matrix_to_rotor(R)
    shape = lambda a, tail=(): a.reshape(batch + tail)
    return TwoViewGeometry(
        config=out(shape(config)),
        E=out(shape(E, (3, 3))),
        F=out(shape(F, (3, 3))),
        H=out(shape(Hm, (3, 3))),
        inliers_epipolar=out(shape(ein, (n,))),
        inliers_homography=out(shape(hin, (n,))),
        num_inliers_epipolar=out(shape(nE.astype(np.int64))),
        num_inliers_homography=out(shape(nH.astype(np.int64))),
        rotor=out.rotor(shape(comps, (4,))),
        translation=out(shape(t, (3,))),
        pose_defined=out(shape(defined)),
    )
