"""Homographies from point correspondences, and their decomposition into motion and plane.

Model (pixels or normalised points, homogeneous): x2_k ~ H x1_k.

* :func:`homography_dlt`: the (weighted) normalised DLT: in Hartley-normalised
  coordinates each pair gives two rows of A h = 0, (x2 x (H x1))_{1,2} = 0; h is the
  smallest eigenvector of A^T W A (the smallest right singular vector for the 4-point
  minimal case), H = T2^-1 H' T1 (Hartley & Zisserman, "Multiple View Geometry", 2nd ed.,
  alg. 4.2).
* :func:`decompose_homography`: for a calibrated H = R + t n^T / d (X2 = R X1 + t, plane
  n^T X1 = d > 0 in camera 1), scaled so that its middle singular value is 1, the SVD
  method of Ma, Soatto, Kosecka & Sastry, "An Invitation to 3-D Vision", 2004, sec. 5.3.3
  (Faugeras & Lustman 1988): with H^T H = V diag(s1^2, 1, s3^2) V^T,
  u_{1,2} = (sqrt(1 - s3^2) v1 +- sqrt(s1^2 - 1) v3) / sqrt(s1^2 - s3^2), and
  R = [H v2, H u, H v2 x H u] [v2, u, v2 x u]^T, n = v2 x u, t / d = (H - R) n, plus the
  sign-flipped (n, t): four solutions, the set ``cv2.decomposeHomographyMat`` returns.
  Points select the physically valid ones: in front of camera 1 (n^T x1 > 0) and of
  camera 2 ((R n)^T x2 > 0).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .fundamental import _apply_h, hartley_normalisation

__all__ = ["homography_dlt", "homography_rows", "decompose_homography", "visible_solutions"]


def homography_rows(q1: np.ndarray, q2: np.ndarray) -> np.ndarray:
    """(..., 2N, 9) rows of the DLT system for homogeneous points q1, q2 (..., N, 3)."""
    z = np.zeros_like(q1)
    r1 = np.concatenate([z, -q2[..., 2:3] * q1, q2[..., 1:2] * q1], -1)
    r2 = np.concatenate([q2[..., 2:3] * q1, z, -q2[..., 0:1] * q1], -1)
    return np.concatenate([r1, r2], -2)


def homography_dlt(p1: Any, p2: Any, w: Any = None) -> np.ndarray:
    """Normalised (weighted) DLT homography (..., 3, 3), scaled so that H[2, 2] >= 0 and
    |H| = 1.

    Args:
        p1, p2: (..., N, 2) points, N >= 4 of positive weight.
        w: optional (..., N) non-negative weights.
    """
    p1 = np.asarray(p1, np.float64)
    p2 = np.asarray(p2, np.float64)
    n = p1.shape[-2]
    T1 = hartley_normalisation(p1, w if w is None else np.asarray(w, np.float64))
    T2 = hartley_normalisation(p2, w if w is None else np.asarray(w, np.float64))
    A = homography_rows(_apply_h(T1, p1), _apply_h(T2, p2))
    if n == 4 and w is None:
        _, _, vh = np.linalg.svd(A, full_matrices=True)
        h = vh[..., 8, :]
    else:
        ww = np.ones(p1.shape[:-1]) if w is None else np.asarray(w, np.float64)
        w2 = np.concatenate([ww, ww], -1)
        M = np.swapaxes(A, -1, -2) @ (w2[..., :, None] * A)
        _, v = np.linalg.eigh(M)
        h = v[..., :, 0]
    Hn = h.reshape(h.shape[:-1] + (3, 3))
    H = np.linalg.solve(T2, Hn @ T1)
    H = H / np.linalg.norm(H, axis=(-2, -1), keepdims=True)
    return H * np.where(H[..., 2, 2] < 0, -1.0, 1.0)[..., None, None]


def decompose_homography(H: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The four (R, t/d, n) of a calibrated homography (normalised coordinates).

    Args:
        H: (..., 3, 3) with x2 ~ H x1 in normalised coordinates (any non-zero scale).

    Returns:
        ``(R (..., 4, 3, 3), t (..., 4, 3), n (..., 4, 3), rotation_only (...))``: t is
        the translation over the plane distance d; ``rotation_only`` marks H ~ R (no
        parallax, s1 = s3): then all four slots hold (R, 0, e3).
    """
    H = np.asarray(H, np.float64)
    s = np.linalg.svd(H, compute_uv=False)
    Hn = H / s[..., 1, None, None]
    Hn = Hn * np.sign(np.linalg.det(Hn))[..., None, None]  # det > 0: cameras on one side
    S, V = np.linalg.eigh(np.swapaxes(Hn, -1, -2) @ Hn)  # ascending: s3^2, 1, s1^2
    s3, s1 = S[..., 0], S[..., 2]
    v1, v2, v3 = V[..., :, 2], V[..., :, 1], V[..., :, 0]
    gap = s1 - s3
    rot_only = gap < 1e-10
    den = np.sqrt(np.where(rot_only, 1.0, gap))
    a = np.sqrt(np.maximum(1.0 - s3, 0.0))[..., None]
    b = np.sqrt(np.maximum(s1 - 1.0, 0.0))[..., None]
    outs = []
    for sign in (1.0, -1.0):
        u = (a * v1 + sign * b * v3) / den[..., None]
        Hv2 = (Hn @ v2[..., None])[..., 0]
        Hu = (Hn @ u[..., None])[..., 0]
        Ub = np.stack([v2, u, np.cross(v2, u)], -1)
        Wb = np.stack([Hv2, Hu, np.cross(Hv2, Hu)], -1)
        R = Wb @ np.swapaxes(Ub, -1, -2)
        nrm = np.cross(v2, u)
        t = ((Hn - R) @ nrm[..., None])[..., 0]
        outs.append((R, t, nrm))
    (R1, t1, n1), (R2, t2, n2) = outs
    # a polar projection keeps R a rotation when s1 ~ s3 loses digits
    Rs = np.stack([R1, R1, R2, R2], -3)
    U_, _, Vt_ = np.linalg.svd(Rs)
    Rs = U_ @ Vt_
    ts = np.stack([t1, -t1, t2, -t2], -2)
    ns = np.stack([n1, -n1, n2, -n2], -2)
    # orient the normals towards camera 1 first (n_z > 0 in the first and third slots)
    Ur, _, Vr = np.linalg.svd(Hn)
    Rrot = Ur @ Vr
    Rs = np.where(rot_only[..., None, None, None], Rrot[..., None, :, :], Rs)
    ts = np.where(rot_only[..., None, None], 0.0, ts)
    ns = np.where(rot_only[..., None, None], np.array([0.0, 0.0, 1.0]), ns)
    return Rs, ts, ns, rot_only


def visible_solutions(R: np.ndarray, n: np.ndarray, x1: np.ndarray, x2: np.ndarray,
                      w: np.ndarray | None = None) -> np.ndarray:
    """(..., 4) bool: the plane is in front of both cameras for every (weighted) point:
    n^T x1 > 0 and (R n)^T x2 > 0 (OpenCV's ``filterHomographyDecompByVisibleRefpoints``)."""
    d1 = np.einsum("...sk,...nk->...sn", n, x1)
    rn = (R @ n[..., :, None])[..., 0]
    d2 = np.einsum("...sk,...nk->...sn", rn, x2)
    ok = (d1 > 0) & (d2 > 0)
    if w is not None:
        ok = ok | (w[..., None, :] <= 0)
    return np.all(ok, -1)
