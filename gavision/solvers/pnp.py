"""Non-minimal absolute pose for N >= 3 points, planar scenes included, batched.

Two stages, both vectorised over any leading batch dimensions:

1. :func:`p3p_hypotheses`: for N <= 6 every triplet, otherwise two well-spread
   triplets per problem (a large triangle of the world points and one of the
   bearings, picked greedily among up to 32 evenly spread points: far from the
   centroid, far from that, largest area), each solved by the minimal P3P
   solver (relaxed: noise can turn a double root complex, its real part is
   kept). All candidates (four per triplet) are scored on up to 16 evenly
   spread points by the weighted angular error sum_i w_i sin^2 angle_i (points
   behind the camera cost 1 to 2) and the best one is kept. Planar targets need no
   special case: any three points are coplanar, and the two-fold planar
   ambiguity is settled by the score. Problems left without any candidate (noise
   can remove every real solution of a triplet) get a second pass over every
   triplet of 8 spread points. The initial pose is then refined by the
   caller (LM in :mod:`gavision.absolute_pose`), which is what makes the final
   accuracy match SQPnP + LM.

2. :func:`orthogonal_iteration`: Lu, Hager and Mjolsness, "Fast and globally
   convergent pose estimation from video images", IEEE TPAMI 22(6), 2000.
   It minimises the object-space error

       E(R, t) = sum_i w_i |(I - V_i)(R X_i R~ + t)|^2,    V_i = y_i y_i^T,

   by alternating the closed-form optimal translation
   t(R) = (sum_i w_i (I - V_i))^-1 sum_i w_i (V_i - I) R X_i R~ with the
   weighted least-squares rotor that maps the X_i onto their projections
   q_i = V_i (R X_i R~ + t) on the lines of sight (Horn / Davenport q-method,
   docs/primer.md, solved by QCP from :mod:`gavision.solvers.rigid`).
   E never increases.

Bearings are unit vectors in the camera frame; points are world coordinates;
poses are cam_from_world, x_cam = R X R~ + t.
"""

from __future__ import annotations

import functools
import itertools
from typing import Any

import array_api_compat

from ..kernels import rotor as K
from .._backend import eps
from .p3p import _ns, _p3p_kernel
from .rigid import rotor_from_covariance, weighted_moments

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


def _sq3(d: Array) -> Array:
    """|d|^2 over the last axis of size 3 (component sums: much faster than a reduction)."""
    return d[..., 0] * d[..., 0] + d[..., 1] * d[..., 1] + d[..., 2] * d[..., 2]


def _triangle(P: Array, active: Array) -> tuple[Array, Array, Array]:
    """Indices of a large triangle of the rows of P (..., N, 3): the active point farthest
    from the active centroid, the one farthest from it, then the largest area with both."""
    xp = _ns(P)
    w = xp.astype(active, P.dtype)
    c = xp.sum(w[..., None] * P, axis=-2) / xp.maximum(xp.sum(w, axis=-1), 1.0)[..., None]
    i0 = _argmax_masked(_sq3(P - c[..., None, :]), active)
    p0 = _take(P, i0)
    d0 = P - p0[..., None, :]
    i1 = _argmax_masked(_sq3(d0), active)
    p1 = _take(P, i1)
    i2 = _argmax_masked(_sq3(K.cross(d0, (p1 - p0)[..., None, :])), active)
    return i0, i1, i2


@functools.lru_cache(maxsize=256)
def _subsample(n: int, m: int) -> tuple[int, ...] | None:
    """Evenly spread point indices (at most m of n), None when all are used (cached)."""
    if n <= m:
        return None
    return tuple(sorted({int(round(k * (n - 1) / (m - 1))) for k in range(m)}))


def angular_cost(rotors: Array, translations: Array, bearings: Array, points3d: Array, weights: Array) -> Array:
    """Weighted angular cost of poses: sum_i w_i sin^2 angle(y_i, R X_i R~ + t).

    rotors (..., C, 4), translations (..., C, 3) for C candidate poses; bearings (..., N, 3)
    unit; points3d (..., N, 3); weights (..., N). A point with non-positive depth along its
    bearing costs 1 + cos^2 angle (in [1, 2], more than any point in front). Returns (..., C).

    With x = M X + t (M the rotation matrix), ``y . x = <[M | t], [y X^T | y]>`` and
    ``|x|^2 = |X|^2 + 2 (M^T t) . X + |t|^2`` are bilinear in (candidate, point), so both
    come from one batched matmul each instead of per-candidate, per-point rotations. The
    points are first centred on their (unweighted) centroid c (t -> t + M c), which keeps
    the expansion free of cancellation for scenes far from the world origin.
    """
    xp = _ns(rotors, bearings)
    M = K.rotor_to_matrix(rotors)  # (..., C, 3, 3)
    c = xp.mean(points3d, axis=-2)  # (..., 3)
    Xc = points3d - c[..., None, :]
    t = translations + xp.matmul(M, c[..., None, :, None])[..., 0]  # (..., C, 3)
    n = int(points3d.shape[-2])
    lead = tuple(points3d.shape[:-2])
    Q = xp.reshape(bearings[..., :, None] * Xc[..., None, :], lead + (n, 9))  # y_k X_l
    A = xp.concat([xp.reshape(M, tuple(M.shape[:-2]) + (9,)), t], axis=-1)  # (..., C, 12)
    along = xp.matmul(A, xp.matrix_transpose(xp.concat([Q, bearings], axis=-1)))  # (..., C, N)
    mt = xp.matmul(xp.matrix_transpose(M), t[..., None])[..., 0]  # M^T t
    Bn = xp.concat([2.0 * mt, xp.sum(t * t, axis=-1, keepdims=True)], axis=-1)  # (..., C, 4)
    Xn = xp.concat([Xc, xp.ones_like(Xc[..., :1])], axis=-1)  # (..., N, 4)
    n2 = xp.matmul(Bn, xp.matrix_transpose(Xn)) + xp.sum(Xc * Xc, axis=-1)[..., None, :]
    # sin^2 = 1 - cos^2 in front; behind (cos <= 0) 1 + cos^2 in [1, 2], always >= any
    # point in front (one signed square instead of a where)
    err = 1.0 - along * xp.abs(along) / xp.maximum(n2, _tiny(n2))
    return xp.matmul(err, weights[..., :, None])[..., 0]


_TRIANGLE_POINTS = 32  # triplets are searched among at most this many points
_SCORE_POINTS = 16  # candidates are scored on at most this many (evenly spread) points


def _triplets(bearings: Array, points3d: Array, active: Array):
    """(Y, P, usable) triplets (..., T, 3, 3): all of them for N <= 6, otherwise two
    spread ones (the large world triangle and the large bearing triangle)."""
    xp = _ns(bearings, points3d)
    dev = array_api_compat.device(points3d)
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
        return Y, P, xp.all(act, axis=-1)
    # the triangles are searched among (at most) 32 evenly spread points: cheap for large N
    sub = _subsample(n, _TRIANGLE_POINTS)
    if sub is None:
        Ps, Bs, As = points3d, bearings, active
    else:
        si = xp.asarray(sub, device=dev)
        Ps, Bs, As = xp.take(points3d, si, axis=-2), xp.take(bearings, si, axis=-2), xp.take(active, si, axis=-1)
        # fall back to all points where the subset holds fewer than three active ones
        few = xp.sum(xp.astype(As, xp.int64), axis=-1) < 3
        if bool(xp.any(few)):
            Ps, Bs, As, sub = points3d, bearings, active, None
    # both triangles (world points, bearings) in one call, stacked on a leading axis
    i0, i1, i2 = _triangle(xp.stack([Ps, Bs], axis=0), xp.stack([As, As], axis=0))
    ids = xp.concat([xp.stack([i0[0], i1[0], i2[0]], axis=-1), xp.stack([i0[1], i1[1], i2[1]], axis=-1)], axis=-1)
    if sub is not None:
        ids = si[ids]  # back to 0..N-1
    ids = xp.broadcast_to(ids[..., None], bshape + (6, 3))
    Y = xp.reshape(xp.take_along_axis(bearings, ids, axis=-2), bshape + (2, 3, 3))
    P = xp.reshape(xp.take_along_axis(points3d, ids, axis=-2), bshape + (2, 3, 3))
    return Y, P, None


def _best_candidate(Y, P, usable, ys, Xs, ws, mirror=False):
    """P3P on the triplets (Y, P) (..., T, 3, 3), all candidates scored by
    :func:`angular_cost` on (ys, Xs, ws); returns the best ``(rotor, translation, valid,
    cost)``. With ``mirror``, the same for the mirrored points -X (the mirror solutions
    come from the same P3P solve), stacked on a new leading axis of 2."""
    xp = _ns(Y, P)
    bshape = tuple(P.shape[:-3])
    T = int(P.shape[-3])
    if mirror:
        rot, tr, val, rot_m, tr_m = _p3p_kernel(Y, P, relaxed=True, mirror=True)
        rot, tr = xp.stack([rot, rot_m], axis=0), xp.stack([tr, tr_m], axis=0)
        val = xp.stack([val, val], axis=0)
        ys, ws = xp.stack([ys, ys], axis=0), xp.stack([ws, ws], axis=0)
        Xs = xp.stack([Xs, -Xs], axis=0)
        bshape = (2,) + bshape
    else:
        rot, tr, val = _p3p_kernel(Y, P, relaxed=True)  # (..., T, 4, 4), (..., T, 4, 3), (..., T, 4)
    if usable is not None:
        val = val & usable[..., None]
    rot = xp.reshape(rot, bshape + (4 * T, 4))
    tr = xp.reshape(tr, bshape + (4 * T, 3))
    val = xp.reshape(val, bshape + (4 * T,))
    cost = angular_cost(rot, tr, ys, Xs, ws)
    big = xp.asarray(float("inf"), dtype=cost.dtype, device=array_api_compat.device(cost))
    cost = xp.where(val & xp.isfinite(cost), cost, big)
    best = xp.argmin(cost, axis=-1)
    valid = xp.any(val, axis=-1)
    best_cost = xp.where(valid, xp.min(cost, axis=-1), 0.0)
    return _take(rot, best), _take(tr, best), valid, best_cost


def p3p_hypotheses(
    bearings: Array, points3d: Array, weights: Array, *, mirror: bool = False
) -> tuple[Array, ...]:
    """Best pose among P3P solutions of a few triplets, scored on (up to 16 of) the points.

    Args:
        bearings: (..., N, 3) unit bearings (camera frame), N >= 3.
        points3d: (..., N, 3) world points.
        weights: (..., N) non-negative weights; zero-weight points are never sampled and
            do not count in the score.
        mirror: also score the mirror image -X of the points (same triplets) and return
            its ``(valid, cost)`` too: pixels cannot tell a point from its mirror through
            the camera centre, so a much better fit of -X means the scene is behind the
            camera.

    Returns:
        ``(rotor (..., 4), translation (..., 3), valid (...), cost (...))`` and, with
        ``mirror``, ``(mirror_valid (...), mirror_cost (...))`` after them. ``valid`` is
        False when no triplet gave a candidate with positive depths (collinear points,
        points behind the camera, inconsistent data); such problems hold the identity
        rotor and zero translation. ``cost`` is :func:`angular_cost` of the pick on the
        scoring subset.
    """
    xp = _ns(bearings, points3d)
    dev = array_api_compat.device(points3d)
    active = weights > 0
    n = int(points3d.shape[-2])
    Y, P, usable = _triplets(bearings, points3d, active)
    sub = _subsample(n, _SCORE_POINTS)
    if sub is None:
        ys, Xs, ws = bearings, points3d, weights
    else:
        si = xp.asarray(sub, device=dev)
        ys, Xs, ws = xp.take(bearings, si, axis=-2), xp.take(points3d, si, axis=-2), xp.take(weights, si, axis=-1)
    if not mirror:
        res = _best_candidate(Y, P, usable, ys, Xs, ws)
        return _fallback(res, bearings, points3d, active, ys, Xs, ws)
    # both signs from one P3P solve (distances, hence the triplets and depths, are sign
    # invariant), stacked on a leading axis of 2
    st = lambda a, b: xp.stack([a, b], axis=0)  # noqa: E731
    res = _best_candidate(Y, P, usable, ys, Xs, ws, mirror=True)
    if n > _ENUMERATE_ALL and not bool(xp.all(res[2])):  # (rare) second pass needed
        res = _fallback(res, st(bearings, bearings), st(points3d, -points3d), st(active, active),
                        st(ys, ys), st(Xs, -Xs), st(ws, ws))
    r, t, v, c = res
    return r[0], t[0], v[0], c[0], v[1], c[1]


_FALLBACK_POINTS = 8  # second pass: every triplet of this many spread points (56 triplets)


def _fallback(res, bearings, points3d, active, ys, Xs, ws):
    """Second pass for the (rare) problems whose spread triplets gave no candidate.

    Noise can remove every real solution of a particular triplet (most often for planar
    scenes seen nearly frontally); those problems alone are re-solved with every triplet
    of 8 evenly spread points, and the results scattered back.
    """
    r, t, v, c = res
    xp = _ns(r)
    n = int(points3d.shape[-2])
    if n <= _ENUMERATE_ALL or bool(xp.all(v)):
        return res
    dev = array_api_compat.device(points3d)
    bshape = tuple(v.shape)
    B = 1
    for d in bshape:
        B *= int(d)
    flat = lambda a, tail: xp.reshape(a, (B,) + tail)  # noqa: E731
    vf = flat(v, ())
    fail = xp.nonzero(~vf)[0]
    pick = lambda a, tail: xp.take(flat(a, tail), fail, axis=0)  # noqa: E731
    yb, Xb, ab = pick(bearings, (n, 3)), pick(points3d, (n, 3)), pick(active, (n,))
    S = int(Xs.shape[-2])
    ysb, Xsb, wsb = pick(ys, (S, 3)), pick(Xs, (S, 3)), pick(ws, (S,))
    pts = _subsample(n, _FALLBACK_POINTS) or tuple(range(n))
    combos = list(itertools.combinations(pts, 3))
    idx = xp.asarray([i for cmb in combos for i in cmb], device=dev)
    F, T = int(fail.shape[0]), len(combos)
    Y = xp.reshape(xp.take(yb, idx, axis=-2), (F, T, 3, 3))
    P = xp.reshape(xp.take(Xb, idx, axis=-2), (F, T, 3, 3))
    usable = xp.all(xp.reshape(xp.take(ab, idx, axis=-1), (F, T, 3)), axis=-1)
    r2, t2, v2, c2 = _best_candidate(Y, P, usable, ysb, Xsb, wsb)
    out = []
    for full, part, tail in ((r, r2, (4,)), (t, t2, (3,)), (v, v2, ()), (c, c2, ())):
        f = xp.asarray(flat(full, tail), copy=True)
        f[fail] = part
        out.append(xp.reshape(f, bshape + tail))
    return tuple(out)


def weighted_rotor_fit(src: Array, dst: Array, weights: Array) -> Array:
    """Weighted least-squares rotor (after centring) mapping src onto dst.

    Minimises sum_i w_i |(dst_i - dst_bar) - R (src_i - src_bar) R~|^2: the top eigenvector
    of Horn's 4x4 matrix, found element-wise by QCP in
    :func:`gavision.solvers.rigid.rotor_from_covariance` (with its ``eigh`` fallback for
    degenerate inputs). Shapes: src, dst (..., N, 3), weights (..., N); returns rotor
    components (..., 4), scalar >= 0, always unit.
    """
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
