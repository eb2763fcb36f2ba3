"""Two-view triangulation and the essential-matrix decomposition with its cheirality test.

Cameras: camera 1 at the origin, camera 2 with X2 = R X1 + t (cam2_from_cam1); x1, x2
are bearings or homogeneous normalised image points (..., N, 3) (rays lambda x).

* :func:`midpoint`: the point halfway between the closest points of the two rays
  lambda1 x1 and R^T (lambda2 x2 - t) (Hartley & Sturm, "Triangulation", CVIU 1997, sec. 5.3):
  [R x1, -x2] (lambda1, lambda2)^T = -t in least squares.
* :func:`linear_eigen`: the homogeneous X minimising |[x1]x P1 X|^2 + |[x2]x P2 X|^2 with
  |X| = 1, P1 = [I | 0], P2 = [R | t] (Hartley & Zisserman, "Multiple View Geometry",
  2nd ed., sec. 12.2), the smallest eigenvector of a 4x4 matrix.
* :func:`optimal`: Lindstrom's niter2 ("Triangulation made easy", CVPR 2010): the smallest
  correction of the normalised points (x/z) that satisfies x2^T E x1 = 0 exactly (two
  Newton-like steps, practically the Hartley-Sturm optimum), then the exact depths of
  the corrected rays.
* :func:`pose_from_essential`: E = U diag(1, 1, 0) V^T gives R in {U W V^T, U W^T V^T}
  and t = +-u3 (Hartley & Zisserman sec. 9.6.2); the one of the four with the most
  points in front of both cameras (positive midpoint depths) wins, as OpenCV's
  ``recoverPose``.

All functions are vectorised numpy (float64) over leading batch axes.
"""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = ["midpoint", "linear_eigen", "optimal", "ray_depths", "pose_from_essential",
           "skew", "METHODS"]

METHODS = ("optimal", "midpoint", "linear")
_W = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])


def skew(t: np.ndarray) -> np.ndarray:
    """[t]x (..., 3, 3) with [t]x v = t x v."""
    z = np.zeros_like(t[..., 0])
    return np.stack([np.stack([z, -t[..., 2], t[..., 1]], -1),
                     np.stack([t[..., 2], z, -t[..., 0]], -1),
                     np.stack([-t[..., 1], t[..., 0], z], -1)], -2)


def _apply(R: np.ndarray, x: np.ndarray) -> np.ndarray:
    """R (..., 3, 3) applied to points x (..., N, 3)."""
    return x @ np.swapaxes(R, -1, -2)


def ray_depths(R: np.ndarray, t: np.ndarray, x1: np.ndarray, x2: np.ndarray) -> np.ndarray:
    """Midpoint depths (..., N, 2) along x1 and x2: argmin |l1 R x1 + t - l2 x2|.

    Parallel rays (no parallax) get depth 0 (never 'in front').
    """
    a = _apply(R, x1)
    tt = t[..., None, :]
    aa = np.sum(a * a, -1)
    bb = np.sum(x2 * x2, -1)
    ab = np.sum(a * x2, -1)
    at = np.sum(a * tt, -1)
    bt = np.sum(x2 * tt, -1)
    det = aa * bb - ab * ab
    ok = det > 1e-14 * aa * bb
    ds = np.where(ok, det, 1.0)
    l1 = np.where(ok, (-at * bb + ab * bt) / ds, 0.0)
    l2 = np.where(ok, (aa * bt - ab * at) / ds, 0.0)
    return np.stack([l1, l2], -1)


def midpoint(R: np.ndarray, t: np.ndarray, x1: np.ndarray, x2: np.ndarray) -> np.ndarray:
    """Midpoint triangulation: points (..., N, 3) in camera 1's frame."""
    lam = ray_depths(R, t, x1, x2)
    p1 = lam[..., 0, None] * x1
    p2 = _apply(np.swapaxes(R, -1, -2), lam[..., 1, None] * x2 - t[..., None, :])
    return 0.5 * (p1 + p2)


def linear_eigen(R: np.ndarray, t: np.ndarray, x1: np.ndarray, x2: np.ndarray) -> np.ndarray:
    """Linear-eigen (DLT) triangulation: points (..., N, 3) in camera 1's frame.

    Points at infinity (homogeneous w ~ 0) come back along the ray at a large finite depth.
    """
    n1 = x1 / np.linalg.norm(x1, axis=-1, keepdims=True)
    n2 = x2 / np.linalg.norm(x2, axis=-1, keepdims=True)
    P1 = np.concatenate([np.eye(3), np.zeros((3, 1))], -1)
    P2 = np.concatenate([R, t[..., :, None]], -1)[..., None, :, :]
    A1 = skew(n1) @ P1  # (..., N, 3, 4)
    A2 = skew(n2) @ P2
    M = np.swapaxes(A1, -1, -2) @ A1 + np.swapaxes(A2, -1, -2) @ A2
    _, v = np.linalg.eigh(M)
    X = v[..., :, 0]
    w = X[..., 3]
    far = np.abs(w) < 1e-12 * np.linalg.norm(X[..., :3], axis=-1)
    ws = np.where(far, 1.0, w)
    P = X[..., :3] / ws[..., None]
    return np.where(far[..., None], 1e12 * X[..., :3] * np.sign(X[..., 2:3] + 1e-300), P)


def optimal(R: np.ndarray, t: np.ndarray, x1: np.ndarray, x2: np.ndarray) -> np.ndarray:
    """Optimal (Lindstrom niter2) triangulation of normalised points: (..., N, 3) in camera 1.

    x1, x2 must have positive z (they are divided by it); the correction minimises the
    squared distance on the normalised image planes.
    """
    from .triangulate import skew as _skew

    E = _skew(t) @ R  # x2^T E x1 = 0
    p1 = x1 / x1[..., 2:3]
    p2 = x2 / x2[..., 2:3]
    Ee = E[..., None, :, :]
    # Lindstrom's x^T E x' = 0 with x = p2, x' = p1
    n = (Ee @ p1[..., :, None])[..., :2, 0]  # S E x'
    nprime = (np.swapaxes(Ee, -1, -2) @ p2[..., :, None])[..., :2, 0]  # S E^T x
    Et = E[..., None, :2, :2]
    a = np.sum(n * (Et @ nprime[..., :, None])[..., 0], -1)
    b = 0.5 * (np.sum(n * n, -1) + np.sum(nprime * nprime, -1))
    c = np.sum(p2 * (Ee @ p1[..., :, None])[..., 0], -1)
    d = np.sqrt(np.maximum(b * b - a * c, 0.0))
    den = b + d
    lam = np.where(den > 0, c / np.where(den > 0, den, 1.0), 0.0)
    dx = lam[..., None] * n
    dxp = lam[..., None] * nprime
    n = n - (Et @ dxp[..., :, None])[..., 0]
    nprime = nprime - (np.swapaxes(Et, -1, -2) @ dx[..., :, None])[..., 0]
    nn = np.sum(n * n, -1) + np.sum(nprime * nprime, -1)
    lam = np.where(nn > 0, lam * 2.0 * d / np.where(nn > 0, nn, 1.0), 0.0)
    q2 = np.array(np.broadcast_to(p2, lam.shape + (3,)))  # the poses' batch may broadcast the points
    q1 = np.array(np.broadcast_to(p1, lam.shape + (3,)))
    q2[..., :2] -= lam[..., None] * n
    q1[..., :2] -= lam[..., None] * nprime
    # exact depth of the corrected rays: q2 x (l1 R q1 + t) = 0
    a1 = np.cross(q2, _apply(R, q1))
    b1 = np.cross(q2, np.broadcast_to(t[..., None, :], q2.shape))
    aa = np.sum(a1 * a1, -1)
    ok = aa > 1e-30
    l1 = np.where(ok, -np.sum(a1 * b1, -1) / np.where(ok, aa, 1.0), 1e12)
    return l1[..., None] * q1


def pose_from_essential(E: np.ndarray, x1: np.ndarray, x2: np.ndarray
                        ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The decomposition of E with the most points in front of both cameras.

    Args:
        E: (..., 3, 3) essential matrices; x1, x2: (..., N, 3) rays (batch dims broadcast).

    Returns:
        ``(R (..., 3, 3), t (..., 3) unit, num_in_front (...) int, depths (..., N, 2))``.
    """
    U, _, Vt = np.linalg.svd(E)
    U = U * np.sign(np.linalg.det(U))[..., None, None]
    Vt = Vt * np.sign(np.linalg.det(Vt))[..., None, None]
    Ra = U @ _W @ Vt
    Rb = U @ _W.T @ Vt
    u3 = U[..., :, 2]
    Rs = np.stack([Ra, Ra, Rb, Rb], -3)  # (..., 4, 3, 3)
    ts = np.stack([u3, -u3, u3, -u3], -2)  # (..., 4, 3)
    lam = ray_depths(Rs, ts, x1[..., None, :, :], x2[..., None, :, :])  # (..., 4, N, 2)
    front = np.sum((lam[..., 0] > 0) & (lam[..., 1] > 0), -1)  # (..., 4)
    k = np.argmax(front, axis=-1)
    R = np.take_along_axis(Rs, k[..., None, None, None], -3)[..., 0, :, :]
    t = np.take_along_axis(ts, k[..., None, None], -2)[..., 0, :]
    nf = np.take_along_axis(front, k[..., None], -1)[..., 0]
    depths = np.take_along_axis(lam, k[..., None, None, None], -3)[..., 0, :, :]
    return R, t, nf, depths
