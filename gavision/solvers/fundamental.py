"""Fundamental and essential matrices from point correspondences: 7-point and 8-point.

Epipolar constraint (pixels or normalised points, homogeneous 3-vectors):

    x2_k^T F x1_k = 0,    rank F = 2.

* :func:`hartley_normalisation`: T = [[s, 0, -s cx], [0, s, -s cy], [0, 0, 1]] with the
  centroid c and s = sqrt(2) / (mean distance to c) (Hartley, "In defense of the
  eight-point algorithm", PAMI 1997).
* :func:`fundamental_eight_point`: the (weighted) least-squares F minimising
  sum w_k (x2_k^T F x1_k)^2 with |F| = 1 in Hartley-normalised coordinates (smallest
  eigenvector of the 9x9 moment matrix A^T W A, A_k = outer(x2_k, x1_k)), rank 2 enforced
  by zeroing the smallest singular value, then denormalised: F = T2^T F' T1.
* :func:`fundamental_seven_point`: the 2-dimensional null space F = a F1 + (1 - a) F2 of
  seven constraints and the real roots of the cubic det F(a) = 0 (Hartley & Zisserman,
  "Multiple View Geometry", 2nd ed., sec. 11.1.2): up to three solutions.
* :func:`essential_eight_point`: the eight-point estimate on normalised points projected
  onto the essential manifold (singular values (1, 1, 0)) (Hartley & Zisserman sec. 9.6).

All functions are vectorised numpy (float64) over leading batch axes; matrices are scaled
to unit Frobenius norm (sign arbitrary).
"""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = ["hartley_normalisation", "fundamental_eight_point", "fundamental_seven_point",
           "essential_eight_point", "epipolar_rows"]


def hartley_normalisation(p: np.ndarray, w: np.ndarray | None = None) -> np.ndarray:
    """T (..., 3, 3) moving the (weighted) centroid of 2D points p (..., N, 2) to the origin
    and their mean distance to sqrt(2)."""
    if w is None:
        w = np.ones(p.shape[:-1])
    sw = np.maximum(np.sum(w, -1), 1e-300)
    c = np.sum(w[..., None] * p, -2) / sw[..., None]
    dist = np.sum(w * np.linalg.norm(p - c[..., None, :], axis=-1), -1) / sw
    s = np.sqrt(2.0) / np.where(dist > 0, dist, 1.0)
    T = np.zeros(p.shape[:-2] + (3, 3))
    T[..., 0, 0] = s
    T[..., 1, 1] = s
    T[..., 0, 2] = -s * c[..., 0]
    T[..., 1, 2] = -s * c[..., 1]
    T[..., 2, 2] = 1.0
    return T


def _apply_h(T: np.ndarray, p: np.ndarray) -> np.ndarray:
    """T (..., 3, 3) applied to 2D points (..., N, 2) -> homogeneous (..., N, 3)."""
    q = p @ np.swapaxes(T[..., :2, :2], -1, -2) + T[..., None, :2, 2]
    return np.concatenate([q, np.ones(q.shape[:-1] + (1,))], -1)


def epipolar_rows(x1: np.ndarray, x2: np.ndarray) -> np.ndarray:
    """Rows (..., N, 9) of the epipolar system: row . F.ravel() = x2^T F x1."""
    return (x2[..., :, :, None] * x1[..., :, None, :]).reshape(x1.shape[:-1] + (9,))


def _rank2(F: np.ndarray) -> np.ndarray:
    U, s, Vt = np.linalg.svd(F)
    s = s.copy()
    s[..., 2] = 0.0
    return (U * s[..., None, :]) @ Vt


def _unit(F: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(F, axis=(-2, -1), keepdims=True)
    return F / np.where(n > 0, n, 1.0)


def fundamental_eight_point(p1: Any, p2: Any, w: Any = None) -> np.ndarray:
    """Normalised (weighted) eight-point fundamental matrix, (..., 3, 3) with rank 2.

    Args:
        p1, p2: (..., N, 2) points (pixels), N >= 8 points of positive weight.
        w: optional (..., N) non-negative weights.
    """
    p1 = np.asarray(p1, np.float64)
    p2 = np.asarray(p2, np.float64)
    w = np.ones(p1.shape[:-1]) if w is None else np.asarray(w, np.float64)
    T1 = hartley_normalisation(p1, w)
    T2 = hartley_normalisation(p2, w)
    A = epipolar_rows(_apply_h(T1, p1), _apply_h(T2, p2))
    M = np.swapaxes(A, -1, -2) @ (w[..., :, None] * A)
    _, v = np.linalg.eigh(M)
    F = _rank2(v[..., :, 0].reshape(v.shape[:-2] + (3, 3)))
    return _unit(np.swapaxes(T2, -1, -2) @ F @ T1)


def essential_eight_point(x1: Any, x2: Any, w: Any = None) -> np.ndarray:
    """Eight-point essential matrix from normalised points (x / z) (..., N, 2): (..., 3, 3)
    with singular values proportional to (1, 1, 0)."""
    F = fundamental_eight_point(x1, x2, w)
    U, _, Vt = np.linalg.svd(F)
    return (U * np.array([1.0, 1.0, 0.0])[..., None, :]) @ Vt / np.sqrt(2.0)


def fundamental_seven_point(p1: Any, p2: Any) -> tuple[np.ndarray, np.ndarray]:
    """Seven-point fundamental matrices: ``(F (..., 3, 3, 3), valid (..., 3))``.

    Args:
        p1, p2: (..., 7, 2) points (pixels).

    Returns up to three rank-2 solutions per problem (one per real root of the cubic);
    invalid slots hold finite garbage.
    """
    p1 = np.asarray(p1, np.float64)
    p2 = np.asarray(p2, np.float64)
    T1 = hartley_normalisation(p1)
    T2 = hartley_normalisation(p2)
    A = epipolar_rows(_apply_h(T1, p1), _apply_h(T2, p2))  # (..., 7, 9)
    _, s, vh = np.linalg.svd(A, full_matrices=True)
    F1 = vh[..., 7, :].reshape(vh.shape[:-2] + (3, 3))
    F2 = vh[..., 8, :].reshape(vh.shape[:-2] + (3, 3))
    # det(a F1 + (1 - a) F2) = c3 a^3 + c2 a^2 + c1 a + c0, from four evaluations
    at = np.array([0.0, 1.0, -1.0, 2.0])
    dets = np.linalg.det(at[:, None, None] * F1[..., None, :, :]
                         + (1.0 - at)[:, None, None] * F2[..., None, :, :])  # (..., 4)
    V = np.vander(at, 4)  # columns a^3, a^2, a, 1
    c = dets @ np.linalg.inv(V).T  # (..., 4): c3, c2, c1, c0
    # roots as eigenvalues of the companion matrix (scaled by the largest coefficient)
    lead = c[..., 0]
    cubic = np.abs(lead) > 1e-12 * np.max(np.abs(c), axis=-1)
    ls = np.where(cubic, lead, 1.0)
    comp = np.zeros(c.shape[:-1] + (3, 3))
    comp[..., 0, :] = -c[..., 1:] / ls[..., None]
    comp[..., 1, 0] = 1.0
    comp[..., 2, 1] = 1.0
    comp = np.where(np.isfinite(comp), comp, 0.0)
    roots = np.linalg.eigvals(comp)  # (..., 3)
    real = cubic[..., None] & (np.abs(roots.imag) <= 1e-8 * (1.0 + np.abs(roots.real)))
    a = np.where(real, roots.real, 0.0)
    # one Newton step on the cubic polishes the companion-matrix roots
    poly = lambda z: ((c[..., 0, None] * z + c[..., 1, None]) * z + c[..., 2, None]) * z + c[..., 3, None]
    dpoly = lambda z: (3.0 * c[..., 0, None] * z + 2.0 * c[..., 1, None]) * z + c[..., 2, None]
    dp = dpoly(a)
    a = np.where(real & (np.abs(dp) > 0), a - poly(a) / np.where(np.abs(dp) > 0, dp, 1.0), a)
    F = a[..., :, None, None] * F1[..., None, :, :] + (1.0 - a)[..., :, None, None] * F2[..., None, :, :]
    F = np.swapaxes(T2, -1, -2)[..., None, :, :] @ F @ T1[..., None, :, :]
    F = _unit(F)
    # a rank-deficient system (null space of dimension > 2: coincident points, or all seven
    # on a plane seen without noise, where F = [e2]x H for every e2) has no seven-point
    # solution; the rule of fundamental.h's pivoted null space (relative tolerance 1e-13)
    full = s[..., 6] > 1e-13 * s[..., 0]
    valid = real & full[..., None] & np.all(np.isfinite(F), axis=(-2, -1))
    return np.where(valid[..., None, None], F, 0.0), valid
