"""Minimal relative pose: the five-point essential-matrix solver, vectorised over a batch.

Problem. Given five correspondences of normalised image points (or bearings) x1_k, x2_k
(homogeneous 3-vectors, cam2_from_cam1: X2 = R X1 + t), find every essential matrix

    E = [t]x R,    x2_k^T E x1_k = 0,    k = 0..4.

Formulation (Stewenius, Engels & Nister, "Recent developments on direct relative
orientation", ISPRS J. 2006; Nister, "An efficient solution to the five-point relative
pose problem", PAMI 2004). The five epipolar equations are linear in the nine entries of
E; their 4-dimensional null space gives E = x X + y Y + z Z + W. The essential-matrix
constraints

    det E = 0,    2 E E^T E - tr(E E^T) E = 0

are ten cubics in (x, y, z) over the 20 monomials of degree <= 3. Eliminating the ten
cubic monomials (Gauss-Jordan, i.e. one 10x10 solve) expresses them in the basis
b = [x^2, xy, y^2, xz, yz, z^2, x, y, z, 1] of the quotient ring (a Groebner basis in
graded reverse lexicographic order), which gives the 10x10 action matrix M of
multiplication by x: M b = x b at every solution. Its eigenvectors are b at the (up to
ten) solutions, so (x, y, z) = (v_6, v_7, v_8) / v_9 for every eigenvector with a real
eigenvalue. Each root is polished by Gauss-Newton steps on the ten cubics (``polish``).

:func:`essential_five_point` returns the essential matrices; :func:`relative_pose_five_point`
also decomposes each into the four (R, t) and keeps the one with the five points in front
of both cameras (the cheirality test of :mod:`gavision.solvers.triangulate`).
"""

from __future__ import annotations

import itertools
from typing import Any

import numpy as np
from .triangulate import pose_from_essential

__all__ = ["essential_five_point", "relative_pose_five_point", "nullspace_basis", "MAX_SOLUTIONS"]

MAX_SOLUTIONS = 10

# monomials of degree <= 3 in (x, y, z) as exponent tuples: 10 cubics, then the basis b
_CUBIC = [(3, 0, 0), (2, 1, 0), (1, 2, 0), (0, 3, 0), (2, 0, 1), (1, 1, 1), (0, 2, 1),
          (1, 0, 2), (0, 1, 2), (0, 0, 3)]
_BASIS = [(2, 0, 0), (1, 1, 0), (0, 2, 0), (1, 0, 1), (0, 1, 1), (0, 0, 2), (1, 0, 0),
          (0, 1, 0), (0, 0, 1), (0, 0, 0)]
_LIN = [(1, 0, 0), (0, 1, 0), (0, 0, 1), (0, 0, 0)]
_ALL = _CUBIC + _BASIS


def _product_table(a: list, b: list, out: list) -> np.ndarray:
    """T (len(a) * len(b), len(out)): coefficient vectors multiply as outer(p, q) @ T."""
    idx = {m: i for i, m in enumerate(out)}
    t = np.zeros((len(a) * len(b), len(out)))
    for (i, ma), (j, mb) in itertools.product(enumerate(a), enumerate(b)):
        t[i * len(b) + j, idx[tuple(p + q for p, q in zip(ma, mb))]] = 1.0
    return t


_T_LL = _product_table(_LIN, _LIN, _BASIS)  # linear x linear -> quadratic (basis order)
_T_QL = _product_table(_BASIS, _LIN, _ALL)  # quadratic x linear -> cubic (all 20)

# row i of the action matrix: x * b_i is a basis monomial (unit row) or a cubic (-G row)
_ACT_CUBIC = {0: 0, 1: 1, 2: 2, 3: 4, 4: 5, 5: 7}  # b_i -> index of x * b_i among _CUBIC
_ACT_BASIS = {6: 0, 7: 1, 8: 3, 9: 6}  # b_i -> index of x * b_i among _BASIS


def _mul(p: np.ndarray, q: np.ndarray, table: np.ndarray) -> np.ndarray:
    """Product of polynomial coefficient vectors p (..., a), q (..., b) -> (..., c)."""
    outer = p[..., :, None] * q[..., None, :]
    return outer.reshape(outer.shape[:-2] + (-1,)) @ table


def nullspace_basis(x1: np.ndarray, x2: np.ndarray) -> np.ndarray:
    """(..., 4, 3, 3): a basis of the 3x3 matrices E with x2_k^T E x1_k = 0 for 5 pairs.

    x1, x2: (..., 5, 3) homogeneous points. The rows of the epipolar system are
    outer(x2_k, x1_k) flattened; its null space is spanned by the last four columns of the
    complete QR factorisation of the system's transpose (cheaper than an SVD).
    """
    a = (x2[..., :, :, None] * x1[..., :, None, :]).reshape(x1.shape[:-2] + (5, 9))
    q, _ = np.linalg.qr(np.swapaxes(a, -1, -2), mode="complete")
    return np.swapaxes(q[..., :, 5:], -1, -2).reshape(x1.shape[:-2] + (4, 3, 3))


def _constraints(basis: np.ndarray) -> np.ndarray:
    """The ten cubics of the essential-matrix constraints as a (..., 10, 20) coefficient matrix.

    E_ij = x X_ij + y Y_ij + z Z_ij + W_ij as linear polynomials over [x, y, z, 1].
    """
    e = np.moveaxis(basis, -3, -1)  # (..., 3, 3, 4) linear polynomials
    # E E^T: (EE^T)_ij = sum_k E_ik E_jk (quadratic, basis order)
    eet = sum(_mul(e[..., :, None, k, :], e[..., None, :, k, :], _T_LL) for k in range(3))
    tr = eet[..., 0, 0, :] + eet[..., 1, 1, :] + eet[..., 2, 2, :]
    # 2 E E^T E - tr(E E^T) E  (cubic, 20 monomials)
    eete = sum(_mul(eet[..., :, k, None, :], e[..., None, k, :, :], _T_QL) for k in range(3))
    tre = _mul(tr[..., None, None, :], e, _T_QL)
    trace = (2.0 * eete - tre).reshape(basis.shape[:-3] + (9, 20))
    # det E by the first row's cofactors
    def cof(i: int, j: int, k: int, m: int) -> np.ndarray:
        return _mul(e[..., i, j, :], e[..., k, m, :], _T_LL) - _mul(e[..., i, m, :], e[..., k, j, :], _T_LL)

    det = (_mul(cof(1, 1, 2, 2), e[..., 0, 0, :], _T_QL)
           - _mul(cof(1, 0, 2, 2), e[..., 0, 1, :], _T_QL)
           + _mul(cof(1, 0, 2, 1), e[..., 0, 2, :], _T_QL))
    return np.concatenate([det[..., None, :], trace], axis=-2)


def _monomials(xyz: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Values (..., 20) and gradients (..., 20, 3) of the 20 monomials at points (..., 3)."""
    ex = _EXPONENTS
    one = np.ones_like(xyz)
    pw = np.stack([one, xyz, xyz * xyz, xyz * xyz * xyz], -1)  # (..., 3, 4): p_k^e
    f = [pw[..., k, ex[:, k]] for k in range(3)]  # (..., 20) each
    val = f[0] * f[1] * f[2]
    d = [pw[..., k, np.maximum(ex[:, k] - 1, 0)] * ex[:, k] for k in range(3)]
    grad = np.stack([d[0] * f[1] * f[2], f[0] * d[1] * f[2], f[0] * f[1] * d[2]], -1)
    return val, grad


_EXPONENTS = np.asarray(_ALL, dtype=np.int64)


def essential_five_point(x1: Any, x2: Any, *, polish: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """All essential matrices through five correspondences (float64 numpy, batched).

    Args:
        x1, x2: (..., 5, 3) homogeneous normalised image points or bearings in camera 1 /
            camera 2 (any non-zero scale per point; x2_k^T E x1_k = 0).
        polish: at most this many Gauss-Newton steps on the ten cubics per real root (a
            root stops once a step fails to halve its residual). One step brings generic
            roots to rounding; ill-conditioned ones (a baseline of 1e-3 of the depth) gain
            from more: the native solver finds the truth to 1e-5 in 0.36 / 0.75 / 0.90 of
            such problems with 0 / 1 / 3 steps.

    Returns:
        ``(E (..., 10, 3, 3), valid (..., 10))``: unit-Frobenius-norm essential matrices
        (up to sign), one per real root; invalid slots hold finite garbage.
    """
    x1 = np.asarray(x1, dtype=np.float64)
    x2 = np.asarray(x2, dtype=np.float64)
    batch = np.broadcast_shapes(x1.shape[:-2], x2.shape[:-2])
    x1 = np.broadcast_to(x1, batch + (5, 3))
    x2 = np.broadcast_to(x2, batch + (5, 3))
    # scale each point to unit length (conditioning of the epipolar rows)
    x1 = x1 / np.linalg.norm(x1, axis=-1, keepdims=True)
    x2 = x2 / np.linalg.norm(x2, axis=-1, keepdims=True)
    basis = nullspace_basis(x1, x2)  # (..., 4, 3, 3)
    A = _constraints(basis)  # (..., 10, 20)
    c3, d = A[..., :10], A[..., 10:]
    with np.errstate(all="ignore"):
        # a singular elimination (degenerate sample) must not stop the batch
        sgn, logdet = np.linalg.slogdet(c3)
        ok_c = (sgn != 0) & np.isfinite(logdet)
        G = np.linalg.solve(np.where(ok_c[..., None, None], c3, np.eye(10)), d)  # cubics = -G b
        ok_c &= np.all(np.isfinite(G), axis=(-2, -1))
    M = np.zeros(batch + (10, 10))
    for i, c in _ACT_CUBIC.items():
        M[..., i, :] = -G[..., c, :]
    for i, j in _ACT_BASIS.items():
        M[..., i, j] = 1.0
    M = np.where(np.isfinite(M), M, 0.0)
    lam, vec = np.linalg.eig(M)  # (..., 10), (..., 10, 10) columns
    v9 = vec[..., 9, :]
    with np.errstate(all="ignore"):
        sol = vec[..., 6:9, :] / v9[..., None, :]  # (..., 3, 10) complex
    sol = np.moveaxis(sol, -1, -2)  # (..., 10, 3)
    scale = 1.0 + np.abs(sol.real).max(axis=-1)
    real = (np.abs(sol.imag).max(axis=-1) <= 1e-6 * scale) & (np.abs(v9) > 1e-12)
    real &= ok_c[..., None]
    xyz = np.where(real[..., None], sol.real, 0.0)
    xyz = np.where(np.isfinite(xyz), xyz, 0.0)
    # Gauss-Newton polish on the ten cubics (the eigenvectors of a non-symmetric matrix
    # lose a few digits near close roots)
    Ab = A[..., None, :, :]
    # at most `polish` steps per root, each kept when it does not increase the residual; a
    # root stops once a step is not kept or does not halve it (as essential5.h's polish)
    active = np.ones(xyz.shape[:-1], dtype=bool)
    for _ in range(polish):
        if not active.any():
            break
        val, grad = _monomials(xyz)
        f = (Ab @ val[..., :, None])[..., 0]  # (..., 10, 10)
        J = Ab @ grad  # (..., 10, 10 eq, 3)
        JtJ = np.swapaxes(J, -1, -2) @ J
        g = (np.swapaxes(J, -1, -2) @ f[..., None])[..., 0]
        with np.errstate(all="ignore"):
            ok = np.abs(np.linalg.det(JtJ)) > 1e-300
            step = np.linalg.solve(np.where(ok[..., None, None], JtJ, np.eye(3)), g[..., None])[..., 0]
            new = xyz - np.where(ok[..., None], step, 0.0)
            valn, _ = _monomials(new)
            fn = (Ab @ valn[..., :, None])[..., 0]
            c0, c1 = np.sum(f * f, -1), np.sum(fn * fn, -1)
            better = active & np.isfinite(fn).all(-1) & (c1 <= c0)
        xyz = np.where(better[..., None], new, xyz)
        active = better & (c1 < 0.5 * c0)
    E = (xyz[..., 0, None, None] * basis[..., None, 0, :, :]
         + xyz[..., 1, None, None] * basis[..., None, 1, :, :]
         + xyz[..., 2, None, None] * basis[..., None, 2, :, :]
         + basis[..., None, 3, :, :])
    E = E / np.linalg.norm(E, axis=(-2, -1), keepdims=True)
    valid = real & np.isfinite(E).all(axis=(-2, -1))
    E = np.where(valid[..., None, None], E, 0.0)
    return E, valid


def relative_pose_five_point(x1: Any, x2: Any, *, polish: int = 1) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Relative poses (cam2_from_cam1) through five correspondences, with the cheirality test.

    Args:
        x1, x2: (..., 5, 3) bearings (or homogeneous normalised points with positive z).
        polish: Gauss-Newton steps per root (:func:`essential_five_point`).

    Returns:
        ``(R (..., 10, 3, 3), t (..., 10, 3) unit, valid (..., 10))``: for each real root
        of :func:`essential_five_point`, the decomposition E = [t]x R whose five
        triangulated points lie in front of both cameras (invalid if none does).
    """

    x1 = np.asarray(x1, dtype=np.float64)
    x2 = np.asarray(x2, dtype=np.float64)
    E, valid = essential_five_point(x1, x2, polish=polish)
    R, t, nfront, _ = pose_from_essential(E, x1[..., None, :, :], x2[..., None, :, :])
    return R, t, valid & (nfront == 5)
