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

from typing import Any

import array_api_compat

from ._backend import as_floats, check_finite, eps
from .camera import as_camera
from .errors import OptionError, ShapeError
from .losses import check_loss
from .optim.lm_pose import finish_pose, lm_pose, refine_pose
from .results import AbsolutePoseEstimate
from .robust.estimators import robust_estimate_absolute_pose
from .rotor import Rotor
from .solvers.p3p import _ns, _p3p_kernel
from .solvers.pnp import orthogonal_iteration, p3p_hypotheses
from .status import Status
from .validation import correspondences, status_codes

Array = Any

__all__ = ["AbsolutePoseEstimate", "estimate_absolute_pose", "refine_absolute_pose", "METHODS"]

METHODS = ("auto", "p3p", "oi")


# --------------------------------------------------------------------------------------------
# input handling
# --------------------------------------------------------------------------------------------
def _prepare(points2d: Any, points3d: Any, weights: Any) -> tuple[Array, Array, Array, tuple]:
    u, X, w, _, batch = correspondences(
        points2d, points3d, names=("points2d", "points3d"), dims=(2, 3), weights=weights,
        min_points=3, what="absolute pose", default_weights=True,
    )
    return u, X, w, batch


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


# --------------------------------------------------------------------------------------------
# refinement
# --------------------------------------------------------------------------------------------
def _init_components(init: Any, xp: Any, like: Array, batch: tuple) -> tuple[Array, Array]:
    """(rotor components, translation) from an estimate, a (Rotor, t) pair or (comps, t)."""
    if isinstance(init, AbsolutePoseEstimate):
        rc, tt = init.rotor.components, init.translation
    elif isinstance(init, (tuple, list)) and len(init) == 2:
        rc, tt = init
        rc = rc.components if isinstance(rc, Rotor) else rc
    else:
        raise OptionError(
            "init: expected an AbsolutePoseEstimate or a (rotor, translation) pair, got "
            f"{type(init).__name__}"
        )
    rc, tt = as_floats(("init rotor", "init translation"), rc, tt)
    if rc.shape[-1:] != (4,) or tt.shape[-1:] != (3,):
        raise ShapeError(
            f"init: expected rotor (..., 4) and translation (..., 3), got {tuple(rc.shape)} "
            f"and {tuple(tt.shape)}"
        )
    check_finite(rc, "init rotor")
    check_finite(tt, "init translation")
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
            default 1e-8 (float64) / 1e-5 (float32).

    Returns:
        :class:`AbsolutePoseEstimate`; ``status`` NO_CONVERGENCE where the tolerances were
        not met within ``max_iterations``, BEHIND_CAMERA where more than half of the weight
        lies behind the camera at the result, INSUFFICIENT_WEIGHT with fewer than 3 active
        points.

    Raises:
        ShapeError / DTypeError / NonFiniteError / OptionError for malformed inputs.
    """
    check_loss(loss, loss_scale)
    if int(max_iterations) < 1:
        raise OptionError(f"max_iterations: expected >= 1, got {max_iterations!r}")
    u, X, w, batch = _prepare(points2d, points3d, weights)
    xp = _ns(u, X)
    cam = as_camera(camera)
    R, t = _init_components(init, xp, u, batch)
    return refine_pose(cam, u, X, w, R, t, loss=loss, loss_scale=float(loss_scale),
                       max_iterations=int(max_iterations), tolerance=tolerance)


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
            given, is passed on as ``weights=``).
        weights: (..., N) non-negative per-point weights (default 1).
        loss, loss_scale: robust loss of the refinement and its scale (pixels).
        max_iterations: LM iteration cap.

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
    if ransac is not None:
        if weights is None:
            return robust_estimate_absolute_pose(points2d, points3d, camera, ransac, refine)
        return robust_estimate_absolute_pose(points2d, points3d, camera, ransac, refine, weights=weights)
    if method not in METHODS:
        raise OptionError(f"method: expected one of {METHODS}, got {method!r}")
    check_loss(loss, loss_scale)
    if int(max_iterations) < 1:
        raise OptionError(f"max_iterations: expected >= 1, got {max_iterations!r}")
    u, X, w, batch = _prepare(points2d, points3d, weights)
    xp = _ns(u, X)
    cam = as_camera(camera)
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
        (collinear, Status.DEGENERATE),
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
    return finish_pose(cam, u, X, w, R, t, status, its, loss, float(loss_scale))
