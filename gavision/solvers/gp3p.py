"""Minimal generalized absolute pose (gP3P): three rays of a multi-camera rig, three world points.

Each ray is an origin ``o_k`` (the centre of the camera that saw it, rig frame) and a unit
direction ``d_k`` (its bearing rotated into the rig frame); the pose rig_from_world (R, t)
maps the world point onto the ray at a positive depth:

    R X_k R~ + t = o_k + lambda_k d_k,    lambda_k > 0,   k = 1, 2, 3.

Distances are invariant, so the depths solve three quadrics (Nistér & Stewénius, "A
minimal solution to the generalised 3-point pose problem", J. Math. Imaging Vis. 27,
2007, reduce the same system to an octic):

    |o_i + lambda_i d_i - o_j - lambda_j d_j|^2 = |X_i - X_j|^2,   (i, j) in {12, 13, 23}.

Elimination. Subtracting the (1,3) equation from the (1,2) one leaves lambda_1 L = -Q with
L linear and Q quadratic in (lambda_2, lambda_3); substituting lambda_1 = -Q / L into the
(1,2) equation gives F(lambda_2, lambda_3) = 0 of total degree 4, and the (2,3) equation
G = 0 is quadratic. Their resultant in lambda_2, the determinant of the 6 x 6 Sylvester
matrix, is a polynomial of degree <= 8 in lambda_3 (Bézout): it is evaluated at 16 points
on a circle of radius rho (a depth scale of the sample) and its coefficients recovered
exactly by a discrete Fourier transform (a perfectly conditioned interpolation), its roots
are the eigenvalues of the companion matrix, and each real root gives lambda_2 (the root of
G that zeroes F), lambda_1 = -Q / L, three Newton steps on the three quadrics, and the pose
by the rigid three-point solver. Up to 8 candidates; a central rig (all origins equal) is
the ordinary P3P and is handled by the same equations.

Everything is vectorised over leading batch dimensions (numpy; the generic RANSAC calls it
on (problems, hypotheses) at once).
"""

from __future__ import annotations

import numpy as np

from ..kernels.rotor import rotor_to_matrix
from .rigid import rigid_from_three_points

__all__ = ["gp3p", "MAX_SOLUTIONS"]

MAX_SOLUTIONS = 8
_NEVAL = 16


def _pair_coeffs(o: np.ndarray, d: np.ndarray, D2: np.ndarray, i: int, j: int):
    """|o_i + a d_i - o_j - b d_j|^2 - D_ij = a^2 + b^2 + c_ab a b + c_a a + c_b b + c_0."""
    dij = o[..., i, :] - o[..., j, :]
    cab = -2.0 * np.sum(d[..., i, :] * d[..., j, :], -1)
    ca = 2.0 * np.sum(d[..., i, :] * dij, -1)
    cb = -2.0 * np.sum(d[..., j, :] * dij, -1)
    c0 = np.sum(dij * dij, -1) - D2
    return cab, ca, cb, c0


def gp3p(origins: np.ndarray, directions: np.ndarray, points3d: np.ndarray):
    """All rig_from_world poses that put three world points on three rays.

    Args:
        origins: (..., 3, 3) ray origins o_k (rig frame), one per row.
        directions: (..., 3, 3) unit ray directions d_k (rig frame), one per row.
        points3d: (..., 3, 3) world points X_k, one per row.

    Returns:
        ``(rotors (..., 8, 4), translations (..., 8, 3), valid (..., 8))``: rig_from_world
        candidates with R X_k R~ + t = o_k + lambda_k d_k, lambda_k > 0; invalid slots hold
        the identity and zero (finite). Degenerate samples (collinear points, parallel
        rays through one point) give no valid slot.

    Example (a two-camera rig, baseline 0.5 along x; the identity pose is a solution):
        >>> import numpy as np
        >>> X = np.array([[0.0, 0.0, 5.0], [1.0, 0.2, 6.0], [-0.3, 1.0, 5.5]])
        >>> o = np.array([[0.0, 0, 0], [0.5, 0, 0], [0.5, 0, 0]])
        >>> d = (X - o) / np.linalg.norm(X - o, axis=-1, keepdims=True)
        >>> rot, t, ok = gp3p(o, d, X)
        >>> bool(np.any(ok & (np.abs(rot[:, 0]) > 1 - 1e-9) & (np.abs(t).max(-1) < 1e-8)))
        True
    """
    o = np.asarray(origins, dtype=np.float64)
    d = np.asarray(directions, dtype=np.float64)
    X = np.asarray(points3d, dtype=np.float64)
    o, d, X = np.broadcast_arrays(o, d, X)
    batch = o.shape[:-2]
    # scale: the triangle's size, so the depths and the polynomial are O(1)-conditioned
    Xc = X - X[..., :1, :]
    s = np.sqrt(np.maximum(np.sum(Xc * Xc, (-1, -2)), 1e-300))[..., None, None]
    o_ = (o - o[..., :1, :]) / s
    X_ = Xc / s
    D2 = lambda i, j: np.sum((X_[..., i, :] - X_[..., j, :]) ** 2, -1)  # noqa: E731
    # (1,2): l1^2 + l2^2 + a l1 l2 + b l1 + c l2 + e;   (1,3) likewise with l3
    a12, b12, c12, e12 = _pair_coeffs(o_, d, D2(0, 1), 0, 1)
    a13, b13, c13, e13 = _pair_coeffs(o_, d, D2(0, 2), 0, 2)
    a23, b23, c23, e23 = _pair_coeffs(o_, d, D2(1, 2), 1, 2)

    # a depth scale: chord / angle for each pair, the median of the three
    def chord(i, j):
        return np.sqrt(D2(i, j)) / np.maximum(np.linalg.norm(d[..., i, :] - d[..., j, :], axis=-1), 1e-12)

    rho = np.median(np.stack([chord(0, 1), chord(0, 2), chord(1, 2)], -1), -1)
    rho = np.where(np.isfinite(rho) & (rho > 0), rho, 1.0)
    z = rho[..., None] * np.exp(2j * np.pi * np.arange(_NEVAL) / _NEVAL)  # (..., 16) values of l3

    def polys(l3):
        """F and G as polynomials in l2 (coefficients, highest first) at given l3."""
        ex = lambda v: v[..., None]  # noqa: E731
        # L l1 + Qv = 0 with L = a12 l2 + b12 - a13 l3 - b13,
        # Qv = l2^2 + c12 l2 + e12 - l3^2 - c13 l3 - e13
        L1, L0 = ex(a12) + 0 * l3, ex(b12) - ex(a13) * l3 - ex(b13)
        Q2, Q1, Q0 = 1.0 + 0 * l3, ex(c12) + 0 * l3, ex(e12) - l3 * l3 - ex(c13) * l3 - ex(e13)
        # F = Q^2 - Q L (a12 l2 + b12) + L^2 (l2^2 + c12 l2 + e12)   (times L^2, l1 = -Q/L)
        Qp = np.stack([Q2, Q1, Q0], -1)
        Lp = np.stack([L1, L0], -1)
        A = np.stack([ex(a12) + 0 * l3, ex(b12) + 0 * l3], -1)
        Bp = np.stack([1.0 + 0 * l3, ex(c12) + 0 * l3, ex(e12) + 0 * l3], -1)
        F = _pmul(Qp, Qp) - _pmul(_pmul(Qp, Lp), A) + _pmul(_pmul(Lp, Lp), Bp)  # (..., 16, 5)
        # G = l2^2 + l3^2 + a23 l2 l3 + b23 l2 + c23 l3 + e23 (quadratic in l2)
        G = np.stack([1.0 + 0 * l3, ex(a23) * l3 + ex(b23), l3 * l3 + ex(c23) * l3 + ex(e23)], -1)
        return F, G, (L1, L0), (Q2, Q1, Q0)

    F, G, _, _ = polys(z)
    # Sylvester matrix of F (degree 4) and G (degree 2) in l2: 6 x 6
    S = np.zeros(F.shape[:-1] + (6, 6), dtype=np.complex128)
    for r in range(2):
        S[..., r, r:r + 5] = F
    for r in range(4):
        S[..., 2 + r, r:r + 3] = G
    vals = np.linalg.det(S)  # (..., 16) resultant at l3 = rho w^k
    # coefficients of R(rho x) in x (lowest first) by the DFT on the unit circle
    coef = np.fft.fft(vals, axis=-1) / _NEVAL
    c = coef[..., :MAX_SOLUTIONS + 1].real  # degree <= 8; imaginary parts are rounding
    scale = np.max(np.abs(c), -1, keepdims=True)
    c = c / np.where(scale > 0, scale, 1.0)
    lead = c[..., MAX_SOLUTIONS]
    lead = np.where(np.abs(lead) < 1e-13, np.where(lead < 0, -1e-13, 1e-13), lead)
    comp = np.zeros(batch + (MAX_SOLUTIONS, MAX_SOLUTIONS))
    comp[..., 1:, :-1] = np.eye(MAX_SOLUTIONS - 1)
    comp[..., :, -1] = -c[..., :MAX_SOLUTIONS] / lead[..., None]
    comp = np.where(np.isfinite(comp), comp, 0.0)
    roots = np.linalg.eigvals(comp)  # (..., 8) roots in x = l3 / rho
    real = np.abs(roots.imag) <= 1e-3 * np.maximum(np.abs(roots), 1.0)
    l3 = roots.real * rho[..., None]  # (..., 8)

    # back-substitution at the real roots: l2 from G (two roots), keep the one zeroing F
    Fr, Gr, (L1, L0), (Q2, Q1, Q0) = polys(l3)
    disc = Gr[..., 1] ** 2 - 4.0 * Gr[..., 2]
    sq = np.sqrt(np.maximum(disc, 0.0))
    cand = np.stack([(-Gr[..., 1] + sq) / 2.0, (-Gr[..., 1] - sq) / 2.0], -1)  # (..., 8, 2)
    Fv = np.abs(sum(Fr[..., k, None] * cand ** (4 - k) for k in range(5)))
    pick = np.argmin(Fv, -1)
    l2 = np.take_along_axis(cand, pick[..., None], -1)[..., 0]
    Lv = L1 * l2 + L0
    Qv = Q2 * l2 * l2 + Q1 * l2 + Q0
    l1 = -Qv / np.where(np.abs(Lv) > 1e-300, Lv, 1e-300)
    lam = np.stack([l1, l2, l3], -1)  # (..., 8, 3)

    # Newton on the three quadrics (fixes the octic's rounding)
    ex2 = lambda v: v[..., None]  # noqa: E731
    pairs = ((0, 1, a12, b12, c12, e12), (0, 2, a13, b13, c13, e13), (1, 2, a23, b23, c23, e23))
    for _ in range(3):
        res = []
        jac = []
        for i, j, a, b, cc, e in pairs:
            li, lj = lam[..., i], lam[..., j]
            res.append(li * li + lj * lj + ex2(a) * li * lj + ex2(b) * li + ex2(cc) * lj + ex2(e))
            row = np.zeros(lam.shape)
            row[..., i] = 2 * li + ex2(a) * lj + ex2(b)
            row[..., j] = 2 * lj + ex2(a) * li + ex2(cc)
            jac.append(row)
        r = np.stack(res, -1)
        J = np.stack(jac, -2)
        ok = np.abs(np.linalg.det(J)) > 1e-14
        Jsafe = np.where(ok[..., None, None], J, np.eye(3))
        step = np.linalg.solve(Jsafe, r[..., None])[..., 0]
        lam = np.where(ok[..., None] & np.all(np.isfinite(step), -1, keepdims=True), lam - step, lam)
    res = np.stack([lam[..., i] ** 2 + lam[..., j] ** 2 + ex2(a) * lam[..., i] * lam[..., j]
                    + ex2(b) * lam[..., i] + ex2(cc) * lam[..., j] + ex2(e)
                    for i, j, a, b, cc, e in pairs], -1)
    consistent = np.max(np.abs(res), -1) <= 1e-7
    valid = real & consistent & np.all(lam > 0, -1) & np.all(np.isfinite(lam), -1)

    # the pose from the three point pairs (world X_k -> rig o_k + lambda_k d_k)
    P = o_[..., None, :, :] + lam[..., None] * d[..., None, :, :]  # (..., 8, 3, 3) scaled
    comps, tt, ok3 = rigid_from_three_points(np.broadcast_to(X_[..., None, :, :], P.shape), P)
    # undo the normalisation: X_ = (X - X0)/s, o_ = (o - o0)/s
    #   s (R X_ + t_) + o0 = R (X - X0) + s t_ + o0  =>  t = s t_ + o0 - R X0
    Rm = rotor_to_matrix(comps)
    X0 = X[..., None, 0, :]
    o0 = o[..., None, 0, :]
    t = s * tt + o0 - np.einsum("...ij,...j->...i", Rm, np.broadcast_to(X0, tt.shape))
    valid = valid & ok3 & np.all(np.isfinite(comps), -1) & np.all(np.isfinite(t), -1)
    # distinct: drop a candidate equal to an earlier valid one (double roots)
    for k in range(1, MAX_SOLUTIONS):
        same = np.zeros(valid.shape[:-1], bool)
        for m in range(k):
            dq = np.minimum(np.abs(comps[..., k, :] - comps[..., m, :]).max(-1),
                            np.abs(comps[..., k, :] + comps[..., m, :]).max(-1))
            same |= valid[..., m] & (dq < 1e-9) & (np.abs(t[..., k, :] - t[..., m, :]).max(-1) < 1e-9 * (1 + np.abs(t[..., m, :]).max(-1)))
        valid[..., k] &= ~same
    comps = np.where(valid[..., None], comps, np.array([1.0, 0, 0, 0]))
    t = np.where(valid[..., None], t, 0.0)
    comps = np.where(comps[..., :1] < 0, -comps, comps)
    return comps, t, valid


def _pmul(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Product of polynomials (coefficients highest first on the last axis), batched."""
    n, m = p.shape[-1], q.shape[-1]
    shape = np.broadcast_shapes(p.shape[:-1], q.shape[:-1]) + (n + m - 1,)
    out = np.zeros(shape, dtype=np.result_type(p, q))
    for i in range(n):
        out[..., i:i + m] += p[..., i, None] * q
    return out

