"""Absolute camera pose (PnP) from 2D-3D correspondences: estimate and refine, batched.

Model (cam_from_world, pixels):

    u_i ~= pi(R X_i R~ + t),    pi = Camera.project (pinhole + OpenCV distortion),

with R a rotor (components (s, b23, b31, b12)), t in world units, u_i in pixels.

:func:`estimate_absolute_pose` initialises with the minimal P3P solver on every triplet
(N <= 6) or on two spread triplets (N > 6), keeping the candidate with the lowest angular
cost on up to 16 evenly spread points (:mod:`gavision.solvers.pnp`), optionally polishes
with the Lu-Hager-Mjolsness orthogonal iteration, and refines with :func:`refine_absolute_pose`:
Levenberg-Marquardt on the pixel reprojection error, the rotor updated in its tangent
space R <- exp(-dB/2) R with dB = I omega (a left rotation by the vector omega), robust
losses by IRLS weights (:mod:`gavision.losses`), damping and convergence per problem.

Speed (batched, numpy or torch): the refinement works on component-major arrays
(B, 3, N); one rotation matmul and about twenty element-wise passes give the residuals
and the (B, 6, 2N) Jacobian, whose normal equations are two batched matmuls; each trial
pose is evaluated together with its normal equations, so an accepted step costs one
evaluation; a problem stops as soon as the Gauss-Newton model predicts no relative
decrease above the tolerance (no trial evaluated then) and converged problems leave the
working set. The mirror check costs no second P3P solve (the mirror solutions follow from
the same depths).

Honesty (per problem, never an exception): ``success`` is ``status == Status.OK`` and
every failed problem still holds finite numbers.

* N = 3: P3P has up to four exact
  solutions that all reproject perfectly, so three points cannot choose between them.
  ``success`` is True only when exactly one candidate has positive depths; otherwise
  ``status = DEGENERATE`` (ambiguous) and the rotor/translation are the candidate with
  the smallest rotation angle among the valid ones (an arbitrary but reproducible pick).
  Noisy pixels can leave no exact solution (two roots merge and turn complex); then the
  status is DEGENERATE with the relaxed solver's approximate pose, or BEHIND_CAMERA when
  no candidate has positive depths at all.
  No refinement is run (the solution is exact). A zero weight: ``INSUFFICIENT_WEIGHT``.
* N >= 4 needs at least four non-zero weights (``INSUFFICIENT_WEIGHT`` otherwise).
* Collinear world points (weighted covariance of rank <= 1): ``DEGENERATE``.
* No P3P candidate with positive depths in any triplet, the mirror image -X of the world
  points explaining the pixels far better than X (a camera that sees the scene behind
  it: pixels cannot tell a point from its mirror through the camera centre), or more than
  half of the (weighted) points behind the camera at the final pose: ``BEHIND_CAMERA``.
  For a planar scene X and -X are congruent, so a plane entirely behind the camera is
  indistinguishable from one in front and is reported as the latter.
* Refinement that did not meet its tolerances within ``max_iterations``: ``NO_CONVERGENCE``.
* Non-finite numbers anywhere in the result: ``NON_FINITE``.
"""

from __future__ import annotations

import dataclasses
import itertools
from typing import Any

import array_api_compat
import numpy as np

from ._backend import as_floats, check_finite, eps
from .camera import Camera, as_camera, param_block
from .errors import GavisionError, NotUnitError, OptionError, ShapeError
from .losses import check_loss
from .metrics import noise_ratio
from .optim.lm_pose import finish_pose, lm_pose, pose_covariance, project_batch, refine_pose
from .kernels.dispatch import native_for
from .optim.native_pose import (LOSS_CODES, native_estimate_pose, native_ransac1, native_refine_pose,
                                raise_input_flags)
from .optim import compiled, implicit
from .pnpl import estimate_absolute_pose_pnpl
from .pose import Pose
from .results import AbsolutePoseEstimate
from .robust.estimators import ransac1_args, robust_estimate_absolute_pose
from .robust.options import as_ransac_options
from .rotor import Rotor
from .solvers.p3p import _ns, _p3p_kernel
from .solvers.pnp import orthogonal_iteration, p3p_hypotheses
from .status import Status
from .kernels.tuning import POSE_SCALE_BOUNDS
from .validation import (
    check_bool,
    check_weights,
    check_choice,
    check_int,
    check_noise,
    check_tolerance,
    correspondences,
    distinct_points,
    follow_torch,
    scale_factors,
    status_codes,
)

Array = Any

__all__ = ["AbsolutePoseEstimate", "estimate_absolute_pose", "refine_absolute_pose", "METHODS"]

METHODS = ("auto", "p3p", "oi")

_F64 = np.dtype(np.float64)


# --------------------------------------------------------------------------------------------
# input handling
# --------------------------------------------------------------------------------------------
def _prepare(points2d: Any, points3d: Any, weights: Any) -> tuple[Array, Array, Array, tuple]:
    """Shapes and dtypes checked; the weights' values and the points' finiteness are left to
    the native kernel's input pass or to :func:`_reference_inputs` (``w`` None when not given)."""
    if (weights is None and type(points2d) is np.ndarray and type(points3d) is np.ndarray
            and points2d.dtype == _F64 and points3d.dtype == _F64 and points2d.ndim == 2
            and points3d.ndim == 2 and points2d.shape[1] == 2 and points3d.shape[1] == 3
            and points2d.shape[0] == points3d.shape[0] >= 3):
        # one float64 numpy problem, already what correspondences() would return: O(1)
        return points2d, points3d, None, ()
    u, X, w, _, batch = correspondences(
        points2d, points3d, names=("points2d", "points3d"), dims=(2, 3), weights=weights,
        min_points=3, what="absolute pose", finite=False, check_weight_values=False,
    )
    return u, X, w, batch


def _reference_inputs(u: Array, X: Array, w: Array | None, batch: tuple) -> Array:
    """The reference path's remaining input checks: the weights' values, finite points,
    unit default weights."""
    if w is not None:
        check_weights(w)
    check_finite(u, "points2d")
    check_finite(X, "points3d")
    if w is None:
        w = _ns(u).ones(batch + (int(u.shape[-2]),), dtype=u.dtype, device=_device(u))
    return w


def _device(x: Array) -> Any:
    return array_api_compat.device(x)


def _collinear(X: Array, w: Array) -> Array:
    """True where the weighted world points span at most a line (covariance rank <= 1)."""
    xp = _ns(X)
    ws = xp.sum(w, axis=-1)
    c = xp.sum(w[..., None] * X, axis=-2) / xp.where(ws > 0, ws, 1.0)[..., None]
    d = X - c[..., None, :]
    C = xp.matmul(xp.matrix_transpose(w[..., None] * d), d)
    lam = xp.linalg.eigvalsh(C)
    tol = 1e-12 if eps(X) < 1e-10 else 1e-6
    return lam[..., 1] <= tol * xp.abs(lam[..., 2])


def _degenerate(X: Array, w: Array) -> Array:
    """Collinear (or coincident) world points, or fewer than 4 distinct ones."""
    return _collinear(X, w) | (distinct_points(X, w) < 4)


def _unscale(est: AbsolutePoseEstimate, k: Array | None) -> AbsolutePoseEstimate:
    """Translation back in world units after solving with X / k (k a power of two)."""
    if k is None:
        return est
    return dataclasses.replace(est, translation=est.translation * k[..., None])


def _with_noise(est: AbsolutePoseEstimate, noise: Any) -> AbsolutePoseEstimate:
    if noise is None:
        return est
    rm = est.reprojection_rmse
    sig = check_noise(noise, rm if not isinstance(rm, np.generic) else np.asarray(rm),
                      tuple(getattr(rm, "shape", ())))
    rm_f = _ns(rm).where(_ns(rm).isfinite(rm), rm, 0.0) if hasattr(rm, "shape") else rm
    return dataclasses.replace(est, noise_ratio=noise_ratio(rm_f, est.num_inliers, sig, 2, 6))


def _with_covariance(est: AbsolutePoseEstimate, camera: Any, u: Array, X: Array,
                     k: Array | None = None) -> AbsolutePoseEstimate:
    """``covariance`` by the array-API formula (:func:`gavision.optim.lm_pose.pose_covariance`)
    at the estimate's pose and final weights: the reference path's (and the RANSAC and
    autograd paths') covariance; the native calls return the kernel's. ``X`` is the world
    divided by ``k`` (None: 1) as it was solved; the covariance comes back in world units
    (translation rows and columns times k), as the kernel's."""
    t = est.translation if k is None else est.translation / k[..., None]
    cov = pose_covariance(as_camera(camera), u, X, est.weights, est.rotor.components, t,
                          est.success)
    if k is not None:
        xp = _ns(cov)
        one = xp.ones_like(k)
        s = xp.stack([one, one, one, k, k, k], axis=-1)
        cov = cov * s[..., :, None] * s[..., None, :]
    return dataclasses.replace(est, covariance=cov)


def _covariance_if(est: AbsolutePoseEstimate, wanted: bool, camera: Any, points2d: Any,
                   points3d: Any) -> AbsolutePoseEstimate:
    """:func:`_with_covariance` on the checked points when ``wanted`` (the paths that do
    not get the covariance from the native call: RANSAC, autograd, torch.compile)."""
    if not wanted:
        return est
    u, X, _, _ = _prepare(points2d, points3d, None)
    return _with_covariance(est, camera, u, X)


# --------------------------------------------------------------------------------------------
# the one-problem native call: options parsed once per distinct set, outputs in one block
# --------------------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class _EstimateOptions:
    """The checked options of an :func:`estimate_absolute_pose` call, built once per
    distinct option set (:func:`_estimate_options`). ``native``: the call is the one
    native call for every N (method "p3p", or "auto" with ``refine``); ``args``: the
    option arguments of ``pnp_estimate1`` after the camera block."""

    method: str
    refine: bool
    loss: str
    loss_scale: float
    max_iterations: int
    covariance: bool
    native: bool
    args: tuple


_OPTIONS: dict = {}  # (values and their types) -> _EstimateOptions (bounded)
_OPTIONS_MAX = 256


def _estimate_options(method: Any, refine: Any, loss: Any, loss_scale: Any, max_iterations: Any,
                      return_covariance: Any) -> _EstimateOptions:
    """The options of :func:`estimate_absolute_pose` checked (typed errors naming the
    option) and converted once; later calls with the same values of the same types get
    the cached object (the types are part of the key: ``True`` and ``1`` hash alike)."""
    return _cached(_OPTIONS, (method, refine, loss, loss_scale, max_iterations, return_covariance),
                   lambda: _build_estimate_options(method, refine, loss, loss_scale, max_iterations,
                                                   return_covariance))


def _cached(cache: dict, values: tuple, build: Any) -> Any:
    """``cache[values and their types]``, built by ``build()`` (which checks and raises the
    typed errors) on a miss; the types are part of the key (``True`` and ``1`` hash
    alike); unhashable values are built every time (and rejected by ``build``); the cache
    is cleared when it holds ``_OPTIONS_MAX`` entries."""
    key = values + tuple(map(type, values))
    try:
        o = cache.get(key)
    except TypeError:  # an unhashable option: checked (and rejected) by build
        return build()
    if o is None:
        o = build()
        if len(cache) >= _OPTIONS_MAX:
            cache.clear()
        cache[key] = o
    return o


def _build_estimate_options(method: Any, refine: Any, loss: Any, loss_scale: Any,
                            max_iterations: Any, return_covariance: Any) -> _EstimateOptions:
    check_choice("method", method, METHODS)
    check_bool("refine", refine)
    check_bool("return_covariance", return_covariance)
    scale = check_loss(loss, loss_scale)
    its = check_int("max_iterations", max_iterations, 1)
    refine, cov = bool(refine), bool(return_covariance)
    o = _EstimateOptions(
        method=method, refine=refine, loss=loss, loss_scale=scale, max_iterations=its,
        covariance=cov, native=method == "p3p" or (method == "auto" and refine),
        args=(refine, LOSS_CODES[loss], scale, its, float(POSE_SCALE_BOUNDS[0]),
              float(POSE_SCALE_BOUNDS[1]), float(_RETRY_PX), int(_RETRY_POINTS)))
    return o


_ND = np.ndarray
_EMPTY = np.empty
_NEW = object.__new__
_BOOL = np.dtype(bool)
# numpy scalars of the int fields, shared (immutable): status codes, small counts
_STATUS = tuple(np.int64(k) for k in range(64))
_SUCCESS = (np.True_,) + (np.False_,) * 63
_COUNTS = tuple(np.int64(k) for k in range(1025))
_ZERO = np.float64(0.0)


def _count(k: int) -> np.int64:
    return _COUNTS[k] if k < 1025 else np.int64(k)


def _camera_block(camera: Any) -> np.ndarray | None:
    """The camera's native parameter block where it is a :class:`Camera` or a numpy 3x3 K
    that :func:`param_block` accepts, else None (the general path then converts, checks
    and raises in its own order)."""
    if isinstance(camera, Camera):
        return camera._param_block
    if type(camera) is _ND:
        try:
            return param_block(camera)
        except GavisionError:
            return None
    return None


def _single(u: Any, X: Any, params: np.ndarray, o: _EstimateOptions) -> AbsolutePoseEstimate | None:
    """One unweighted numpy (N, 2) / (N, 3) problem of :func:`estimate_absolute_pose` by one
    native call (``pnp_estimate1``), or None when the points do not have exactly that
    structure (C-contiguous float32 / float64 of one dtype, N >= 3): the general path then
    converts or raises.

    O(1) in Python: the binding checks the structure in C++ and writes every float field
    into one preallocated float64 block (rotor, translation, rmse, weights, covariance)
    and the inlier mask into a preallocated bool array, whose views become the result's
    fields; the int fields are shared numpy scalars; the result is filled through its
    ``__dict__`` (no generated ``__init__``, no validation of kernel output)."""
    nat = native_for(u) if u.ndim == 2 else None
    if nat is None:
        return None
    return _block_call(nat.pnp_estimate1, u.shape[0], o.covariance, u, X, None, params, *o.args)


def _ransac_single(u: Any, X: Any, camera: Any, ransac: Any,
                   refine: bool) -> AbsolutePoseEstimate | None:
    """``robust_estimate_absolute_pose(u, X, camera, ransac, refine)`` for one unweighted
    numpy float64 (N, 2) / (N, 3) problem with a :class:`Camera` / numpy 3x3 K and a
    :class:`RansacOptions` of the uniform sampler, by one native call
    (``native_pose.native_ransac1``: options parsed once per options object, the fields
    views of three preallocated blocks); None for any other structure (the general path
    then converts, checks and raises in its own order). Same fields, types, dtypes and
    values as the general path (tests/test_native_ransac_single.py)."""
    nat = native_for(u) if u.ndim == 2 else None
    if nat is None:
        return None
    args = ransac1_args(ransac, refine)
    if args is None:
        return None
    params = _camera_block(camera)
    if params is None:
        return None
    return native_ransac1(nat, params, u, X, args)


def _block_call(call: Any, n: int, covariance: bool, *args: Any) -> AbsolutePoseEstimate | None:
    """The result of a one-problem native call of the float64-block form (``pnp_estimate1``,
    ``pnp_refine1``): allocates the block ``out`` (8 + n numbers, + 36 with ``covariance``)
    and the inlier mask, calls ``call(*args, out, inl, covariance)`` and builds the result
    from them (:func:`_result_from_block`); None where the binding returns None (the
    arguments do not have its structure); raises what the input flags say."""
    out = _EMPTY(8 + n + 36 if covariance else 8 + n)
    inl = _EMPTY(n, _BOOL)
    r = call(*args, out, inl, covariance)
    if r is None:
        return None
    st, its, ninl, flags = r
    if flags:
        raise_input_flags(flags)
    return _result_from_block(out, inl, n, st, its, ninl, covariance)


def _result_from_block(out: np.ndarray, inl: np.ndarray, n: int, st: int, its: int, ninl: int,
                       covariance: bool) -> AbsolutePoseEstimate:
    """The result of a one-problem native call (``pnp_estimate1``, ``pnp_refine1``,
    ``pnp_multi_start1``) from its float64 block ``out`` (rotor (4), translation (3),
    rmse, weights (n)[, covariance (36)]) and inlier mask: views of the block, shared numpy
    scalars for the int fields, filled through ``__dict__`` (no validation of kernel
    output: the rotor is unit by construction)."""
    rot = _NEW(Rotor)
    rot.__dict__["components"] = out[:4]  # unit by construction (the kernel normalises)
    est = _NEW(AbsolutePoseEstimate)
    d = est.__dict__
    d["rotor"] = rot
    d["translation"] = out[4:7]
    d["reprojection_rmse"] = out[7]
    d["success"] = _SUCCESS[st]
    d["status"] = _STATUS[st]
    d["num_iterations"] = _count(its)
    d["weights"] = out[8:8 + n]
    d["inliers"] = inl
    d["num_inliers"] = _count(ninl)
    d["ransac_report"] = None
    d["noise_ratio"] = _ZERO
    d["covariance"] = out[8 + n:].reshape(6, 6) if covariance else None  # zeros if failed
    return est


_RETRY_PX = 8.0  # a refined pose with a larger pixel rmse gets a second, wider hypothesis search
# (8 px, OpenCV's default RANSAC threshold: ordinary pixel noise never pays for the search)
_RETRY_POINTS = 8  # that search: every triplet of this many spread points (56 triplets)


def _wider_search(cam: Any, u: Array, X: Array, w: Array, est: AbsolutePoseEstimate,
                  loss: str, loss_scale: float, max_iterations: int) -> AbsolutePoseEstimate:
    """Post-solve verification of the refined poses: a second opinion where the pixel rmse
    is above ``_RETRY_PX``.

    The initial P3P candidates are scored by an angular cost that charges every point
    behind the camera, so a scene with some points behind the camera can start LM in the
    wrong basin (a confident local minimum of 165 px next to an exact pose). Those problems
    are re-seeded from every triplet of 8 spread points, scored on the pixel error itself,
    refined again, and the new pose is kept only where its rmse is below half the old
    one (a different minimum, not a rounding-level change)."""
    xp = _ns(u, X)
    rm = est.reprojection_rmse
    bad = est.success & (rm > _RETRY_PX)
    if not bool(xp.any(bad)):
        return est
    batch = tuple(bad.shape)
    n = int(X.shape[-2])
    B = int(np.prod(batch)) if batch else 1
    fl = lambda a, tail: xp.reshape(a, (B,) + tail)  # noqa: E731
    idx = xp.nonzero(fl(bad, ()))[0]
    pick = lambda a, tail: xp.take(fl(a, tail), idx, axis=0)  # noqa: E731
    ub, Xb, wb = pick(u, (n, 2)), pick(X, (n, 3)), pick(w, (n,))
    yb = cam.unproject(ub)  # bearings of the retried problems only
    F = int(idx.shape[0])
    pts = range(n) if n <= _RETRY_POINTS else sorted(
        {int(round(k * (n - 1) / (_RETRY_POINTS - 1))) for k in range(_RETRY_POINTS)})
    combos = list(itertools.combinations(pts, 3))
    T = len(combos)
    ci = xp.asarray([i for c in combos for i in c], device=_device(u))
    Y = xp.reshape(xp.take(yb, ci, axis=-2), (F, T, 3, 3))
    P = xp.reshape(xp.take(Xb, ci, axis=-2), (F, T, 3, 3))
    usable = xp.all(xp.reshape(xp.take(wb > 0, ci, axis=-1), (F, T, 3)), axis=-1)
    rot, tr, val = _p3p_kernel(Y, P, relaxed=True)
    C = 4 * T
    rot = xp.reshape(rot, (F, C, 4))
    tr = xp.reshape(tr, (F, C, 3))
    val = xp.reshape(val & usable[..., None], (F, C))
    # invalid candidates hold NaN: evaluate the identity instead (their cost is discarded)
    fin = xp.all(xp.isfinite(rot), axis=-1, keepdims=True) & xp.all(xp.isfinite(tr), axis=-1, keepdims=True)
    ident = xp.asarray([1.0, 0.0, 0.0, 0.0], dtype=u.dtype, device=_device(u))
    rot = xp.where(fin, rot, ident)
    tr = xp.where(fin, tr, 0.0)
    r, _, _ = project_batch(cam, rot, tr, Xb[:, None], ub[:, None], False)  # (F, C, 2, N)
    sq = xp.sum(r * r, axis=-2)
    big = 1e300 if eps(u) < 1e-10 else 1e30  # finite in the dtype
    sq = xp.where(xp.isfinite(sq), xp.minimum(sq, big), big)
    cost = xp.sum(sq * wb[:, None, :], axis=-1)
    cost = xp.where(val, cost, xp.inf)
    best = xp.argmin(cost, axis=-1)
    sel = xp.arange(F, device=_device(u)) * C + best
    R0 = xp.take(xp.reshape(rot, (F * C, 4)), sel, axis=0)
    t0 = xp.take(xp.reshape(tr, (F * C, 3)), sel, axis=0)
    ok0 = xp.any(val, axis=-1)
    R0 = xp.where(ok0[:, None], R0, xp.take(fl(est.rotor.components, (4,)), idx, axis=0))
    t0 = xp.where(ok0[:, None], t0, xp.take(fl(est.translation, (3,)), idx, axis=0))
    R0 = R0 / xp.linalg.vector_norm(R0, axis=-1, keepdims=True)
    R1, t1, its1, conv1 = lm_pose(cam, ub, Xb, wb, R0, t0, ok0, loss=loss, loss_scale=loss_scale,
                                  max_iterations=max_iterations, tolerance=None)
    st1 = xp.where(conv1, int(Status.OK), int(Status.NO_CONVERGENCE))
    st1 = xp.astype(st1, xp.int64)
    e1 = finish_pose(cam, ub, Xb, wb, R1, t1, st1, its1, loss, loss_scale)
    keep = e1.success & (e1.reprojection_rmse < 0.5 * pick(rm, ()))
    if not bool(xp.any(keep)):
        return est
    out = {}
    for f in ("translation", "reprojection_rmse", "success", "status", "num_iterations",
              "weights", "inliers", "num_inliers"):
        old, new = getattr(est, f), getattr(e1, f)
        tail = tuple(new.shape[1:])
        full = xp.asarray(fl(old, tail), copy=True)
        cur = xp.take(full, idx, axis=0)
        kk = xp.reshape(keep, (F,) + (1,) * len(tail))
        full[idx] = xp.where(kk, new, cur)
        out[f] = xp.reshape(full, batch + tail)
    comps = xp.asarray(fl(est.rotor.components, (4,)), copy=True)
    comps[idx] = xp.where(keep[:, None], e1.rotor.components, xp.take(comps, idx, axis=0))
    out["rotor"] = Rotor(xp.reshape(comps, batch + (4,)))
    if batch == () and xp is np:
        out = {k: (v if k in ("rotor", "translation", "weights", "inliers") else v[()])
               for k, v in out.items()}
    return dataclasses.replace(est, **out)


# --------------------------------------------------------------------------------------------
# refinement
# --------------------------------------------------------------------------------------------
def _init_components(init: Any, xp: Any, like: Array, batch: tuple) -> tuple[Array, Array]:
    """(rotor components, translation) from an estimate, a (Rotor, t) pair or (comps, t)."""
    unit = True  # the rotor is a validated Rotor's (finite, unit): no rotor checks
    if isinstance(init, AbsolutePoseEstimate):
        rc, tt = init.rotor.components, init.translation
    elif isinstance(init, Pose):
        rc, tt = init.rotor.components, init.translation
    elif isinstance(init, (tuple, list)) and len(init) == 2:
        rc, tt = init
        unit = isinstance(rc, Rotor)
        rc = rc.components if unit else rc
    else:
        raise OptionError(
            "init: expected an AbsolutePoseEstimate, a Pose or a (rotor, translation) pair, got "
            f"{type(init).__name__}"
        )
    if (unit and type(rc) is np.ndarray and type(tt) is np.ndarray and type(like) is np.ndarray
            and rc.dtype == tt.dtype == like.dtype and rc.shape == batch + (4,)
            and tt.shape == batch + (3,)):
        # numpy components of the problems' dtype and batch (an earlier estimate): only
        # the translation's finiteness is left to check (O(B))
        check_finite(tt, "init translation")
        return rc, tt
    rc, tt = as_floats(("init rotor", "init translation"), rc, tt)
    if tuple(tt.shape) == (3, 1):  # an OpenCV tvec column
        tt = xp.reshape(tt, (3,))
    if rc.shape[-1:] != (4,) or tt.shape[-1:] != (3,):
        raise ShapeError(
            f"init: expected rotor (..., 4) and translation (..., 3), got {tuple(rc.shape)} "
            f"and {tuple(tt.shape)}"
        )
    check_finite(rc, "init rotor")
    check_finite(tt, "init translation")
    nr = _ns(rc).linalg.vector_norm(rc, axis=-1)
    if not bool(_ns(rc).all(nr > 0)):
        raise NotUnitError("init rotor: found a zero rotor (components all 0); expected a unit rotor")
    rc = xp.asarray(rc, dtype=like.dtype, device=_device(like))
    tt = xp.asarray(tt, dtype=like.dtype, device=_device(like))
    try:
        rc = xp.broadcast_to(rc, batch + (4,))
        tt = xp.broadcast_to(tt, batch + (3,))
    except (ValueError, RuntimeError):
        raise ShapeError(
            f"init: batch shape {tuple(rc.shape[:-1])} does not match the points' {batch}"
        ) from None
    return rc, tt


@dataclasses.dataclass(frozen=True)
class _RefineOptions:
    """The checked options of a :func:`refine_absolute_pose` call, built once per distinct
    option set (:func:`_refine_options`); ``args``: the option arguments of
    ``pnp_refine1`` after the camera block."""

    loss: str
    loss_scale: float
    max_iterations: int
    tolerance: float | None
    covariance: bool
    args: tuple


_REFINE_OPTIONS: dict = {}  # (values and their types) -> _RefineOptions (bounded)


def _refine_options(loss: Any, loss_scale: Any, max_iterations: Any, tolerance: Any,
                    return_covariance: Any) -> _RefineOptions:
    """The options of :func:`refine_absolute_pose` checked (typed errors naming the option)
    and converted once; later calls with the same values of the same types get the cached
    object (as :func:`_estimate_options`)."""
    return _cached(_REFINE_OPTIONS, (loss, loss_scale, max_iterations, tolerance, return_covariance),
                   lambda: _build_refine_options(loss, loss_scale, max_iterations, tolerance,
                                                 return_covariance))


def _build_refine_options(loss: Any, loss_scale: Any, max_iterations: Any, tolerance: Any,
                          return_covariance: Any) -> _RefineOptions:
    scale = check_loss(loss, loss_scale)
    its = check_int("max_iterations", max_iterations, 1)
    tol = check_tolerance("tolerance", tolerance)
    check_bool("return_covariance", return_covariance)
    o = _RefineOptions(
        loss=loss, loss_scale=scale, max_iterations=its, tolerance=tol,
        covariance=bool(return_covariance),
        args=(LOSS_CODES[loss], float(scale), int(its), float("nan") if tol is None else float(tol),
              float(POSE_SCALE_BOUNDS[0]), float(POSE_SCALE_BOUNDS[1])))
    return o


def _numpy_init(init: Any) -> tuple[np.ndarray, np.ndarray] | None:
    """(rotor components, translation) of an init that holds plain numpy arrays (an
    estimate, a Pose, a (Rotor or components, translation) pair), else None. O(1): the
    native call checks shapes, dtype and finiteness (and returns None where the general
    path must convert or raise)."""
    if isinstance(init, (AbsolutePoseEstimate, Pose)):
        rc, tt = init.rotor.components, init.translation
    elif isinstance(init, (tuple, list)) and len(init) == 2:
        rc, tt = init
        if isinstance(rc, Rotor):
            rc = rc.components
    else:
        return None
    return (rc, tt) if type(rc) is _ND and type(tt) is _ND else None


def _refine_single(u: Any, X: Any, params: np.ndarray, init: tuple[np.ndarray, np.ndarray],
                   o: _RefineOptions) -> AbsolutePoseEstimate | None:
    """One unweighted numpy float64 (N, 2) / (N, 3) problem of :func:`refine_absolute_pose`
    by one native call (``pnp_refine1``: input pass, rescaling, LM, collinear / distinct
    checks, statuses, covariance), or None when the arguments do not have exactly that
    structure (the general path then converts or raises). O(1) in Python, as
    :func:`_single`."""
    nat = native_for(u) if u.ndim == 2 else None
    if nat is None:
        return None
    return _block_call(nat.pnp_refine1, u.shape[0], o.covariance, u, X, init[0], init[1], params,
                       *o.args)


def refine_absolute_pose(
    points2d: Array,
    points3d: Array,
    camera: Any,
    init: Any,
    *,
    weights: Array | None = None,
    loss: str = "cauchy",
    loss_scale: float = 1.0,
    max_iterations: int = 100,
    tolerance: float | None = None,
    noise: Any = None,
    return_covariance: bool = False,
) -> AbsolutePoseEstimate:
    """Levenberg-Marquardt refinement of cam_from_world poses on the pixel reprojection error.

    Minimises sum_i w_i rho(|pi(R X_i R~ + t) - u_i|^2) over (R, t), with pi the camera's
    projection (distortion included, its analytic Jacobian from ``Camera.project``). Each
    step solves (H + lambda diag H) delta = -g with the IRLS-weighted Gauss-Newton H, g;
    delta = (omega, dt) and the update is R <- exp(-I omega / 2) R (left rotation by
    omega), t <- t + dt. lambda is per problem, Nielsen's update (shrunk by the gain
    ratio on success, grown geometrically on failure), starting at 1e-3 (a smaller start
    saves a fraction of an iteration on easy problems but changes which basin hard ones,
    e.g. pure noise, end in). A problem converges when the model's
    predicted decrease falls below 1e-14 (float32 1e-10) of the cost, an accepted step
    lowers the cost by less than 1e-10 (1e-6) relatively, the step is below
    ``tolerance``, or, in the quadratic regime (gain ratio within 0.25 of 1, damping
    below 1e-3), the decrease extrapolated for the next step, pred^3 / pred_prev^2, is
    below 1e-16 (1e-12) of the cost (then that step's Jacobian is never computed).
    Measured on noisy scenes, the result is within ~1e-9 rad (median; worst ~5e-7 rad
    for planar scenes) of the fully converged optimum.

    Args:
        points2d: (..., N, 2) observed pixels.
        points3d: (..., N, 3) world points.
        camera: :class:`gavision.camera.Camera`, a 3x3 K or a ``pycolmap.Camera``.
        init: an :class:`AbsolutePoseEstimate` or a ``(rotor, translation)`` pair (Rotor or
            components (..., 4), translation (..., 3)), broadcast to the batch.
        weights: (..., N) non-negative per-point weights (default 1).
        loss, loss_scale: robust loss ("l2", "huber", "cauchy") and its scale in pixels.
        max_iterations: LM iteration cap (>= 1).
        tolerance: step tolerance (rad for the rotation, relative for the translation);
            None (default) 1e-8 (float64) / 1e-5 (float32), else a finite number >= 0.
        noise: None or the pixel noise sigma (per coordinate): fills ``noise_ratio``.
        return_covariance: also fill ``covariance`` (..., 6, 6) over (d theta, d t):
            sigma^2 (J^T W J)^-1 at the result, W its final ``weights``, sigma^2 =
            sum W |r|^2 / (2 n - 6) (see :class:`AbsolutePoseEstimate`; natively one more
            pass over the points and a 6 x 6 eigendecomposition per problem, so off by
            default).

    Returns:
        :class:`AbsolutePoseEstimate`; ``status`` NO_CONVERGENCE where the tolerances were
        not met within ``max_iterations``, BEHIND_CAMERA where more than half of the weight
        lies behind the camera at the result, INSUFFICIENT_WEIGHT with fewer than 3 active
        points, DEGENERATE where the weighted world points are collinear or coincident or
        fewer than 4 of them are distinct (the pose is then not unique, however small the
        reprojection error).

    Raises:
        ShapeError / DTypeError / NonFiniteError / OptionError for malformed inputs.
    """
    o = _refine_options(loss, loss_scale, max_iterations, tolerance, return_covariance)
    if weights is None and type(points2d) is _ND and type(points3d) is _ND:
        params = _camera_block(camera)
        rt = None if params is None else _numpy_init(init)
        est = None if rt is None else _refine_single(points2d, points3d, params, rt, o)
        if est is not None:  # one unweighted numpy problem: one native call, O(1) around it
            return est if noise is None else _with_noise(est, noise)
    loss_scale, max_iterations, tolerance = o.loss_scale, o.max_iterations, o.tolerance
    # mixed inputs: a torch init or K with numpy points gives torch results
    points2d, points3d, weights = follow_torch(
        ("points2d", "points3d", "weights"), (points2d, points3d, weights), init, camera)
    if isinstance(camera, Camera) and compiled.compiling(points2d, points3d, weights):
        est = compiled.refine_absolute_pose(  # torch.compile: one node
            points2d, points3d, camera, init, weights, loss, loss_scale, max_iterations,
            tolerance)
        return _covariance_if(est, return_covariance, camera, points2d, points3d)
    if implicit.wants_grad(points2d, points3d, weights, camera):  # implicit-function backward
        est = implicit.refine_pose_with_grad(
            refine_absolute_pose, points2d, points3d, camera, init, weights=weights, loss=loss,
            loss_scale=loss_scale, max_iterations=max_iterations, tolerance=tolerance)
        return _covariance_if(est, return_covariance, camera, points2d, points3d)
    u, X, w, batch = _prepare(points2d, points3d, weights)
    xp = _ns(u, X)
    R, t = _init_components(init, xp, u, batch)
    nat = native_for(u, X, w, R, t)
    params = param_block(camera) if nat is not None else None
    if params is not None:  # the whole call in one native call (optim/native_pose.py)
        est = native_refine_pose(nat, params, u, X, w, R, t, batch, loss=loss,
                                 loss_scale=float(loss_scale), max_iterations=int(max_iterations),
                                 tolerance=tolerance, scale_bounds=POSE_SCALE_BOUNDS,
                                 covariance=return_covariance)
        return _with_noise(est, noise)
    w = _reference_inputs(u, X, w, batch)
    cam = as_camera(camera)
    k = scale_factors(X, bounds=POSE_SCALE_BOUNDS)  # world scale: pixels are invariant to X -> X / k, t -> t / k
    if k is not None:
        X, t = X / k[..., None, None], t / k[..., None]
    est = refine_pose(cam, u, X, w, R, t, loss=loss, loss_scale=loss_scale,
                      max_iterations=max_iterations, tolerance=tolerance)
    est = _unscale(est, k)
    # post-solve verification: a small reprojection error proves nothing when the points
    # cannot fix the pose (every pose on a family fits coincident or collinear points)
    st = est.status
    # DEGENERATE outranks what LM saw (behind the camera, no convergence): the data cannot
    # determine a pose at all; only too few points and non-finite numbers rank higher
    deg = _degenerate(X, w) & (st != int(Status.INSUFFICIENT_WEIGHT)) & (st != int(Status.NON_FINITE))
    if bool(xp.any(deg)):
        st = xp.where(deg, int(Status.DEGENERATE), st)
        st = st if hasattr(st, "dtype") and getattr(st, "ndim", 0) else xp.astype(xp.asarray(st), xp.int64)
        est = dataclasses.replace(est, status=st, success=st == int(Status.OK))
    if return_covariance:
        est = _with_covariance(est, cam, u, X, k)
    return _with_noise(est, noise)


def estimate_absolute_pose(
    points2d: Array,
    points3d: Array,
    camera: Any,
    *,
    method: str = "auto",
    refine: bool = True,
    ransac: Any = None,
    weights: Array | None = None,
    loss: str = "l2",
    loss_scale: float = 1.0,
    max_iterations: int = 100,
    noise: Any = None,
    lines2d: Array | None = None,
    lines3d: Array | None = None,
    return_covariance: bool = False,
) -> AbsolutePoseEstimate:
    """Camera pose (cam_from_world) from N >= 3 pixel / world-point correspondences.

    Solves u_i ~= pi(R X_i R~ + t) for rotor R and translation t, batched over leading
    dimensions, numpy or torch (results in the input's library/device/dtype).

    Pipeline: pixels are unprojected to unit bearings (``Camera.unproject``); then

    * ``method="p3p"``: the minimal P3P solver (Ding et al., CVPR 2023) on three spread
      triplets, the candidate with the lowest angular cost over all points kept;
    * ``method="oi"``: the same initialisation followed by the Lu-Hager-Mjolsness
      orthogonal iteration (object-space error, weighted least-squares rotor per step);
    * ``method="auto"``: for N >= 4 "p3p" when ``refine`` (LM then does the work and the
      OI adds nothing measurable) and "oi" when not.

    N = 3 always runs the exact minimal P3P (whatever ``method``), with the ambiguity rule
    of the module docstring and no refinement.

    and, if ``refine``, Levenberg-Marquardt on the pixel error (see
    :func:`refine_absolute_pose`; here the default loss is least squares, the maximum
    likelihood estimate under Gaussian pixel noise, since without RANSAC all points are
    taken as inliers). Planar scenes need no special handling.

    Args:
        points2d: (..., N, 2) observed (distorted) pixels.
        points3d: (..., N, 3) world points (world units).
        camera: :class:`gavision.camera.Camera`, a 3x3 K (no distortion) or a
            ``pycolmap.Camera``; one camera for the whole batch.
        method: "auto", "p3p" or "oi".
        refine: run LM after the initialisation (ignored for N = 3). Without it the
            initialiser's pose is returned; the orthogonal iteration (at most 20 steps)
            is an initialiser, so its own convergence is not a success criterion.
        ransac: a ``gavision.robust.RansacOptions``: delegate to
            ``gavision.robust.estimators.robust_estimate_absolute_pose(points2d, points3d,
            camera, ransac, refine)`` (``method``, ``loss``, ``loss_scale`` and
            ``max_iterations`` are then the robust module's business; ``weights``, when
            given, is passed on as ``weights=``). One unweighted numpy float64 (N, 2) /
            (N, 3) problem with a ``Camera`` / 3x3 K and the uniform sampler is the same
            call made as one native call (options parsed once per options object), with
            the same result field for field.
        weights: (..., N) non-negative per-point weights (default 1).
        loss, loss_scale: robust loss of the refinement and its scale (pixels).
        max_iterations: LM iteration cap (integer >= 1).
        lines2d, lines3d: PnPL: (..., M, 2, 2) two pixels on each image line and (..., M, 2, 3)
            two world points on each 3D line; when given, the pose is estimated from points
            and lines together by :func:`gavision.pnpl.estimate_absolute_pose_pnpl` (P3P
            hypotheses, reprojection-error scoring of points and lines, object-space
            refinement weighted to pixel units; ``ransac`` and ``weights`` are passed on,
            ``method``, ``refine``, ``loss``, ``max_iterations`` and ``noise`` are not used).
        return_covariance: also fill ``covariance`` (..., 6, 6) over (d theta, d t) at
            the returned pose (see :func:`refine_absolute_pose`; not with ``lines2d``).
        noise: None or the pixel noise sigma (per coordinate): fills ``noise_ratio``,
            the reduced chi-square of the reprojection error. Without RANSAC every point
            is taken as an inlier, so a least-squares pose for pure noise still succeeds;
            a ``noise_ratio`` far above 1 is how to tell.

    Every option is validated on every path (``ransac=`` included).
    A refined pose whose pixel rmse exceeds 8 px gets a second opinion (every triplet
    of 8 spread points, scored on the pixel error, refined again; kept where it halves
    the rmse), so a wrong basin chosen by the angular score is not reported as the
    answer when an exact pose exists.

    Returns:
        :class:`AbsolutePoseEstimate`; failure modes and status codes are listed in the
        module docstring (N = 3 ambiguity: success only for a unique positive-depth
        solution).

    Raises:
        ShapeError: wrong shapes, N < 3, mismatched N, batch shapes that do not broadcast.
        OptionError: unknown method / loss, negative weights. NonFiniteError: NaN/inf input.

    Example:
        >>> import numpy as np
        >>> K = np.array([[800.0, 0, 320], [0, 800.0, 240], [0, 0, 1]])
        >>> X = np.random.default_rng(0).uniform(-1, 1, (8, 3)) + [0, 0, 5]
        >>> u = X[:, :2] / X[:, 2:] * 800 + [320, 240]
        >>> est = estimate_absolute_pose(u, X, K)
        >>> bool(est.success), bool(np.abs(est.translation).max() < 1e-8)
        (True, True)
    """
    o = _estimate_options(method, refine, loss, loss_scale, max_iterations, return_covariance)
    if (o.native and ransac is None and lines2d is None and lines3d is None and weights is None
            and type(points2d) is _ND and type(points3d) is _ND):
        params = _camera_block(camera)
        est = None if params is None else _single(points2d, points3d, params, o)
        if est is not None:  # one unweighted numpy problem: one native call, O(1) around it
            return est if noise is None else _with_noise(est, noise)
    if (ransac is not None and not o.covariance and lines2d is None and lines3d is None
            and weights is None and type(points2d) is _ND and type(points3d) is _ND):
        est = _ransac_single(points2d, points3d, camera, ransac, o.refine)
        if est is not None:  # one unweighted numpy float64 problem, uniform sampler: one native call
            return est if noise is None else _with_noise(est, noise)
    loss_scale, max_iterations = o.loss_scale, o.max_iterations
    # numpy points with a numpy K or a Camera hold no tensor: the mixed-input rule and the
    # gradient test have nothing to do (O(1) either way; this skips their object walks)
    plain = (type(points2d) is np.ndarray and type(points3d) is np.ndarray
             and (weights is None or type(weights) is np.ndarray)
             and (type(camera) is np.ndarray or isinstance(camera, Camera)))
    if not plain:
        points2d, points3d, weights = follow_torch(  # mixed inputs: a torch K gives torch results
            ("points2d", "points3d", "weights"), (points2d, points3d, weights), camera)
    if lines2d is not None or lines3d is not None:  # PnPL (pnpl module)
        return estimate_absolute_pose_pnpl(points2d, points3d, camera, lines2d, lines3d,
                                           ransac=ransac, weights=weights)
    ransac = as_ransac_options(ransac)
    if not plain and implicit.wants_grad(points2d, points3d, weights, camera) and (
            refine or ransac is not None or implicit.num_points(points2d) == 3):  # analytic backward
        est = implicit.pose_with_grad(
            estimate_absolute_pose, refine_absolute_pose, points2d, points3d, camera,
            method=method, refine=refine, ransac=ransac, weights=weights, loss=loss,
            loss_scale=loss_scale, max_iterations=max_iterations)
        return _covariance_if(est, return_covariance, camera, points2d, points3d)
    if ransac is not None:
        if weights is None:
            est = robust_estimate_absolute_pose(points2d, points3d, camera, ransac, refine)
        else:
            est = robust_estimate_absolute_pose(points2d, points3d, camera, ransac, refine,
                                                weights=weights)
        est = _covariance_if(est, return_covariance, camera, points2d, points3d)
        return _with_noise(est, noise)
    u, X, w, batch = _prepare(points2d, points3d, weights)
    n = int(u.shape[-2])
    if n == 3 or method == "p3p" or (method == "auto" and refine):
        # the whole call (input pass, rescaling, P3P + LM, post-solve checks, the wider
        # search) in one native call
        nat = native_for(u, X, w)
        params = param_block(camera) if nat is not None else None
        if params is not None:
            est = native_estimate_pose(
                nat, params, u, X, w, batch, refine=refine and n > 3, loss=loss,
                loss_scale=float(loss_scale), max_iterations=int(max_iterations),
                scale_bounds=POSE_SCALE_BOUNDS, retry_px=_RETRY_PX, retry_points=_RETRY_POINTS,
                covariance=return_covariance)
            return _with_noise(est, noise)
    w = _reference_inputs(u, X, w, batch)
    cam = as_camera(camera)
    # scale-invariant numerics: pixels do not change under X -> X / k, t -> t / k, so a
    # 1e-200 or 1e200 scene is solved as a unit one (k a power of two: exact)
    k = scale_factors(X, bounds=POSE_SCALE_BOUNDS)
    if k is not None:
        X = X / k[..., None, None]
    est = _estimate(u, X, w, batch, cam, method, refine, loss, loss_scale, max_iterations)
    est = _unscale(est, k)
    if return_covariance:
        est = _with_covariance(est, cam, u, X, k)
    return _with_noise(est, noise)


def _estimate(u: Array, X: Array, w: Array, batch: tuple, cam: Any, method: str, refine: bool,
              loss: str, loss_scale: float, max_iterations: int) -> AbsolutePoseEstimate:
    """Body of :func:`estimate_absolute_pose` on checked, scale-normalised arrays."""
    xp = _ns(u, X)
    n = int(u.shape[-2])
    y = cam.unproject(u)
    dev = _device(u)
    zeros_i = xp.zeros(batch, dtype=xp.int64, device=dev)
    active = w > 0
    n_active = xp.sum(xp.astype(active, xp.int64), axis=-1)
    collinear = _collinear(X, w)

    if n == 3:
        rot, tr, val = _p3p_kernel(y, X)
        nval = xp.sum(xp.astype(val, xp.int64), axis=-1)
        # no exact solution (noise can make the real roots complex near a double root): the
        # relaxed solver still tells "noisy but in front" (DEGENERATE) from "behind"
        rot_r, tr_r, val_r = _p3p_kernel(y, X, relaxed=True)
        none = (nval == 0)[..., None, None]
        rot = xp.where(none, rot_r, rot)
        tr = xp.where(none, tr_r, tr)
        anyv = val | ((nval == 0)[..., None] & val_r)
        # reproducible pick among the candidates: the smallest rotation angle
        score = xp.where(anyv, xp.abs(rot[..., 0]), -1.0)
        h = xp.arange(4, device=dev) == xp.argmax(score, axis=-1)[..., None]
        hf = xp.astype(h, u.dtype)[..., None]
        R = xp.sum(hf * rot, axis=-2)
        t = xp.sum(hf * tr, axis=-2)
        status = status_codes(xp, [
            (n_active < 3, Status.INSUFFICIENT_WEIGHT),
            (collinear, Status.DEGENERATE),
            (~xp.any(anyv, axis=-1), Status.BEHIND_CAMERA),
            (nval != 1, Status.DEGENERATE),
        ])
        return finish_pose(cam, u, X, w, R, t, status, zeros_i, "l2", 1.0)

    if method == "auto":
        method = "p3p" if refine else "oi"
    # Hypotheses for the world points and for their mirror image -X at once. Pixels cannot
    # tell a point from its mirror through the camera centre, so if -X explains the data
    # much better than X, the scene lies behind the camera (cheirality violated).
    R, t, valid, cost, valid_m, cost_m = p3p_hypotheses(y, X, w, mirror=True)
    # floor: an angular cost of 1e-10 per unit weight is ~1e-5 rad, far below pixel noise
    floor = (1e-10 if eps(u) < 1e-10 else 1e-5) * xp.sum(w, axis=-1)
    mirrored = valid_m & ((~valid) | ((cost_m < 0.25 * cost) & (cost > floor)))
    its = zeros_i
    if method == "oi":
        R, t, its, _ = orthogonal_iteration(y, X, w, R, max_iterations=20)
    status = status_codes(xp, [
        (n_active < 4, Status.INSUFFICIENT_WEIGHT),
        (collinear | (distinct_points(X, w) < 4), Status.DEGENERATE),
        (~(valid & ~mirrored), Status.BEHIND_CAMERA),
    ])
    if refine:
        ok = status == int(Status.OK)
        R, t, its, conv = lm_pose(
            cam, u, X, w, R, t, ok, loss=loss, loss_scale=float(loss_scale),
            max_iterations=int(max_iterations), tolerance=None,
        )
        status = xp.where(ok & ~conv, int(Status.NO_CONVERGENCE), status)
    else:
        loss, loss_scale = "l2", 1.0
    est = finish_pose(cam, u, X, w, R, t, status, its, loss, float(loss_scale))
    if refine:
        est = _wider_search(cam, u, X, w, est, loss, float(loss_scale), max_iterations)
    return est


compiled.set_forward("refine_absolute_pose", refine_absolute_pose)
