"""Levenberg-Marquardt refinement of camera poses on the pixel reprojection error.

Unvalidated optimiser layer: :func:`refine_pose` (and the LM loop :func:`lm_pose`) take
already converted and checked arrays of one batch shape, so the public
:func:`gavision.refine_absolute_pose` validates once and calls it, and RANSAC's local
optimisation calls it on every LO step without re-validating.

Model (cam_from_world, pixels): r_i = pi(R X_i R~ + t) - u_i, minimised as
sum_i w_i rho(|r_i|^2); step (H + lambda diag H) delta = -g, delta = (omega, dt),
update R <- exp(-I omega / 2) R, t <- t + dt (see :func:`gavision.refine_absolute_pose`
for the convergence rules and tolerances, which live in :mod:`gavision.kernels.tuning`).

Single-problem fast path: a native LM kernel is wired in :func:`refine_pose` through
:func:`gavision.kernels.dispatch.native_for` (one call replacing :func:`lm_pose`).
"""

from __future__ import annotations

from typing import Any

import array_api_compat
import numpy as np

from ..kernels import rotor as K
from .._backend import eps
from ..camera import Camera
from ..kernels.rotvec import rotvec_to_matrix
from ..kernels.tuning import (
    LM_DECREASE_TOL_F32,
    LM_DECREASE_TOL_F64,
    LM_INITIAL_DAMPING,
    LM_STEP_TOL_F32,
    LM_STEP_TOL_F64,
)
from ..losses import robust_cost, robust_weights
from ..results import AbsolutePoseEstimate
from ..rotor import Rotor
from ..status import Status

__all__ = ["finish_pose", "lm_pose", "pose_covariance", "project_batch", "refine_pose"]

Array = Any


def _ns(*arrays: Array) -> Any:
    if all(type(x) is np.ndarray for x in arrays):
        return np
    return array_api_compat.array_namespace(*arrays)


def _device(x: Array) -> Any:
    return array_api_compat.device(x)


def _tracked(x: Array) -> bool:
    """True for a tensor that autograd records (in-place writes would break its graph)."""
    return bool(getattr(x, "requires_grad", False))


def _project(cam: Camera, M: Array, t: Array, Xt: Array, cu: Array, jac: bool, buf: Array | None = None):
    """Pixel residuals of the poses and, with ``jac``, their Jacobian: the one model of the
    refinement, in component-major layout (contiguous rows of N: fast element-wise work,
    and the normal equations become two well-shaped batched matmuls).

    r = pi(R X R~ + t) - u, with ``cu`` = (cx, cy) - u for the pinhole (fused) and -u
    otherwise (see :func:`_offset`). Shapes: M (B, 3, 3) the rotation matrix of R, t (B, 3),
    Xt (B, 3, N) world points by component, cu (B, 2, N). Returns ``(r (B, 2, N), z (B, N), J (B, 6, 2N) or None)``:
    J[:, k, :N] (u rows) and J[:, k, N:] (v rows) = d r / d p_k for p = (omega, dt) and the
    update R <- exp(-I omega / 2) R, t <- t + dt. With x_r = R X R~, d x_cam / d omega =
    -[x_r]x, so the omega part of a row is x_r x (d r / d x_cam).

    ``buf``: optional scratch (>= B, 12, N) for the pinhole Jacobian, reused across the
    evaluations of one refinement (one allocation instead of one per evaluation); the
    returned J is a view of it.
    """
    xp = _ns(Xt)
    xr = xp.matmul(M, Xt)  # (B, 3, N): R X R~
    xc = xr + t[..., None]
    z = xc[..., 2, :]
    B, n = int(Xt.shape[0]), int(Xt.shape[-1])
    if not cam.is_distorted:
        iz = 1.0 / xp.where(z != 0, z, 1.0)
        pn = xc[..., :2, :] * iz[..., None, :]  # normalised coordinates (B, 2, N)
        f = xp.asarray([[cam.fx], [cam.fy]], dtype=Xt.dtype, device=_device(Xt))
        pf = pn * f
        r = pf + cu
        if not jac:
            return r, z, None
        x, y, zr = xr[..., 0, :], xr[..., 1, :], xr[..., 2, :]
        # u row (fa, 0, -p) and v row (0, fb, -q) of d pixel / d x_cam, crossed with x_r;
        # written row by row into one buffer (B, 12, N): (u, v) per parameter
        J = xp.empty((B, 12, n), dtype=Xt.dtype, device=_device(Xt)) if buf is None else buf[:B]
        J[:, 7:9, :] = 0.0
        J[:, 6, :] = fa = cam.fx * iz
        J[:, 9, :] = fb = cam.fy * iz
        J[:, 10:, :] = pq = -(pf * iz[..., None, :])  # (-p, -q)
        p, q = pq[:, 0, :], pq[:, 1, :]  # minus the p, q above
        J[:, 0, :] = p * y
        J[:, 1, :] = q * y - fb * zr
        J[:, 2, :] = fa * zr - p * x
        J[:, 3, :] = -q * x
        J[:, 4, :] = -fa * y
        J[:, 5, :] = fb * x
        return r, z, xp.reshape(J, (B, 6, 2 * n))
    xcp = xp.permute_dims(xc, (0, 2, 1))  # (B, N, 3)
    if jac:
        pix, Jc = cam._project(xcp, xp, True, False)  # (B, N, 2), (B, N, 2, 3)
    else:
        pix = cam._project(xcp, xp, False, False)
    r = xp.permute_dims(pix, (0, 2, 1)) + cu
    if not jac:
        return r, z, None
    xrp = xp.permute_dims(xr, (0, 2, 1))[..., None, :]  # (B, N, 1, 3)
    J = xp.concat([K.cross(xrp, Jc), Jc], axis=-1)  # (B, N, 2, 6)
    return r, z, xp.reshape(xp.permute_dims(J, (0, 3, 2, 1)), (B, 6, 2 * n))


def _offset(cam: Camera, u: Array) -> Array:
    """The constant term ``cu`` (B, 2, N) of :func:`_project` from pixels u (B, N, 2):
    (cx, cy) - u (pinhole) or -u."""
    xp = _ns(u)
    ut = _components(u)
    if cam.is_distorted:
        return -ut
    return xp.asarray([[cam.cx], [cam.cy]], dtype=u.dtype, device=_device(u)) - ut


def _components(X: Array) -> Array:
    """(B, N, k) -> contiguous (B, k, N) (element-wise kernels on strided views are slow)."""
    xp = _ns(X)
    Xt = xp.permute_dims(X, (0, 2, 1))
    if array_api_compat.is_torch_array(Xt):
        return Xt.contiguous()
    return np.ascontiguousarray(Xt) if type(Xt) is np.ndarray else Xt


def project_batch(cam: Camera, R: Array, t: Array, X: Array, u: Array, jac: bool):
    """:func:`_project` for any batch shape (...): R (..., 4), t (..., 3), X (..., N, 3),
    u (..., N, 2) pixels. Returns ``(r (..., 2, N), z (..., N), J (..., 6, 2N) or None)``."""
    xp = _ns(X, u)
    shape = tuple(R.shape[:-1])
    n = int(X.shape[-2])
    B = 1
    for d in shape:
        B *= int(d)
    Xt = _components(xp.reshape(xp.broadcast_to(X, shape + (n, 3)), (B, n, 3)))
    cu = _offset(cam, xp.reshape(xp.broadcast_to(u, shape + (n, 2)), (B, n, 2)))
    r, z, J = _project(cam, K.rotor_to_matrix(xp.reshape(R, (B, 4))), xp.reshape(t, (B, 3)), Xt, cu, jac)
    return (xp.reshape(r, shape + (2, n)), xp.reshape(z, shape + (n,)),
            None if J is None else xp.reshape(J, shape + (6, 2 * n)))


def _normal_equations(r: Array, J: Array, w: Array) -> tuple[Array, Array]:
    """Gauss-Newton H = J^T W J (B, 6, 6) and g = J^T W r (B, 6) from r (B, 2, N),
    J (B, 6, 2N), per-point weights w (B, N) >= 0: J is scaled by sqrt(w), then two batched
    matmuls. J is scratch, so on numpy and on tensors outside autograd the scaling is done
    in place (no second Jacobian-sized array); a tensor that autograd tracks is scaled
    out of place (an in-place write would invalidate the graph)."""
    xp = _ns(r)
    B, n = int(r.shape[0]), int(r.shape[-1])
    sw = xp.sqrt(w)
    J4 = xp.reshape(J, (B, 6, 2, n))
    if _tracked(J4) or _tracked(sw):
        J4 = J4 * sw[..., None, None, :]
    else:
        J4 *= sw[..., None, None, :]
    Jw = xp.reshape(J4, (B, 6, 2 * n))
    H = xp.matmul(Jw, xp.matrix_transpose(Jw))
    g = xp.matmul(Jw, xp.reshape(r * sw[..., None, :], (B, 2 * n, 1)))[..., 0]
    return H, g


def lm_pose(
    cam: Camera,
    u: Array,
    X: Array,
    w_in: Array,
    R: Array,
    t: Array,
    active: Array,
    *,
    loss: str,
    loss_scale: float,
    max_iterations: int,
    tolerance: float | None,
) -> tuple[Array, Array, Array, Array]:
    """Batched LM with Nielsen's damping update; returns (R, t, iterations, converged).

    No validation: ``u`` (..., N, 2), ``X`` (..., N, 3), ``w_in`` (..., N) >= 0, ``R``
    (..., 4) unit rotor components, ``t`` (..., 3), ``active`` (...) bool, all of one
    batch shape, library, device and dtype (the entry points validate once, RANSAC's LO
    calls this on already checked data).

    Each trial pose is evaluated with its Jacobian and normal equations at once, so an
    accepted step needs no second evaluation and the state carried between iterations is
    only (R, t, cost, H, g) per problem. A problem stops when the Gauss-Newton model
    predicts a relative decrease below the tolerance (then the trial is not even
    evaluated), when an accepted step decreases the cost by less than that, or when the
    step is below ``tolerance``. The batch is flattened; once fewer than half of the
    problems still iterate, the converged ones are dropped from the working set (their
    results are stored), so a few slow problems do not make the whole batch pay.
    """
    xp = _ns(u, X)
    e = eps(u)
    f64 = e < 1e-10
    tol = tolerance if tolerance is not None else (LM_STEP_TOL_F64 if f64 else LM_STEP_TOL_F32)
    dec_tol = LM_DECREASE_TOL_F64 if f64 else LM_DECREASE_TOL_F32
    dev = _device(u)
    shape = tuple(R.shape[:-1])
    n = int(X.shape[-2])
    B = 1
    for d in shape:
        B *= int(d)
    eye6 = xp.eye(6, dtype=u.dtype, device=dev)
    X = _components(xp.reshape(X, (B, n, 3)))  # (B, 3, N)
    cu = _offset(cam, xp.reshape(u, (B, n, 2)))  # (B, 2, N)
    w_in = xp.reshape(w_in, (B, n))
    R = xp.reshape(R, (B, 4))
    t = xp.reshape(t, (B, 3))
    l2 = loss == "l2"

    # one Jacobian buffer reused by every evaluation, except under autograd (a reused
    # buffer would overwrite values the backward pass still needs)
    reuse = not cam.is_distorted and not (_tracked(u) or _tracked(X) or _tracked(R) or _tracked(t))
    buf = xp.empty((B, 12, n), dtype=u.dtype, device=dev) if reuse else None

    def evaluate(M: Array, t: Array, X: Array, cu: Array, w_in: Array, jac: bool = True):
        r, _, J = _project(cam, M, t, X, cu, jac, buf)
        sq = r[..., 0, :] * r[..., 0, :] + r[..., 1, :] * r[..., 1, :]
        if l2:
            cost, w = xp.sum(w_in * sq, axis=-1), w_in
        else:
            cost = xp.sum(w_in * robust_cost(sq, loss, loss_scale), axis=-1)
            w = w_in * robust_weights(sq, loss, loss_scale)
        if not jac:
            return cost, None, None
        H, g = _normal_equations(r, J, w)
        return cost, H, g

    # the state carries the rotation matrix (one rotor conversion at the end)
    R = K.rotor_to_matrix(R)  # (B, 3, 3)
    cost, H, g = evaluate(R, t, X, cu, w_in)
    lam = xp.full((B,), LM_INITIAL_DAMPING, dtype=u.dtype, device=dev)
    nu = xp.full((B,), 2.0, dtype=u.dtype, device=dev)
    prev = xp.full((B,), float("inf"), dtype=u.dtype, device=dev)  # last accepted pred
    its = xp.zeros((B,), dtype=xp.int64, device=dev)
    done = ~xp.reshape(active, (B,)) | ~xp.isfinite(cost)
    # outputs for rows dropped from the working set; ix maps working rows to batch rows
    out_R, out_t, out_its, out_done = R, t, its, done
    ix = None
    for it in range(max_iterations):
        if it == 0 and not bool(xp.any(~done)):
            break
        diag = xp.linalg.diagonal(H)
        dscale = xp.max(diag, axis=-1)
        damp = lam[..., None] * diag + (1e-12 * dscale + 1e-300)[..., None]
        delta = -xp.linalg.solve(H + damp[..., None, :] * eye6, g[..., None])[..., 0]
        delta = xp.where(xp.isfinite(delta), delta, 0.0)
        # gain-ratio denominator (Nielsen 1999): the decrease the Gauss-Newton model predicts
        Hd = xp.matmul(H, delta[..., None])[..., 0]
        pred = -xp.sum(delta * (2.0 * g + Hd), axis=-1)
        its = its + xp.astype(~done, its.dtype)
        # nothing left to gain according to the model: converged at the current pose
        flat = (pred <= 1e-4 * dec_tol * cost) & (lam < 1.0)
        done = done | flat | (cost <= 0)
        nb = int(done.shape[0])
        n_left = int(xp.sum(xp.astype(~done, xp.int64)))
        if n_left == 0:
            break
        if n_left * 2 < nb and nb > 8:
            # compact: the trial evaluation (the expensive part) only for the working rows
            if ix is None:
                out_R, out_t, out_its, out_done = (xp.asarray(a, copy=True) for a in (R, t, its, done))
                ix = xp.arange(B, device=dev)
            out_R[ix], out_t[ix], out_its[ix], out_done[ix] = R, t, its, done
            keep = xp.nonzero(~done)[0]
            ix = xp.take(ix, keep, axis=0)
            sel = lambda a: xp.take(a, keep, axis=0)  # noqa: E731
            X, cu, w_in, R, t, cost, H, g, lam, nu, prev, its, done, delta, pred = (
                sel(a) for a in (X, cu, w_in, R, t, cost, H, g, lam, nu, prev, its, done, delta, pred))
        Rn = xp.matmul(rotvec_to_matrix(delta[..., :3]), R)
        tn = t + delta[..., 3:]
        # first step: the trial will be accepted and iterated on, so evaluate it with its
        # normal equations at once; later trials first by cost alone (see below)
        first = it == 0
        costn, Hn, gn = evaluate(Rn, tn, X, cu, w_in, jac=first)
        better = (costn <= cost) & xp.isfinite(costn) & ~done
        rho = (cost - costn) / xp.where(pred > 0, pred, 1.0)
        step_rot = xp.sqrt(xp.sum(delta[..., :3] ** 2, axis=-1))
        step_t = xp.sqrt(xp.sum(delta[..., 3:] ** 2, axis=-1)) / (1.0 + xp.sqrt(xp.sum(t * t, axis=-1)))
        small_step = (step_rot < tol) & (step_t < tol)
        rel_dec = (cost - costn) / xp.where(cost > 0, cost, 1.0)
        conv = (better & (rel_dec < dec_tol)) | small_step | (lam > 1e12)
        # quadratic convergence (the model fits, rho ~ 1, barely damped): the decrease the
        # next step could bring is about pred^3 / prev^2 (errors square each step); far
        # below the tolerance the accepted trial is the answer and its Jacobian is not needed
        ratio = pred / xp.where(prev > 0, prev, 1.0)
        quad = (better & (prev < float("inf")) & (xp.abs(rho - 1.0) < 0.25) & (lam < 1e-3)
                & (pred * ratio * ratio <= 1e-6 * dec_tol * costn))
        conv = conv | quad
        b1 = better[..., None]
        if first:
            H = xp.where(b1[..., None], Hn, H)
            g = xp.where(b1, gn, g)
        else:
            need = better & ~conv
            k = int(xp.sum(xp.astype(need, xp.int64)))
            if 2 * k > int(need.shape[0]):
                _, Hn, gn = evaluate(Rn, tn, X, cu, w_in)
                H = xp.where(need[..., None, None], Hn, H)
                g = xp.where(need[..., None], gn, g)
            elif k > 0:
                idx = xp.nonzero(need)[0]
                pk = lambda a: xp.take(a, idx, axis=0)  # noqa: E731
                _, Hs, gs = evaluate(pk(Rn), pk(tn), pk(X), pk(cu), pk(w_in))
                H, g = xp.asarray(H, copy=True), xp.asarray(g, copy=True)
                H[idx], g[idx] = Hs, gs
        R = xp.where(b1[..., None], Rn, R)
        t = xp.where(b1, tn, t)
        cost = xp.where(better, costn, cost)
        prev = xp.where(better, pred, prev)
        shrink = xp.maximum(1.0 / 3.0, 1.0 - (2.0 * xp.clip(rho, 0.0, 1.0) - 1.0) ** 3)
        lam = xp.where(done, lam, xp.where(better, xp.maximum(lam * shrink, 1e-15), lam * nu))
        nu = xp.where(better | done, 2.0, nu * 2.0)
        done = done | conv
    if ix is not None:
        out_R[ix], out_t[ix], out_its[ix], out_done[ix] = R, t, its, done
        R, t, its, done = out_R, out_t, out_its, out_done
    return (
        xp.reshape(K.matrix_to_rotor(R), shape + (4,)),
        xp.reshape(t, shape + (3,)),
        xp.reshape(its, shape),
        xp.reshape(done, shape),
    )


def finish_pose(
    cam: Camera,
    u: Array,
    X: Array,
    w_in: Array,
    R: Array,
    t: Array,
    status: Array,
    its: Array,
    loss: str,
    loss_scale: float,
) -> AbsolutePoseEstimate:
    """Common tail: cheirality, rmse, weights, finite check, failure clean-up."""
    xp = _ns(u, X)
    r, zc, _ = project_batch(cam, R, t, X, u, False)
    sq = r[..., 0, :] * r[..., 0, :] + r[..., 1, :] * r[..., 1, :]
    active = w_in > 0
    na = xp.sum(xp.astype(active, u.dtype), axis=-1)
    rmse = xp.sqrt(xp.sum(xp.where(active, sq, 0.0), axis=-1) / xp.where(na > 0, na, 1.0))
    wsum = xp.sum(w_in, axis=-1)
    behind = xp.sum(xp.where(zc > 0, 0.0, w_in), axis=-1) > 0.5 * wsum
    ok = status == int(Status.OK)
    status = xp.where(ok & behind, int(Status.BEHIND_CAMERA), status)
    finite = xp.all(xp.isfinite(R), axis=-1) & xp.all(xp.isfinite(t), axis=-1) & xp.isfinite(rmse)
    status = xp.where(finite, status, int(Status.NON_FINITE))
    ident = xp.concat([xp.ones_like(R[..., :1]), xp.zeros_like(R[..., 1:])], axis=-1)
    R = xp.where(finite[..., None], R, ident)
    t = xp.where(finite[..., None], t, 0.0)
    rmse = xp.where(finite, rmse, float("inf"))
    sqf = xp.where(xp.isfinite(sq), sq, 0.0)
    weights = w_in * robust_weights(sqf, loss, loss_scale)
    inliers = weights > 0
    R = xp.where(R[..., :1] < 0, -R, R)
    return AbsolutePoseEstimate(
        rotor=Rotor(R),
        translation=t,
        reprojection_rmse=rmse,
        success=status == int(Status.OK),
        status=status,
        num_iterations=its,
        weights=weights,
        inliers=inliers,
        num_inliers=xp.sum(xp.astype(inliers, xp.int64), axis=-1),
    )




def refine_pose(
    cam: Camera,
    u: Array,
    X: Array,
    w: Array,
    R: Array,
    t: Array,
    *,
    loss: str,
    loss_scale: float,
    max_iterations: int,
    tolerance: float | None = None,
) -> AbsolutePoseEstimate:
    """LM refinement of checked arrays (no validation): the body of
    :func:`gavision.refine_absolute_pose`.

    ``u`` (..., N, 2), ``X`` (..., N, 3), ``w`` (..., N) >= 0, ``R`` (..., 4) rotor
    components (normalised here), ``t`` (..., 3): one batch shape, library, device and
    dtype. Problems with fewer than 3 points of positive weight are not iterated
    (``INSUFFICIENT_WEIGHT``).
    """
    xp = _ns(u, X)
    R = K.normalize(R)
    enough = xp.sum(xp.astype(w > 0, xp.int64), axis=-1) >= 3
    R, t, its, conv = lm_pose(
        cam, u, X, w, R, t, enough, loss=loss, loss_scale=float(loss_scale),
        max_iterations=int(max_iterations), tolerance=tolerance,
    )
    status = xp.where(conv, int(Status.OK), int(Status.NO_CONVERGENCE))
    status = xp.where(enough, status, int(Status.INSUFFICIENT_WEIGHT))
    return finish_pose(cam, u, X, w, R, t, status, its, loss, float(loss_scale))


def pose_covariance(cam: Camera, u: Array, X: Array, w: Array, R: Array, t: Array, ok: Array) -> Array:
    """Covariance (..., 6, 6) of cam_from_world poses over (d theta, d t), the formula of
    :func:`gavision.generalized.absolute_pose_covariance`: sigma^2 (J^T W J)^-1 with J the
    Jacobian of the pixel residuals at (R, t) (rotation perturbed on the left,
    R <- exp(d theta) R, d theta in radians; translation in the units of X), W the final
    per-point weights ``w`` (..., N) (an estimate's ``weights``), sigma^2 =
    sum W |r|^2 / (2 n - 6) over the n points with W > 0. Zeros where ``ok`` is False or
    the covariance is undefined (2 n <= 6, J^T W J not positive definite or with a
    condition number of 1e14 or more). Unvalidated arrays of one batch shape (...)."""
    xp = _ns(u, X)
    shape = tuple(R.shape[:-1])
    n = int(X.shape[-2])
    B = 1
    for d in shape:
        B *= int(d)
    r, _, J = project_batch(cam, R, t, X, u, True)
    r = xp.reshape(r, (B, 2, n))
    wb = xp.reshape(xp.broadcast_to(w, shape + (n,)), (B, n))
    fin_r = xp.isfinite(r[:, 0, :]) & xp.isfinite(r[:, 1, :])
    wb = xp.where(fin_r, wb, 0.0)
    r = xp.where(fin_r[:, None, :], r, 0.0)
    J = xp.reshape(J, (B, 6, 2 * n))
    J = xp.where(xp.isfinite(J), J, 0.0)
    H, _ = _normal_equations(r, J, wb)
    ss = xp.sum(wb * xp.sum(r * r, axis=-2), axis=-1)
    cnt = xp.sum(xp.astype(wb > 0, u.dtype), axis=-1)
    dof = 2.0 * cnt - 6.0
    eye = xp.eye(6, dtype=u.dtype, device=_device(u))
    finite = xp.all(xp.isfinite(xp.reshape(H, (B, 36))), axis=-1)
    lam, V = xp.linalg.eigh(xp.where(finite[:, None, None], H, eye))
    good = (xp.reshape(ok, (B,)) & finite & (dof > 0) & (lam[:, 0] > 0)
            & (lam[:, -1] < 1e14 * lam[:, 0]))
    inv_lam = 1.0 / xp.where(good[:, None], lam, 1.0)
    inv = xp.matmul(V * inv_lam[:, None, :], xp.matrix_transpose(V))
    cov = inv * (ss / xp.where(dof > 0, dof, 1.0))[:, None, None]
    cov = xp.where(good[:, None, None], cov, 0.0)
    return xp.reshape(cov, shape + (6, 6))
