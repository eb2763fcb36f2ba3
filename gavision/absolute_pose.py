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
import numpy as np

from . import _kernels as K
from ._backend import as_floats, broadcast_batch, check_finite, eps
from .camera import Camera, as_camera
from .errors import OptionError, ShapeError
from .losses import check_loss, robust_cost, robust_weights
from .results import AbsolutePoseEstimate
from .rotor import Rotor
from .solvers.p3p import _ns, _p3p_kernel
from .solvers.pnp import orthogonal_iteration, p3p_hypotheses
from .status import Status

Array = Any

__all__ = ["AbsolutePoseEstimate", "estimate_absolute_pose", "refine_absolute_pose", "METHODS"]

METHODS = ("auto", "p3p", "oi")


# --------------------------------------------------------------------------------------------
# input handling
# --------------------------------------------------------------------------------------------
def _prepare(points2d: Any, points3d: Any, weights: Any) -> tuple[Array, Array, Array, tuple]:
    names = ("points2d", "points3d") + (("weights",) if weights is not None else ())
    arrs = as_floats(names, points2d, points3d, *(() if weights is None else (weights,)))
    u, X = arrs[0], arrs[1]
    if u.ndim < 2 or u.shape[-1] != 2:
        raise ShapeError(f"points2d: expected shape (..., N, 2), got {tuple(u.shape)}")
    if X.ndim < 2 or X.shape[-1] != 3:
        raise ShapeError(f"points3d: expected shape (..., N, 3), got {tuple(X.shape)}")
    if u.shape[-2] != X.shape[-2]:
        raise ShapeError(
            f"points2d, points3d: numbers of points differ ({u.shape[-2]} vs {X.shape[-2]})"
        )
    n = int(u.shape[-2])
    if n < 3:
        raise ShapeError(f"points2d, points3d: absolute pose needs N >= 3 points, got N = {n}")
    check_finite(u, "points2d")
    check_finite(X, "points3d")
    xp = _ns(u, X)
    bshapes = [tuple(u.shape[:-2]), tuple(X.shape[:-2])]
    if weights is not None:
        w = arrs[2]
        if w.ndim < 1 or w.shape[-1] != n:
            raise ShapeError(f"weights: expected shape (..., N) with N = {n}, got {tuple(w.shape)}")
        check_finite(w, "weights")
        if bool(xp.any(w < 0)):
            raise OptionError("weights: must be non-negative")
        bshapes.append(tuple(w.shape[:-1]))
    batch = broadcast_batch(("points2d", "points3d", "weights")[: len(bshapes)], *bshapes)
    u = xp.broadcast_to(u, batch + (n, 2))
    X = xp.broadcast_to(X, batch + (n, 3))
    if weights is None:
        w = xp.ones(batch + (n,), dtype=u.dtype, device=array_api_compat.device(u))
    else:
        w = xp.broadcast_to(w, batch + (n,))
    return u, X, w, batch


def _device(x: Array) -> Any:
    return array_api_compat.device(x)


def _rotor_from_rotvec(w: Array) -> Array:
    """exp(-|w| I n / 2) for rotation vectors w (..., 3): rotor components (..., 4)."""
    xp = _ns(w)
    th2 = xp.sum(w * w, axis=-1)
    th = xp.sqrt(th2)
    small = th < 1e-4
    ths = xp.where(small, 1.0, th)
    c = xp.where(small, 1.0 - th2 / 8.0, xp.cos(0.5 * ths))
    s = xp.where(small, 0.5 - th2 / 48.0, xp.sin(0.5 * ths) / ths)
    return xp.concat([c[..., None], -s[..., None] * w], axis=-1)


def _matrix_from_rotvec(w: Array) -> Array:
    """Rotation matrices (..., 3, 3) of rotation vectors w (..., 3) (Rodrigues, the rotation
    of :func:`_rotor_from_rotvec`): (1 - b th^2) I + a [w]x + b w w^T with a = sin th / th,
    b = (1 - cos th) / th^2 (series for small th)."""
    xp = _ns(w)
    th2 = xp.sum(w * w, axis=-1)
    th = xp.sqrt(th2)
    small = th < 1e-4
    ths = xp.where(small, 1.0, th)
    a = xp.where(small, 1.0 - th2 / 6.0, xp.sin(ths) / ths)
    b = xp.where(small, 0.5 - th2 / 24.0, (1.0 - xp.cos(ths)) / (ths * ths))
    w1, w2, w3 = w[..., 0], w[..., 1], w[..., 2]
    zero = xp.zeros_like(w1)
    Kw = xp.reshape(xp.stack([zero, -w3, w2, w3, zero, -w1, -w2, w1, zero], axis=-1), tuple(w.shape[:-1]) + (3, 3))
    eye = xp.eye(3, dtype=w.dtype, device=_device(w))
    return ((1.0 - b * th2)[..., None, None] * eye + a[..., None, None] * Kw
            + b[..., None, None] * (w[..., :, None] * w[..., None, :]))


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
def _split(X: Array) -> tuple[Array, Array, Array]:
    """Component arrays (..., N) of points (..., N, 3) (kept for tests and callers that hold
    component form; :func:`_residuals` accepts them)."""
    return X[..., 0], X[..., 1], X[..., 2]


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


def _project_batch(cam: Camera, R: Array, t: Array, X: Array, u: Array, jac: bool):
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


def _residuals(cam: Camera, R: Array, t: Array, Xs, us, jac: bool):
    """Component form of :func:`_project` (for tests): Xs, us tuples of (..., N) arrays.

    Returns ``(ru, rv, z, (Gu, Gv) or None)`` with Gu, Gv (..., 6, N)."""
    xp = _ns(t)
    n = int(Xs[0].shape[-1])
    r, z, J = _project_batch(cam, R, t, xp.stack(list(Xs), axis=-1), xp.stack(list(us)[:2], axis=-1), jac)
    G = None if J is None else (J[..., :n], J[..., n:])
    return r[..., 0, :], r[..., 1, :], z, G


def _normal_equations(r: Array, J: Array, w: Array) -> tuple[Array, Array]:
    """Gauss-Newton H = J^T W J (B, 6, 6) and g = J^T W r (B, 6) from r (B, 2, N),
    J (B, 6, 2N), per-point weights w (B, N) >= 0: J is scaled by sqrt(w) IN PLACE (it is
    scratch), then two batched matmuls (no second Jacobian-sized array)."""
    xp = _ns(r)
    B, n = int(r.shape[0]), int(r.shape[-1])
    sw = xp.sqrt(w)
    J4 = xp.reshape(J, (B, 6, 2, n))
    J4 *= sw[..., None, None, :]
    Jw = xp.reshape(J4, (B, 6, 2 * n))
    H = xp.matmul(Jw, xp.matrix_transpose(Jw))
    g = xp.matmul(Jw, xp.reshape(r * sw[..., None, :], (B, 2 * n, 1)))[..., 0]
    return H, g


def _lm(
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
    tol = tolerance if tolerance is not None else (1e-8 if e < 1e-10 else 1e-5)
    dec_tol = 1e-10 if e < 1e-10 else 1e-6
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

    buf = xp.empty((B, 12, n), dtype=u.dtype, device=dev) if not cam.is_distorted else None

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
    lam = xp.full((B,), 1e-3, dtype=u.dtype, device=dev)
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
        Rn = xp.matmul(_matrix_from_rotvec(delta[..., :3]), R)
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


def _finish(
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
    r, zc, _ = _project_batch(cam, R, t, X, u, False)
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
    return K.normalize(rc), tt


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
    active_pts = xp.sum(xp.astype(w > 0, xp.int64), axis=-1)
    enough = active_pts >= 3
    R, t, its, conv = _lm(
        cam, u, X, w, R, t, enough, loss=loss, loss_scale=float(loss_scale),
        max_iterations=int(max_iterations), tolerance=tolerance,
    )
    status = xp.where(conv, int(Status.OK), int(Status.NO_CONVERGENCE))
    status = xp.where(enough, status, int(Status.INSUFFICIENT_WEIGHT))
    return _finish(cam, u, X, w, R, t, status, its, loss, float(loss_scale))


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
        from .robust.estimators import robust_estimate_absolute_pose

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
        status = xp.where(nval == 1, int(Status.OK), int(Status.DEGENERATE))
        status = xp.where(~xp.any(anyv, axis=-1), int(Status.BEHIND_CAMERA), status)
        status = xp.where(collinear, int(Status.DEGENERATE), status)
        status = xp.where(n_active < 3, int(Status.INSUFFICIENT_WEIGHT), status)
        return _finish(cam, u, X, w, R, t, status, zeros_i, "l2", 1.0)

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
    status = xp.where(valid & ~mirrored, int(Status.OK), int(Status.BEHIND_CAMERA))
    status = xp.where(collinear, int(Status.DEGENERATE), status)
    status = xp.where(n_active < 4, int(Status.INSUFFICIENT_WEIGHT), status)
    if refine:
        ok = status == int(Status.OK)
        R, t, its, conv = _lm(
            cam, u, X, w, R, t, ok, loss=loss, loss_scale=float(loss_scale),
            max_iterations=int(max_iterations), tolerance=None,
        )
        status = xp.where(ok & ~conv, int(Status.NO_CONVERGENCE), status)
    else:
        loss, loss_scale = "l2", 1.0
    return _finish(cam, u, X, w, R, t, status, its, loss, float(loss_scale))
