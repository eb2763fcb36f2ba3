"""Geometric RANSAC estimators (adapters of :class:`gavision.robust.Estimator`) and the
robust entry points that ``registration`` and ``absolute_pose`` delegate to.

Estimators (residual units = the unit of ``RansacOptions.threshold``):

* :class:`RotationEstimator`: dst_i ~ R src_i R~ (directions or centred points). Minimal
  sample 2 pairs: the reciprocal frame of (a1, a2, a1 x a2) (docs/primer.md, exact for
  exact data); residual |dst_i - R src_i R~| (units of dst); refit = weighted least-squares
  rotor (QCP on Horn's K).
* :class:`RigidEstimator`: dst_i ~ s R src_i R~ + t. Minimal sample 3 pairs
  (``solvers.rigid.rigid_from_three_points``; with ``scale=True`` the sample's scale
  sqrt(G_dst / G_src) first); residual |dst_i - (s R src_i R~ + t)| (units of dst);
  refit = weighted Kabsch/Umeyama by the linearised psi (QCP); the final refinement is the
  same least-squares psi on the final inliers.
* :class:`AbsolutePoseEstimator`: u_i ~ pi(R X_i R~ + t) (cam_from_world). Minimal sample
  3 pairs (``solvers.p3p.p3p`` on unit bearings, up to 4 candidates); residual the
  reprojection error in pixels through ``Camera.project`` (infinite behind the camera);
  refit = a few Levenberg-Marquardt steps on the inliers (least squares), final refinement
  ``absolute_pose.refine_absolute_pose`` on the inliers (Cauchy at half the threshold, as PoseLib), run by
  :func:`robust_estimate_absolute_pose` after the RANSAC core and kept where its robust
  cost over all points is not above the plain fit's (``ransac_report.refined``).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import array_api_compat
import numpy as _np

from ..kernels import rotor as K
from .._backend import check_finite, eps, namespace
from ..errors import OptionError
from ..camera import as_camera, param_block
from ..kernels import native3d
from ..kernels.dispatch import native_for
from ..kernels.rigid import rigid_residuals
from ..losses import check_loss, robust_cost
from ..status import Status
from ..solvers.p3p import p3p
from ..solvers.rigid import (
    degenerate_tolerance,
    moment_entries,
    qcp_entries,
    rigid_from_three_points,
    rotor_from_covariance,
    rotor_from_frames,
    weighted_moments,
)
from ..optim.lm_pose import refine_pose
from ..optim.native_pose import LOSS_CODES, native_ransac_call
from ..results import (
    AbsolutePoseEstimate,
    RansacReport,
    RigidEstimate,
    RotationEstimate,
)
from ..rotor import Rotor
from .core import ransac
from .options import RansacOptions
from ..kernels.tuning import (
    MIN_INLIERS_BEYOND_SAMPLE,
    PNP_DEFAULT_THRESHOLD,
    PNP_FINAL_SCALE_RATIO,
    POSE_SCALE_BOUNDS,
)
from ..validation import check_weights, correspondences, distinct_points, scale_factors

Array = Any

__all__ = [
    "AbsolutePoseEstimator",
    "MotorEstimator",
    "RigidEstimator",
    "RotationEstimator",
    "robust_estimate_absolute_pose",
    "robust_estimate_rigid",
    "robust_estimate_rotation",
]


def _device(x: Array) -> Any:
    return array_api_compat.device(x)


def _gather(x: Array, idx: Array) -> Array:
    """x (A, N, d), idx (A, H, s) int -> (A, H, s, d)."""
    xp = namespace(x)
    a = x.shape[0]
    rows = xp.reshape(xp.arange(a, device=_device(x)), (a, 1, 1))
    return x[rows, idx]


def _take_points(x: Array, perm: Array) -> Array:
    """x (A, N, d) re-ordered along N by perm (A, N)."""
    xp = namespace(x)
    a = x.shape[0]
    rows = xp.reshape(xp.arange(a, device=_device(x)), (a, 1))
    return x[rows, perm]


def _transform_all(rotors: Array, trans: Array | None, scale: Array | None, pts: Array) -> Array:
    """s R p R~ + t for all models at once: (A, N, 3, M), one batched GEMM.

    The models are stacked into one (A, 4, 3M) matrix [s R^T; t] (column c M + m is
    coordinate c of model m) and the points taken homogeneous (A, N, 4), so hypotheses x
    points is a single BLAS call, and each output coordinate is contiguous over models.
    """
    xp = namespace(rotors, pts)
    a, m = rotors.shape[0], rotors.shape[1]
    n = pts.shape[1]
    rt = xp.matrix_transpose(K.rotor_to_matrix(rotors))  # (A, M, 3 in, 3 out)
    if scale is not None:
        rt = rt * scale[..., None, None]
    if trans is None:
        trans = xp.zeros((a, m, 3), dtype=pts.dtype, device=_device(pts))
    blk = xp.concat([rt, trans[:, :, None, :]], axis=-2)  # (A, M, 4, 3)
    big = xp.reshape(xp.permute_dims(blk, (0, 2, 3, 1)), (a, 4, 3 * m))
    ph = xp.concat([pts, xp.ones((a, n, 1), dtype=pts.dtype, device=_device(pts))], axis=-1)
    return xp.reshape(xp.matmul(ph, big), (a, n, 3, m))


def _sq_dist_one(models: _np.ndarray, src: _np.ndarray, dst: _np.ndarray) -> _np.ndarray:
    """numpy, one model per problem (models (A, 1, 8)): ``_sq_dist_to(_transform_all(...))``
    with the same products and sums in the same order (bit-identical), fewer temporaries.
    Returns (A, 1, N)."""
    a, n = src.shape[0], src.shape[1]
    rt = _np.swapaxes(K.rotor_to_matrix(models[:, 0, :4]), -1, -2) * models[:, 0, 7, None, None]
    big = _np.concatenate([rt, models[:, 0, None, 4:7]], axis=1)  # (A, 4, 3) = [s R^T; t]
    ph = _np.concatenate([src, _np.ones((a, n, 1), dtype=src.dtype)], axis=-1)
    d = _np.matmul(ph, big)
    d -= dst
    r2 = d[:, :, 0] * d[:, :, 0] + d[:, :, 1] * d[:, :, 1] + d[:, :, 2] * d[:, :, 2]
    return r2[:, None, :]


def _sq_dist_to(pred: Array, target: Array) -> Array:
    """|pred - target|^2 for pred (A, N, 3, M), target (A, N, 3) -> (A, M, N) (a view)."""
    xp = namespace(pred, target)
    d = pred - target[..., None]
    r2 = d[:, :, 0] * d[:, :, 0] + d[:, :, 1] * d[:, :, 1] + d[:, :, 2] * d[:, :, 2]
    return xp.permute_dims(r2, (0, 2, 1))


class _FeatureCache:
    """One-entry cache of per-point features, keyed by the identity of the data arrays.

    The RANSAC core scores a round's hypotheses in several blocks on the same data
    arrays (it never mutates them), so the per-point features of the GEMM forms are
    built once per round instead of once per block. Holding references to the key
    arrays keeps their ids from being reused while cached.

    Only enabled while :func:`gavision.robust.ransac` runs (it calls the estimator's
    ``cache_features(True)`` first and ``cache_features(False)`` at the end, which also
    drops the entry); outside it nothing is cached, so arrays modified in place between
    direct calls of ``squared_residuals`` can never hit a stale entry.
    """

    def __init__(self) -> None:
        self._key: tuple = ()
        self._val: Any = None
        self.enabled = False

    def set_enabled(self, on: bool) -> None:
        self.enabled = bool(on)
        self._key, self._val = (), None

    def get(self, arrays: tuple, build: Any) -> Any:
        if not self.enabled:
            return build()
        if len(arrays) == len(self._key) and all(x is y for x, y in zip(arrays, self._key)):
            return self._val
        val = build()
        self._key, self._val = tuple(arrays), val
        return val


def _dist_features(src: Array, dst: Array) -> tuple[Array, Array, Array]:
    """Centroids and per-point features [|b'|^2, |a'|^2, 1, b' a'^T, b', a'] as (A, 18, N)."""
    xp = namespace(src, dst)
    a, n = src.shape[0], src.shape[1]
    ca = xp.mean(src, axis=1, keepdims=True)
    cb = xp.mean(dst, axis=1, keepdims=True)
    ap, bp = src - ca, dst - cb
    ones = xp.ones((a, n), dtype=src.dtype, device=_device(src))
    a_c = [ap[..., i] for i in range(3)]
    b_c = [bp[..., i] for i in range(3)]
    rows = [xp.sum(bp * bp, axis=-1), xp.sum(ap * ap, axis=-1), ones]
    rows += [b_c[i] * a_c[j] for i in range(3) for j in range(3)] + b_c + a_c
    # stacked as (A, 18, N), contiguous: the product comes out (A, M, N) contiguous, so
    # the core's reductions over points run along unit stride
    return ca, cb, xp.stack(rows, axis=1)


def _sq_dist_gemm(rotors: Array, trans: Array | None, scale: Array | None, src: Array,
                  dst: Array, cache: _FeatureCache | None = None) -> Array:
    """|dst - (s R src R~ + t)|^2 for all models by one GEMM with K = 18: (A, M, N) (a view).

    With both sides centred on their centroids (a' = a - abar, b' = b - bbar) and
    t' = t + s R abar - bbar,

        r^2 = |b'|^2 + s^2 |a'|^2 + |t'|^2 - 2 s b'^T R a' - 2 b'.t' + 2 s (R^T t').a',

    a dot product of per-point features [|b'|^2, |a'|^2, 1, b' a'^T, b', a'] with per-model
    coefficients. The rounding error is ~1e-16 (|a'|^2 + |b'|^2), far below any sensible
    threshold in float64 (float32 uses the direct form), and the hypotheses x points
    product is one BLAS call instead of ~10 passes over (A, N, M) arrays.
    """
    xp = namespace(rotors, src)
    a, m = rotors.shape[0], rotors.shape[1]
    dev = _device(src)
    if cache is not None:
        ca, cb, feats = cache.get((src, dst), lambda: _dist_features(src, dst))
    else:
        ca, cb, feats = _dist_features(src, dst)
    rm = K.rotor_to_matrix(rotors)  # (A, M, 3, 3)
    sc = xp.ones((a, m), dtype=src.dtype, device=dev) if scale is None else scale
    if trans is None:
        trans = xp.zeros((a, m, 3), dtype=src.dtype, device=dev)
    ra = xp.matmul(rm, ca[:, :, :, None])[..., 0]  # R abar: (A, M, 3)
    tp = trans + sc[..., None] * ra - cb  # (A, M, 3)
    rtt = xp.matmul(xp.matrix_transpose(rm), tp[..., None])[..., 0]  # R^T t'
    coef = xp.concat([
        xp.ones((a, m, 1), dtype=src.dtype, device=dev),
        (sc * sc)[..., None],
        xp.sum(tp * tp, axis=-1, keepdims=True),
        -2.0 * sc[..., None] * xp.reshape(rm, (a, m, 9)),
        -2.0 * tp,
        2.0 * sc[..., None] * rtt,
    ], axis=-1)  # (A, M, 18)
    r2 = xp.matmul(coef, feats)  # (A, M, N), contiguous
    if isinstance(r2, _np.ndarray):
        return _np.maximum(r2, 0.0, out=r2)  # in place (no temporary)
    return xp.clip(r2, min=0.0)


def _reproj_features(u: Array, X: Array) -> Array:
    """Per-point features [X, 1, u X, u, v X, v] of the reprojection GEMM as (A, 12, N).

    Stacked contiguous along the point axis, so the product is (A, 3M, N) contiguous.
    """
    xp = namespace(u, X)
    uu, vv = u[..., 0], u[..., 1]
    xs = [X[..., i] for i in range(3)]
    ones = xp.ones(tuple(X.shape[:2]), dtype=X.dtype, device=_device(X))
    rows = xs + [ones] + [uu * c for c in xs] + [uu] + [vv * c for c in xs] + [vv]
    return xp.stack(rows, axis=1)


def _sq_reproj_gemm(cam: Any, models: Array, u: Array, X: Array,
                    cache: _FeatureCache | None = None) -> Array:
    """Squared pinhole reprojection errors of all models by one GEMM (K = 12): (A, M, N).

    With x_c = R X + t = (x, y, z): fx x / z + cx - u = n_u / z where
    n_u = (fx r0 + cx r2).X + fx t0 + cx t2 - u (r2.X + t2) is linear in the per-point
    features [X, 1, u X, u, v X, v]; likewise n_v and z. So r^2 = (n_u^2 + n_v^2) / z^2
    (infinite for z <= 0), three outputs per model from one BLAS call.
    """
    xp = namespace(models, X)
    a, m = models.shape[0], models.shape[1]
    dev = _device(X)
    if cache is not None:
        feats = cache.get((u, X), lambda: _reproj_features(u, X))  # (A, 12, N)
    else:
        feats = _reproj_features(u, X)
    rm = K.rotor_to_matrix(models[..., :4])  # (A, M, 3, 3)
    t = models[..., 4:7]
    r0, r1, r2 = rm[..., 0, :], rm[..., 1, :], rm[..., 2, :]
    t0, t1, t2 = t[..., 0:1], t[..., 1:2], t[..., 2:3]
    z4 = xp.zeros((a, m, 4), dtype=X.dtype, device=dev)
    cu = xp.concat([cam.fx * r0 + cam.cx * r2, cam.fx * t0 + cam.cx * t2, -r2, -t2, z4], axis=-1)
    cv = xp.concat([cam.fy * r1 + cam.cy * r2, cam.fy * t1 + cam.cy * t2, z4, -r2, -t2], axis=-1)
    cz = xp.concat([r2, t2, z4, z4], axis=-1)
    coef = xp.concat([cu, cv, cz], axis=1)  # (A, 3M, 12)
    out = xp.matmul(coef, feats)  # (A, 3M, N), contiguous
    nu, nv, z = out[:, :m], out[:, m:2 * m], out[:, 2 * m:]
    front = z > 0
    if isinstance(out, _np.ndarray):
        # numpy: the same operations in place (bit-identical, no temporaries)
        _np.multiply(nu, nu, out=nu)
        _np.multiply(nv, nv, out=nv)
        _np.add(nu, nv, out=nu)
        _np.multiply(z, z, out=z)
        _np.divide(nu, z, out=nu, where=front)
        _np.copyto(nu, _np.inf, where=~front)
        return nu
    zs = xp.where(front, z, 1.0)
    return xp.where(front, (nu * nu + nv * nv) / (zs * zs), xp.inf)


def _use_gemm(x: Array, models: Array | None = None) -> bool:
    """The GEMM forms pay off for many models at once, and need float64's precision."""
    return eps(x) < 1e-10 and (models is None or models.shape[1] >= 8)


def _identity_like(x: Array, shape: tuple) -> Array:
    xp = namespace(x)
    one = xp.ones(shape + (1,), dtype=x.dtype, device=_device(x))
    return xp.concat([one, xp.zeros(shape + (3,), dtype=x.dtype, device=_device(x))], axis=-1)


# --------------------------------------------------------------------------------------------
# 3D-3D estimators
# --------------------------------------------------------------------------------------------
class _CachedFeatures:
    """The ``cache_features`` hook shared by the built-in estimators (each owns a
    :class:`_FeatureCache` as ``self._cache``)."""

    _cache: _FeatureCache

    def cache_features(self, on: bool) -> None:
        """Enable (during one ransac call) or disable and drop the per-point feature cache."""
        self._cache.set_enabled(on)


class RotationEstimator(_CachedFeatures):
    """dst ~ R src R~: 2-pair minimal solver, residuals in the units of dst (data = (src, dst))."""

    sample_size = 2
    max_candidates = 1
    default_threshold = None

    def __init__(self) -> None:
        self._cache = _FeatureCache()

    def solve(self, data: tuple[Array, ...], idx: Array) -> tuple[Array, Array]:
        src, dst = data
        a2, b2 = _gather(src, idx), _gather(dst, idx)

        def frame(p: Array) -> Array:
            xp = namespace(p)
            return xp.stack([p[..., 0, :], p[..., 1, :], K.cross(p[..., 0, :], p[..., 1, :])], axis=-2)

        comps, valid, _ = rotor_from_frames(frame(a2), frame(b2))
        return comps[:, :, None, :], valid[:, :, None]

    def squared_residuals(self, data: tuple[Array, ...], models: Array) -> Array:
        src, dst = data
        if _use_gemm(src, models):
            return _sq_dist_gemm(models, None, None, src, dst, self._cache)
        return _sq_dist_to(_transform_all(models, None, None, src), dst)

    def residuals(self, data: tuple[Array, ...], models: Array) -> Array:
        return namespace(models).sqrt(self.squared_residuals(data, models))

    def refit(self, data: tuple[Array, ...], w: Array, model: Array) -> Array:
        src, dst = data
        h, _, _, _, ga, gb = weighted_moments(src, dst, w, center=False)
        comps, _, _ = rotor_from_covariance(h, ga, gb)
        return comps

    def break_correspondences(self, data: tuple[Array, ...], perm: Array) -> tuple[Array, ...]:
        return (data[0], _take_points(data[1], perm))


class RigidEstimator(_CachedFeatures):
    """dst ~ s R src R~ + t (s = 1 unless ``scale``): 3-pair minimal solver.

    Models are (..., 8) = (rotor (4), translation (3), scale (1)); data = (src, dst);
    residuals in the units of dst.
    """

    sample_size = 3
    max_candidates = 1
    default_threshold = None

    def __init__(self, scale: bool = False):
        self.scale = bool(scale)
        self._cache = _FeatureCache()

    def solve(self, data: tuple[Array, ...], idx: Array) -> tuple[Array, Array]:
        src, dst = data
        xp = namespace(src, dst)
        s3, d3 = _gather(src, idx), _gather(dst, idx)
        if self.scale:
            cs = s3 - xp.mean(s3, axis=-2, keepdims=True)
            cd = d3 - xp.mean(d3, axis=-2, keepdims=True)
            gs = xp.sum(xp.sum(cs * cs, axis=-1), axis=-1)
            gd = xp.sum(xp.sum(cd * cd, axis=-1), axis=-1)
            ok = (gs > 0) & (gd > 0)
            k = xp.sqrt(gd / xp.where(ok, gs, 1.0))
            k = xp.where(ok, k, 1.0)
            s3 = s3 * k[..., None, None]
        else:
            k = xp.ones(tuple(idx.shape[:2]), dtype=src.dtype, device=_device(src))
            ok = None
        comps, t, valid = rigid_from_three_points(s3, d3)
        if ok is not None:
            valid = valid & ok
        model = xp.concat([comps, t, k[..., None]], axis=-1)
        return model[:, :, None, :], valid[:, :, None]

    def squared_residuals(self, data: tuple[Array, ...], models: Array) -> Array:
        src, dst = data
        if _use_gemm(src, models):
            return _sq_dist_gemm(models[..., :4], models[..., 4:7], models[..., 7], src, dst,
                                 self._cache)
        if type(models) is _np.ndarray and type(src) is _np.ndarray and models.shape[1] == 1:
            return _sq_dist_one(models, src, dst)
        pred = _transform_all(models[..., :4], models[..., 4:7], models[..., 7], src)
        return _sq_dist_to(pred, dst)

    def residuals(self, data: tuple[Array, ...], models: Array) -> Array:
        return namespace(models).sqrt(self.squared_residuals(data, models))

    def refit(self, data: tuple[Array, ...], w: Array, model: Array) -> Array:
        return self._lsq(data, w)[0]

    refine = refit

    def _lsq(self, data: tuple[Array, ...], w: Array) -> tuple[Array, Array]:
        """Weighted least squares (Horn / Umeyama by QCP): (model (A, 8), conditioning (A,))."""
        src, dst = data
        if (type(src) is _np.ndarray and type(dst) is _np.ndarray and type(w) is _np.ndarray
                and src.ndim == 3 and src.shape[0] == 1 and dst.shape == src.shape
                and w.shape == src.shape[:2] and src.dtype == _np.float64):
            out = self._lsq_one(src[0], dst[0], w[0])
            if out is not None:
                return out
        xp = namespace(src, dst)
        h, ma, mb, _, ga, gb = weighted_moments(src, dst, w, center=True)
        comps, lam, cond = rotor_from_covariance(h, ga, gb)
        if self.scale:
            sc = xp.where(ga > 0, lam / xp.where(ga > 0, ga, 1.0), 1.0)
        else:
            sc = xp.ones_like(ga)
        t = mb - sc[..., None] * K.rotor_apply(comps, ma)
        return xp.concat([comps, t, sc[..., None]], axis=-1), cond

    def _lsq_one(self, src: _np.ndarray, dst: _np.ndarray,
                 w: _np.ndarray) -> tuple[Array, Array] | None:
        """:meth:`_lsq` of one float64 numpy problem, (N, 3) points and (N,) weights: the
        same moments and QCP on Python floats (``moment_entries`` / ``qcp_entries``, the
        single-problem fast path of ``rotor_from_covariance``) instead of the batched
        arrays, ~10x fewer numpy calls. Returns ((1, 8) model, (1,) conditioning), or None
        where the moments did not take the float path (the caller then runs the batch one)."""
        m = moment_entries(src, dst, w, center=True)
        if not m.scalar:  # not the float path (not expected for float64 numpy input)
            return None
        (s, b1, b2, b3), lam, cond = qcp_entries(m, degenerate_tolerance(src))
        ga = m.ga
        if self.scale:
            sc = lam / ga if ga > 0 else 1.0
        else:
            sc = 1.0
        comps = _np.array([[s, b1, b2, b3]])
        ma = _np.array([m.ma])
        t = _np.array([m.mb]) - sc * K.rotor_apply(comps, ma)
        model = _np.concatenate([comps, t, _np.array([[sc]])], axis=-1)
        return model, _np.array([cond])

    def break_correspondences(self, data: tuple[Array, ...], perm: Array) -> tuple[Array, ...]:
        return (data[0], _take_points(data[1], perm))


def _prepare_3d(src: Any, dst: Any, weights: Any, quality: Any):
    # finiteness: by the native kernel's input pass (_native_ransac_3d), or by the caller
    # on the reference path
    a, b, w, extra, batch = correspondences(
        src, dst, weights=weights, per_point={"quality": quality}, min_points=1,
        what="RANSAC", finite=False, check_weight_values=False,
    )
    return a, b, w, extra.get("quality"), batch, namespace(a, b)


def _check_options(options: Any) -> RansacOptions:
    if isinstance(options, RansacOptions):
        return options
    if isinstance(options, dict):
        return RansacOptions.from_dict(options)
    raise OptionError(f"ransac: expected a RansacOptions (or a dict), got {type(options).__name__}")


def _report_like(rep: RansacReport, like: Array) -> RansacReport:
    """The report's floating fields (score, chance_rate) in the dtype of the result's
    floating fields (float32 for float32 torch data: the mixed-input rule)."""
    dt = getattr(like, "dtype", None)
    if rep is None or dt is None or getattr(rep.score, "dtype", dt) == dt:
        return rep
    xp = namespace(like)
    return dataclasses.replace(rep, score=xp.astype(rep.score, dt),
                               chance_rate=xp.astype(rep.chance_rate, dt))


def _rms(xp: Any, r: Array, w: Array) -> Array:
    sw = xp.sum(w, axis=-1)
    rr = xp.where(w > 0, r * r, 0.0)
    return xp.sqrt(xp.sum(w * rr, axis=-1) / xp.where(sw > 0, sw, 1.0))


def _native_ransac_3d(a: Array, b: Array, w: Array | None, batch: tuple, mode: int,
                      opts: RansacOptions) -> tuple | None:
    """The whole RANSAC loop and the adapter's fields by the native kernel
    (cpp/include/gavision/rigid_ransac.h, a port of :func:`gavision.robust.ransac` with these
    estimators: same samples, inlier sets and models), or None where it does not apply
    (not numpy / CPU torch, PROSAC, no threshold: the reference path handles those)."""
    if opts.sampler != "uniform" or opts.threshold is None:
        return None
    nat = native_for(a, b, w)
    if nat is None:
        return None
    bad, out = native3d.ransac(nat, a, b, w, batch, mode, opts)
    if bad.any():  # O(B); the typed error names the argument (weights, then the points)
        if w is not None:
            check_weights(w)
        check_finite(a, "src")
        check_finite(b, "dst")
    report = RansacReport(score=out[11], chance_rate=out[12], num_local_optimization_steps=out[13],
                          num_iterations=out[8], refined=out[14])
    return out, report


def robust_estimate_rotation(
    src: Array,
    dst: Array,
    weights: Array | None,
    options: RansacOptions,
    *,
    quality: Array | None = None,
) -> Any:
    """Robust rotation dst_i ~ R src_i R~ by RANSAC/MSAC + LO, batched (numpy or torch).

    Args:
        src, dst: (..., N, 3) source / target vectors (same units; batch dims broadcast).
        weights: (..., N) non-negative weights or None; zero = ignored (never sampled).
        options: :class:`RansacOptions`; ``threshold`` (required) is a distance in the units
            of ``dst``: |dst_i - R src_i R~| <= threshold.
        quality: (..., N) PROSAC quality (larger = better); default ``weights``.

    Returns:
        ``registration.RotationEstimate``: rotor = least-squares rotor on the inliers, rmse
        over the inliers, success/status (TOO_FEW_INLIERS when the support is too small or
        not significant; INSUFFICIENT_WEIGHT with fewer than 2 valid points), conditioning
        of the inlier set, weights = input weights on the inliers (0 elsewhere), inliers,
        num_inliers, num_iterations (hypotheses drawn). Failed problems hold the identity.
    """
    opts = _check_options(options)
    a, b, w, q, batch, xp = _prepare_3d(src, dst, weights, quality)
    nat = _native_ransac_3d(a, b, w, batch, native3d.ROTATION, opts)
    if nat is not None:
        (comps, _, _, rmse, cond, st, ok, ninl, nit, inl, wf, *_), report = nat
        return RotationEstimate(
            rotor=Rotor(comps), rmse=rmse, success=ok, status=st, conditioning=cond, weights=wf,
            inliers=inl, num_inliers=ninl, num_iterations=nit, ransac_report=report,
        )
    if w is not None:
        check_weights(w)
    check_finite(a, "src")
    check_finite(b, "dst")
    est = RotationEstimator()
    res = ransac(est, (a, b), opts, weights=w, quality=q)
    if res.model is None:
        comps = _identity_like(a, batch)
    else:
        comps = res.model
    wf = xp.astype(res.inliers, a.dtype) if w is None else w * xp.astype(res.inliers, a.dtype)
    h, _, _, _, ga, gb = weighted_moments(a, b, wf, center=False)
    _, _, cond = rotor_from_covariance(h, ga, gb)
    ok = res.success
    comps = xp.where(ok[..., None], comps, _identity_like(a, batch))
    comps = xp.where(comps[..., :1] < 0, -comps, comps)
    r = rigid_residuals(comps, None, None, a, b)
    return RotationEstimate(
        rotor=Rotor(comps),
        rmse=_rms(xp, r, wf),
        success=ok,
        status=res.status,
        conditioning=cond,
        weights=wf,
        inliers=res.inliers,
        num_inliers=res.num_inliers,
        num_iterations=res.num_iterations,
        ransac_report=_report_like(res.report, wf),
    )


def robust_estimate_rigid(
    src: Array,
    dst: Array,
    weights: Array | None,
    scale: bool,
    options: RansacOptions,
    *,
    quality: Array | None = None,
) -> Any:
    """Robust rigid motion (or similarity) dst_i ~ s R src_i R~ + t by RANSAC/MSAC + LO.

    Minimal samples of 3 pairs (``rigid_from_three_points``), hypotheses x points scored per
    array operation, LO and the final refinement by the weighted least-squares psi (QCP) on
    the inliers.

    Args:
        src, dst: (..., N, 3) points (tgt_from_src; batch dims broadcast).
        weights: (..., N) non-negative weights or None (zero = ignored).
        scale: estimate a similarity (s > 0) instead of a rigid motion (s = 1).
        options: :class:`RansacOptions`; ``threshold`` (required) is a distance in the units
            of ``dst``: |dst_i - (s R src_i R~ + t)| <= threshold.
        quality: (..., N) PROSAC quality (larger = better); default ``weights``.

    Returns:
        ``registration.RigidEstimate`` (rotor, translation, scale, rmse over the inliers,
        success, status, conditioning, weights (input weight on the inliers, else 0),
        inliers, num_inliers, num_iterations). Failure (TOO_FEW_INLIERS: support below
        ``min_inliers`` or not significant against chance; INSUFFICIENT_WEIGHT: fewer than 3
        valid points) gives identity, zero translation, scale 1 and success False.
    """

    opts = _check_options(options)
    a, b, w, q, batch, xp = _prepare_3d(src, dst, weights, quality)
    nat = _native_ransac_3d(a, b, w, batch, native3d.SIMILARITY if scale else native3d.RIGID, opts)
    if nat is not None:
        (comps, t, sc, rmse, cond, st, ok, ninl, nit, inl, wf, *_), report = nat
        return RigidEstimate(
            rotor=Rotor(comps), translation=t, scale=sc, rmse=rmse, success=ok, status=st,
            conditioning=cond, weights=wf, inliers=inl, num_inliers=ninl, num_iterations=nit,
            ransac_report=report,
        )
    if w is not None:
        check_weights(w)
    check_finite(a, "src")
    check_finite(b, "dst")
    est = RigidEstimator(scale=scale)
    res = ransac(est, (a, b), opts, weights=w, quality=q)
    wf = xp.astype(res.inliers, a.dtype) if w is None else w * xp.astype(res.inliers, a.dtype)
    flat = lambda x: xp.reshape(x, (-1,) + tuple(x.shape[len(batch):]))
    _, cond = est._lsq((flat(a), flat(b)), flat(wf))
    cond = xp.reshape(cond, batch)
    ok = res.success
    if res.model is None:
        model = xp.concat([_identity_like(a, batch), xp.zeros(batch + (3,), dtype=a.dtype,
                          device=_device(a)), xp.ones(batch + (1,), dtype=a.dtype,
                          device=_device(a))], axis=-1)
    else:
        model = res.model
    comps = xp.where(ok[..., None], model[..., :4], _identity_like(a, batch))
    sign = xp.where(comps[..., :1] < 0, -1.0, 1.0)
    comps = comps * sign
    t = xp.where(ok[..., None], model[..., 4:7], 0.0)
    sc = xp.where(ok, model[..., 7], 1.0)
    r = rigid_residuals(comps, t, sc, a, b)
    return RigidEstimate(
        rotor=Rotor(comps),
        translation=t,
        scale=sc,
        rmse=_rms(xp, r, wf),
        success=ok,
        status=res.status,
        conditioning=cond,
        weights=wf,
        inliers=res.inliers,
        num_inliers=res.num_inliers,
        num_iterations=res.num_iterations,
        ransac_report=_report_like(res.report, wf),
    )


# --------------------------------------------------------------------------------------------
# absolute pose
# --------------------------------------------------------------------------------------------
_POSE_LO_ITERATIONS = 10  # AbsolutePoseEstimator's LO LM cap (lo_max_iterations)
_POSE_MAX_ITERATIONS = 100  # and its final refinement's (max_iterations)


class AbsolutePoseEstimator(_CachedFeatures):
    """u_i ~ pi(R X_i R~ + t): P3P on unit bearings, residuals in pixels.

    data = (points2d (A, N, 2), bearings (A, N, 3), points3d (A, N, 3)); models (..., 7) =
    (rotor (4), translation (3)).
    """

    sample_size = 3
    max_candidates = 4
    default_threshold = PNP_DEFAULT_THRESHOLD

    def __init__(self, camera: Any, *, refine: bool = True, loss: str = "cauchy",
                 loss_scale: float = 1.0, lo_max_iterations: int = _POSE_LO_ITERATIONS,
                 max_iterations: int = _POSE_MAX_ITERATIONS):
        check_loss(loss, loss_scale)
        self.camera = as_camera(camera)
        self.loss, self.loss_scale = loss, float(loss_scale)
        self.lo_max_iterations = int(lo_max_iterations)
        self.max_iterations = int(max_iterations)
        self._cache = _FeatureCache()
        if not refine:
            self.refine = None  # type: ignore[assignment]

    def solve(self, data: tuple[Array, ...], idx: Array) -> tuple[Array, Array]:
        _, y, X = data
        xp = namespace(X)
        rot, tr, valid = p3p(_gather(y, idx), _gather(X, idx))
        return xp.concat([rot, tr], axis=-1), valid

    def squared_residuals(self, data: tuple[Array, ...], models: Array) -> Array:
        u, _, X = data
        xp = namespace(models, X)
        cam = self.camera
        if not cam.is_distorted and _use_gemm(X, models):
            return _sq_reproj_gemm(cam, models, u, X, self._cache)
        xc = _transform_all(models[..., :4], models[..., 4:7], None, X)  # (A, N, 3, M)
        z = xc[:, :, 2]
        front = z > 0  # False for NaN too
        if cam.is_distorted:
            xcs = xp.where(front[:, :, None], xc, 1.0)
            pix = cam.project(xp.permute_dims(xcs, (0, 1, 3, 2)))  # (A, N, M, 2)
            du = pix[..., 0] - u[:, :, None, 0]
            dv = pix[..., 1] - u[:, :, None, 1]
        else:  # pinhole: the same formula as Camera.project (no clamping needed here)
            iz = 1.0 / xp.where(front, z, 1.0)
            du = (cam.fx * iz) * xc[:, :, 0] + (cam.cx - u[:, :, None, 0])
            dv = (cam.fy * iz) * xc[:, :, 1] + (cam.cy - u[:, :, None, 1])
        r2 = xp.where(front, du * du + dv * dv, xp.inf)
        return xp.permute_dims(r2, (0, 2, 1))

    def residuals(self, data: tuple[Array, ...], models: Array) -> Array:
        return namespace(models).sqrt(self.squared_residuals(data, models))

    def _lm(self, data, w, model, loss, scale, iters):
        # data and weights were validated once by the entry point: call the optimiser directly
        u, _, X = data
        xp = namespace(u, X)
        est = refine_pose(self.camera, u, X, w, model[..., :4], model[..., 4:7], loss=loss,
                          loss_scale=float(scale), max_iterations=int(iters))
        return xp.concat([est.rotor.components, est.translation], axis=-1)

    def refit(self, data: tuple[Array, ...], w: Array, model: Array) -> Array:
        return self._lm(data, w, model, "l2", 1.0, self.lo_max_iterations)

    def refine(self, data: tuple[Array, ...], w: Array, model: Array) -> Array:
        return self._lm(data, w, model, self.loss, self.loss_scale, self.max_iterations)

    def break_correspondences(self, data: tuple[Array, ...], perm: Array) -> tuple[Array, ...]:
        u, y, X = data
        return (_take_points(u, perm), _take_points(y, perm), X)


def _pose_cost(est: AbsolutePoseEstimator, u: Array, X: Array, w: Array, model: Array,
               loss: str, scale: float) -> tuple[Array, Array]:
    """Robust cost sum_i w_i rho(r_i^2) over all points and the squared residuals r_i^2
    (a point behind the camera counts as r^2 = 1e300: finite, maximal cost)."""
    xp = namespace(u, X)
    sq = est.squared_residuals((u, None, X), model[..., None, :])[..., 0, :]
    big = 1e300 if eps(u) < 1e-10 else 1e30  # finite in the dtype
    sq = xp.where(xp.isfinite(sq), xp.minimum(sq, big), big)
    return xp.sum(w * robust_cost(sq, loss, scale), axis=-1), sq


def _final_refinement(est: AbsolutePoseEstimator, res: Any, u: Array, y: Array, X: Array,
                      w: Array, tau: float, loss: str, scale: float) -> tuple[Any, Array]:
    """Refine RANSAC's model on its inliers (LM, ``loss`` / ``scale``) and keep whichever
    of the two has the lower robust cost over all points (for ``"l2"`` over the inliers
    the refinement fitted; the refinement wins ties); the
    inliers are those of the kept model. Returns the updated result and the (...) mask of
    the problems whose model is the refinement."""
    xp = namespace(u, X)
    bshape = tuple(res.success.shape)
    B = int(_np.prod(bshape)) if bshape else 1
    n = int(u.shape[-2])
    fl = lambda a, tail: xp.reshape(a, (B,) + tail)  # noqa: E731
    uf, yf, Xf, wf = fl(u, (n, 2)), fl(y, (n, 3)), fl(X, (n, 3)), fl(w, (n,))
    model = fl(res.model, (7,))
    inl = fl(res.inliers, (n,))
    fin_m = xp.all(xp.isfinite(model), axis=-1)
    safe = xp.where(fin_m[:, None], model, xp.asarray([1.0, 0, 0, 0, 0, 0, 0], dtype=u.dtype,
                                                       device=_device(u)))
    new = est._lm((uf, yf, Xf), wf * xp.astype(inl, u.dtype), safe, est.loss, est.loss_scale,
                  est.max_iterations)
    # least squares ("l2", OpenCV's final step) is compared on the inliers it fitted: an l2
    # sum over the outliers measures only how far they are; robust losses over all points
    wc = wf * xp.astype(inl, u.dtype) if loss == "l2" else wf
    c_old, sq_old = _pose_cost(est, uf, Xf, wc, safe, loss, scale)
    c_new, sq_new = _pose_cost(est, uf, Xf, wc, new, loss, scale)
    keep = fin_m & xp.all(xp.isfinite(new), axis=-1) & xp.isfinite(c_new) & (c_new <= c_old)
    keep = keep & fl(res.success, ())
    model = xp.where(keep[:, None], new, model)
    sq = xp.where(keep[:, None], sq_new, sq_old)
    inl = xp.where(keep[:, None], (sq <= tau * tau) & (wf > 0), inl)
    cnt = xp.sum(xp.astype(inl, xp.int64), axis=-1)
    msac = xp.sum(wf * xp.minimum(sq, tau * tau), axis=-1)
    out = dataclasses.replace(
        res, model=xp.reshape(model, bshape + (7,)), inliers=xp.reshape(inl, bshape + (n,)),
        num_inliers=xp.reshape(xp.where(keep, cnt, fl(res.num_inliers, ())), bshape),
        score=xp.reshape(xp.where(keep, xp.astype(msac, res.score.dtype) if hasattr(res.score, "dtype")
                                  else msac, fl(res.score, ())), bshape),
    )
    return out, xp.reshape(keep, bshape)


_RANSAC1: dict = {}  # (id(options), refine) -> (options, args): the options held, so the id stays theirs
_RANSAC1_MAX = 256


def ransac1_args(options: Any, refine: bool) -> tuple | None:
    """The option arguments of the one-problem native call (``native_pose.native_ransac1``,
    binding ``pnp_ransac1``) that :func:`robust_estimate_absolute_pose` ``(u, X, camera,
    options, refine)`` makes with its defaults (Cauchy loss at half the threshold), parsed
    once per options object; None where that call does not apply (not a
    :class:`RansacOptions`, the PROSAC sampler): the caller's general path then runs."""
    key = (id(options), refine)
    e = _RANSAC1.get(key)
    if e is not None and e[0] is options:
        return e[1]
    if type(options) is not RansacOptions or options.sampler != "uniform":
        return None
    tau = AbsolutePoseEstimator.default_threshold if options.threshold is None else options.threshold
    loss_scale = check_loss("cauchy", PNP_FINAL_SCALE_RATIO * tau)
    min_inliers = (AbsolutePoseEstimator.sample_size + MIN_INLIERS_BEYOND_SAMPLE
                   if options.min_inliers is None else options.min_inliers)
    args = (float(tau), options.confidence, options.min_iterations, options.max_iterations,
            options.seed, options.score == "msac", options.local_optimization,
            options.local_optimization_iterations, int(min_inliers), options.significance,
            options.hypotheses_per_round, options.max_round_elements, bool(refine),
            LOSS_CODES["cauchy"], float(loss_scale), _POSE_LO_ITERATIONS, _POSE_MAX_ITERATIONS,
            float(POSE_SCALE_BOUNDS[0]), float(POSE_SCALE_BOUNDS[1]), int(options.problem_offset))
    if len(_RANSAC1) >= _RANSAC1_MAX:
        _RANSAC1.clear()
    _RANSAC1[key] = (options, args)
    return args


def robust_estimate_absolute_pose(
    points2d: Array,
    points3d: Array,
    camera: Any,
    options: RansacOptions,
    refine: bool = True,
    *,
    weights: Array | None = None,
    quality: Array | None = None,
    loss: str = "cauchy",
    loss_scale: float | None = None,
) -> Any:
    """Robust camera pose (cam_from_world) u_i ~ pi(R X_i R~ + t) by P3P-RANSAC/MSAC + LO.

    Args:
        points2d: (..., N, 2) observed pixels; points3d: (..., N, 3) world points.
        camera: ``Camera``, 3x3 K or ``pycolmap.Camera`` (one for the batch).
        options: :class:`RansacOptions`; ``threshold`` is the reprojection error in pixels
            (default 12 px, as COLMAP / PoseLib).
        refine: final LM (``refine_absolute_pose``) on the inliers with ``loss`` /
            ``loss_scale`` in pixels (default Cauchy at half the threshold, as PoseLib's
            ``estimate_absolute_pose`` sets its bundle's scale), after the RANSAC core; the
            refined pose replaces the plain least-squares fit where its robust cost
            sum_i w_i rho(r_i^2) over all points is not larger (a refinement that moves a
            few boundary points past the threshold is still kept when it fits better);
            ``ransac_report.refined`` says which problems got it, and ``inliers`` are those
            of the returned pose.
        weights, quality: (..., N) optional point weights (0 = ignored) / PROSAC quality.

    Returns:
        ``absolute_pose.AbsolutePoseEstimate``: rotor, translation, reprojection_rmse over the
        inliers (px), success, status (TOO_FEW_INLIERS: support below ``min_inliers`` or not
        significant against chance; INSUFFICIENT_WEIGHT: fewer than 3 valid points),
        num_iterations (hypotheses drawn), weights (input weight on inliers, else 0), inliers,
        num_inliers. DEGENERATE where the inliers hold fewer than 4 distinct world points
        (three correspondences repeated: the P3P ambiguity). Failed problems hold the
        identity and a zero translation. World points far from unit scale are solved as
        X / k (k a power of two) and the translation scaled back.
    """
    opts = _check_options(options)
    # shapes, dtypes and quality checked here; the weights' values and the points'
    # finiteness by the kernel's input pass (native) or below (reference)
    u, X, wu, extra, batch = correspondences(
        points2d, points3d, names=("points2d", "points3d"), dims=(2, 3), weights=weights,
        per_point={"quality": quality}, min_points=3, what="absolute pose", finite=False,
        check_weight_values=False,
    )
    q = extra.get("quality")
    nat = native_for(u, X, wu, q)
    params = param_block(camera) if nat is not None else None
    tau = AbsolutePoseEstimator.default_threshold if opts.threshold is None else opts.threshold
    loss_scale = check_loss(loss, PNP_FINAL_SCALE_RATIO * tau if loss_scale is None else loss_scale)
    if params is not None and not (opts.sampler == "prosac" and q is None and wu is None):
        # the whole call in one kernel call (samples identical to the reference's)
        return native_ransac_call(
            nat, params, u, X, wu, q if q is not None else wu, batch, opts, refine=refine,
            loss=loss, loss_scale=float(loss_scale),
            threshold=tau,
            min_inliers=(AbsolutePoseEstimator.sample_size + MIN_INLIERS_BEYOND_SAMPLE
                         if opts.min_inliers is None else opts.min_inliers),
            lo_max_iterations=_POSE_LO_ITERATIONS, max_iterations=_POSE_MAX_ITERATIONS,
            scale_bounds=POSE_SCALE_BOUNDS)
    if wu is not None:
        check_weights(wu)
    check_finite(u, "points2d")
    check_finite(X, "points3d")
    xp = namespace(u, X)
    w = wu if wu is not None else xp.ones(batch + (int(u.shape[-2]),), dtype=u.dtype,
                                          device=_device(u))
    k = scale_factors(X, bounds=POSE_SCALE_BOUNDS)  # pixels are invariant to X -> X / k, t -> t / k (k a power of 2)
    if k is not None:
        X = X / k[..., None, None]
    # the core returns the best RANSAC / LO fit; the final robust refinement is run after
    # it (below) and accepted on the robust cost, not on the inlier count
    est = AbsolutePoseEstimator(camera, refine=False, loss=loss, loss_scale=loss_scale)
    y = est.camera.unproject(u)
    res = ransac(est, (u, y, X), opts, weights=wu, quality=q)
    refined = xp.zeros(batch, dtype=xp.bool, device=_device(u))
    if refine and res.model is not None:
        res, refined = _final_refinement(est, res, u, y, X, w, float(tau), loss, float(loss_scale))
    # distinct support: three distinct correspondences repeated any number of times are
    # fitted exactly by up to four poses (the P3P ambiguity), whatever the inlier count
    wf = w * xp.astype(res.inliers, u.dtype)
    few = distinct_points(X, wf) < 4
    st = xp.where(res.success & few, xp.full_like(res.status, int(Status.DEGENERATE)), res.status)
    res = dataclasses.replace(res, status=st, success=st == int(Status.OK), refined=refined)
    ok = res.success
    if res.model is None:
        model = xp.concat([_identity_like(u, batch), xp.zeros(batch + (3,), dtype=u.dtype,
                          device=_device(u))], axis=-1)
    else:
        model = res.model
    comps = xp.where(ok[..., None], model[..., :4], _identity_like(u, batch))
    comps = comps * xp.where(comps[..., :1] < 0, -1.0, 1.0)
    t = xp.where(ok[..., None], model[..., 4:7], 0.0)
    xc = K.rotor_apply(comps[..., None, :], X) + t[..., None, :]
    xc = xp.where(xp.isfinite(xc), xc, 1.0)
    r = xp.linalg.vector_norm(est.camera.project(xc) - u, axis=-1)
    r = xp.where(xp.isfinite(r), r, 0.0)
    rmse = xp.sqrt(xp.sum(xp.where(res.inliers, r * r, 0.0), axis=-1)
                   / xp.where(res.num_inliers > 0, xp.astype(res.num_inliers, u.dtype), 1.0))
    # no inliers: the rms over every valid point instead (finite, never inf or NaN)
    act = w > 0
    na = xp.sum(xp.astype(act, u.dtype), axis=-1)
    rms_all = xp.sqrt(xp.sum(xp.where(act, r * r, 0.0), axis=-1) / xp.where(na > 0, na, 1.0))
    rmse = xp.where(res.num_inliers > 0, rmse, rms_all)
    return AbsolutePoseEstimate(
        rotor=Rotor(comps),
        translation=t if k is None else t * k[..., None],
        reprojection_rmse=rmse,
        success=ok,
        status=res.status,
        num_iterations=res.num_iterations,
        weights=wf,
        inliers=res.inliers,
        num_inliers=res.num_inliers,
        ransac_report=_report_like(res.report, wf),
    )


class MotorEstimator:
    """Motors (tgt_from_src) from mixed points, lines and planes, or point-to-plane pairs.

    ``data = (src (A, N, 6), dst (A, N, 6))``: the correspondences of each kind of
    ``kinds`` in one contiguous segment of ``counts`` rows, in the layouts of
    :func:`gavision.estimate_motor` (points (3), Plücker lines (d, m) (6), planes
    (n, d) (4), point-to-plane: point (3) -> plane (4)), zero-padded to 6 columns.
    Models are (..., 7) = (rotor (4), translation (3)). A residual is |r_k| of the
    correspondence's geometric cost (:mod:`gavision.motor_estimation`), the same
    threshold for every kind. The formulas are the entry point's (imports flow downward):

    * ``hypotheses(sample) -> (rotors (B, 4), translations (B, 3))`` on a minimal-sample
      mapping kind -> (src (B, s, dA), dst (B, s, dB), weights (B, s)), weight 0 where a
      sample member is of another kind;
    * ``sq_residuals(kind, src, dst, rotors, translations) -> (..., M, n)``: squared
      residuals of src / dst (..., 1, n, d) under models (..., M, 4), (..., M, 3);
    * ``refit(sets, rotors, translations) -> (rotors, translations)``: the weighted
      least-squares refinement from the given motors, sets as ``sample``.

    Re-pairing for the chance test pairs datum i with the dst row of datum j read in the
    layout of i's kind (the cpp/include/gavision/motor_ransac.h estimator does the same).
    """

    max_candidates = 1
    default_threshold = None
    DIMS = {"points": (3, 3), "lines": (6, 6), "planes": (4, 4), "point_to_plane": (3, 4)}

    def __init__(self, kinds: tuple, counts: tuple, sample_size: int, hypotheses: Any,
                 sq_residuals: Any, refit: Any):
        self.sample_size = int(sample_size)
        self.hypotheses, self.sq_residuals, self.refit_fn = hypotheses, sq_residuals, refit
        self.segments, lo = [], 0
        for kind, n in zip(kinds, counts):
            self.segments.append((kind, lo, lo + int(n)) + self.DIMS[kind])
            lo += int(n)

    def solve(self, data: tuple[Array, ...], idx: Array) -> tuple[Array, Array]:
        src, dst = data
        xp = namespace(src, dst)
        a, h, s = (int(v) for v in idx.shape)
        s3, d3 = _gather(src, idx), _gather(dst, idx)
        sample = {}
        for kind, lo, hi, da, db in self.segments:
            inside = xp.astype((idx >= lo) & (idx < hi), src.dtype)
            sample[kind] = (xp.reshape(s3[..., :da], (a * h, s, da)), xp.reshape(d3[..., :db], (a * h, s, db)),
                            xp.reshape(inside, (a * h, s)))
        r, t = self.hypotheses(sample)
        model = xp.reshape(xp.concat([r, t], axis=-1), (a, h, 1, 7))
        return model, xp.all(xp.isfinite(model), axis=-1)

    def squared_residuals(self, data: tuple[Array, ...], models: Array) -> Array:
        src, dst = data
        xp = namespace(src, models)
        parts = [self.sq_residuals(kind, src[:, None, lo:hi, :da], dst[:, None, lo:hi, :db],
                                   models[..., :4], models[..., 4:])
                 for kind, lo, hi, da, db in self.segments]
        return parts[0] if len(parts) == 1 else xp.concat(parts, axis=-1)

    def residuals(self, data: tuple[Array, ...], models: Array) -> Array:
        return namespace(models).sqrt(self.squared_residuals(data, models))

    def refit(self, data: tuple[Array, ...], w: Array, model: Array) -> Array:
        src, dst = data
        xp = namespace(src, model)
        sets = {kind: (src[:, lo:hi, :da], dst[:, lo:hi, :db], w[:, lo:hi])
                for kind, lo, hi, da, db in self.segments}
        r, t = self.refit_fn(sets, model[..., :4], model[..., 4:])
        return xp.concat([r, t], axis=-1)

    def break_correspondences(self, data: tuple[Array, ...], perm: Array) -> tuple[Array, ...]:
        return (data[0], _take_points(data[1], perm))
