"""Rotors of Cl(3,0): even unit elements R = exp(-theta I n / 2).

Components ``(..., 4) = (s, b23, b31, b12)``.  ``R.apply(v)`` is the sandwich
R v R~, a right-handed rotation by theta about n, identical to
``scipy.spatial.transform.Rotation.from_rotvec(theta * n).apply(v)``.
The Hamilton quaternion (scipy, Eigen, COLMAP, PoseLib) of R is
``(s, -b23, -b31, -b12)`` (w, x, y, z).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from . import _kernels as K
from ._backend import as_float, as_floats, check_finite, check_last_dim, namespace

Array = Any

__all__ = ["Rotor"]


@dataclass(frozen=True, eq=False)
class Rotor:
    """A batch of rotors, shape ``(...)``, components ``(..., 4)``.

    Construct with the ``from_*`` factories; the constructor takes raw
    components ``(s, b23, b31, b12)`` and trusts they are unit.
    """

    components: Array

    # ---- basic structure -------------------------------------------------
    @property
    def shape(self) -> tuple[int, ...]:
        return tuple(self.components.shape[:-1])

    @property
    def scalar(self) -> Array:
        return self.components[..., 0]

    @property
    def bivector(self) -> Array:
        """(..., 3) = (b23, b31, b12)."""
        return self.components[..., 1:4]

    # ---- factories ---------------------------------------------------------
    @classmethod
    def from_quat(cls, quat: Array, *, scalar_first: bool = False) -> "Rotor":
        """From Hamilton quaternions, xyzw (default) or wxyz; normalised like scipy."""
        q = as_float(quat, "quat")
        check_last_dim(q, "quat", 4)
        check_finite(q, "quat")
        xp = namespace(q)
        if not scalar_first:
            q = xp.concat([q[..., 3:4], q[..., 0:3]], axis=-1)
        n = xp.linalg.vector_norm(q, axis=-1, keepdims=True)
        if bool(xp.any(n == 0)):
            from .errors import NotUnitError

            raise NotUnitError("quat: found a zero-norm quaternion")
        return cls(K.rotor_from_quat_wxyz(q / n))

    @classmethod
    def from_matrix(cls, matrix: Array) -> "Rotor":
        m = as_float(matrix, "matrix")
        if m.ndim < 2 or tuple(m.shape[-2:]) != (3, 3):
            from .errors import ShapeError

            raise ShapeError(f"matrix: expected shape (..., 3, 3), got {tuple(m.shape)}")
        check_finite(m, "matrix")
        return cls(K.matrix_to_rotor(m))

    @classmethod
    def identity(cls, num: int | None = None) -> "Rotor":
        import numpy as np

        shape = () if num is None else (num,)
        c = np.zeros(shape + (4,))
        c[..., 0] = 1.0
        return cls(c)

    # ---- conversions -------------------------------------------------------
    def as_quat(self, *, canonical: bool = False, scalar_first: bool = False) -> Array:
        xp = namespace(self.components)
        q = K.rotor_to_quat_wxyz(self.components)
        if canonical:
            # scipy: w >= 0; where w == 0 the first non-zero of x, y, z positive.
            q = _canonical_wxyz(q)
        if not scalar_first:
            q = xp.concat([q[..., 1:4], q[..., 0:1]], axis=-1)
        return q

    def as_matrix(self) -> Array:
        return K.rotor_to_matrix(self.components)

    # ---- group operations ------------------------------------------------
    def __mul__(self, other: "Rotor") -> "Rotor":
        """Composition: (R2 * R1) applies R1 first."""
        if not isinstance(other, Rotor):
            return NotImplemented
        a, b = as_floats(("self", "other"), self.components, other.components)
        return Rotor(K.even_mul(a, b))

    def inv(self) -> "Rotor":
        return Rotor(K.even_reverse(self.components))

    def apply(self, vectors: Array, inverse: bool = False) -> Array:
        r, v = as_floats(("rotor", "vectors"), self.components, vectors)
        check_last_dim(v, "vectors", 3)
        check_finite(v, "vectors")
        if inverse:
            r = K.even_reverse(r)
        return K.rotor_apply(r, v)


def _canonical_wxyz(q: Array) -> Array:
    xp = namespace(q)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    neg = (w < 0) | ((w == 0) & ((x < 0) | ((x == 0) & ((y < 0) | ((y == 0) & (z < 0))))))
    return xp.where(neg[..., None], -q, q)
