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


# --------------------------------------------------------------------------- PGA
# Projective GA Cl(3,0,1) (e0^2 = 0, e1^2 = e2^2 = e3^2 = 1), written from its product
# table so that :mod:`gavision.motor` and the motor estimator can be tested against the
# algebra itself. Blade order (that of ``clifford.pga``):
#   '', e0, e1, e2, e3, e01, e02, e03, e12, e13, e23, e012, e013, e023, e123, e0123
# Elements are (..., 16) arrays. Embeddings follow the motor module's conventions:
# plane n . x = d -> n - d e0; point x -> e123 + x1 e032 + x2 e013 + x3 e021;
# line (d, m) -> d1 e23 + d2 e31 + d3 e12 + m1 e01 + m2 e02 + m3 e03;
# motor (s, b23, b31, b12, b01, b02, b03, p) -> the even element with those coefficients.

PGA_BLADES = ("", "e0", "e1", "e2", "e3", "e01", "e02", "e03", "e12", "e13", "e23",
              "e012", "e013", "e023", "e123", "e0123")


def _pga_table() -> tuple[list[tuple[int, int, int, float]], np.ndarray]:
    masks = []
    for name in PGA_BLADES:
        m = 0
        for ch in name[1:]:
            m |= 1 << int(ch)
        masks.append(m)
    index = {m: k for k, m in enumerate(masks)}
    metric = (0.0, 1.0, 1.0, 1.0)
    terms = []
    for i, a in enumerate(masks):
        for j, b in enumerate(masks):
            # sign of reordering e_a e_b into canonical order, times the metric of shared vectors
            swaps, x = 0, a >> 1
            while x:
                swaps += bin(x & b).count("1")
                x >>= 1
            sign = -1.0 if swaps % 2 else 1.0
            for k in range(4):
                if a & b & (1 << k):
                    sign *= metric[k]
            if sign != 0.0:
                terms.append((i, j, index[a ^ b], sign))
    grades = np.array([bin(m).count("1") for m in masks])
    return terms, grades


_PGA_TERMS, PGA_GRADES = _pga_table()


def pga_gp(a: Any, b: Any) -> Array:
    """The geometric product of Cl(3,0,1) elements a, b (..., 16) (broadcast)."""
    x, y = as_floats(("a", "b"), a, b)
    xp = namespace(x, y)
    out: list[Any] = [0.0] * 16
    for i, j, k, s in _PGA_TERMS:
        out[k] = out[k] + s * x[..., i] * y[..., j]
    return xp.stack(out, axis=-1)  # every blade receives terms: all entries are arrays


def pga_reverse(a: Any) -> Array:
    """Reverse: grade k flips sign when k(k-1)/2 is odd (grades 2 and 3)."""
    x = as_float(a, "a")
    sign = np.where((PGA_GRADES * (PGA_GRADES - 1) // 2) % 2 == 1, -1.0, 1.0)
    return x * as_float(sign, "sign", like=x if is_torch(x) else None)


def _pga_embed(slots: tuple[tuple[int, float], ...], c: Any, name: str) -> Array:
    x = as_float(c, name)
    xp = namespace(x)
    cols = [xp.zeros_like(x[..., 0])] * 16
    for k, (slot, sign) in enumerate(slots):
        cols[slot] = cols[slot] + sign * x[..., k]
    return xp.stack(cols, axis=-1)


# blade slots: e0=1, e1=2, e2=3, e3=4, e01=5, e02=6, e03=7, e12=8, e13=9, e23=10,
# e012=11, e013=12, e023=13, e123=14, e0123=15 (e31 = -e13, e032 = -e023, e021 = -e012)
_MOTOR_SLOTS = ((0, 1.0), (10, 1.0), (9, -1.0), (8, 1.0), (5, 1.0), (6, 1.0), (7, 1.0), (15, 1.0))
_LINE_SLOTS = ((10, 1.0), (9, -1.0), (8, 1.0), (5, 1.0), (6, 1.0), (7, 1.0))
_PLANE_SLOTS = ((2, 1.0), (3, 1.0), (4, 1.0), (1, -1.0))
_POINT_SLOTS = ((13, -1.0), (12, 1.0), (11, -1.0))  # e032 = -e023, e013, e021 = -e012


def pga_motor(c: Any) -> Array:
    """Motor components (..., 8) -> the even element (..., 16)."""
    return _pga_embed(_MOTOR_SLOTS, c, "motor")


def pga_line(c: Any) -> Array:
    """Line (d, m) (..., 6) -> the bivector (..., 16)."""
    return _pga_embed(_LINE_SLOTS, c, "line")


def pga_plane(c: Any) -> Array:
    """Plane (n, d) (..., 4) for n . x = d -> the vector n - d e0 (..., 16)."""
    return _pga_embed(_PLANE_SLOTS, c, "plane")


def pga_point(x: Any) -> Array:
    """Point x (..., 3) -> the trivector e123 + x1 e032 + x2 e013 + x3 e021 (..., 16)."""
    p = _pga_embed(_POINT_SLOTS, x, "point")
    e123 = np.zeros(16)
    e123[14] = 1.0
    return p + as_float(e123, "e123", like=p if is_torch(p) else None)


def _pga_extract(v: Array, slots: tuple[tuple[int, float], ...]) -> Array:
    xp = namespace(v)
    return xp.stack([sign * v[..., slot] for slot, sign in slots], axis=-1)


def pga_sandwich(motor: Any, x: Array) -> Array:
    """M x M~ for a motor (..., 8) and an element x (..., 16)."""
    m = pga_motor(motor)
    return pga_gp(pga_gp(m, x), pga_reverse(m))


def pga_apply_point(motor: Any, x: Any) -> Array:
    """The point M X M~ (..., 3) (the trivector divided by its e123 weight)."""
    y = pga_sandwich(motor, pga_point(x))
    return _pga_extract(y, _POINT_SLOTS) / y[..., 14:15]


def pga_apply_line(motor: Any, line: Any) -> Array:
    """The line M L M~ as (d, m) (..., 6)."""
    return _pga_extract(pga_sandwich(motor, pga_line(line)), _LINE_SLOTS)


def pga_apply_plane(motor: Any, plane: Any) -> Array:
    """The plane M p M~ as (n, d) (..., 4)."""
    return _pga_extract(pga_sandwich(motor, pga_plane(plane)), _PLANE_SLOTS)


def pga_motor_product(a: Any, b: Any) -> Array:
    """The motor a b (..., 8) from the full product table."""
    return _pga_extract(pga_gp(pga_motor(a), pga_motor(b)), _MOTOR_SLOTS)


def pga_exp(bivector: Any, terms: int = 40) -> Array:
    """exp(B) (..., 8) by its power series (B (..., 6) = (b23, b31, b12, b01, b02, b03))."""
    b = as_float(bivector, "bivector")
    xp = namespace(b)
    B = pga_line(b)
    one = np.zeros(16)
    one[0] = 1.0
    term = xp.zeros_like(B) + as_float(one, "one", like=B if is_torch(B) else None)
    out = term
    for k in range(1, terms):
        term = pga_gp(term, B) / float(k)
        out = out + term
    return _pga_extract(out, _MOTOR_SLOTS)


def pga_constraint_matrix(kind: str, src: Any, dst: Any) -> Array:
    """The linear map m -> Y' M - M Y (..., 16, 8) from motor components m (8) to the
    16 coefficients, for a correspondence Y -> Y' of ``kind`` "point" ((..., 3) pairs),
    "line" ((..., 6)) or "plane" ((..., 4)): M Y M~ = Y' <=> Y' M = M Y for unit M, the
    motor generalisation of the linearised psi (b psi - psi a = 0).
    """
    embed = {"point": pga_point, "line": pga_line, "plane": pga_plane}[kind]
    a, b = embed(src), embed(dst)
    xp = namespace(a, b)
    cols = []
    for k in range(8):
        e = np.zeros(8)
        e[k] = 1.0
        mk = pga_motor(as_float(e, "basis", like=a if is_torch(a) else None))
        cols.append(pga_gp(b, mk) - pga_gp(mk, a))
    return xp.stack(cols, axis=-1)
