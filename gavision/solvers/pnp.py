"""Non-minimal absolute pose for N >= 3 points, planar scenes included, batched.

Two stages, both vectorised over any leading batch dimensions:

1. :func:`p3p_hypotheses`: for N <= 6 every triplet, otherwise three
   well-spread triplets per problem (largest triangle in world space, largest
   triangle of the bearings, and a third built from the first's far corner), each solved by the minimal P3P
   solver (:func:`gavision.solvers.p3p.p3p`); all candidates (four per triplet) are scored
   on every point by the weighted angular error sum_i w_i (1 - cos angle_i)
   (points behind the camera cost 2) and the best one is kept. Planar targets
   need no special case: any three points are coplanar, and the two-fold
   planar ambiguity is settled by the score over all points.

2. :func:`orthogonal_iteration`: Lu, Hager and Mjolsness, "Fast and globally
   convergent pose estimation from video images", IEEE TPAMI 22(6), 2000.
   It minimises the object-space error

       E(R, t) = sum_i w_i |(I - V_i)(R X_i R~ + t)|^2,    V_i = y_i y_i^T,

   by alternating the closed-form optimal translation
   t(R) = (sum_i w_i (I - V_i))^-1 sum_i w_i (V_i - I) R X_i R~ with the
   weighted least-squares rotor that maps the X_i onto their projections
   q_i = V_i (R X_i R~ + t) on the lines of sight (Horn / Davenport q-method,
   REFERENCE section 2, solved by QCP from :mod:`gavision.solvers.rigid`).
   E never increases.

Bearings are unit vectors in the camera frame; points are world coordinates;
poses are cam_from_world, x_cam = R X R~ + t.
"""

from __future__ import annotations

import itertools
from typing import Any

import array_api_compat

from .. import _kernels as K
from .._backend import eps
from .p3p import _ns, _p3p_kernel

Array = Any

_ENUMERATE_ALL = 6  # N <= this: try all C(N, 3) triplets

__all__ = ["p3p_hypotheses", "orthogonal_iteration", "weighted_rotor_fit", "angular_cost"]


def _take(x: Array, idx: Array) -> Array:
    """x[..., idx, :] for integer idx (...) (batched gather on the point axis)."""
    xp = _ns(x)
    shape = tuple(x.shape[:-2]) + (1, int(x.shape[-1]))
    i = xp.broadcast_to(idx[..., None, None], shape)
    return xp.take_along_axis(x, i, axis=-2)[..., 0, :]


def _argmax_masked(score: Array, mask: Array) -> Array:
    xp = _ns(score)
    return xp.argmax(xp.where(mask, score, -1.0), axis=-1)


def _triangle(P: Array, active: Array) -> tuple[Array, Array, Array]:
    """Indices of a large triangle of the rows of P (..., N, 3): the active point farthest
    from the active centroid, the one farthest from it, then the largest area with both."""
    xp = _ns(P)
    w = xp.astype(active, P.dtype)
    c = xp.sum(w[..., None] * P, axis=-2) / xp.maximum(xp.sum(w, axis=-1), 1.0)[..., None]
    i0 = _argmax_masked(xp.sum((P - c[..., None, :]) ** 2, axis=-1), active)
    p0 = _take(P, i0)
    i1 = _argmax_masked(xp.sum((P - p0[..., None, :]) ** 2, axis=-1), active)
    p1 = _take(P, i1)
    a = K.cross(P - p0[..., None, :], (p1 - p0)[..., None, :])
    i2 = _argmax_masked(xp.sum(a * a, axis=-1), active)
    return i0, i1, i2


def _subsample(n: int, m: int) -> list[int] | None:
    """Evenly spread point indices (at most m of n), None when all are used."""
    if n <= m:
        return None
    return sorted({int(round(k * (n - 1) / (m - 1))) for k in range(m)})


def angular_cost(rotors: Array, translations: Array, bearings: Array, points3d: Array, weights: Array) -> Array:
    """Weighted angular cost of poses: sum_i w_i (1 - cos angle(y_i, R X_i R~ + t)).

    rotors (..., C, 4), translations (..., C, 3) for C candidate poses; bearings (..., N, 3)
    unit; points3d (..., N, 3); weights (..., N). Points with non-positive depth along their
    bearing cost 2. Returns (..., C).
    """
    xp = _ns(rotors, bearings)
    M = K.rotor_to_matrix(rotors)  # (..., C, 3, 3)
    xc = xp.matmul(points3d[..., None, :, :], xp.matrix_transpose(M)) + translations[..., :, None, :]
    nrm = xp.linalg.vector_norm(xc, axis=-1)
    along = xp.sum(xc * bearings[..., None, :, :], axis=-1)
    cos = along / xp.where(nrm > 0, nrm, 1.0)
    err = xp.where(along > 0, 1.0 - cos, 2.0)
    return xp.sum(weights[..., None, :] * err, axis=-1)


_SCORE_POINTS = 32  # candidates are scored on at most this many (evenly spread) points


def p3p_hypotheses(bearings: Array, points3d: Array, weights: Array) -> tuple[Array, Array, Array, Array]:
    """Best pose among P3P solutions of a few triplets, scored on (up to 32 of) the points.

    Args:
        bearings: (..., N, 3) unit bearings (camera frame), N >= 3.
        points3d: (..., N, 3) world points.
        weights: (..., N) non-negative weights; zero-weight points are never sampled and
            do not count in the score.

    Returns:
        ``(rotor (..., 4), translation (..., 3), valid (...), cost (...))``; ``valid`` is
        False when no triplet gave a candidate with positive depths (collinear points,
        points behind the camera, inconsistent data); such problems hold the identity
        rotor and zero translation. ``cost`` is :func:`angular_cost` of the pick on the
        scoring subset.
    """
    xp = _ns(bearings, points3d)
    dev = array_api_compat.device(points3d)
    active = weights > 0
    n = int(points3d.shape[-2])
    bshape = tuple(points3d.shape[:-2])
    if n <= _ENUMERATE_ALL:
        # few points: every triplet (at most 20), so no near-degenerate pick is forced
        combos = list(itertools.combinations(range(n), 3))
        idx = xp.asarray([i for c in combos for i in c], device=dev)
        T = len(combos)
        Y = xp.reshape(xp.take(bearings, idx, axis=-2), bshape + (T, 3, 3))
        P = xp.reshape(xp.take(points3d, idx, axis=-2), bshape + (T, 3, 3))
        act = xp.reshape(xp.take(active, idx, axis=-1), bshape + (T, 3))
        usable = xp.all(act, axis=-1)
    else:
        ar = xp.arange(n, device=dev)
        a0, a1, a2 = _triangle(points3d, active)
        b0, b1, b2 = _triangle(bearings, active)
        # third triplet: from the first triangle's last corner, avoiding its other corners
        p2 = _take(points3d, a2)
        free = active & (ar != a0[..., None]) & (ar != a1[..., None]) & (ar != a2[..., None])
        c1 = _argmax_masked(xp.sum((points3d - p2[..., None, :]) ** 2, axis=-1), free)
        c1 = xp.where(xp.any(free, axis=-1), c1, a0)
        p1 = _take(points3d, c1)
        a = K.cross(points3d - p2[..., None, :], (p1 - p2)[..., None, :])
        free2 = active & (ar != a2[..., None]) & (ar != c1[..., None])
        c2 = _argmax_masked(xp.sum(a * a, axis=-1), free2)
        ids = xp.stack([a0, a1, a2, b0, b1, b2, a2, c1, c2], axis=-1)  # (..., 9)
        T = 3
        Y = xp.reshape(xp.take_along_axis(bearings, xp.broadcast_to(ids[..., None], bshape + (9, 3)), axis=-2), bshape + (T, 3, 3))
        P = xp.reshape(xp.take_along_axis(points3d, xp.broadcast_to(ids[..., None], bshape + (9, 3)), axis=-2), bshape + (T, 3, 3))
        usable = None
    rot, tr, val = _p3p_kernel(Y, P, relaxed=True)  # (..., T, 4, 4), (..., T, 4, 3), (..., T, 4)
    if usable is not None:
        val = val & usable[..., None]
    rot = xp.reshape(rot, bshape + (4 * T, 4))
    tr = xp.reshape(tr, bshape + (4 * T, 3))
    val = xp.reshape(val, bshape + (4 * T,))
    sub = _subsample(n, _SCORE_POINTS)
    if sub is None:
        ys, Xs, ws = bearings, points3d, weights
    else:
        si = xp.asarray(sub, device=dev)
        ys, Xs, ws = xp.take(bearings, si, axis=-2), xp.take(points3d, si, axis=-2), xp.take(weights, si, axis=-1)
    cost = angular_cost(rot, tr, ys, Xs, ws)
    big = xp.asarray(float("inf"), dtype=cost.dtype, device=dev)
    cost = xp.where(val & xp.isfinite(cost), cost, big)
    best = xp.argmin(cost, axis=-1)
    best_rot = _take(rot, best)
    best_t = _take(tr, best)
    valid = xp.any(val, axis=-1)
    best_cost = xp.min(cost, axis=-1)
    return best_rot, best_t, valid, xp.where(valid, best_cost, 0.0)


def weighted_rotor_fit(src: Array, dst: Array, weights: Array) -> Array:
    """Weighted least-squares rotor (after centring) mapping src onto dst.

    Minimises sum_i w_i |(dst_i - dst_bar) - R (src_i - src_bar) R~|^2: the top eigenvector
    of Horn's 4x4 matrix, found element-wise by QCP in
    :func:`gavision.solvers.rigid.rotor_from_covariance` (with its ``eigh`` fallback for
    degenerate inputs). Shapes: src, dst (..., N, 3), weights (..., N); returns rotor
    components (..., 4), scalar >= 0, always unit.
    """
    from .rigid import rotor_from_covariance, weighted_moments

    h, _, _, _, ga, gb = weighted_moments(src, dst, weights, center=True)
    comps, _, _ = rotor_from_covariance(h, ga, gb)
    return comps


def _rotor_angle(r1: Array, r2: Array) -> Array:
    xp = _ns(r1, r2)
    rel = K.even_mul(K.even_reverse(r2), r1)
    return 2.0 * xp.atan2(xp.linalg.vector_norm(rel[..., 1:], axis=-1), xp.abs(rel[..., 0]))


def orthogonal_iteration(
    bearings: Array,
    points3d: Array,
    weights: Array,
    rotor: Array,
    *,
    max_iterations: int = 20,
    tolerance: float | None = None,
) -> tuple[Array, Array, Array, Array]:
    """Lu-Hager-Mjolsness orthogonal iteration from an initial rotor (see module docstring).

    Args:
        bearings: (..., N, 3) unit bearings; points3d: (..., N, 3) world points;
        weights: (..., N) non-negative; rotor: (..., 4) initial rotor components.
        max_iterations: upper bound on iterations (the loop stops early once every
            problem in the batch has converged).
        tolerance: convergence threshold on the rotor change per iteration (rad);
            default 1e-10 (float64) / 1e-5 (float32).

    Returns:
        ``(rotor (..., 4), translation (..., 3), num_iterations (...) int,
        converged (...) bool)``. Problems whose rotor change stayed above ``tolerance``
        report ``converged`` False (their estimate is still the best so far).
    """
    xp = _ns(bearings, points3d)
    if tolerance is None:
        tolerance = 1e-10 if eps(bearings) < 1e-10 else 1e-5
    y = bearings
    w = weights[..., None]
    # F = sum w (I - y y^T); its inverse gives t(R)
    eye = xp.eye(3, dtype=y.dtype, device=array_api_compat.device(y))
    F = xp.sum(weights, axis=-1)[..., None, None] * eye - xp.matmul(xp.matrix_transpose(w * y), y)
    # a tiny ridge keeps F invertible for degenerate inputs (e.g. all weights zero)
    F = F + (1e-12 * xp.max(xp.abs(F), axis=(-2, -1)) + _tiny(y))[..., None, None] * eye
    Finv = xp.linalg.inv(F)

    def translation(R: Array) -> Array:
        z = K.rotor_apply(R[..., None, :], points3d)
        rhs = xp.sum(w * (y * xp.sum(y * z, axis=-1, keepdims=True) - z), axis=-2)
        return xp.matmul(Finv, rhs[..., None])[..., 0], z

    R = rotor
    t, z = translation(R)
    its = xp.zeros(tuple(R.shape[:-1]), dtype=xp.int64, device=array_api_compat.device(y))
    done = xp.zeros(tuple(R.shape[:-1]), dtype=xp.bool, device=array_api_compat.device(y))
    for _ in range(max_iterations):
        p = z + t[..., None, :]
        q = y * xp.sum(y * p, axis=-1, keepdims=True)
        Rn = weighted_rotor_fit(points3d, q, weights)
        step = _rotor_angle(Rn, R)
        Rn = xp.where(done[..., None], R, Rn)
        its = its + xp.astype(~done, its.dtype)
        done = done | (step < tolerance) | ~xp.isfinite(step)
        R = Rn
        t, z = translation(R)
        if bool(xp.all(done)):
            break
    return R, t, its, done


def _tiny(x: Array) -> float:
    return 1e-30 if eps(x) < 1e-10 else 1e-20
