"""Rotors of Cl(3,0): even unit elements R = exp(-theta I n / 2).

Components ``(..., 4) = (s, b23, b31, b12)``, i.e. R = s + b23 e23 + b31 e31 + b12 e12.
``R.apply(v)`` is the sandwich R v R~, a right-handed rotation by theta about the unit
axis n, identical to ``scipy.spatial.transform.Rotation.from_rotvec(theta * n).apply(v)``.
Composition ``R2 * R1`` is the geometric product and applies R1 first (like scipy).

Quaternions
-----------
The Hamilton quaternion (scipy, Eigen, COLMAP, PoseLib) with the same rotation matrix
as R is ``(s, -b23, -b31, -b12)`` (w, x, y, z); the map R -> q is an algebra
isomorphism of the even subalgebra onto the quaternions (q(R2 R1) = q(R2) q(R1)).

Beware of the identification often taught in lectures, i = e2e3, j = -e3e1, k = e1e2.
It is an algebra isomorphism too (i^2 = j^2 = k^2 = ijk = -1), but it is *not* the one
that reproduces Hamilton rotation matrices: with it, ``q v q*`` and ``R v R~`` rotate in
opposite senses about some axes. The identification that does reproduce them (and the
one used everywhere here) is i <-> -e2e3, j <-> -e3e1, k <-> -e1e2, i.e. a Hamilton
imaginary unit is minus the bivector of the plane it rotates in. ``tests/test_rotor.py``
pins this against scipy.

Exponential and logarithm
-------------------------
:func:`exp` maps a bivector B (given as (..., 3) = (b23, b31, b12) or as a
:class:`~gavision.algebra.Multivector`) to the rotor exp(B); the rotation by theta
about n is exp(-theta I n / 2), whose bivector array is ``-theta * n / 2``.
:func:`log` is its principal inverse (returns (..., 3), ``exp(log(R)) == R`` exactly,
sign included). Both are branch-free: |B| is evaluated as sqrt(|B|^2 + tiny), which is
never zero, so values are exact and gradients finite (and accurate, checked by
``gradcheck``) at the identity without a Taylor branch; ``log`` is smooth at rotation
angle pi as well.

Performance
-----------
Conversions are written once as component-wise kernels (lists of component arrays,
array-API operations only), run by the block driver ``kernels.rotor._ew`` that this module
shares with the raw kernels of :mod:`gavision.kernels.rotor`: torch runs them on the whole
batch; numpy runs single rotors on numpy scalars and batches in blocks of 8192 elements
transposed to contiguous rows, so temporaries stay in cache (2-4x faster than
whole-array numpy at 10^6 elements). Output-bound numpy conversions (``as_matrix``,
``as_quat``, ``from_quat``) write each output row once, through one small BLAS product
per block (a signed permutation, or the ten quadratic monomials of the rotor).

Validation and normalisation
----------------------------
Factories validate their input once (shape, dtype, finiteness) and raise typed errors
from :mod:`gavision.errors` naming the argument. ``from_quat`` normalises (like scipy);
``from_matrix`` projects non-orthogonal input onto SO(3) (like scipy). The plain
constructor ``Rotor(components)`` validates too: finite (``NonFiniteError``), non-zero
(``NotUnitError``), and normalises to unit norm (like scipy's ``Rotation(quat)``), so
every method sees the same unit rotor; composition renormalises the same way, so long
chains of products do not drift from unit norm.
Results keep the input's library, device and dtype (numpy input -> float64); ``identity``
and ``random`` return numpy float64 unless ``like=`` names a torch tensor.
"""

from __future__ import annotations

import warnings
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import array_api_compat
import math

import numpy as np

from .kernels import rotor as K
from . import algebra as _algebra
from ._backend import (
    as_checked,
    as_float,
    as_floats,
    broadcast_batch,
    check_finite,
    check_last_dim,
    eps,
    is_torch,
    namespace,
)

# Component kernels (lists of component arrays) and their driver ``_ew`` live in
# gavision.kernels.rotor (one implementation of each formula, shared with the estimators);
# this module adds the conversions only rotors need. ``_ew`` is re-exported (algebra).
from .kernels.rotor import _CHUNK, _ew, _k_mul, _k_shepperd, _xp
from .algebra import GradeError, Multivector
from .errors import DTypeError, NonFiniteError, NotUnitError, OptionError, ShapeError
from . import _native
from .kernels.dispatch import native_enabled

Array = Any

__all__ = ["Rotor", "exp", "log"]


def _k_canonical(c: list[Array]) -> list[Array]:
    """The sign of +-R that scipy calls canonical (w >= 0, then first non-zero of q > 0).

    In rotor components q = (s, -b), so the tie-breaks on b flip sign.
    """
    xp = _xp(*c)
    s, b1, b2, b3 = c
    neg = (s < 0) | ((s == 0) & ((b1 > 0) | ((b1 == 0) & ((b2 > 0) | ((b2 == 0) & (b3 > 0))))))
    return [xp.where(neg, -x, x) for x in c]


def _tiny(x: Array) -> float:
    """A squared length far below any meaningful one, whose root's reciprocal square
    is still finite in the dtype of x (1e-300 in float64, 1e-30 in float32)."""
    return 1e-30 if str(x.dtype).endswith("float32") else 1e-300


def _k_exp(v: list[Array], scale: float = 1.0) -> list[Array]:
    """exp(I w) = cos|w| + I w sin|w| / |w| for w = scale * v, v = (b23, b31, b12).

    Branch-free and stable at w = 0 without a Taylor branch: t = sqrt(|w|^2 + tiny) is
    never 0 (so values are exact there: sinc = 1, cos = 1, and sqrt has a finite
    derivative), and sin t / t is accurate for every t > 0. The derivative of sinc
    loses relative accuracy for t -> 0 but only enters the gradient multiplied by
    |w| = t, so gradients stay accurate to rounding (checked by gradcheck at 0).
    sin t and cos t come from one tangent of the half angle, u = tan(t/2):
    sin t = 2u/(1+u^2), cos t = (1-u^2)/(1+u^2), with absolute error ~ eps t everywhere
    (near the poles of tan too, where u is large but finite). numpy's tan is
    vectorised while sin/cos are not, which makes this about 5x cheaper.
    """
    xp = _xp(*v)
    v1, v2, v3 = v
    t2 = v1 * v1 + v2 * v2 + v3 * v3
    if scale != 1.0:
        t2 = t2 * (scale * scale)
    t = xp.sqrt(t2 + _tiny(t2))
    u = xp.tan(0.5 * t)
    uu = u * u
    d = 1.0 / (1.0 + uu)
    sinc = (2.0 * scale) * u * d / t
    return [(1.0 - uu) * d, v1 * sinc, v2 * sinc, v3 * sinc]


def _k_log(c: list[Array], scale: float = 1.0) -> list[Array]:
    """Principal log of unit even components: B with exp(I B) = c, times ``scale``.

    c = cos(phi) + I u sin(phi), phi = atan2(|b|, s) in [0, pi]; returns phi u.
    Stable at b = 0 like :func:`_k_exp` (|b| replaced by sqrt(|b|^2 + tiny): the factor
    atan2(n, s) / n tends to 1/s, exact at b = 0, finite gradients); smooth at s = 0
    (rotation angle pi). At c = -1 exactly (b = 0, s < 0) the direction is undefined:
    returns (0, 0, pi).
    """
    xp = _xp(*c)
    s, b1, b2, b3 = c
    n2 = b1 * b1 + b2 * b2 + b3 * b3
    n = xp.sqrt(n2 + _tiny(n2))
    f = xp.atan2(n, s) / n
    if scale != 1.0:
        f = f * scale
    minus_one = (n2 == 0) & (s < 0)  # R = -1: any pi I n is a logarithm; pick n = e3
    return [b1 * f, b2 * f, xp.where(minus_one, xp.pi * scale + 0.0 * s, b3 * f)]


def _k_magnitude(c: list[Array]) -> Array:
    xp = _xp(*c)
    s, b1, b2, b3 = c
    n2 = b1 * b1 + b2 * b2 + b3 * b3
    nz = n2 > 0  # safe sqrt: exact 0 and a zero (sub)gradient at the identity, not NaN
    n = xp.where(nz, xp.sqrt(xp.where(nz, n2, xp.ones_like(n2))), xp.zeros_like(n2))
    return 2.0 * xp.atan2(n, xp.abs(s))


def _k_from_quat(q: list[Array], scalar_first: bool) -> tuple[list[Array], Array]:
    """Hamilton (x, y, z, w) or (w, x, y, z) -> unit rotor (w, -x, -y, -z), and |q|^2."""
    xp = _xp(*q)
    w, x, y, z = q if scalar_first else (q[3], q[0], q[1], q[2])
    n2 = w * w + x * x + y * y + z * z
    inv = 1.0 / xp.sqrt(n2)
    m = -inv
    return [w * inv, x * m, y * m, z * m], n2


# Signed permutations (rows: input component, columns: output component) for numpy
# conversions written as one small BLAS product per block (each output row written once,
# contiguously; numpy's strided column writes cost more than the arithmetic).
_XYZW_TO_ROTOR = np.zeros((4, 4))
_XYZW_TO_ROTOR[3, 0] = 1.0
_XYZW_TO_ROTOR[0, 1] = _XYZW_TO_ROTOR[1, 2] = _XYZW_TO_ROTOR[2, 3] = -1.0
_WXYZ_TO_ROTOR = np.diag([1.0, -1.0, -1.0, -1.0])
_ROTOR_TO_XYZW = _XYZW_TO_ROTOR.T.copy()


def _from_quat_numpy(q: np.ndarray, scalar_first: bool) -> tuple[np.ndarray, np.ndarray]:
    """numpy (..., 4) quaternions -> (unit rotor components, |q|^2), as :func:`_k_from_quat`
    (|q|^2 by one fused einsum per cache block, then scale and signed permutation by one
    (m, 4) @ (4, 4) product written straight into the output)."""
    f = q.reshape(-1, 4)
    n = f.shape[0]
    out = np.empty((n, 4))
    n2 = np.empty(n)
    perm = _WXYZ_TO_ROTOR if scalar_first else _XYZW_TO_ROTOR
    for i in range(0, n, _CHUNK):
        j = min(i + _CHUNK, n)
        a = np.ascontiguousarray(f[i:j].T)
        s = np.einsum("ij,ij->j", a, a, out=n2[i:j])
        a /= np.sqrt(s)
        np.matmul(a.T, perm, out=out[i:j])
    return out.reshape(q.shape), n2.reshape(q.shape[:-1])


def _permute_rows(c: np.ndarray, perm: np.ndarray) -> np.ndarray:
    """numpy (..., 4) @ perm (a signed permutation), by cache blocks."""
    f = c.reshape(-1, 4)
    out = np.empty(f.shape, dtype=c.dtype)
    p = perm.astype(c.dtype, copy=False)
    for i in range(0, f.shape[0], _CHUNK):
        np.matmul(f[i:i + _CHUNK], p, out=out[i:i + _CHUNK])
    return out.reshape(c.shape)


def _k_as_quat(c: list[Array], canonical: bool, scalar_first: bool) -> list[Array]:
    if canonical:
        c = _k_canonical(c)
    s, b1, b2, b3 = c
    return [s, -b1, -b2, -b3] if scalar_first else [-b1, -b2, -b3, s]


def _k_det(m: list[Array]) -> Array:
    m00, m01, m02, m10, m11, m12, m20, m21, m22 = m
    return (
        m00 * (m11 * m22 - m12 * m21)
        - m01 * (m10 * m22 - m12 * m20)
        + m02 * (m10 * m21 - m11 * m20)
    )


def _k_matrix_checks(m: list[Array]) -> tuple[Array, Array]:
    """det(M), and scipy 1.17's orthogonality test isclose(M M^T, I, rtol=1e-5, atol=1e-12).

    (atol 1e-6 for float32 input.)
    """
    xp = _xp(*m)
    r0, r1, r2 = m[0:3], m[3:6], m[6:9]

    def dot(a: list[Array], b: list[Array]) -> Array:
        return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]

    # float32 input cannot meet 1e-12; there the tolerance is a few float32 eps
    off_tol = 1e-6 if str(m[0].dtype).endswith("float32") else 1e-12
    diag_tol = off_tol + 1e-5
    ok = (xp.abs(dot(r0, r0) - 1.0) <= diag_tol) & (xp.abs(dot(r1, r1) - 1.0) <= diag_tol)
    ok = ok & (xp.abs(dot(r2, r2) - 1.0) <= diag_tol) & (xp.abs(dot(r0, r1)) <= off_tol)
    ok = ok & (xp.abs(dot(r0, r2)) <= off_tol) & (xp.abs(dot(r1, r2)) <= off_tol)
    return _k_det(m), ok


def _k_from_matrix(m: list[Array], det: list[Array] | None = None) -> list[Array]:
    """One Newton polar step (M + M^-T)/2, then Shepperd's conversion (branch-free).

    The Newton step changes an orthogonal M by rounding only, but makes the derivative
    equal to that of the projection onto SO(3) (so gradients are those of "project,
    then convert"). Shepperd: the candidate 4|q_k| q with the largest |q_k| is kept
    (first one on ties, like argmax), normalised, scalar part made >= 0.
    """
    m00, m01, m02, m10, m11, m12, m20, m21, m22 = m
    # cofactor matrix = det(M) M^-T
    c00, c01, c02 = m11 * m22 - m12 * m21, m12 * m20 - m10 * m22, m10 * m21 - m11 * m20
    c10, c11, c12 = m21 * m02 - m22 * m01, m22 * m00 - m20 * m02, m20 * m01 - m21 * m00
    c20, c21, c22 = m01 * m12 - m02 * m11, m02 * m10 - m00 * m12, m00 * m11 - m01 * m10
    d = (m00 * c00 + m01 * c01 + m02 * c02) if det is None else det[0]
    h = 0.5 / d
    m00, m01, m02 = 0.5 * m00 + h * c00, 0.5 * m01 + h * c01, 0.5 * m02 + h * c02
    m10, m11, m12 = 0.5 * m10 + h * c10, 0.5 * m11 + h * c11, 0.5 * m12 + h * c12
    m20, m21, m22 = 0.5 * m20 + h * c20, 0.5 * m21 + h * c21, 0.5 * m22 + h * c22
    return _k_shepperd([m00, m01, m02, m10, m11, m12, m20, m21, m22])


def _k_polar(m: list[Array], iterations: int = 12) -> list[Array]:
    """Orthogonal polar factor of M (det M > 0): the rotation nearest to M (Frobenius).

    Scaled Newton iteration X <- (g X + X^-T / g) / 2 with g = sqrt(|X^-1|_F / |X|_F)
    (Higham, "Computing the polar decomposition", SIAM J. Sci. Stat. Comput. 7, 1986),
    a fixed number of steps: quadratic convergence, machine precision for condition
    numbers far beyond 1e8 within 12 steps. Equals scipy's U V^T, but is a rational,
    branch-free function of M, so its gradient exists where the SVD's does not
    (repeated singular values, e.g. a scaled rotation).
    """
    xp = _xp(*m)
    for _ in range(iterations):
        m00, m01, m02, m10, m11, m12, m20, m21, m22 = m
        cof = [
            m11 * m22 - m12 * m21, m12 * m20 - m10 * m22, m10 * m21 - m11 * m20,
            m21 * m02 - m22 * m01, m22 * m00 - m20 * m02, m20 * m01 - m21 * m00,
            m01 * m12 - m02 * m11, m02 * m10 - m00 * m12, m00 * m11 - m01 * m10,
        ]
        det = m00 * cof[0] + m01 * cof[1] + m02 * cof[2]
        inv_t = [c / det for c in cof]
        nm = sum(x * x for x in m)
        ni = sum(x * x for x in inv_t)
        g = xp.sqrt(xp.sqrt(ni / nm))
        hg, hi = 0.5 * g, 0.5 / g
        m = [hg * a + hi * b for a, b in zip(m, inv_t)]
    return m


def _k_elementary(axis: int, angle: Array) -> list[Array]:
    """Rotor of a rotation by ``angle`` about basis axis ``axis``: exp(-angle I e_k / 2)."""
    xp = _xp(angle)
    h = angle * 0.5
    z = xp.zeros_like(h)
    comps = [xp.cos(h), z, z, z]
    comps[1 + axis] = -xp.sin(h)
    return comps


def _k_from_euler(a: list[Array], axes: list[int], intrinsic: bool, scale: float) -> list[Array]:
    r = _k_elementary(axes[0], a[0] * scale)
    for t in range(1, len(axes)):
        e = _k_elementary(axes[t], a[t] * scale)
        r = _k_mul(r, e) if intrinsic else _k_mul(e, r)
    return r


_GIMBAL_MSG = (
    "Gimbal lock detected. Setting third angle to zero since it is not possible to "
    "uniquely determine all angles."
)


def _k_euler(
    c: list[Array], axes: list[int], intrinsic: bool, scale: float
) -> tuple[list[Array], Array]:
    """Bernardes & Viollet (2022) quaternion -> Euler angles, as in scipy 1.17.

    Port of scipy's array-API implementation so results (gimbal-lock conventions
    included: third angle set to zero) agree to rounding. Returns (angles, not_locked).
    """
    xp = _xp(*c)
    q = [-c[1], -c[2], -c[3], c[0]]  # Hamilton x, y, z, w
    extrinsic = not intrinsic
    i, j, k = axes if extrinsic else axes[::-1]
    symmetric = i == k
    if symmetric:
        k = 3 - i - j
    sign = float((i - j) * (j - k) * (k - i) // 2)
    qw = q[3]
    if symmetric:
        a, b, cc, d = qw, q[i], q[j], q[k] * sign
    else:
        a, b, cc, d = qw - q[j], q[i] + q[k] * sign, q[j] + qw, q[k] * sign - q[i]
    eps = 1e-7
    half_sum = xp.atan2(b, a)
    half_diff = xp.atan2(d, cc)
    theta = 2.0 * xp.atan2(xp.sqrt(cc * cc + d * d), xp.sqrt(a * a + b * b))
    case1 = xp.abs(theta) <= eps
    case2 = xp.abs(theta - xp.pi) <= eps
    case0 = ~(case1 | case2)
    a0 = xp.where(case1, 2.0 * half_sum, 2.0 * half_diff * (-1.0 if extrinsic else 1.0))
    first = 0 if extrinsic else 2
    third = 2 if extrinsic else 0
    ang = [a0, theta, xp.zeros_like(theta)]
    ang[first] = xp.where(case0, half_sum - half_diff, ang[first])
    a3 = xp.where(case0, half_sum + half_diff, ang[third])
    if not symmetric:
        a3 = a3 * sign
        ang[1] = ang[1] - xp.pi / 2
    ang[third] = a3
    two_pi = 2 * xp.pi
    out = [((x + xp.pi) % two_pi - xp.pi) for x in ang]
    if scale != 1.0:
        out = [x * scale for x in out]
    return out, case0


# --------------------------------------------------------------------------- helpers
def _device(x: Array) -> Any:
    return array_api_compat.device(x)


def _signs(x: Array, values: tuple[float, ...]) -> Array:
    """A constant vector in x's library / dtype / device (for one-pass sign flips)."""
    xp = namespace(x)
    return xp.asarray(values, dtype=x.dtype, device=_device(x))


def _reverse(c: Array) -> Array:
    """Reverse of even components: (s, b) -> (s, -b)."""
    return K.even_reverse(c)


def _to_xyzw(c: Array) -> Array:
    """Rotor components -> Hamilton (x, y, z, w) = (-b1, -b2, -b3, s).

    numpy: one (m, 4) @ (4, 4) signed permutation per cache block, which writes the
    output once (a gather plus negation, or a column fix-up, is a second pass). A NaN or
    infinite component (never present in a valid rotor) spreads to its whole row.
    """
    if type(c) is np.ndarray and c.size >= 64 and c.dtype == np.float64:
        if c.size <= 4 * _CHUNK:  # one product: fewest calls
            return np.matmul(c, _ROTOR_TO_XYZW)
        return _permute_rows(c, _ROTOR_TO_XYZW)
    xp = namespace(c)
    return xp.concat([-c[..., 1:4], c[..., 0:1]], axis=-1)


_UNIT_TOL = {np.dtype(np.float64): 8.0 * float(np.finfo(np.float64).eps),
             np.dtype(np.float32): 8.0 * float(np.finfo(np.float32).eps)}


_F64 = np.dtype(np.float64)


def _nat(x: Array) -> Any:
    """The native module for a numpy float32 / float64 array (cpp/bind/rotor.cpp: any batch
    shape in, the same batch shape out), else None (the reference kernels)."""
    if type(x) is np.ndarray and x.dtype in _UNIT_TOL and x.ndim and native_enabled():
        return _native.get()
    return None




def _max_norm_deviation(c: np.ndarray) -> float:
    """max | |c|^2 - 1 | over a numpy batch (..., 4), one fused reduction."""
    f = c.reshape(-1, 4)
    n2 = np.einsum("ij,ij->i", f, f)
    return max(float(n2.max()) - 1.0, 1.0 - float(n2.min()))


def _unit_components(c: Any, name: str) -> Array:
    """Validated unit rotor components: float (..., 4), finite, non-zero, normalised.

    Components already unit to rounding (| |c|^2 - 1 | <= 8 eps) pass unchanged, so
    exact values (e.g. exp(log(R)) == R) survive; huge or tiny finite components are
    rescaled before squaring so that |c|^2 cannot overflow or underflow.
    """
    if type(c) is np.ndarray and c.dtype in _UNIT_TOL and c.ndim and c.shape[-1] == 4:
        # fast path (numpy, the common case of unit input): one fused reduction
        if c.ndim == 1:  # Python floats: overflow gives inf silently, no errstate cost
            dev = abs(sum(v * v for v in c.tolist()) - 1.0)
        else:
            with np.errstate(over="ignore", invalid="ignore"):
                dev = _max_norm_deviation(c) if c.size else 0.0
        if dev <= _UNIT_TOL[c.dtype]:  # NaN compares False: falls through to the checks
            return c

    if not ((type(c) is np.ndarray and c.dtype.kind == "f" and c.dtype.itemsize >= 4)
            or is_torch(c)):
        c = as_float(c, name)  # numpy float16 refused here
    elif is_torch(c) and (not c.dtype.is_floating_point or c.dtype.itemsize < 4):
        c = as_float(c, name)  # torch float16 / bfloat16 refused as numpy float16 is
    check_last_dim(c, name, 4)
    xp = namespace(c)
    with np.errstate(over="ignore", invalid="ignore"):  # huge / NaN input handled below
        n2 = xp.sum(c * c, axis=-1, keepdims=True)
    tol = 8.0 * eps(c)
    grad = is_torch(c) and c.requires_grad
    if c.size == 0 or (not grad and bool(xp.all(xp.abs(n2 - 1.0) <= tol))):
        return c
    if not bool(xp.all(xp.isfinite(n2) & (n2 > 0))):
        check_finite(c, name)
        big = xp.max(xp.abs(c), axis=-1, keepdims=True)
        if not bool(xp.all(big > 0)):
            raise NotUnitError(f"{name}: zero rotor (all four components 0) at index "
                               f"{_first_index(big[..., 0] == 0)}")
        c = c / big
        n2 = xp.sum(c * c, axis=-1, keepdims=True)
    if is_torch(c) and c.requires_grad:
        # differentiate the normalisation itself, also where its value is the identity
        return c / xp.sqrt(n2)
    keep = xp.abs(n2 - 1.0) <= tol
    return c / xp.where(keep, xp.ones_like(n2), xp.sqrt(n2))


def _canonical_rotor(c: Array) -> Array:
    return _ew(lambda x: (_k_canonical(x),), (c,), (1,), ((4,),))[0]


def _log_components(c: Array, scale: float = 1.0) -> Array:
    return _ew(lambda x: (_k_log(x, scale),), (c,), (1,), ((3,),))[0]


def _exp_components(v: Array, scale: float = 1.0, big: float = 1e150) -> Array:
    """Components of exp(scale * v) (v = (b23, b31, b12)). Bivectors with a component
    above ``big`` (|B|^2 would overflow) take |B| from the max-scaled components and
    cos / sin of it from the library (exact argument reduction): the right rotor, not NaN."""
    # gate: one full reduction (a per-row max over the length-3 axis is slow in numpy)
    if type(v) is np.ndarray and v.ndim == 1:
        vmax = max(abs(x) for x in v.tolist()) if v.size else 0.0
    elif math.prod(v.shape):
        xp = namespace(v)
        vmax = float(xp.max(xp.abs(v)))
    else:
        vmax = 0.0
    if not vmax * abs(scale) > big:  # NaN compares False: the kernel's own checks handle it
        return _ew(lambda x: (_k_exp(x, scale),), (v,), (1,), ((4,),))[0]
    xp = namespace(v)
    m = xp.max(xp.abs(v), axis=-1, keepdims=True)
    huge = m * abs(scale) > big
    one = xp.ones_like(m)
    u = v / xp.where(huge, m, one)
    nu = xp.linalg.vector_norm(u, axis=-1, keepdims=True)
    with np.errstate(over="ignore"):
        theta = m * (nu * abs(scale))
    if not bool(xp.all(xp.isfinite(theta))):
        raise NonFiniteError("B: the bivector's norm overflows float (|B| > 1.8e308)")
    sign = 1.0 if scale >= 0 else -1.0
    comps_big = xp.concat([xp.cos(theta), (sign * xp.sin(theta)) * (u / xp.where(nu > 0, nu, one))],
                          axis=-1)
    small = _ew(lambda x: (_k_exp(x, scale),), (xp.where(huge, 0.0 * v, v),), (1,), ((4,),))[0]
    return xp.where(huge, comps_big, small)


def _ident_like(c: Array) -> Array:
    return _signs(c, (1.0, 0.0, 0.0, 0.0))


def _first_index(mask: Any) -> tuple[int, ...]:
    m = np.asarray(mask.cpu() if is_torch(mask) else mask)
    idx = np.argwhere(np.atleast_1d(m))[0]
    return tuple(int(i) for i in idx) if m.ndim else ()


def _to_like(arr: np.ndarray, like: Array | None) -> Array:
    if like is None:
        return arr
    if not is_torch(like) and not isinstance(like, np.ndarray):
        raise DTypeError(f"like: expected a numpy array or torch tensor, got {type(like).__name__}")
    return as_float(arr, "like", like=like if is_torch(like) else None)


_SEQS: dict = {}  # (seq, allow_short) -> (axes, intrinsic) of sequences already validated


def _normalise_seq(seq: Any, *, allow_short: bool) -> tuple[tuple[int, ...], bool]:
    """Validate an Euler sequence; returns (axes indices, intrinsic)."""
    if type(seq) is str:
        hit = _SEQS.get((seq, allow_short))
        if hit is not None:
            return hit
    if not isinstance(seq, str):
        raise OptionError(f"seq: expected a string such as 'xyz' or 'ZYX', got {seq!r}")
    n = len(seq)
    if allow_short:
        if not 1 <= n <= 3:
            raise OptionError(f"seq: expected 1 to 3 axes, got {seq!r}")
    elif n != 3:
        raise OptionError(f"seq: expected 3 axes, got {seq!r}")
    intrinsic = all(ch in "XYZ" for ch in seq)
    extrinsic = all(ch in "xyz" for ch in seq)
    if not (intrinsic or extrinsic):
        raise OptionError(
            f"seq: expected axes all from 'xyz' (extrinsic) or all from 'XYZ' (intrinsic), "
            f"got {seq!r}"
        )
    if any(seq[i] == seq[i + 1] for i in range(n - 1)):
        raise OptionError(f"seq: consecutive axes must differ, got {seq!r}")
    out = tuple("xyz".index(ch) for ch in seq.lower()), intrinsic
    if type(seq) is str and len(_SEQS) < 256:
        _SEQS[(seq, allow_short)] = out
    return out


# --------------------------------------------------------------------------- Rotor
@dataclass(frozen=True, eq=False)
class Rotor:
    """A batch of rotors, shape ``(...)``, components ``(..., 4) = (s, b23, b31, b12)``.

    Construct with the ``from_*`` factories (validated, scipy-compatible names and
    semantics) or from raw components (..., 4) (s, b23, b31, b12): validated (finite,
    non-zero, last dim 4) and normalised to unit norm, as scipy normalises quaternions.
    A rotor with components of shape ``(4,)`` is *single* (like scipy's single
    Rotation): it has no ``len`` and cannot be indexed.

    Examples
    --------
    >>> import numpy as np
    >>> R = Rotor.from_rotvec([0.0, 0.0, np.pi / 2])
    >>> np.round(R.apply([1.0, 0.0, 0.0]), 12) + 0.0
    array([0., 1., 0.])
    """

    components: Array

    __array_ufunc__ = None  # ndarray * Rotor must not build an object array

    def __post_init__(self) -> None:
        object.__setattr__(self, "components", _unit_components(self.components, "components"))

    @classmethod
    def _unit(cls, c: Array) -> Rotor:
        """Wrap components already unit by construction (skips the validating pass)."""
        r = object.__new__(cls)
        object.__setattr__(r, "components", c)
        return r

    # ---- basic structure -------------------------------------------------
    def __bool__(self) -> bool:
        """Always True, as scipy's Rotation (an empty batch is still a Rotor)."""
        return True

    @property
    def shape(self) -> tuple[int, ...]:
        """Batch shape ``(...)`` (the components have shape ``(..., 4)``)."""
        return tuple(self.components.shape[:-1])

    @property
    def single(self) -> bool:
        """True for a single rotor (components of shape ``(4,)``), as scipy."""
        return self.components.ndim == 1

    @property
    def scalar(self) -> Array:
        """Scalar part s, shape ``(...)``."""
        return self.components[..., 0]

    @property
    def bivector(self) -> Array:
        """Bivector part ``(..., 3) = (b23, b31, b12)``."""
        return self.components[..., 1:4]

    def __len__(self) -> int:
        if self.single:
            raise TypeError("Single rotor has no len().")
        return int(self.components.shape[0])

    def __getitem__(self, index: Any) -> Rotor:
        """Index the batch axes (never the component axis), like scipy."""
        if self.single:
            raise TypeError("Single rotor is not subscriptable.")
        idx = index if isinstance(index, tuple) else (index,)
        if any(i is Ellipsis for i in idx):
            idx = idx + (slice(None),)
        else:
            idx = idx + (Ellipsis, slice(None))
        return Rotor(self.components[idx])

    def __iter__(self) -> Iterator[Rotor]:
        if self.single:
            raise TypeError("Single rotor is not iterable.")
        for i in range(self.components.shape[0]):
            yield Rotor(self.components[i])

    def __repr__(self) -> str:
        lib = "torch" if is_torch(self.components) else "numpy"
        head = f"Rotor(shape={self.shape}, {lib}, components (s, b23, b31, b12)="
        return f"{head}\n{self.components!r})"

    # ---- factories ---------------------------------------------------------
    @classmethod
    def from_quat(cls, quat: Array, *, scalar_first: bool = False) -> Rotor:
        """From Hamilton quaternions (scipy ``Rotation.from_quat``).

        Parameters
        ----------
        quat : (..., 4) array, xyzw (default) or wxyz when ``scalar_first``. Normalised
            here (as scipy does); a zero-norm quaternion raises :class:`NotUnitError`.

        The rotor is ``(w, -x, -y, -z) / |q|``. Raises ``ShapeError`` (last dim != 4),
        ``NonFiniteError`` (NaN/inf), ``NotUnitError`` (zero norm).
        Non-finite input is detected from the squared norms (one fused pass).
        """
        q = as_float(quat, "quat")
        check_last_dim(q, "quat", 4)
        nat = _nat(q)
        if nat is not None and q.size:
            c, n2 = nat.rotor_from_quat(q, scalar_first)
            lo, hi = (n2, n2) if n2.ndim == 0 else (n2.min(), n2.max())
            if lo > 0 and hi < np.inf:  # NaN fails both: the checks below
                return cls._unit(c)
        xp = namespace(q)
        kern = lambda x: _k_from_quat(x, scalar_first)
        big = type(q) is np.ndarray and q.size >= 64
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):  # validated below
            c, n2 = _from_quat_numpy(q, scalar_first) if big else _ew(kern, (q,), (1,), ((4,), ()))
        if big:  # two reductions, no temporaries; NaN fails both tests
            ok = bool(n2.min() > 0) and bool(n2.max() < np.inf) if n2.size else True
        else:
            ok = bool(xp.all(xp.isfinite(n2) & (n2 > 0)))
        if not ok:
            check_finite(q, "quat")
            if not bool(xp.all(n2 > 0)):
                raise NotUnitError(
                    f"quat: found a zero-norm quaternion at index {_first_index(n2 == 0)}"
                )
            # finite but |q|^2 overflowed: rescale first
            q = q / xp.max(xp.abs(q), axis=-1, keepdims=True)
            c, n2 = _ew(kern, (q,), (1,), ((4,), ()))
        return cls(c)

    @classmethod
    def from_matrix(cls, matrix: Array, *, assume_valid: bool = False) -> Rotor:
        """From rotation matrices (..., 3, 3) (scipy ``Rotation.from_matrix``).

        Like scipy 1.17, a matrix that is not orthogonal (``M M^T`` not close to I, with
        scipy's tolerances rtol=1e-5, atol=1e-12) is first replaced by its nearest
        rotation, the polar factor U V^T (orthogonal Procrustes), computed here by a
        scaled Newton iteration (differentiable even for repeated singular values, e.g.
        a scaled rotation, where the SVD's gradient does not exist). All matrices
        also get one Newton polar step (M + M^-T)/2, which changes an orthogonal matrix
        by rounding only but makes the derivative equal to that of the projection, so
        gradients are those of "project, then convert". Conversion: Shepperd's method
        (branch-free selection of the largest candidate), scalar part made >= 0.

        Each matrix is first scaled by a power of two (exact) so that its largest entry
        lies in (1/2, 1]: the nearest rotation of s M (s > 0) is that of M, and scaled
        input such as ``1e100 * I`` gives the identity instead of overflowing.
        ``assume_valid``: the caller guarantees orthogonal input; the projection is
        skipped (scipy's keyword).

        Raises ``ShapeError`` (not (..., 3, 3)), ``NonFiniteError``, and
        ``NotUnitError`` for a non-positive determinant (reflection or singular frame;
        scipy raises ValueError there too), naming the first offending index.
        """
        m = as_float(matrix, "matrix")
        if m.ndim < 2 or tuple(m.shape[-2:]) != (3, 3):
            raise ShapeError(f"matrix: expected shape (..., 3, 3), got {tuple(m.shape)}")
        nat = None if assume_valid else _nat(m)
        if nat is not None and m.size:
            c, det = nat.rotor_from_matrix(m)
            lo, hi = (det, det) if det.ndim == 0 else (det.min(), det.max())
            # NaN / inf input fails both; far-from-unit scales take the rescaling path below
            if 1e-150 < lo and hi < 1e150:
                return cls._unit(c)
        check_finite(m, "matrix")
        xp = namespace(m)
        m = _rescale_pow2(m)
        det, ortho = _ew(_k_matrix_checks, (m,), (2,), ((), ()))
        if not bool(xp.all(det > 0)):
            idx = _first_index(det <= 0)
            raise NotUnitError(
                "matrix: non-positive determinant (left-handed or singular frame) "
                f"at index {idx}"
            )
        c = _ew(lambda x, d: (_k_from_matrix(x, d),), (m, det), (2, 0), ((4,),))[0]
        if not assume_valid and not bool(xp.all(ortho)):

            def project(x: list[Array]) -> tuple[list[Array]]:
                return (_k_from_matrix(_k_polar(x)),)

            if m.ndim == 2:
                c = _ew(project, (m,), (2,), ((4,),))[0]
            else:
                bad = ~ortho
                c = c * 1.0  # a fresh array we may write into
                c[bad] = _ew(project, (m[bad],), (2,), ((4,),))[0]
        return cls(c)

    @classmethod
    def from_rotvec(cls, rotvec: Array, degrees: bool = False) -> Rotor:
        """From rotation vectors θn (..., 3) (scipy ``Rotation.from_rotvec``).

        R = exp(-I rotvec / 2) = cos(θ/2) - I n sin(θ/2); branch-free, exact at θ = 0
        with finite gradients there (see :func:`exp`). ``degrees``: rotvec in degrees.
        """
        r = as_float(rotvec, "rotvec")
        check_last_dim(r, "rotvec", 3)
        scale = -0.5 * (np.pi / 180.0) if degrees else -0.5
        nat = _nat(r)
        if nat is not None:
            c, nonfinite = nat.rotor_exp_checked(r, scale)
            # rows whose angle is NaN / inf (bad input, or |rotvec|^2 overflowing): the
            # reference path raises or rescales
            if not nonfinite:
                return cls._unit(c)
        check_finite(r, "rotvec")
        return cls(_exp_components(r, scale))

    @classmethod
    def from_euler(cls, seq: str, angles: Array, degrees: bool = False) -> Rotor:
        """From Euler angles (scipy ``Rotation.from_euler``, same conventions).

        Parameters
        ----------
        seq : 1 to 3 axes, all from 'xyz' (extrinsic, about the fixed frame) or all from
            'XYZ' (intrinsic, about the moving frame); consecutive axes differ.
        angles : (..., len(seq)) radians (degrees if ``degrees``). As in scipy, a
            one-axis sequence also takes a scalar (a single rotor); otherwise the last
            axis must have length len(seq) (so 'x' with angles (N,) is an error, use
            (N, 1)).

        Extrinsic 'xyz' with angles (a, b, c) is R = R_z(c) R_y(b) R_x(a); intrinsic
        'XYZ' is R = R_X(a) R_Y(b) R_Z(c). Raises ``OptionError`` for a bad ``seq``,
        ``ShapeError`` for a bad angles shape.
        """
        axes, intrinsic = _normalise_seq(seq, allow_short=True)
        a = as_float(angles, "angles")
        if a.ndim == 0:
            if len(axes) != 1:
                raise ShapeError(
                    f"angles: expected shape (..., {len(axes)}) for seq {seq!r}, got ()"
                )
            a = a[None]
        if a.shape[-1] != len(axes):
            raise ShapeError(
                f"angles: expected shape (..., {len(axes)}) for seq {seq!r}, "
                f"got {tuple(a.shape)}"
            )
        scale = np.pi / 180.0 if degrees else 1.0
        nat = _nat(a)
        if nat is not None:
            c = nat.rotor_from_euler(a, axes, intrinsic, scale)
            if np.isfinite(np.add.reduce(c[..., 0], axis=None)):  # NaN / inf angles: NaN
                return cls._unit(c)
        check_finite(a, "angles")
        kern = lambda x: (_k_from_euler(x, axes, intrinsic, scale),)
        return cls(_ew(kern, (a,), (1,), ((4,),))[0])

    @classmethod
    def from_mrp(cls, mrp: Array) -> Rotor:
        """From modified Rodrigues parameters p = n tan(θ/4) (..., 3) (scipy ``from_mrp``).

        q = (2p, 1 - |p|^2) / (1 + |p|^2) (xyzw), already unit.
        """
        p = as_float(mrp, "mrp")
        check_last_dim(p, "mrp", 3)
        check_finite(p, "mrp")

        def kern(x: list[Array]) -> tuple[list[Array]]:
            p2 = x[0] * x[0] + x[1] * x[1] + x[2] * x[2]
            f = 1.0 / (1.0 + p2)
            g = -2.0 * f
            return ([(1.0 - p2) * f, x[0] * g, x[1] * g, x[2] * g],)

        return cls(_ew(kern, (p,), (1,), ((4,),))[0])

    def as_mrp(self) -> Array:
        """Modified Rodrigues parameters (..., 3), |p| <= 1 (scipy ``as_mrp``: the sign
        with w >= 0 is used, p = xyz / (1 + w))."""

        def kern(c: list[Array]) -> tuple[list[Array]]:
            xp = _xp(*c)
            s = c[0]
            sign = xp.where(s < 0, -xp.ones_like(s), xp.ones_like(s))
            f = -sign / (1.0 + sign * s)
            return ([c[1] * f, c[2] * f, c[3] * f],)

        return _ew(kern, (self.components,), (1,), ((3,),))[0]

    @classmethod
    def from_bivector(cls, bivector: Array) -> Rotor:
        """exp(B) for a bivector B (..., 3) = (b23, b31, b12); alias of :func:`exp`."""
        return exp(bivector)

    @classmethod
    def from_reflections(cls, m: Array, n: Array) -> Rotor:
        """The rotor m n: reflect in (the plane orthogonal to) n, then in m.

        m, n : (..., 3) vectors, broadcasting; normalised here (zero vectors raise
        :class:`NotUnitError`). m n = m.n + m^n rotates by twice the angle from n to m,
        in the plane of n and m (sense n -> m). Components (m.n, m x n) / (|m||n|).
        """
        a, b = as_checked(("m", "n"), m, n)
        xp = namespace(a, b)
        na = xp.sum(a * a, axis=-1)
        nb = xp.sum(b * b, axis=-1)
        for name, nn in (("m", na), ("n", nb)):
            if not bool(xp.all(nn > 0)):
                raise NotUnitError(f"{name}: zero-length vector at index {_first_index(nn == 0)}")
        s = xp.sum(a * b, axis=-1)
        v = K.cross(a, b)
        c = xp.concat([s[..., None], v], axis=-1) / xp.sqrt(na * nb)[..., None]
        return cls(c)

    @classmethod
    def between(cls, a: Array, b: Array) -> Rotor:
        """Shortest-arc rotor taking the direction of a to the direction of b.

        a, b : (..., 3), broadcasting, any non-zero length (normalised here; a zero
        vector raises :class:`NotUnitError`). R = (1 + b^ a^) / |1 + b^ a^|, the rotation
        in the plane of a and b by the angle between them (R a^ R~ = b^).
        Antiparallel (1 + a^.b^ <= 4 eps): the rotation by pi about the unit axis
        p = normalise(a^ x e_k), e_k the basis vector with the smallest |a^_k| (first one
        on ties), components (0, -p). Deterministic and branch-free.
        """
        x, y = as_checked(("a", "b"), a, b)
        xp = namespace(x, y)
        with np.errstate(over="ignore", under="ignore"):
            nx = xp.linalg.vector_norm(x, axis=-1, keepdims=True)
            ny = xp.linalg.vector_norm(y, axis=-1, keepdims=True)
        tiny = 1e-150 if x.dtype == getattr(xp, "float64", None) else 1e-18
        if math.prod(x.shape) and math.prod(y.shape) and not bool(
                xp.all(xp.isfinite(nx) & (nx > tiny)) and xp.all(xp.isfinite(ny) & (ny > tiny))):
            # only the directions matter: divide by max |component| first, so lengths near
            # 1e300 (whose squares overflow) or 1e-300 (underflow) give the right rotor
            mx = xp.max(xp.abs(x), axis=-1, keepdims=True)
            my = xp.max(xp.abs(y), axis=-1, keepdims=True)
            x = x / xp.where(mx > 0, mx, xp.ones_like(mx))
            y = y / xp.where(my > 0, my, xp.ones_like(my))
            nx = xp.linalg.vector_norm(x, axis=-1, keepdims=True)
            ny = xp.linalg.vector_norm(y, axis=-1, keepdims=True)
        for name, nn in (("a", nx), ("b", ny)):
            if not bool(xp.all(nn > 0)):
                raise NotUnitError(
                    f"{name}: zero-length vector at index {_first_index(nn[..., 0] == 0)}"
                )
        x = x / nx
        y = y / ny
        x, y = xp.broadcast_arrays(x, y)
        s = 1.0 + xp.sum(x * y, axis=-1)
        v = K.cross(y, x)  # bivector of b^ a^ is b^ ^ a^ = I (b^ x a^)
        c = xp.concat([s[..., None], v], axis=-1)
        anti = s <= 4.0 * eps(x)
        # fallback axis: a x e_k with e_k the least aligned basis vector
        ax = xp.abs(x)
        k = xp.argmin(ax, axis=-1)
        eye = xp.eye(3, dtype=x.dtype, device=_device(x))
        ek = xp.take(eye, xp.reshape(k, (-1,)), axis=0)
        ek = xp.reshape(ek, tuple(x.shape))
        p = K.cross(x, ek)
        p = p / xp.linalg.vector_norm(p, axis=-1, keepdims=True)
        fb = xp.concat([xp.zeros_like(s)[..., None], -p], axis=-1)
        c = xp.where(anti[..., None], fb, c)
        return cls(K.normalize(c))

    @classmethod
    def identity(
        cls, num: int | None = None, *, shape: int | tuple[int, ...] | None = None,
        like: Array | None = None,
    ) -> Rotor:
        """Identity rotor(s): single (num None), (num,), or ``shape`` (as scipy).

        numpy float64, or the library/device/dtype of ``like`` (a torch tensor).
        """
        shp = _batch_shape_arg(num, shape, "identity")
        c = np.zeros(shp + (4,))
        c[..., 0] = 1.0
        return cls(_to_like(c, like))

    @classmethod
    def random(
        cls, num: int | None = None, rng: Any = None, *,
        shape: int | tuple[int, ...] | None = None, like: Array | None = None,
        random_state: Any = None,
    ) -> Rotor:
        """Uniformly distributed rotors (Haar measure), like scipy ``Rotation.random``.

        ``rng``: None, an int seed or a ``numpy.random.Generator`` (passed to
        ``numpy.random.default_rng``). Draws normal (..., 4) samples and normalises,
        exactly as scipy does, so the same seed gives the same rotations as scipy.
        numpy float64, or the library/device/dtype of ``like``. ``random_state``: the
        older scipy name of ``rng`` (give one of them).
        """
        shp = _batch_shape_arg(num, shape, "random")
        if random_state is not None:
            if rng is not None:
                raise OptionError("random: give rng or random_state, not both")
            rng = random_state
        name = "rng" if random_state is None else "random_state"
        if like is not None:
            as_float(like, "like")  # float16 / bfloat16 / complex refused by name
        if isinstance(rng, (bool, np.bool_, float, complex, str, bytes)):
            raise OptionError(f"{name}: expected None, an int seed, a numpy Generator or "
                              f"RandomState, got {rng!r}")
        try:
            gen = rng if isinstance(rng, np.random.RandomState) else np.random.default_rng(rng)
        except (TypeError, ValueError) as exc:
            raise OptionError(f"{name}: expected None, an int seed, a numpy Generator or "
                              f"RandomState, got {rng!r} ({exc})") from None
        q = gen.normal(size=shp + (4,))
        q /= np.linalg.norm(q, axis=-1, keepdims=True)
        c = np.empty_like(q)
        c[..., 0] = q[..., 3]
        c[..., 1:] = -q[..., :3]
        return cls._unit(_to_like(c, like))

    @classmethod
    def concatenate(cls, rotors: Rotor | list[Rotor] | None = None, *,
                    rotations: Rotor | list[Rotor] | None = None) -> Rotor:
        """Concatenate rotors along the first batch axis (single ones count as one).

        Always a new Rotor (a single argument is copied), as scipy. ``rotations`` is
        scipy's keyword name for ``rotors``.
        """
        if rotations is not None:
            if rotors is not None:
                raise OptionError("rotations: give rotors or rotations (scipy's name), not both")
            rotors = rotations
        if rotors is None:
            raise DTypeError("rotors: expected a Rotor or a non-empty sequence of Rotor")
        if isinstance(rotors, Rotor):
            return cls._unit(rotors.components * 1.0)
        rs = list(rotors)
        if not rs or not all(isinstance(r, Rotor) for r in rs):
            raise DTypeError("rotors: expected a non-empty sequence of Rotor")
        cs = as_floats(tuple(f"rotors[{i}]" for i in range(len(rs))), *[r.components for r in rs])
        xp = namespace(*cs)
        cs = [c[None] if c.ndim == 1 else c for c in cs]
        return cls(xp.concat(cs, axis=0))

    # ---- conversions -------------------------------------------------------
    def as_quat(self, canonical: bool = False, *, scalar_first: bool = False) -> Array:
        """Hamilton quaternions (..., 4), xyzw (default) or wxyz (scipy ``as_quat``).

        ``canonical``: pick the sign with w >= 0 (ties broken by the first non-zero of
        x, y, z being positive, as scipy).
        """
        c = self.components
        nat = _nat(c)
        if nat is not None:
            return nat.rotor_as_quat(c, canonical, scalar_first)
        if not canonical:
            return _reverse(c) if scalar_first else _to_xyzw(c)
        kern = lambda x: (_k_as_quat(x, canonical, scalar_first),)
        return _ew(kern, (c,), (1,), ((4,),))[0]

    def as_matrix(self) -> Array:
        """Rotation matrices (..., 3, 3) with ``M @ v == R.apply(v)``."""
        c = self.components
        nat = _nat(c)
        if nat is not None:
            # unit components (to 8 eps): the homogeneous form, no division by |R|^2
            return nat.rotor_to_matrix_unit(c).reshape(c.shape[:-1] + (3, 3))
        return K.rotor_to_matrix(c)

    def as_rotvec(self, degrees: bool = False) -> Array:
        """Rotation vectors θn (..., 3), θ in [0, π] (scipy ``as_rotvec``).

        rotvec = -2 log(R) with R first made canonical (scalar >= 0, scipy's tie
        breaks at θ = π exactly). Branch-free, finite gradients at θ = 0.
        """
        f = -2.0 * 180.0 / np.pi if degrees else -2.0
        c = self.components
        nat = _nat(c)
        if nat is not None:
            return nat.rotor_as_rotvec(c, f)
        kern = lambda c: (_k_log(_k_canonical(c), f),)
        return _ew(kern, (self.components,), (1,), ((3,),))[0]

    def as_euler(
        self, seq: str, degrees: bool = False, *, suppress_warnings: bool = False
    ) -> Array:
        """Euler angles (..., 3) (scipy ``as_euler``: same sequences, ranges, gimbal lock).

        ``seq``: 3 axes from 'xyz' (extrinsic) or 'XYZ' (intrinsic), consecutive ones
        different (the 12 proper Euler and Tait-Bryan sequences). Angles in (-π, π], the
        middle one in [0, π] (symmetric sequences) or [-π/2, π/2]. At gimbal lock
        (middle angle within 1e-7 of its end points) the third angle is set to zero and a
        ``UserWarning`` is issued unless ``suppress_warnings``. Quaternion algorithm of
        Bernardes & Viollet, PLoS ONE 17(11) 2022 (the one scipy uses).
        """
        axes, intrinsic = _normalise_seq(seq, allow_short=False)
        f = 180.0 / np.pi if degrees else 1.0

        c = self.components
        nat = _nat(c)
        if nat is not None:
            out, ok = nat.rotor_as_euler(c, axes, intrinsic, f)
            if not suppress_warnings and not bool((ok if ok.ndim == 0 else ok.min()) > 0):
                warnings.warn(_GIMBAL_MSG, UserWarning, stacklevel=2)
            return out
        kern = lambda c: _k_euler(c, axes, intrinsic, f)
        out, ok = _ew(kern, (c,), (1,), ((3,), ()))
        if not suppress_warnings and not bool(namespace(ok).all(ok)):
            warnings.warn(_GIMBAL_MSG, UserWarning, stacklevel=2)
        return out

    def as_bivector(self) -> Array:
        """log(R): the bivector B (..., 3) with exp(B) = R (see :func:`log`)."""
        return log(self)

    def canonical(self) -> Rotor:
        """The same rotations with the scalar part >= 0 (scipy's canonical sign)."""
        return Rotor(_canonical_rotor(self.components))

    # ---- group operations ------------------------------------------------
    def __mul__(self, other: Any) -> Any:
        """Composition: (R2 * R1) applies R1 first; batch shapes broadcast.

        The product is renormalised (as scipy does), so long chains stay unit.
        ``R * X`` with a :class:`~gavision.algebra.Multivector` X is the geometric
        product of R's even multivector with X (a Multivector), so the textbook
        sandwich ``R * x * ~R`` works.
        """
        if isinstance(other, Multivector):
            return self.as_multivector().gp(other)
        if not isinstance(other, Rotor):
            return NotImplemented
        a, b = self.components, other.components
        if type(a) is not type(b) or a.dtype != b.dtype:
            a, b = as_floats(("self", "other"), a, b)
        if a.shape != b.shape:
            batch = broadcast_batch(("self", "other"), tuple(a.shape[:-1]), tuple(b.shape[:-1]))
        else:
            batch = tuple(a.shape[:-1])
        nat = _nat(a)
        if nat is not None and (a.shape == b.shape or a.size == 4 or b.size == 4):
            return Rotor._unit(nat.rotor_mul(a, b, normalise=True).reshape(batch + (4,)))
        return Rotor(_ew(lambda x, y: (_k_mul(x, y),), (a, b), (1, 1), ((4,),))[0])

    def __rmul__(self, other: Any) -> Any:
        """``X * R`` for a Multivector X: the geometric product X R (a Multivector)."""
        if isinstance(other, Multivector):
            return other.gp(self.as_multivector())
        return NotImplemented

    def __invert__(self) -> Rotor:
        """~R: the reverse R~ = s - B, which is the inverse of a unit rotor."""
        return self.inv()

    def __rshift__(self, x: Any) -> Any:
        """``R >> x``: the sandwich R x R~ (see :meth:`sandwich`)."""
        return self.sandwich(x)

    def sandwich(self, x: Any) -> Any:
        """R x R~ for a Multivector x of any grade (rotates every grade; a Multivector),
        or for vectors (..., 3) (same as :meth:`apply`)."""
        if isinstance(x, Multivector):
            m = self.as_multivector()
            return m.gp(x).gp(m.reverse())
        return self.apply(x)

    def as_multivector(self) -> Multivector:
        """The even multivector s + b23 e23 + b31 e31 + b12 e12, components (..., 8)."""
        c = self.components
        xp = namespace(c)
        z = xp.zeros_like(c[..., :1])
        return Multivector(xp.concat([c[..., :1], z, z, z, c[..., 1:4], z], axis=-1))

    def __pow__(self, n: float, modulo: None = None) -> Rotor:
        """R**n: the rotation angle scaled by n about the same axis (scipy ``__pow__``).

        ``from_rotvec(n * as_rotvec())`` (shortest arc, so R**0.5 turns by half of the
        angle in [0, π]); n = 0, 1, -1 give exactly the identity, R, R~. n is a Python
        number or a 0-d / (1,) array.
        """
        if modulo is not None:
            raise NotImplementedError("modulo: not supported for rotors (scipy neither)")
        if isinstance(n, bool):
            raise DTypeError("n: expected a number, got bool")
        if not isinstance(n, (int, float)):
            arr = np.asarray(n.detach().cpu() if is_torch(n) else n)
            if arr.size != 1:
                raise ShapeError(f"n: expected a scalar exponent, got shape {arr.shape}")
            n = float(arr.reshape(()))
        if not np.isfinite(n):
            raise NonFiniteError(f"n: expected a finite exponent, got {n}")
        if n == 0:
            c = self.components
            return Rotor._unit(_reverse(c) * 0.0 + _ident_like(c))
        if n == 1:
            return self
        if n == -1:
            return self.inv()
        return Rotor(_exp_components(self.as_rotvec(), -0.5 * n))

    def inv(self) -> Rotor:
        """Inverse rotation: the reverse R~ = s - B (unit, as R is: not re-validated)."""
        c = self.components
        nat = _nat(c)
        if nat is not None:
            return Rotor._unit(nat.rotor_inv(c))
        return Rotor._unit(_reverse(c))

    def magnitude(self) -> Array:
        """Rotation angle in [0, π], shape (...): 2 atan2(|B|, |s|) (a numpy scalar for a
        single numpy rotor, as scipy)."""
        c = self.components
        nat = _nat(c)
        if nat is not None:
            m = nat.rotor_magnitude(c)
            return _np_scalar(m if c.dtype == np.float64 else m.astype(c.dtype))
        return _np_scalar(_ew(lambda c: (_k_magnitude(c),), (c,), (1,), ((),))[0])

    def approx_equal(self, other: Rotor, atol: float | None = None, degrees: bool = False) -> Array:
        """Element-wise: angle of other * self^-1 < atol (default 1e-8 rad); up to sign."""
        if not isinstance(other, Rotor):
            raise DTypeError(f"other: expected a Rotor, got {type(other).__name__}")
        if atol is None:
            if degrees:
                warnings.warn(
                    "atol must be set to use the degrees flag, defaulting to 1e-8 radians.",
                    stacklevel=2,
                )
            atol = 1e-8
        else:
            if isinstance(atol, bool):
                raise DTypeError("atol: expected a number or an array, got bool")
            a = as_float(atol, "atol", like=self.components if is_torch(self.components) else None)
            xa = namespace(a)
            if not bool(xa.all(xa.isfinite(a) & (a >= 0))):
                raise OptionError(f"atol: expected finite non-negative values, got {atol!r}")
            atol = a * (np.pi / 180.0) if degrees else a
        return _np_scalar((other * self.inv()).magnitude() < atol)

    def apply(self, vectors: Array, inverse: bool = False) -> Array:
        """Rotate vectors: R v R~ (or R~ v R if ``inverse``); batch shapes broadcast.

        vectors : (..., 3), or a :class:`~gavision.algebra.Multivector` of any grade
        (returns the Multivector R x R~, or R~ x R). Returns (broadcast(...), 3).
        Raises ``ShapeError`` for a bad last dim or non-broadcasting batch shapes,
        ``NonFiniteError`` for NaN/inf.
        """
        if isinstance(vectors, Multivector):
            check_finite(vectors.components, "vectors")
            return (self.inv() if inverse else self).sandwich(vectors)
        c = self.components
        nat = _nat(c)
        # float64 only: numpy float32 input is computed in float64 (as_floats), as below
        if (nat is not None and type(vectors) is np.ndarray and vectors.dtype == c.dtype == _F64
                and vectors.ndim and vectors.shape[-1] == 3
                and (c.ndim == 1 or vectors.ndim == 1 or c.shape[:-1] == vectors.shape[:-1])):
            out = nat.rotor_apply(c, vectors, inverse)
            if np.isfinite(np.add.reduce(out, axis=None)):  # NaN / inf vectors: the checks below
                return out
        r, v = as_floats(("rotor", "vectors"), c, vectors)
        check_last_dim(v, "vectors", 3)
        broadcast_batch(("rotor", "vectors"), tuple(r.shape[:-1]), tuple(v.shape[:-1]))
        check_finite(v, "vectors")
        return K._apply(r, v, inverse)

    def mean(self, weights: Array | None = None, axis: int | tuple[int, ...] | None = None
             ) -> Rotor:
        """Chordal L2 mean (scipy ``mean``): over all batch axes, or those in ``axis``.

        The dominant eigenvector of sum_i w_i q_i q_i^T (Markley et al. 2007), computed on
        rotor components (the map to quaternions is linear and orthogonal, so identical).
        ``weights``: (...) finite, non-negative, broadcasting to the batch shape, not all
        zero over a reduced set (the mean is undefined there: ``OptionError``).
        Returns a Rotor of the batch shape with the ``axis`` dimensions removed.
        """
        c = self.components
        if weights is not None and is_torch(weights) and not is_torch(c):
            c = as_floats(("rotors", "weights"), c, weights)[0]  # mixed: torch wins
        xp = namespace(c)
        nd = len(self.shape)
        if self.single:
            raise ShapeError("rotors: the mean of a single rotor is itself; expected a batch")
        if axis is None:
            axes = tuple(range(nd))
        else:
            raw = (axis,) if not isinstance(axis, tuple) else axis
            if not all(isinstance(a, (int, np.integer)) and not isinstance(a, bool) for a in raw):
                raise OptionError(f"axis: expected None, an int or a tuple of ints, got {axis!r}")
            if not all(-nd <= a < nd for a in raw):
                raise ShapeError(f"axis: {axis!r} out of range for batch shape {self.shape}")
            axes = tuple(sorted({int(a) % nd for a in raw}))
        keep = tuple(a for a in range(nd) if a not in axes)
        if weights is None:
            w = xp.ones_like(c[..., 0])
        else:
            w = as_float(weights, "weights", like=c if is_torch(c) else None)
            check_finite(w, "weights")
            try:
                w = xp.broadcast_to(w, tuple(c.shape[:-1]))
            except (ValueError, RuntimeError):
                raise ShapeError(
                    f"weights: expected a shape broadcasting to {self.shape}, got {tuple(w.shape)}"
                ) from None
            if not bool(xp.all(w >= 0)):
                raise OptionError("weights: must be non-negative")
        if any(self.shape[a] == 0 for a in axes):
            raise ShapeError("rotors: mean of an empty set is undefined")
        perm = keep + axes
        lead = tuple(self.shape[a] for a in keep)
        cf = xp.reshape(xp.permute_dims(c, perm + (nd,)), lead + (-1, 4))
        wf = xp.reshape(xp.permute_dims(w, perm), lead + (-1,))
        wsum = xp.sum(wf, axis=-1)
        if not bool(xp.all(wsum > 0)):
            raise OptionError("weights: all zero over a reduced set; the mean is undefined")
        # scale weights to sum 1 first: huge finite weights must not overflow the matrix
        fw = cf * (wf / wsum[..., None])[..., None]
        m = xp.matmul(xp.matrix_transpose(fw), cf)
        _, vecs = xp.linalg.eigh(m)
        return Rotor(_canonical_rotor(vecs[..., :, -1]))


    # ---- scipy's remaining Rotation API ------------------------------------------
    @classmethod
    def align_vectors(
        cls, a: Array, b: Array, weights: Array | None = None, return_sensitivity: bool = False
    ) -> tuple[Any, ...]:
        """The rotation C best mapping b onto a (scipy ``Rotation.align_vectors``).

        Minimises sum_i w_i |a_i - C b_i|^2 (note the order: **b onto a**; with
        :func:`gavision.estimate_rotation` it is ``estimate_rotation(b, a, w)``, the
        batched / robust path). a, b : (3,) or (N, 3); weights (N,) non-negative, at most
        one infinite: that pair (or a single pair) is aligned exactly by the shortest arc
        and the others only rotate about it (scipy's "primary / secondary" rule).
        Returns (C, rssd) or (C, rssd, sensitivity) with rssd = sqrt(sum w |a - C b|^2)
        and scipy's sensitivity matrix (3, 3). The finite-weight optimum is Kabsch by SVD
        of B = sum w a b^T with the reflection fix, exactly as scipy (the singular values
        are needed for the sensitivity); it equals the smallest eigenvector of the
        linearised-psi matrix S (see :mod:`gavision.ga_reference`).
        """
        x, y = as_floats(("a", "b"), a, b)
        if x.ndim == 1:
            x = x[None]
        if y.ndim == 1:
            y = y[None]
        for name, v, orig in (("a", x, a), ("b", y, b)):
            if v.ndim != 2 or v.shape[-1] != 3:
                raise ShapeError(f"{name}: expected shape (3,) or (N, 3), got {tuple(np.shape(orig))}")
        if x.shape != y.shape:
            raise ShapeError(f"a, b: expected the same shapes, got {tuple(x.shape)} and {tuple(y.shape)}")
        check_finite(x, "a")
        check_finite(y, "b")
        xp = namespace(x, y)
        n = x.shape[0]
        if weights is None:
            w = xp.ones_like(x[:, 0])
        else:
            w = as_float(weights, "weights", like=x if is_torch(x) else None)
            if w.ndim != 1:
                raise ShapeError(f"weights: expected shape (N,), got {tuple(w.shape)}")
            if n > 1 and w.shape[0] != n:
                raise ShapeError(f"weights: expected {n} values (one per vector), got {w.shape[0]}")
            if bool(xp.any(xp.isnan(w))):
                raise NonFiniteError("weights: contains NaN")
            if bool(xp.any(w < 0)):
                raise OptionError("weights: may not contain negative values")
        inf = (w == xp.inf) if n > 1 else xp.ones_like(w, dtype=xp.bool)
        n_inf = int(xp.sum(xp.astype(inf, xp.int64)))
        if n_inf > 1:
            raise OptionError("weights: only one infinite weight is allowed")
        if n_inf == 1 and return_sensitivity:
            raise OptionError(
                "return_sensitivity: no sensitivity matrix with an infinite weight or one "
                "vector pair"
            )
        if n_inf == 1:
            C, rssd = _align_primary(x, y, w, inf)
            return C, rssd
        B = xp.matmul(xp.matrix_transpose(w[:, None] * x), y)
        u, sv, vh = xp.linalg.svd(B)
        if float(xp.linalg.det(xp.matmul(u, vh))) < 0:  # reflection fix (Kabsch)
            flip = xp.asarray([1.0, 1.0, -1.0], dtype=x.dtype)
            if is_torch(x):
                flip = flip.to(x.device)
            sv = sv * flip
            u = u * flip
        C = cls.from_matrix(xp.matmul(u, vh))
        # scipy's sign (its Shepperd branch: the component picked by the largest of
        # M00, M11, M22, tr M is positive), so the quaternion equals scipy's, sign included
        m = C.as_matrix()
        pick = int(xp.argmax(xp.stack([m[0, 0], m[1, 1], m[2, 2], m[0, 0] + m[1, 1] + m[2, 2]])))
        cc = C.components
        if (float(cc[0]) if pick == 3 else -float(cc[1 + pick])) < 0:
            C = Rotor._unit(-cc)
        ssd = xp.sum(w * xp.sum(x * x + y * y, axis=-1)) - 2.0 * xp.sum(sv)
        rssd = _np_scalar(xp.sqrt(xp.maximum(ssd, xp.zeros_like(ssd))))
        if not return_sensitivity:
            return C, rssd
        zeta = (sv[0] + sv[1]) * (sv[1] + sv[2]) * (sv[2] + sv[0])
        kappa = sv[0] * sv[1] + sv[1] * sv[2] + sv[2] * sv[0]
        eye = xp.eye(3, dtype=x.dtype)
        if is_torch(x):
            eye = eye.to(x.device)
        sens = xp.mean(w) / zeta * (kappa * eye + xp.matmul(B, xp.matrix_transpose(B)))
        return C, rssd, sens

    def reduce(self, left: Rotor | None = None, right: Rotor | None = None,
               return_indices: bool = False) -> Any:
        """The equivalent rotation with the smallest angle: q = l p r over l in ``left``
        and r in ``right`` (rotation groups, e.g. :meth:`create_group`), maximising
        |<q>_0| (scipy ``reduce``). Returns the Rotor, or (Rotor, left index, right
        index) with ``return_indices`` (None for an absent side)."""
        if left is None and right is None:
            out = Rotor._unit(self.components * 1.0)
            return (out, None, None) if return_indices else out
        for name, g in (("left", left), ("right", right)):
            if g is not None and not isinstance(g, Rotor):
                raise DTypeError(f"{name}: expected a Rotor, got {type(g).__name__}")
        p = self.components
        xp = namespace(p)
        pf = xp.reshape(p, (-1, 4))
        ident = xp.reshape(_ident_like(p), (1, 4))
        lc = ident if left is None else xp.reshape(as_float(left.components, "left", like=p if is_torch(p) else None), (-1, 4))
        rc = ident if right is None else xp.reshape(as_float(right.components, "right", like=p if is_torch(p) else None), (-1, 4))
        # all products l p r, shape (P, L, R, 4): the angle is smallest where |scalar| peaks
        lp = _ew(lambda x, y: (_k_mul(x, y),), (lc[None, :, None, :], pf[:, None, None, :]),
                 (1, 1), ((4,),))[0]
        q = _ew(lambda x, y: (_k_mul(x, y),), (lp, rc[None, None, :, :]), (1, 1), ((4,),))[0]
        score = xp.reshape(xp.abs(q[..., 0]), (pf.shape[0], -1))
        best = xp.argmax(score, axis=-1)
        nr = rc.shape[0]
        qf = xp.reshape(q, (pf.shape[0], -1, 4))
        picked = xp.take_along_axis(qf, xp.reshape(best, (-1, 1, 1)) * xp.ones_like(qf[:, :1, :], dtype=best.dtype), axis=1)[:, 0, :]
        out = Rotor(xp.reshape(picked, tuple(p.shape)))
        if not return_indices:
            return out
        li, ri = best // nr, best % nr
        if self.single:
            li, ri = li[0], ri[0]
        return out, (None if left is None else li), (None if right is None else ri)

    @classmethod
    def create_group(cls, group: str, axis: str = "Z") -> Rotor:
        """The finite rotation group ``group`` (scipy ``create_group``).

        'I' (icosahedral, 60), 'O' (octahedral, 24), 'T' (tetrahedral, 12), 'Cn'
        (cyclic, n rotations about ``axis``), 'Dn' (dihedral, 2n: Cn plus n half-turns
        about axes perpendicular to ``axis``); ``axis`` one of x, y, z (either case).
        T, O and I are built as the closure of two generating rotors under the
        geometric product (T: half-turn about e3 and a third of a turn about
        (1, 1, 1); O: a quarter turn about e3 instead; I: T's generators plus a fifth of
        a turn about (0, 1, phi)), so the 2-fold axes of T lie on the coordinate axes, as
        scipy's. Elements come in a fixed order.
        """
        if not isinstance(group, str):
            raise OptionError(f"group: expected a string, got {type(group).__name__}")
        if axis not in ("x", "y", "z", "X", "Y", "Z"):
            raise OptionError(f"axis: must be one of x, y, z, X, Y, Z, got {axis!r}")
        if group in ("I", "O", "T"):
            symbol, order = group, 1
        elif group[:1] in ("C", "D") and group[1:].isdigit():
            symbol, order = group[:1], int(group[1:])
        else:
            raise OptionError(f"group: must be one of 'I', 'O', 'T', 'Dn', 'Cn', got {group!r}")
        if order < 1:
            raise OptionError(f"group: order must be positive, got {group!r}")
        k = "xyz".index(axis.lower())
        e = np.eye(3)
        if symbol in ("C", "D"):
            th = 2.0 * np.pi * np.arange(order) / order
            rv = th[:, None] * e[k]
            if symbol == "D":
                ph = np.pi * np.arange(order) / order
                # half-turn axes in the plane orthogonal to e_k: e_{k+1} cos + e_{k+2} sin
                perp = np.cos(ph)[:, None] * e[(k + 1) % 3] + np.sin(ph)[:, None] * e[(k + 2) % 3]
                rv = np.concatenate([rv, np.pi * perp])
            return cls.from_rotvec(rv)
        third = 2.0 * np.pi / 3.0 * np.ones(3) / np.sqrt(3.0)
        gens = [np.pi * e[2], third]
        if symbol == "O":
            gens[0] = 0.5 * np.pi * e[2]
        if symbol == "I":
            phi = (1.0 + np.sqrt(5.0)) / 2.0
            v = np.array([0.0, 1.0, phi])
            gens.append(0.4 * np.pi * v / np.linalg.norm(v))
        return cls(_closure(cls.from_rotvec(np.array(gens)).components))


# --------------------------------------------------------------------------- exp / log
def exp(B: Any) -> Rotor:
    """Rotor exponential exp(B) of a bivector B.

    B : (..., 3) array (b23, b31, b12), or a :class:`~gavision.algebra.Multivector`
        whose only non-zero grade is 2.

    exp(B) = cos|B| + B sin|B| / |B| (B^2 = -|B|^2). The rotation by θ about the unit
    axis n is exp(-θ I n / 2), i.e. B = -θ n / 2 as an array; so
    ``exp(-rotvec / 2) == Rotor.from_rotvec(rotvec)``. Branch-free: |B| is taken as
    sqrt(|B|^2 + tiny) (tiny = 1e-300, 1e-30 in float32), so exp(0) = 1 exactly with the
    exact Jacobian, and sin/cos come from tan(|B|/2). Returns a :class:`Rotor` of batch
    shape (...), in B's library / device / dtype. Raises ``ShapeError`` / ``DTypeError``
    / ``NonFiniteError`` for bad input.

    Examples
    --------
    >>> import numpy as np
    >>> R = exp(-np.array([0.0, 0.0, np.pi / 2]) / 2)   # B = -theta n / 2
    >>> np.round(R.apply([1.0, 0.0, 0.0]), 12) + 0.0
    array([0., 1., 0.])
    """
    v = _bivector_array(B, "B")
    check_finite(v, "B")
    return Rotor._unit(_exp_components(v))


def log(R: Any, *, as_multivector: bool = False) -> Any:
    """Principal rotor logarithm: the bivector B (..., 3) = (b23, b31, b12) with exp(B) = R.

    R : :class:`Rotor` or (..., 4) unit components (s, b23, b31, b12).
    With R = cos φ + I u sin φ, φ = atan2(|b|, s) ∈ [0, π], returns B = φ u, so
    ``exp(log(R))`` reproduces R exactly (sign included; |B| = φ > π/2 when s < 0).
    The rotation angle is 2|B| for s >= 0; for the rotation vector of ±R use
    :meth:`Rotor.as_rotvec` (= -2 log of the canonical sign). At R = -1 (φ = π, axis
    undefined) returns (0, 0, π). Branch-free (|b| taken as sqrt(|b|^2 + tiny)): exact
    at the identity with the exact Jacobian, smooth at s = 0 (rotation angle π),
    finite gradients at both.

    ``R`` may also be a unit even :class:`~gavision.algebra.Multivector` (checked by
    :meth:`~gavision.algebra.Multivector.as_rotor`); then, or with ``as_multivector``,
    the result is the bivector Multivector B (components (..., 8)) instead of (..., 3).
    An array is validated like ``Rotor(R)``: non-finite raises ``NonFiniteError``, all
    zero ``NotUnitError`` (zero is no rotor; it has no logarithm).

    Examples
    --------
    >>> import numpy as np
    >>> R = Rotor.from_rotvec([0.0, 0.0, 1.0])
    >>> np.round(log(R), 12) + 0.0
    array([ 0. ,  0. , -0.5])
    >>> bool(np.allclose(exp(log(R)).components, R.components))
    True
    """
    if isinstance(R, Multivector):
        c = R.as_rotor().components
        as_multivector = True
    elif isinstance(R, Rotor):
        c = R.components
    else:
        c = _unit_components(R, "R")
    b = _log_components(c)
    return Multivector.from_bivector(b) if as_multivector else b


def _bivector_array(B: Any, name: str) -> Array:
    if isinstance(B, Multivector):
        c = B.components
        xp = namespace(c)
        other = xp.concat([c[..., 0:4], c[..., 7:8]], axis=-1)
        # rounding from products (e.g. R * B * ~R) leaves tiny other grades: a tolerance
        # relative to the whole multivector, not exact zero
        # max-abs (not the norm, whose square overflows for |B| near 1e300): same scale
        tol = 1024.0 * eps(c) * xp.max(xp.abs(c), axis=-1)
        if not bool(xp.all(xp.max(xp.abs(other), axis=-1) <= tol)):
            raise GradeError(
                f"{name}: expected a pure bivector Multivector (grades 0, 1, 3 zero), got "
                "non-zero grades other than 2"
            )
        return c[..., 4:7]
    if isinstance(B, Rotor):
        raise DTypeError(f"{name}: expected a bivector, got a Rotor (use log(R) first)")
    v = as_float(B, name)
    check_last_dim(v, name, 3)
    return v


def _closure(gens: np.ndarray) -> np.ndarray:
    """All products of the generator rotors (..., 4) (a finite group), up to sign, in
    discovery order starting from the identity; canonical signs."""
    elems = [np.array([1.0, 0.0, 0.0, 0.0])]
    frontier = list(elems)
    while frontier:
        new = []
        for g in gens:
            for x in frontier:
                y = np.asarray(K.even_mul(g, x))
                y = y if y[0] > 0 or (y[0] == 0 and (y[1:] <= 0).all()) else -y
                if not any(min(np.abs(y - z).max(), np.abs(y + z).max()) < 1e-9 for z in elems):
                    elems.append(y)
                    new.append(y)
        frontier = new
    return _canonical_rotor(np.array(elems))


def _align_primary(a: Array, b: Array, w: Array, inf: Array) -> tuple[Rotor, Array]:
    """scipy's align_vectors with one infinite weight (or a single pair): the shortest
    arc taking the primary b onto the primary a, then the rotation about a that best
    aligns the other pairs, phi = atan2(sum w (c x a).a_p, sum w (c.a - (c.a_p)(a.a_p)))."""
    xp = namespace(a, b)
    i = int(xp.argmax(xp.astype(inf, xp.int64)))
    ap, bp = a[i], b[i]
    if not (bool(xp.linalg.vector_norm(ap) > 0) and bool(xp.linalg.vector_norm(bp) > 0)):
        raise NotUnitError("a, b: cannot align zero-length primary vectors")
    ap = ap / xp.linalg.vector_norm(ap)
    n = a.shape[0]
    r_pri = Rotor.between(bp, ap)
    if n > 1 and float(xp.sum(ap * bp)) < 0:
        # near-antiparallel primaries: the shortest arc loses accuracy (1 + cos theta
        # cancels); any rotation taking b_p to a_p will do, because the secondary step
        # below optimises the rotation about a_p: turn by pi about an axis orthogonal to
        # a_p after the (small, accurate) arc from b_p to -a_p
        flip = Rotor.between(ap, -ap)
        r_pri = flip * Rotor.between(bp, -ap)
    if n == 1:
        r = r_pri
    else:
        keep = xp.arange(n) != i
        a_s, b_s, w_s = a[keep], b[keep], w[keep]
        c = r_pri.apply(b_s)
        sin_t = xp.sum(K.cross(c, a_s) * ap, axis=-1)
        cos_t = xp.sum(c * a_s, axis=-1) - xp.sum(c * ap, axis=-1) * xp.sum(a_s * ap, axis=-1)
        phi = xp.atan2(xp.sum(w_s * sin_t), xp.sum(w_s * cos_t))
        r = Rotor.from_rotvec(phi * ap) * r_pri
    wz = xp.where(inf, xp.zeros_like(w), w) if n > 1 and bool(w[i] == xp.inf) else (
        w if n > 1 else xp.where(w == xp.inf, xp.zeros_like(w), w))
    rssd = _np_scalar(xp.sqrt(xp.sum(wz * xp.sum((a - r.apply(b)) ** 2, axis=-1))))
    return r, rssd


def _np_scalar(x: Array) -> Array:
    """A 0-d numpy result as a numpy scalar (what scipy returns for single rotations)."""
    return x[()] if type(x) is np.ndarray and x.ndim == 0 else x


def _batch_shape_arg(num: Any, shape: Any, fn: str) -> tuple[int, ...]:
    """scipy's (num, shape) pair of ``identity`` / ``random``: integers only."""
    if num is not None and shape is not None:
        raise OptionError(f"{fn}: give num or shape, not both")

    def as_int(x: Any, name: str) -> int:
        if isinstance(x, bool) or not isinstance(x, (int, np.integer)):
            raise ShapeError(f"{name}: expected a non-negative int, got {x!r}")
        if x < 0:
            raise ShapeError(f"{name}: expected a non-negative int, got {x!r}")
        return int(x)

    if shape is None:
        return () if num is None else (as_int(num, "num"),)
    if isinstance(shape, tuple):
        return tuple(as_int(x, "shape") for x in shape)
    return (as_int(shape, "shape"),)


def _rescale_pow2(m: Array) -> Array:
    """Matrices (..., 3, 3) scaled by 2^-k (exact) so each one's largest |entry| lies in
    (1/2, 1]; rotation matrices (largest entry in [1/sqrt 3, 1]) are returned as is."""
    xp = namespace(m)
    big = xp.max(xp.abs(m), axis=(-2, -1), keepdims=True)
    if m.size == 0 or bool(xp.all((big > 0.5) & (big <= 1.0))):
        return m
    safe = xp.where(big > 0, big, xp.ones_like(big))
    k = xp.ceil(xp.log2(safe))
    return m * xp.pow(2.0 * xp.ones_like(k), -k)


# Multivector.as_rotor / to_rotor construct Rotors through this hook (algebra is imported
# by this module, never the other way round).
_algebra._ROTOR_TYPE.append(Rotor)
