"""The seed's rotor estimators written literally in geometric algebra (reference, not fast).

Every formula here is evaluated with :class:`~gavision.algebra.Multivector` products,
exactly as it is written on paper, so that the fast paths (QCP in
:func:`gavision.estimate_rotation`, the matrix form of the reciprocal frame in
:mod:`gavision.solvers.rigid`) can be tested against the geometric algebra they
implement. numpy or torch, batched over leading axes; slow (one Multivector product per
term), meant for tests and teaching.

Reciprocal frame (exact rotor from three vector pairs)
------------------------------------------------------
For a frame a_1, a_2, a_3 with reciprocal frame a^k (a^j . a_k = delta_jk),
a^1 = (a_2 ^ a_3) (a_1 ^ a_2 ^ a_3)^-1 and cyclically, and b_k = R a_k R~:

    psi_X = X + sum_k b_k X a^k = 4 <R~ X>_0 R          (any even X)

X = 1 gives 4 cos(theta/2) R, which vanishes at theta = pi; Shepperd's method in GA
form evaluates X in {1, e23, e31, e12}, keeps the largest |psi_X| and normalises
(:func:`rotor_from_frames`).

Linearised psi (least squares)
------------------------------
b psi - psi a = 0 is linear in the even element psi = w + I v. As a map from even
coordinates (1, e23, e31, e12) to odd ones (e1, e2, e3, I) it is a 4x4 matrix M(a, b),
here built column by column from Multivector products (:func:`linear_map`). Then

    sum_i w_i |b_i psi - psi a_i|^2 = psi^T S psi,   S = sum_i w_i M_i^T M_i,

and, since |x psi| = |x| |psi| for a vector x and an even psi in Cl(3,0),

    sum_i w_i |b_i psi - psi a_i|^2 = |psi|^2 sum_i w_i |b_i - R a_i R~|^2   (R = psi/|psi|)

("the relaxation loses nothing"): the least-squares rotor is the eigenvector of the
smallest eigenvalue of S, and that eigenvalue is the weighted residual. Expanding,
S = sum_i w_i (|a_i|^2 + |b_i|^2) I_4 - 2 K with Horn's matrix K (written in rotor
coordinates, i.e. conjugated by diag(1, -1, -1, -1) from Hamilton's (w, x, y, z)), so this
is Horn 1987 / Davenport's q-method / Kabsch with the reflection fix.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ._backend import as_checked, as_float, as_floats, is_torch, namespace
from .algebra import Multivector, e12, e23, e31
from .errors import ShapeError
from .rotor import Rotor

Array = Any

__all__ = [
    "even_basis",
    "least_squares_rotor",
    "linear_map",
    "linearised_matrix",
    "psi",
    "reciprocal_frame",
    "relaxation_residual",
    "rotor_from_frames",
]

_EVEN = (0, 4, 5, 6)  # slots of (1, e23, e31, e12) among the 8 components
_ODD = (1, 2, 3, 7)  # slots of (e1, e2, e3, I)


def even_basis(like: Array) -> list[Multivector]:
    """The even basis (1, e23, e31, e12) as Multivectors in like's library / dtype."""
    out = []
    for k in _EVEN:
        onehot = np.zeros(8)
        onehot[k] = 1.0
        out.append(Multivector(as_float(onehot, "basis", like=like if is_torch(like) else None)))
    return out


def _frames(a: Any, b: Any) -> tuple[Array, Array]:
    a, b = as_floats(("a", "b"), a, b)
    for name, x in (("a", a), ("b", b)):
        if x.ndim < 2 or tuple(x.shape[-2:]) != (3, 3):
            raise ShapeError(f"{name}: expected shape (..., 3, 3) (row k is a_k), got {tuple(x.shape)}")
    return a, b


def reciprocal_frame(a: Any) -> list[Multivector]:
    """a^k = (-1)^(k-1) (a_1 ^ ... (no a_k) ... ^ a_3) (a_1 ^ a_2 ^ a_3)^-1, as vectors.

    a : (..., 3, 3), row k is a_k. Returns three vector Multivectors of batch (...).
    A degenerate frame (a_1 ^ a_2 ^ a_3 = 0) raises ``NotInvertibleError``.
    """
    a, _ = _frames(a, a)
    v = [Multivector.from_vector(a[..., k, :]) for k in range(3)]
    inv_vol = (v[0] ^ v[1] ^ v[2]).inverse()
    return [(v[1] ^ v[2]) * inv_vol, (v[2] ^ v[0]) * inv_vol, (v[0] ^ v[1]) * inv_vol]


def psi(a: Any, b: Any, X: Multivector) -> Multivector:
    """psi_X = X + sum_k b_k X a^k for frames a, b (..., 3, 3) and an even X."""
    a, b = _frames(a, b)
    rec = reciprocal_frame(a)
    out = X
    for k in range(3):
        out = out + Multivector.from_vector(b[..., k, :]) * X * rec[k]
    return out


def rotor_from_frames(a: Any, b: Any) -> Rotor:
    """The rotor R with b_k = R a_k R~ (exact data), by Shepperd's choice among
    psi_X, X in {1, e23, e31, e12}: the largest |psi_X|, normalised (scalar >= 0)."""
    a, b = _frames(a, b)
    one = Multivector.from_scalar(a[..., 0, 0] * 0.0 + 1.0)
    cands = [psi(a, b, X) for X in (one, one * e23, one * e31, one * e12)]
    xp = namespace(a, b)
    pick = cands[0].components
    best = cands[0].norm()
    for c in cands[1:]:  # strictly larger wins: the first candidate on ties, like argmax
        n = c.norm()
        pick = xp.where((n > best)[..., None], c.components, pick)
        best = xp.where(n > best, n, best)
    return Multivector(pick).to_rotor().canonical()


def linear_map(a: Any, b: Any) -> Array:
    """M (..., 4, 4): odd coordinates (e1, e2, e3, I) of b psi - psi a for psi running
    over the even basis (1, e23, e31, e12) (column j = the image of basis element j).

    a, b : (..., 3) vectors. Each column is computed with two geometric products.
    """
    x, y = as_checked(("a", "b"), a, b)
    xp = namespace(x, y)
    ma, mb = Multivector.from_vector(x), Multivector.from_vector(y)
    cols = []
    for basis in even_basis(x):
        img = (mb * basis - basis * ma).components
        cols.append(xp.stack([img[..., k] for k in _ODD], axis=-1))
    return xp.stack(cols, axis=-1)


def linearised_matrix(a: Any, b: Any, weights: Any = None) -> Array:
    """S = sum_i w_i M_i^T M_i (..., 4, 4) for pairs a, b (..., N, 3), weights (..., N)."""
    x, y = as_checked(("a", "b"), a, b)
    xp = namespace(x, y)
    m = linear_map(x, y)  # (..., N, 4, 4)
    mtm = xp.matmul(xp.matrix_transpose(m), m)
    if weights is None:
        return xp.sum(mtm, axis=-3)
    w = as_float(weights, "weights", like=x if is_torch(x) else None)
    return xp.sum(w[..., None, None] * mtm, axis=-3)


def least_squares_rotor(a: Any, b: Any, weights: Any = None) -> tuple[Rotor, Array]:
    """(R, residual): the smallest eigenvector of S as a Rotor (scalar >= 0) and its
    eigenvalue sum_i w_i |b_i - R a_i R~|^2."""
    s = linearised_matrix(a, b, weights)
    xp = namespace(s)
    vals, vecs = xp.linalg.eigh(s)
    return Rotor(vecs[..., :, 0]).canonical(), vals[..., 0]


def relaxation_residual(a: Any, b: Any, psi_even: Multivector, weights: Any = None
                        ) -> tuple[Array, Array]:
    """Both sides of the no-loss identity for an even psi:
    (sum w |b psi - psi a|^2, |psi|^2 sum w |b - R a R~|^2), shapes (...)."""
    x, y = as_checked(("a", "b"), a, b)
    xp = namespace(x, y)
    ma, mb = Multivector.from_vector(x), Multivector.from_vector(y)
    p = Multivector(psi_even.components[..., None, :])
    lhs_terms = (mb * p - p * ma).norm() ** 2
    rotor = psi_even.to_rotor()
    rb = Rotor(rotor.components[..., None, :]).apply(x)
    rhs_terms = xp.sum((y - rb) ** 2, axis=-1)
    w = xp.ones_like(lhs_terms) if weights is None else as_float(
        weights, "weights", like=x if is_torch(x) else None)
    n2 = psi_even.norm() ** 2
    return xp.sum(w * lhs_terms, axis=-1), n2 * xp.sum(w * rhs_terms, axis=-1)
