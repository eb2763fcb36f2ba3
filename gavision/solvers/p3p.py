"""Minimal absolute pose: P3P on unit bearings, vectorised over a batch.

Problem. Given three unit bearings y_k (camera frame) and three world points
X_k, find every pose (R, t), cam_from_world, with

    lambda_k y_k = R X_k R~ + t,    lambda_k > 0,    k = 0, 1, 2.

Eliminating the pose leaves the three distance equations in the depths

    lambda_i^2 - 2 lambda_i lambda_j (y_i . y_j) + lambda_j^2 = |X_i - X_j|^2,

two of which (after scaling by the largest distance) are conics in the
depth ratios. Following Ding, Yang, Larsson, Olsson and Astrom, "Revisiting
the P3P problem", CVPR 2023 (the solver OpenCV 5 and PoseLib use), one real
root of a cubic picks a degenerate member of the pencil of the two conics; it
factors into two lines, each line meets a conic in at most two points, so
there are at most four solutions. Here every stage is evaluated for all four
slots at once and the invalid ones are masked (no Python branch on data):

* the three points are relabelled (by ``where``) so that |X_1 - X_2| is the
  largest distance, as the paper requires for a well-conditioned pencil;
* the cubic root (Cardano / trigonometric form, whichever the discriminant
  selects) is polished by Newton's method;
* each candidate's depths are polished by Newton's method on the three
  distance equations (closed-form 3x3 inverse);
* the rotor is recovered from the reciprocal frame of
  (X_0 - X_1, X_0 - X_2, their cross product) (docs/primer.md) and
  converted by the branch-free Shepperd kernel.

A candidate is valid when its quadratic has real roots, all three depths are
positive and finite, the polished depths satisfy the distance equations to a
relative 1e-6 (1e-3 in float32), and the world points are not collinear.
"""

from __future__ import annotations

from typing import Any

import array_api_compat
import numpy as np

from ..kernels import rotor as K
from .._backend import as_floats, check_finite, eps, namespace
from ..errors import ShapeError
from ..kernels.tuning import POSE_SCALE_BOUNDS
from ..validation import scale_factors

Array = Any

__all__ = ["p3p"]


_NUMPY_NS = None


def _ns(*arrays: Array) -> Any:
    """Array namespace with a fast path for plain numpy arrays (array_namespace costs
    tens of microseconds a call, which dominates single small problems)."""
    global _NUMPY_NS
    if all(type(a) is np.ndarray for a in arrays):
        if _NUMPY_NS is None:
            _NUMPY_NS = namespace(np.empty(0))
        return _NUMPY_NS
    return namespace(*arrays)


def _safe(x: Array, tiny: float) -> Array:
    """x with values of magnitude below ``tiny`` replaced by +-tiny (sign kept)."""
    xp = _ns(x)
    return xp.where(xp.abs(x) < tiny, xp.where(x < 0, -tiny, tiny), x)


def _cbrt(x: Array) -> Array:
    xp = _ns(x)
    return xp.sign(x) * xp.abs(x) ** (1.0 / 3.0)


def _dot(a: Array, b: Array) -> Array:
    xp = _ns(a, b)
    return xp.sum(a * b, axis=-1)


def _cubic_root(c2: Array, c1: Array, c0: Array, tiny: float) -> Array:
    """One real root of r^3 + c2 r^2 + c1 r + c0 (the largest when all are real)."""
    xp = _ns(c2, c1, c0)
    a = c1 - c2 * c2 / 3.0
    b = (2.0 * c2 * c2 * c2 - 9.0 * c2 * c1) / 27.0 + c0
    c = b * b / 4.0 + a * a * a / 27.0
    one_real = c > 0
    sc = xp.sqrt(xp.where(one_real, c, 0.0))
    r_cardano = _cbrt(-0.5 * b + sc) + _cbrt(-0.5 * b - sc)
    a_neg = xp.where(a < 0, a, -1.0)
    arg = xp.clip(3.0 * b / (2.0 * a_neg) * xp.sqrt(-3.0 / a_neg), -1.0, 1.0)
    r_trig = 2.0 * xp.sqrt(-a_neg / 3.0) * xp.cos(xp.acos(arg) / 3.0)
    r = xp.where(one_real | (a >= 0), r_cardano, r_trig) - c2 / 3.0
    for _ in range(2):  # Newton polish: the closed forms lose digits to cancellation
        f = ((r + c2) * r + c1) * r + c0
        df = (3.0 * r + 2.0 * c2) * r + c1
        step = f / _safe(df, tiny)
        r = xp.where(xp.isfinite(step) & (xp.abs(df) > tiny), r - step, r)
    return r


def _refine_depths(l0, l1, l2, a01, a02, a12, m01, m02, m12, tiny, iterations=3):
    """Newton steps on the distance equations (closed-form inverse of the 3x3 Jacobian)."""
    xp = _ns(l0)
    for _ in range(iterations):
        r1 = l0 * l0 - 2.0 * l0 * l1 * m01 + l1 * l1 - a01
        r2 = l0 * l0 - 2.0 * l0 * l2 * m02 + l2 * l2 - a02
        r3 = l1 * l1 - 2.0 * l1 * l2 * m12 + l2 * l2 - a12
        x11 = l0 - l1 * m01
        x12 = l1 - l0 * m01
        x21 = l0 - l2 * m02
        x23 = l2 - l0 * m02
        x32 = l1 - l2 * m12
        x33 = l2 - l1 * m12
        den = x11 * x23 * x32 + x12 * x21 * x33
        ok = xp.abs(den) > tiny
        h = 0.5 / _safe(den, tiny)
        d0 = (-x23 * x32 * r1 - x12 * x33 * r2 + x12 * x23 * r3) * h
        d1 = (-x21 * x33 * r1 + x11 * x33 * r2 - x11 * x23 * r3) * h
        d2 = (x21 * x32 * r1 - x11 * x32 * r2 - x12 * x21 * r3) * h
        ok = ok & xp.isfinite(d0) & xp.isfinite(d1) & xp.isfinite(d2)
        l0 = xp.where(ok, l0 + d0, l0)
        l1 = xp.where(ok, l1 + d1, l1)
        l2 = xp.where(ok, l2 + d2, l2)
    return l0, l1, l2


def _depth_residual(l0, l1, l2, a01, a02, a12, m01, m02, m12):
    xp = _ns(l0)
    e1 = l0 * l0 - 2.0 * l0 * l1 * m01 + l1 * l1 - a01
    e2 = l0 * l0 - 2.0 * l0 * l2 * m02 + l2 * l2 - a02
    e3 = l1 * l1 - 2.0 * l1 * l2 * m12 + l2 * l2 - a12
    return xp.abs(e1) + xp.abs(e2) + xp.abs(e3)


def _quadratic_roots(cb: Array, cc: Array, tiny: float):
    """Roots of tau^2 + cb tau + cc (stable form) and their validity."""
    xp = _ns(cb, cc)
    v = cb * cb - 4.0 * cc
    y = xp.sqrt(xp.where(v > 0, v, 0.0))
    q = -0.5 * (cb + xp.where(cb < 0, -y, y))
    r1 = q
    r2 = cc / _safe(q, tiny)
    ok1 = v >= -1e-12
    ok2 = v >= 0
    return r1, r2, ok1, ok2


def p3p(bearings: Array, points3d: Array) -> tuple[Array, Array, Array]:
    """All poses that map three world points onto three lines of sight.

    Solves lambda_k y_k = R X_k R~ + t with lambda_k > 0 (cam_from_world) for
    up to four candidates, vectorised over any leading batch dimensions
    (Ding et al., "Revisiting the P3P problem", CVPR 2023; see the module
    docstring for the steps).

    Args:
        bearings: (..., 3, 3) unit bearing vectors y_k in the camera frame, one
            per row (normalise them first; the cosines y_i . y_j are used as is).
        points3d: (..., 3, 3) world points X_k, one per row (world units).

    Returns:
        ``(rotors, translations, valid)``: rotor components (..., 4, 4) =
        (s, b23, b31, b12) per candidate, translations (..., 4, 3) in world
        units, and a bool mask (..., 4). Invalid slots hold the identity rotor
        and zero translation (finite, never NaN). The order of the valid
        candidates carries no meaning.

    Failure: degenerate inputs (collinear world points, coincident bearings,
    no real solution, no solution with positive depths) give ``valid`` all
    False for that problem; nothing is raised for data-dependent trouble.

    Raises:
        ShapeError: if either input is not (..., 3, 3) or the batch shapes do
            not broadcast.

    Example (camera frame = world frame, so the identity pose is a solution):
        >>> import numpy as np
        >>> X = np.array([[0.0, 0.0, 5.0], [1.0, 0.0, 6.0], [0.0, 1.0, 5.5]])
        >>> y = X / np.linalg.norm(X, axis=-1, keepdims=True)
        >>> rotors, t, valid = p3p(y, X)
        >>> rotors.shape, t.shape, valid.shape
        ((4, 4), (4, 3), (4,))
        >>> bool(np.any(valid & (np.abs(rotors[:, 0]) > 1 - 1e-12) & (np.abs(t).max(-1) < 1e-9)))
        True
    """
    y, X = as_floats(("bearings", "points3d"), bearings, points3d)
    for arr, name in ((y, "bearings"), (X, "points3d")):
        if arr.ndim < 2 or tuple(arr.shape[-2:]) != (3, 3):
            raise ShapeError(f"{name}: expected shape (..., 3, 3), got {tuple(arr.shape)}")
    check_finite(y, "bearings")
    check_finite(X, "points3d")
    xp = _ns(y, X)
    try:
        shape = tuple(xp.broadcast_arrays(y, X)[0].shape)
    except (ValueError, RuntimeError):
        raise ShapeError(
            f"batch shapes do not broadcast: bearings {tuple(y.shape)}, points3d {tuple(X.shape)}"
        ) from None
    y = xp.broadcast_to(y, shape)
    X = xp.broadcast_to(X, shape)
    # the depths scale with X: solve a 1e-200 or 1e200 triplet as a unit one (k a power of
    # two, exact), so no intermediate square overflows or underflows
    k = scale_factors(X, bounds=POSE_SCALE_BOUNDS)
    if k is None:
        return _p3p_kernel(y, X)
    rot, tr, ok = _p3p_kernel(y, X / k[..., None, None])
    return rot, tr * k[..., None, None], ok


def _p3p_kernel(y: Array, X: Array, relaxed: bool = False, mirror: bool = False) -> tuple[Array, ...]:
    """p3p without validation: y, X already (..., 3, 3) of one dtype and shape.

    ``relaxed=True`` (for initialising non-minimal solvers from noisy triplets): a pair of
    complex roots contributes its real part (noise near a double root makes real solutions
    complex) and the distance equations need not hold exactly; depths must still be
    positive. The result is an approximate pose, not a P3P solution.

    ``mirror=True`` also returns the solutions for the mirrored points -X (same distances,
    hence the same depths: only the world frame (X01, X02, n) becomes (-X01, -X02, n), i.e.
    R_m = R Rot_n(pi)), as ``(rot, tr, valid, rot_m, tr_m)`` with the same ``valid``; at no
    extra cost beyond the frame products.
    """
    xp = _ns(y, X)
    e = eps(y)
    tiny = e * 1e-3 if e < 1e-10 else 1e-30
    res_tol = 1e-6 if e < 1e-10 else 1e-3

    y0, y1, y2 = y[..., 0, :], y[..., 1, :], y[..., 2, :]
    X0, X1, X2 = X[..., 0, :], X[..., 1, :], X[..., 2, :]
    a01 = _dot(X0 - X1, X0 - X1)
    a02 = _dot(X0 - X2, X0 - X2)
    a12 = _dot(X1 - X2, X1 - X2)
    # relabel so that |X1 - X2| is the largest distance: swap 0<->2 if a01 is,
    # swap 0<->1 if a02 is (branch-free).
    sw02 = ((a01 > a02) & (a01 > a12))[..., None]
    sw01 = ((a01 <= a02) & (a02 > a12))[..., None]
    Xs = (xp.where(sw02, X2, xp.where(sw01, X1, X0)), xp.where(sw01, X0, X1), xp.where(sw02, X0, X2))
    ys = (xp.where(sw02, y2, xp.where(sw01, y1, y0)), xp.where(sw01, y0, y1), xp.where(sw02, y0, y2))
    X0, X1, X2 = Xs
    y0, y1, y2 = ys
    X01 = X0 - X1
    X02 = X0 - X2
    a01 = _dot(X01, X01)
    a02 = _dot(X02, X02)
    a12 = _dot(X1 - X2, X1 - X2)
    a12s = _safe(a12, tiny)
    a = a01 / a12s
    b = a02 / a12s
    m01 = _dot(y0, y1)
    m02 = _dot(y0, y2)
    m12 = _dot(y1, y2)

    # cubic whose root selects a degenerate conic of the pencil
    m12sq = 1.0 - m12 * m12
    m02sq = m02 * m02 - 1.0
    m01sq = m01 * m01 - 1.0
    ab = a * b
    m013 = -2.0 + 2.0 * m01 * m02 * m12
    k3 = b * b * m12sq + b * m02sq
    k3s = _safe(k3, tiny)
    k2 = ((a - 1.0) * m02sq + 2.0 * ab * m12sq + b * b * m12sq + b * m013) / k3s
    k1 = (a * a * m12sq + 2.0 * ab * m12sq + a * m013 + (b - 1.0) * m01sq) / k3s
    k0 = (a * a * m12sq + a * m01sq) / k3s
    s = _cubic_root(k2, k1, k0, tiny)

    # the degenerate conic C = p q^T + q p^T and its two lines p, q
    c00 = -a + s * (1.0 - b)
    c01 = -m02 * s
    c02 = a * m12 + b * m12 * s
    c11 = s + 1.0
    c12 = -m01
    c22 = -a - b * s + 1.0
    # minus the adjugate (symmetric), = (p x q)(p x q)^T up to a positive factor
    j00 = c12 * c12 - c11 * c22
    j11 = c02 * c02 - c00 * c22
    j22 = c01 * c01 - c00 * c11
    j01 = c01 * c22 - c02 * c12
    j02 = c02 * c11 - c01 * c12
    j12 = c00 * c12 - c02 * c01
    use0 = (j00 > j11) & (j00 > j22)
    use1 = (~use0) & (j11 > j22)
    col0 = xp.stack([j00, j01, j02], axis=-1)
    col1 = xp.stack([j01, j11, j12], axis=-1)
    col2 = xp.stack([j02, j12, j22], axis=-1)
    dmax = xp.where(use0, j00, xp.where(use1, j11, j22))
    conic_ok = dmax > tiny
    v = xp.where(use0[..., None], col0, xp.where(use1[..., None], col1, col2))
    v = v / xp.sqrt(xp.where(conic_ok, dmax, 1.0))[..., None]
    v1, v2 = v[..., 1], v[..., 2]
    # D = C + [v]_x is rank one: its first column and first row are the lines
    lines = (
        (c00, c01 + v2, c02 - v1),  # column 0: (D00, D10, D20)
        (c00, c01 - v2, c02 + v1),  # row 0: (D00, D01, D02)
    )

    # reciprocal frame of (X01, X02, X01 x X02)
    n = K.cross(X01, X02)
    det = _dot(n, n)
    frame_ok = det > (res_tol * 1e-4) * a12 * a12
    dets = _safe(det, tiny)[..., None]
    r0 = K.cross(X02, n) / dets
    r1 = K.cross(n, X01) / dets
    r2 = n / dets

    # both lines at once on a trailing axis of 2, then both roots: 4 slots on the last axis
    p0 = xp.stack([lines[0][0], lines[1][0]], axis=-1)
    p1 = xp.stack([lines[0][1], lines[1][1]], axis=-1)
    p2 = xp.stack([lines[0][2], lines[1][2]], axis=-1)
    a_, b_ = a[..., None], b[..., None]
    m01_, m02_, m12_ = m01[..., None], m02[..., None], m12[..., None]
    sw = xp.abs(p0) <= xp.abs(p1)
    # branch "sw": the line gives d0 = w0 d2 + w1 d1, roots tau = d1 / d2
    p1s = _safe(p1, tiny)
    w0s, w1s = -p0 / p1s, -p2 / p1s
    cas = w1s * w1s - b_
    cbs = 2.0 * (b_ * m12_ - m02_ * w1s + w0s * w1s) / _safe(cas, tiny)
    ccs = (w0s * w0s - 2.0 * m02_ * w0s - b_ + 1.0) / _safe(cas, tiny)
    # other branch: d2 = w0 d0 + w1 d1, roots tau = d1 / d0
    p0s = _safe(p0, tiny)
    w0n, w1n = -p1 / p0s, -p2 / p0s
    can = -a_ * w1n * w1n + 2.0 * a_ * m12_ * w1n - a_ + 1.0
    cbn = 2.0 * (a_ * m12_ * w0n - m01_ - a_ * w0n * w1n) / _safe(can, tiny)
    ccn = (1.0 - a_ * w0n * w0n) / _safe(can, tiny)
    cb = xp.where(sw, cbs, cbn)
    cc = xp.where(sw, ccs, ccn)
    ca_ok = xp.abs(xp.where(sw, cas, can)) > tiny
    line_ok = conic_ok[..., None] & ca_ok & (xp.maximum(xp.abs(p0), xp.abs(p1)) > tiny)
    t1, t2, ok1, ok2 = _quadratic_roots(cb, cc, tiny)
    if relaxed:
        ok1 = xp.ones_like(ok1)
    # slots: (line 0, root 1), (line 1, root 1), (line 0, root 2), (line 1, root 2)
    tau = xp.concat([t1, t2], axis=-1)
    ok = xp.concat([ok1, ok2], axis=-1)
    sw = xp.concat([sw, sw], axis=-1)
    line_ok = xp.concat([line_ok, line_ok], axis=-1)
    w0s, w1s = xp.concat([w0s, w0s], axis=-1), xp.concat([w1s, w1s], axis=-1)
    w0n, w1n = xp.concat([w0n, w0n], axis=-1), xp.concat([w1n, w1n], axis=-1)
    # sw: d2 from a12, d1 = tau d2, d0 on the line; else d0 from a01, d1 = tau d0
    q = tau * (tau - 2.0 * xp.where(sw, m12_, m01_)) + 1.0
    base = xp.sqrt(xp.where(sw, a12[..., None], a01[..., None]) / xp.where(q > tiny, q, 1.0))
    l1 = tau * base
    l0 = xp.where(sw, w0s * base + w1s * l1, base)
    l2 = xp.where(sw, base, w0n * base + w1n * l1)
    good = line_ok & ok & (tau > 0) & (q > tiny) & (l0 > 0) & (l2 > 0)
    l0 = xp.where(good, l0, 1.0)
    l1 = xp.where(good, l1, 1.0)
    l2 = xp.where(good, l2, 1.0)
    A01, A02, A12 = a01[..., None], a02[..., None], a12[..., None]
    k0, k1, k2 = l0, l1, l2
    # two Newton steps suffice for an initialiser (relaxed: LM follows), three for exact P3P
    l0, l1, l2 = _refine_depths(l0, l1, l2, A01, A02, A12, m01_, m02_, m12_, tiny,
                                iterations=2 if relaxed else 3)
    resid = _depth_residual(l0, l1, l2, A01, A02, A12, m01_, m02_, m12_) / a12s[..., None]
    if relaxed:
        res0 = _depth_residual(k0, k1, k2, A01, A02, A12, m01_, m02_, m12_) / a12s[..., None]
        keep = (res0 < resid) | ~xp.isfinite(resid)
        l0, l1, l2 = xp.where(keep, k0, l0), xp.where(keep, k1, l1), xp.where(keep, k2, l2)
        resid = xp.zeros_like(resid)
    good = (
        good
        & frame_ok[..., None]
        & (l0 > 0)
        & (l1 > 0)
        & (l2 > 0)
        & (resid < res_tol)
        & xp.isfinite(l0 + l1 + l2)
    )
    Y0, Y1, Y2 = y0[..., None, :], y1[..., None, :], y2[..., None, :]
    c0 = l0[..., None] * Y0
    u1 = c0 - l1[..., None] * Y1
    u2 = c0 - l2[..., None] * Y2
    u3 = K.cross(u1, u2)
    # R = sum_k u_k (x) r^k (camera-frame frame vectors times the reciprocal world frame)
    R0, R1, R2 = r0[..., None, None, :], r1[..., None, None, :], r2[..., None, None, :]
    Rp = u1[..., :, None] * R0 + u2[..., :, None] * R1  # the in-plane part
    Rn = u3[..., :, None] * R2
    eye = xp.eye(3, dtype=Rp.dtype, device=_device(Rp))
    g4 = good[..., None, None]
    if not mirror:
        R = xp.where(g4, Rp + Rn, eye)
        rot = K.matrix_to_rotor(R)
        tr = c0 - K.rotor_apply(rot, X0[..., None, :])
        ok = xp.all(xp.isfinite(rot), axis=-1) & xp.all(xp.isfinite(tr), axis=-1)
    else:
        # -X: the frame vectors X01, X02 flip sign and n does not; both in one conversion
        R = xp.stack([xp.where(g4, Rp + Rn, eye), xp.where(g4, Rn - Rp, eye)], axis=0)
        rot = K.matrix_to_rotor(R)
        sgn = xp.reshape(xp.asarray([1.0, -1.0], dtype=Rp.dtype, device=_device(Rp)),
                         (2,) + (1,) * (X0.ndim + 1))
        tr = c0 - K.rotor_apply(rot, sgn * X0[..., None, :])
        ok = xp.all(xp.isfinite(rot), axis=-1) & xp.all(xp.isfinite(tr), axis=-1)
        ok = ok[0] & ok[1]
    good = good & ok
    ident = xp.concat([xp.ones_like(rot[..., :1]), xp.zeros_like(rot[..., 1:])], axis=-1)
    rot = xp.where(good[..., None], rot, ident)
    tr = xp.where(good[..., None], tr, 0.0)
    if mirror:
        return rot[0], tr[0], good, rot[1], tr[1]
    return rot, tr, good


def _device(x: Array) -> Any:
    return array_api_compat.device(x)
