"""The geometric algebra Cl(3,0): multivectors with components last, numpy or torch.

A :class:`Multivector` wraps components ``(..., 8)`` in the order
``(1, e1, e2, e3, e23, e31, e12, e123)``; leading axes are a batch and broadcast.
The basis squares to +1 (e_k^2 = 1), I = e123 squares to -1 and commutes with
everything, and the bivector basis is the dual of the vector basis:
I e1 = e23, I e2 = e31, I e3 = e12.

Products (each operator also has a named method):

* ``a * b`` / ``a.gp(b)``: geometric product (associative; a b = a.b + a^b for vectors);
* ``a ^ b`` / ``a.outer(b)``: outer (wedge) product;
* ``a | b`` / ``a.inner(b)``: the **left contraction** a ⌋ b (Dorst's convention):
  for blades of grades r, s it is the grade s - r part of a b (zero when r > s).
  For vectors it is the dot product a.b = (ab + ba)/2; for a vector a and bivector B,
  a ⌋ B = (aB - Ba)/2; a scalar contracts as plain multiplication
  (clifford's ``<<``, not its symmetric Hestenes ``|``);
* ``~a`` / ``a.reverse()``: reverse (grades 2, 3 change sign);
* ``a.dual()``: a I^-1 = -a I (I is central, so the side does not matter).

Division ``a / b`` by a scalar or array divides component-wise; by a multivector it is
``a * b.inverse()``. There is no ``==``: use :func:`allclose`.

Example
-------
>>> (e1 * e2 + e2 * e1).allclose(Multivector.from_scalar(0.0))
True
"""

from __future__ import annotations

from dataclasses import dataclass
from numbers import Real
from typing import Any

import array_api_compat
import math

import numpy as np

from ._backend import (
    as_float,
    as_floats,
    broadcast_batch,
    check_finite,
    check_last_dim,
    eps,
    is_torch,
    namespace,
)
from .kernels.rotor import _ew
from .errors import (
    DTypeError,
    NonFiniteError,
    NotInvertibleError,
    NotUnitError,
    OptionError,
    ShapeError,
)

Array = Any

__all__ = [
    "GradeError",
    "I",
    "Multivector",
    "allclose",
    "e1",
    "e2",
    "e3",
    "e12",
    "e23",
    "e31",
    "reflect",
]

# ---------------------------------------------------------------- multiplication table
# basis blade k as (bitmask over e1,e2,e3; sign relative to the sorted blade)
_BLADES = [(0b000, 1), (0b001, 1), (0b010, 1), (0b100, 1),
           (0b110, 1), (0b101, -1), (0b011, 1), (0b111, 1)]  # e31 = -e13
_INDEX = {mask: (k, s) for k, (mask, s) in enumerate(_BLADES)}
GRADES = (0, 1, 1, 1, 2, 2, 2, 3)


def _reorder_sign(a: int, b: int) -> int:
    """Sign of the product of sorted basis blades a, b (Euclidean metric)."""
    a >>= 1
    swaps = 0
    while a:
        swaps += (a & b).bit_count()
        a >>= 1
    return -1 if swaps & 1 else 1


def _table(keep) -> list[list[tuple[int, int, int]]]:
    """For each output component k: [(i, j, sign)] with out_k += sign a_i b_j."""
    out: list[list[tuple[int, int, int]]] = [[] for _ in range(8)]
    for i, (ma, sa) in enumerate(_BLADES):
        for j, (mb, sb) in enumerate(_BLADES):
            if not keep(ma, mb):
                continue
            k, sk = _INDEX[ma ^ mb]
            sign = sa * sb * sk * _reorder_sign(ma, mb)
            out[k].append((i, j, sign))
    return out


_GP = _table(lambda a, b: True)
_OP = _table(lambda a, b: (a & b) == 0)
_LC = _table(lambda a, b: (a & b) == a)  # left contraction: blade a inside blade b
_RC = _table(lambda a, b: (a & b) == b)  # right contraction: blade b inside blade a
_SP = _table(lambda a, b: a == b)  # scalar product <a b>_0: only equal blades meet

_REV = (1.0, 1.0, 1.0, 1.0, -1.0, -1.0, -1.0, -1.0)
_INVOL = (1.0, -1.0, -1.0, -1.0, 1.0, 1.0, 1.0, -1.0)
_CONJ = (1.0, -1.0, -1.0, -1.0, -1.0, -1.0, -1.0, 1.0)


def _table_product(ac: list[Array], bc: list[Array], table) -> list[Array]:
    """Component-wise bilinear product from a sparse table (lists of component arrays)."""
    comps = []
    for terms in table:
        acc = None
        for i, j, s in terms:
            t = ac[i] * bc[j]
            acc = (t if s > 0 else -t) if acc is None else (acc + t if s > 0 else acc - t)
        comps.append(acc if acc is not None else 0.0 * (ac[0] * bc[0]))
    return comps


def _product(a: Array, b: Array, table) -> Array:
    """Bilinear product of component arrays (..., 8), broadcasting over the batch.

    Evaluated with the shared component-wise driver (numpy: cache-sized blocks).
    """
    return _ew(lambda x, y: (_table_product(x, y, table),), (a, b), (1, 1), ((8,),))[0]


def _signs(x: Array, values: tuple[float, ...]) -> Array:
    xp = namespace(x)
    return xp.asarray(values, dtype=x.dtype, device=array_api_compat.device(x))


class GradeError(ShapeError):
    """A multivector has non-zero parts in grades the operation does not accept
    (e.g. :func:`gavision.exp` of something that is not a bivector)."""


# Filled in by gavision.rotor, which sits above this module in the import graph:
# ``Multivector.as_rotor`` builds a Rotor without algebra importing rotor.
_ROTOR_TYPE: list[type] = []


def _grade_tol(c: Array) -> float:
    """Relative size below which a grade counts as absent (a few hundred eps)."""
    return 256.0 * eps(c)


# --------------------------------------------------------------------------- class
@dataclass(frozen=True, eq=False)
class Multivector:
    """A batch of Cl(3,0) multivectors, components ``(..., 8)``.

    Order ``(1, e1, e2, e3, e23, e31, e12, e123)``. The constructor trusts its input;
    :meth:`from_components` validates. Operators broadcast over batch axes; mixing numpy
    and torch operands gives torch (see :mod:`gavision._backend`). ``a == b`` compares
    values exactly (same batch shape and every component equal) and returns a bool;
    use :meth:`allclose` for tolerances.

    Non-finite values and zero divisors: scalars given as operands of ``+``, ``-``, ``*``,
    ``/`` must be finite (:class:`NonFiniteError`); NaN / infinity already inside the
    components propagate through the ring operations (``+``, ``-``, ``gp``, ``^``, ``|``)
    by IEEE rules, as in numpy arrays (the constructor trusts its input; use
    :meth:`from_components` to check). Division is multiplication by the inverse: ``x / 0`` and ``x / y`` with a null ``y`` raise :class:`NotInvertibleError`
    (never inf / NaN). The paths that divide by a norm (:meth:`inverse`, :meth:`to_rotor`,
    :meth:`as_rotor`, :func:`reflect`) refuse NaN / infinity with
    :class:`NonFiniteError` and are scale-free: they work on x / max|x_i|, so elements
    near 1e300 or 1e-300 give the right answer instead of overflow.

    Examples
    --------
    >>> from gavision import I, e1, e2, e12
    >>> print(e1 * e2, "|", e2 * e1, "|", e12 * e12, "|", I * e1)
    e12 | -e12 | -1 | e23
    >>> v = Multivector.from_vector([1.0, 2.0, 3.0])
    >>> print(v ^ e1, "|", v | e1)
    3 e31 - 2 e12 | 1
    """

    components: Array

    # numpy must not broadcast ``ndarray * Multivector`` element by element into an
    # object array: returning NotImplemented from ndarray's operators hands the
    # operation to Multivector.__rmul__ (scaling by the array).
    __array_ufunc__ = None

    # ---- construction ------------------------------------------------------
    @classmethod
    def from_components(cls, components: Array) -> Multivector:
        """Validated constructor: components (..., 8), finite."""
        c = as_float(components, "components")
        check_last_dim(c, "components", 8)
        check_finite(c, "components")
        return cls(c)

    @classmethod
    def from_scalar(cls, s: Array) -> Multivector:
        """Scalar multivectors from (...) finite values."""
        x = as_float(s, "s")
        check_finite(x, "s")
        xp = namespace(x)
        z = xp.zeros_like(x)
        return cls(xp.stack([x] + [z] * 7, axis=-1))

    @classmethod
    def _from_triple(cls, values: Array, name: str, first: int) -> Multivector:
        """Place (..., 3) components at slots first..first+2 (1: vector, 4: bivector)."""
        x = as_float(values, name)
        check_last_dim(x, name, 3)
        check_finite(x, name)
        xp = namespace(x)
        z = xp.zeros_like(x[..., :1])
        parts = [z] * first + [x] + [z] * (5 - first)
        return cls(xp.concat(parts, axis=-1))

    @classmethod
    def from_vector(cls, v: Array) -> Multivector:
        """Vectors v1 e1 + v2 e2 + v3 e3 from (..., 3) finite values."""
        return cls._from_triple(v, "v", 1)

    @classmethod
    def from_bivector(cls, b: Array) -> Multivector:
        """Bivectors b23 e23 + b31 e31 + b12 e12 from (..., 3) = (b23, b31, b12)."""
        return cls._from_triple(b, "b", 4)

    @classmethod
    def from_pseudoscalar(cls, p: Array) -> Multivector:
        """p I from (...) finite values."""
        x = as_float(p, "p")
        check_finite(x, "p")
        xp = namespace(x)
        z = xp.zeros_like(x)
        return cls(xp.stack([z] * 7 + [x], axis=-1))

    @classmethod
    def from_rotor(cls, rotor: Any) -> Multivector:
        """The even multivector s + b23 e23 + b31 e31 + b12 e12 of a Rotor (or (..., 4)).

        ``rotor``: a :class:`~gavision.Rotor` (anything with ``components`` (..., 4)) or a
        finite (..., 4) array (s, b23, b31, b12).
        """
        raw = getattr(rotor, "components", rotor) if not isinstance(rotor, Multivector) else rotor
        if isinstance(raw, Multivector):
            raise DTypeError("rotor: expected a Rotor or (..., 4) components, got a Multivector")
        c = as_float(raw, "rotor")
        check_last_dim(c, "rotor", 4)
        check_finite(c, "rotor")
        xp = namespace(c)
        z = xp.zeros_like(c[..., :1])
        return cls(xp.concat([c[..., :1], z, z, z, c[..., 1:4], z], axis=-1))

    def _even_odd_norms(self) -> tuple[Array, Array, Array]:
        c = self.components
        xp = namespace(c)
        ev = xp.concat([c[..., 0:1], c[..., 4:7]], axis=-1)
        od = xp.concat([c[..., 1:4], c[..., 7:8]], axis=-1)
        return ev, xp.linalg.vector_norm(ev, axis=-1), xp.linalg.vector_norm(od, axis=-1)

    def to_rotor(self) -> Any:
        """The Rotor of an even multivector, normalised to unit norm.

        Raises :class:`NotUnitError` if the odd part is not negligible (|odd| >
        sqrt(eps) |x|) or the even part is zero.
        """
        check_finite(self.components, "multivector")
        c0 = self.components
        if math.prod(c0.shape):  # scale-free: |x|^2 of a 1e200 element overflows
            xp0 = namespace(c0)
            k = xp0.max(xp0.abs(c0), axis=-1, keepdims=True)
            if bool(xp0.all(k > 0)):
                c0 = c0 / k
        ev, ne, no = Multivector(c0)._even_odd_norms()
        xp = namespace(ev)
        if not bool(xp.all(no <= eps(ev) ** 0.5 * (ne + no))):
            raise NotUnitError("multivector: has an odd part, not a rotor")
        if not bool(xp.all(ne > 0)):
            raise NotUnitError("multivector: zero even part, not a rotor")
        return _ROTOR_TYPE[0](ev / ne[..., None])

    def as_rotor(self, tol: float | None = None) -> Any:
        """The Rotor equal to this multivector, which must already be one.

        Checked: every odd component and | |x| - 1 | at most ``tol`` (default
        sqrt(eps): 1.5e-8 in float64) for every batch element, else
        :class:`NotUnitError` naming the first offending index. The even part is
        returned unchanged up to the Rotor's own renormalisation (rounding).
        Compare :meth:`to_rotor`, which normalises any even element.
        """
        ev, ne, no = self._even_odd_norms()
        xp = namespace(ev)
        t = eps(ev) ** 0.5 if tol is None else float(tol)
        if not t >= 0:
            raise OptionError(f"tol: expected a non-negative number, got {tol!r}")
        check_finite(self.components, "multivector")
        bad = (no > t) | (xp.abs(ne - 1.0) > t)
        if bool(xp.any(bad)):
            idx = _first_true(bad)
            raise NotUnitError(
                f"multivector: not a unit even element (odd part or |x| - 1 above {t:g}) "
                f"at index {idx}"
            )
        return _ROTOR_TYPE[0](ev)

    # ---- accessors ------------------------------------------------------------
    @property
    def shape(self) -> tuple[int, ...]:
        """Batch shape (...)."""
        return tuple(self.components.shape[:-1])

    @property
    def scalar(self) -> Array:
        """Grade-0 part, (...)."""
        return self.components[..., 0]

    @property
    def vector(self) -> Array:
        """Grade-1 part (..., 3) = (e1, e2, e3)."""
        return self.components[..., 1:4]

    @property
    def bivector(self) -> Array:
        """Grade-2 part (..., 3) = (e23, e31, e12)."""
        return self.components[..., 4:7]

    @property
    def pseudoscalar(self) -> Array:
        """Grade-3 coefficient (...) of I."""
        return self.components[..., 7]

    def grade(self, k: int) -> Multivector:
        """Grade-k part <x>_k (k in 0..3); other k give zero."""
        if not isinstance(k, (int, np.integer)):
            raise DTypeError(f"k: expected an int grade, got {type(k).__name__}")
        mask = tuple(1.0 if g == k else 0.0 for g in GRADES)
        return Multivector(self.components * _signs(self.components, mask))

    def __getitem__(self, index: Any) -> Multivector:
        """Index the batch axes."""
        idx = index if isinstance(index, tuple) else (index,)
        idx = idx + ((slice(None),) if any(i is Ellipsis for i in idx) else (Ellipsis, slice(None)))
        return Multivector(self.components[idx])

    def __repr__(self) -> str:
        head = f"Multivector(shape={self.shape}, components (1,e1,e2,e3,e23,e31,e12,e123)="
        return f"{head}\n{self.components!r})"

    def __str__(self) -> str:
        """Blade notation, e.g. ``1 + 2 e12`` (a batch prints as a nested list)."""
        c = np.asarray(self.components.detach().cpu() if is_torch(self.components)
                       else self.components, dtype=float)
        if c.ndim == 1:
            return _blade_string(c)
        return str(np.array([_blade_string(x) for x in c.reshape(-1, 8)],
                            dtype=object).reshape(c.shape[:-1]).tolist())

    def __eq__(self, other: object) -> bool:
        """Exact value equality: same batch shape and every component equal."""
        if not isinstance(other, Multivector):
            return NotImplemented
        a, b = self._pair(other)
        if tuple(a.shape) != tuple(b.shape):
            return False
        return bool(namespace(a, b).all(a == b))

    __hash__ = None  # type: ignore[assignment]  # value equality on a mutable-backed array

    # ---- products -----------------------------------------------------------
    def _pair(self, other: Any, name: str = "other") -> tuple[Array, Array]:
        if not isinstance(other, Multivector):
            raise DTypeError(f"{name}: expected a Multivector, got {type(other).__name__}")
        a, b = self.components, other.components
        if type(a) is not type(b) or a.dtype != b.dtype:
            a, b = as_floats(("self", name), _writable(a), _writable(b))
        if a.shape != b.shape:
            broadcast_batch(("self", name), tuple(a.shape[:-1]), tuple(b.shape[:-1]))
        return a, b

    def gp(self, other: Multivector) -> Multivector:
        """Geometric product self * other."""
        a, b = self._pair(other)
        return Multivector(_product(a, b, _GP))

    def outer(self, other: Multivector) -> Multivector:
        """Outer product self ^ other (grade r + s part of the product of blades)."""
        a, b = self._pair(other)
        return Multivector(_product(a, b, _OP))

    def inner(self, other: Multivector) -> Multivector:
        """Left contraction self ⌋ other (grade s - r part for blades; a.b for vectors)."""
        a, b = self._pair(other)
        return Multivector(_product(a, b, _LC))

    def left_contraction(self, other: Multivector) -> Multivector:
        """Left contraction self ⌋ other (alias of :meth:`inner`, operator ``|``)."""
        return self.inner(other)

    def right_contraction(self, other: Multivector) -> Multivector:
        """Right contraction self ⌊ other: grade r - s part of the product of blades of
        grades r, s (zero when s > r); for vectors the dot product."""
        a, b = self._pair(other)
        return Multivector(_product(a, b, _RC))

    def scalar_product(self, other: Multivector) -> Array:
        """Scalar product <self other>_0, shape (broadcast(...)): for vectors a.b, for
        bivectors -A.B, and <x x~>_0 = |x|^2."""
        a, b = self._pair(other)
        return _product(a, b, _SP)[..., 0]

    def regressive(self, other: Multivector) -> Multivector:
        """Regressive product (meet) self ∨ other = (other* ∧ self*) I with x* = x I^-1,
        operator ``&``; the sign convention of clifford's ``vee`` (checked against it).
        Two planes (bivectors) meet in their common line (e23 ∨ e31 = e3); a line and a
        plane in a scalar (their oriented volume)."""
        a, b = self._pair(other)
        return Multivector(b).dual().outer(Multivector(a).dual()).undual()

    def sandwich(self, other: Multivector) -> Multivector:
        """self other self~ (operator ``>>``): for a unit rotor, the rotation of every
        grade of ``other``; for a unit vector n, -(reflection) of a vector."""
        if not isinstance(other, Multivector):
            raise DTypeError(f"other: expected a Multivector, got {type(other).__name__}")
        return self.gp(other).gp(self.reverse())

    def reverse(self) -> Multivector:
        """Reverse x~: the order of vector factors reversed; grades 2 and 3 negate."""
        return Multivector(self.components * _signs(self.components, _REV))

    def involute(self) -> Multivector:
        """Grade involution x^: odd grades negate."""
        return Multivector(self.components * _signs(self.components, _INVOL))

    def conjugate(self) -> Multivector:
        """Clifford conjugate x- = reverse of the grade involution (grades 1, 2 negate)."""
        return Multivector(self.components * _signs(self.components, _CONJ))

    def dual(self) -> Multivector:
        """Dual x I^-1 = -x I (= -I x, I is central): maps I a to a, a to -I a."""
        c = self.components
        xp = namespace(c)
        # -x I: 1 -> -I, e1 -> -e23, e2 -> -e31, e3 -> -e12, e23 -> e1, ..., I -> 1
        return Multivector(
            xp.concat([c[..., 7:8], c[..., 4:7], -c[..., 1:4], -c[..., 0:1]], axis=-1)
        )

    def undual(self) -> Multivector:
        """Inverse of :meth:`dual`: x I (so ``x.dual().undual() == x``)."""
        return -self.dual()

    def norm(self) -> Array:
        """|x| = sqrt(<x x~>_0), the Euclidean norm of the 8 components, (...)."""
        xp = namespace(self.components)
        return xp.linalg.vector_norm(self.components, axis=-1)

    def inverse(self) -> Multivector:
        """x^-1 with x x^-1 = x^-1 x = 1.

        In Cl(3,0), x x- (Clifford conjugate) = a + b I lies in the centre, so
        x^-1 = x- (a - b I) / (a^2 + b^2). Raises :class:`NotInvertibleError` when
        a^2 + b^2 <= (16 eps |x|^2)^2 for some element (null elements such as 1 + e1,
        zero), naming the first index.
        """
        check_finite(self.components, "multivector")
        # x^-1 = (x / k)^-1 / k with k = max |x_i|: the quartic a^2 + b^2 of a 1e100 or 1e-100
        # element would overflow / underflow and call an invertible element singular
        c0 = self.components
        xp0 = namespace(c0)
        k = xp0.max(xp0.abs(c0), axis=-1, keepdims=True) if math.prod(c0.shape) else None
        if k is not None:
            k = xp0.where(k > 0, k, xp0.ones_like(k))
            return Multivector(Multivector(c0 / k)._inverse_unscaled().components / k)
        return self._inverse_unscaled()

    def _inverse_unscaled(self) -> Multivector:
        xc = self.conjugate()
        n = _product(self.components, xc.components, _GP)
        a, b = n[..., 0], n[..., 7]
        d = a * a + b * b
        xp = namespace(d)
        nn = xp.sum(self.components * self.components, axis=-1)
        tol = (16.0 * eps(d) * nn) ** 2
        bad = ~(d > tol)
        if bool(xp.any(bad)):
            m = np.asarray(bad.cpu() if is_torch(bad) else bad)
            idx = tuple(int(i) for i in np.argwhere(np.atleast_1d(m))[0]) if m.ndim else ()
            raise NotInvertibleError(
                "multivector: not invertible (x times its Clifford conjugate is zero) "
                f"at index {idx}"
            )
        z = xp.zeros_like(a)
        center = xp.stack([a, z, z, z, z, z, z, -b], axis=-1) / d[..., None]
        return Multivector(_product(xc.components, center, _GP))

    def reflect(self, n: Any) -> Multivector:
        """This multivector reflected in the plane orthogonal to ``n``: :func:`reflect`."""
        return reflect(self, n)

    def allclose(self, other: Multivector, rtol: float = 1e-9, atol: float = 1e-12) -> bool:
        """True if all components agree: |a - b| <= atol + rtol |b| (numpy semantics)."""
        a, b = self._pair(other)
        xp = namespace(a, b)
        return bool(xp.all(xp.abs(a - b) <= atol + rtol * xp.abs(b)))

    # ---- operators ------------------------------------------------------------
    def _scalar_factor(self, s: Any, name: str) -> Array | float:
        """A Python number, or a (...) array broadcasting over the batch (as (..., 1))."""
        if isinstance(s, Real) and not isinstance(s, bool):
            if not math.isfinite(float(s)):
                raise NonFiniteError(f"{name}: scalar factor must be finite, got {float(s)}")
            return float(s)
        x = as_float(s, name, like=self.components if is_torch(self.components) else None)
        check_finite(x, name)
        return x[..., None]

    def __mul__(self, other: Any) -> Multivector:
        if isinstance(other, Multivector):
            return self.gp(other)
        if _is_scalar_like(other):
            f = self._scalar_factor(other, "other")
            c = self.components
            if not isinstance(f, float) and is_torch(f) and not is_torch(c):
                c = as_float(c, "self", like=f)
            return Multivector(c * f)
        return NotImplemented

    def __rmul__(self, other: Any) -> Multivector:
        if _is_scalar_like(other):
            return self.__mul__(other)  # scalars commute
        return NotImplemented

    def __truediv__(self, other: Any) -> Multivector:
        if isinstance(other, Multivector):
            return self.gp(other.inverse())
        if _is_scalar_like(other):
            f = self._scalar_factor(other, "other")
            xp = namespace(self.components) if isinstance(f, float) else namespace(f)
            if not bool(xp.all(xp.asarray(f) != 0)):  # 0 has no inverse (as x / Multivector(0))
                raise NotInvertibleError("other: division by zero")
            c = self.components
            if not isinstance(f, float) and is_torch(f) and not is_torch(c):
                c = as_float(c, "self", like=f)
            return Multivector(c / f)
        return NotImplemented

    def __xor__(self, other: Multivector) -> Multivector:
        return self.outer(other) if isinstance(other, Multivector) else NotImplemented

    def __or__(self, other: Multivector) -> Multivector:
        return self.inner(other) if isinstance(other, Multivector) else NotImplemented

    def __and__(self, other: Multivector) -> Multivector:
        return self.regressive(other) if isinstance(other, Multivector) else NotImplemented

    def __rshift__(self, other: Multivector) -> Multivector:
        return self.sandwich(other) if isinstance(other, Multivector) else NotImplemented

    def __invert__(self) -> Multivector:
        return self.reverse()

    def __neg__(self) -> Multivector:
        return Multivector(-self.components)

    def __pos__(self) -> Multivector:
        return self

    def __add__(self, other: Any) -> Multivector:
        if isinstance(other, Multivector):
            a, b = self._pair(other)
            return Multivector(a + b)
        if _is_scalar_like(other):
            return self + Multivector.from_scalar(other)
        return NotImplemented

    def __radd__(self, other: Any) -> Multivector:
        return self.__add__(other)

    def __sub__(self, other: Any) -> Multivector:
        if isinstance(other, Multivector):
            a, b = self._pair(other)
            return Multivector(a - b)
        if _is_scalar_like(other):
            return self - Multivector.from_scalar(other)
        return NotImplemented

    def __rsub__(self, other: Any) -> Multivector:
        return (-self).__add__(other)


def _is_scalar_like(x: Any) -> bool:
    if isinstance(x, bool):
        return False
    if isinstance(x, Real):
        return True
    return isinstance(x, np.ndarray) or is_torch(x)


_NAMES = ("", "e1", "e2", "e3", "e23", "e31", "e12", "I")


def _blade_string(c: np.ndarray) -> str:
    terms = []
    for v, name in zip(c, _NAMES):
        if v == 0:
            continue
        mag = f"{abs(v):.8g}"
        body = mag if not name else (name if mag == "1" else f"{mag} {name}")
        sign = "-" if v < 0 else "+"
        terms.append((sign, body))
    if not terms:
        return "0"
    head = ("-" if terms[0][0] == "-" else "") + terms[0][1]
    return " ".join([head] + [f"{sg} {b}" for sg, b in terms[1:]])


def _writable(x: Array) -> Array:
    """A copy of a read-only numpy array (the basis constants), which torch cannot wrap
    without a warning; anything else unchanged."""
    return np.array(x) if type(x) is np.ndarray and not x.flags.writeable else x


def _first_true(mask: Any) -> tuple[int, ...]:
    m = np.asarray(mask.cpu() if is_torch(mask) else mask)
    return tuple(int(i) for i in np.argwhere(np.atleast_1d(m))[0]) if m.ndim else ()


def _basis(k: int) -> Multivector:
    c = np.zeros(8)
    c[k] = 1.0
    c.flags.writeable = False  # shared module constants: nobody may change e1
    return Multivector(c)


e1 = _basis(1)
e2 = _basis(2)
e3 = _basis(3)
e23 = _basis(4)
e31 = _basis(5)
e12 = _basis(6)
I = _basis(7)


def allclose(a: Multivector, b: Multivector, rtol: float = 1e-9, atol: float = 1e-12) -> bool:
    """True if the multivectors agree component-wise (see :meth:`Multivector.allclose`)."""
    return a.allclose(b, rtol=rtol, atol=atol)


def reflect(a: Any, n: Any) -> Any:
    """Reflect a in the plane through the origin orthogonal to n.

    For a vector: a' = -n a n^-1 = a - 2 (a.n) n / |n|^2 (n need not be unit: it is
    normalised implicitly through n^-1; a zero n raises :class:`NotInvertibleError`).
    For a general Multivector the outermorphism n a^ n^-1 (a^ the grade involution) is
    applied, which reflects every grade (equals -n a n^-1 on vectors).

    a : (..., 3) array or Multivector;  n : (..., 3) array or vector Multivector.
    Returns the type of ``a``: (broadcast(...), 3) array or Multivector.

    Examples
    --------
    >>> import numpy as np
    >>> from gavision import e3, reflect
    >>> np.round(reflect(np.array([1.0, 2.0, 3.0]), np.array([0.0, 0.0, 2.0])), 12) + 0.0
    array([ 1.,  2., -3.])
    >>> print(reflect(e3, e3))
    -e3
    """
    nvec = n.vector if isinstance(n, Multivector) else n
    if isinstance(a, Multivector):
        check_finite(a.components, "a")
        nv = as_float(nvec, "n", like=a.components if is_torch(a.components) else None)
        check_last_dim(nv, "n", 3)
        check_finite(nv, "n")
        nv = _unit_scale(nv, "n")
        nm = Multivector.from_vector(nv)
        return nm.gp(a.involute()).gp(nm.inverse())
    x, m = as_floats(("a", "n"), a, nvec)
    check_last_dim(x, "a", 3)
    check_last_dim(m, "n", 3)
    broadcast_batch(("a", "n"), tuple(x.shape[:-1]), tuple(m.shape[:-1]))
    check_finite(x, "a")
    check_finite(m, "n")
    xp = namespace(x, m)
    m = _unit_scale(m, "n")
    mm = xp.sum(m * m, axis=-1, keepdims=True)
    return x - (2.0 * xp.sum(x * m, axis=-1, keepdims=True) / mm) * m


def _unit_scale(m: Any, name: str) -> Any:
    """``m / max|m_k|`` (exact direction, length in [1, sqrt 3]): the reflection does not
    depend on the normal's length, and |n|^2 of a 1e200 or 1e-200 normal would overflow
    or underflow. A zero normal raises :class:`NotInvertibleError`."""
    xp = namespace(m)
    if not math.prod(m.shape):
        return m
    big = xp.max(xp.abs(m), axis=-1, keepdims=True)
    if not bool(xp.all(big > 0)):
        raise NotInvertibleError(f"{name}: zero-length normal vector")
    return m / big
