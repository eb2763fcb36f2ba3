"""Lines and planes as data: Plücker lines (PGA bivectors) and oriented planes (PGA vectors).

Conventions (those of :mod:`gavision.motor`, projective GA Cl(3,0,1), e0^2 = 0):

* :class:`Line`, components (..., 6) = (d1, d2, d3, m1, m2, m3): the unit direction d
  and the Plücker moment m = p x d of any point p on the line (d . m = 0). As a PGA
  bivector L = d1 e23 + d2 e31 + d3 e12 + m1 e01 + m2 e02 + m3 e03. Lines are
  oriented: (d, m) and (-d, -m) are the same set of points with opposite directions.
* :class:`Plane`, components (..., 4) = (n1, n2, n3, d): the oriented plane n . x = d
  with unit normal n; as a PGA vector p = n1 e1 + n2 e2 + n3 e3 - d e0.

Both are frozen value objects around one array, batched over leading axes, numpy or
torch. Construction normalises (direction / normal to unit length, the moment made
orthogonal to the direction) and raises typed errors naming the argument: a zero-length
direction or a zero normal raises :class:`~gavision.NotUnitError`, mismatched batch
shapes :class:`~gavision.ShapeError`, NaN / inf :class:`~gavision.NonFiniteError`.

Examples
--------
>>> import numpy as np
>>> L = Line.from_points([0.0, 0.0, 1.0], [1.0, 0.0, 1.0])   # the x axis lifted to z = 1
>>> float(L.distance_to_point([0.0, 2.0, 1.0]))
2.0
>>> P = Plane.from_normal_offset([0.0, 0.0, 2.0], 3.0)        # 2 z = 3 -> z = 1.5
>>> float(P.signed_distance([0.0, 0.0, 2.0]))
0.5
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from ._backend import as_float, as_floats, broadcast_batch, check_finite, check_last_dim, eps, namespace
from .errors import NotUnitError, ShapeError

Array = Any

__all__ = ["Line", "Plane"]


def _cross(xp: Any, a: Array, b: Array) -> Array:
    return xp.stack([a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1],
                     a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2],
                     a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]], axis=-1)


def _dot(xp: Any, a: Array, b: Array) -> Array:
    return xp.sum(a * b, axis=-1)


def _unit_dir(xp: Any, d: Array, name: str) -> tuple[Array, Array]:
    n = xp.linalg.vector_norm(d, axis=-1)
    if d.size and not bool(xp.all(n > 0)):
        raise NotUnitError(f"{name}: zero-length direction (the two points coincide or d = 0)")
    return d / n[..., None], n


def _index(idx: Any) -> tuple[Any, ...]:
    idx = idx if isinstance(idx, tuple) else (idx,)
    return idx + ((slice(None),) if any(i is Ellipsis for i in idx) else (Ellipsis, slice(None)))


def _pair(names: tuple[str, str], a: Any, b: Any) -> tuple[Array, Array, tuple[int, ...]]:
    x, y = as_floats(names, a, b)
    check_last_dim(x, names[0], 3)
    check_last_dim(y, names[1], 3)
    check_finite(x, names[0])
    check_finite(y, names[1])
    shape = broadcast_batch(names, tuple(x.shape[:-1]), tuple(y.shape[:-1]))
    xp = namespace(x, y)
    return xp.broadcast_to(x, shape + (3,)), xp.broadcast_to(y, shape + (3,)), shape


@dataclass(frozen=True, eq=False)
class Line:
    """A batch of oriented lines, components (..., 6) = (d, m): unit direction, moment.

    The constructor normalises raw (d, m): both divided by |d| (zero raises
    :class:`NotUnitError`), then m made orthogonal to d (the Plücker condition).

    Examples
    --------
    >>> import numpy as np
    >>> L = Line.from_point_direction([1.0, 0.0, 0.0], [0.0, 0.0, 3.0])
    >>> L.components
    array([ 0.,  0.,  1.,  0., -1.,  0.])
    """

    components: Array

    __array_ufunc__ = None

    def __post_init__(self) -> None:
        c = as_float(self.components, "components")
        check_last_dim(c, "components", 6)
        check_finite(c, "components")
        xp = namespace(c)
        d, n = _unit_dir(xp, c[..., :3], "components")
        m = c[..., 3:] / n[..., None]
        m = m - _dot(xp, m, d)[..., None] * d
        object.__setattr__(self, "components", xp.concat([d, m], axis=-1))

    @classmethod
    def _unit(cls, c: Array) -> Line:
        ln = object.__new__(cls)
        object.__setattr__(ln, "components", c)
        return ln

    @classmethod
    def from_points(cls, a: Array, b: Array) -> Line:
        """The line through a and b, oriented from a to b: d = (b - a)/|b - a|, m = a x d.

        a, b : (..., 3), batch shapes broadcast. a == b raises :class:`NotUnitError`.
        """
        x, y, _ = _pair(("a", "b"), a, b)
        xp = namespace(x, y)
        d, _ = _unit_dir(xp, y - x, "a, b")
        return cls._unit(xp.concat([d, _cross(xp, x, d)], axis=-1))

    @classmethod
    def from_point_direction(cls, point: Array, direction: Array) -> Line:
        """The line through ``point`` (..., 3) along ``direction`` (..., 3) (normalised)."""
        x, v, _ = _pair(("point", "direction"), point, direction)
        xp = namespace(x, v)
        d, _ = _unit_dir(xp, v, "direction")
        return cls._unit(xp.concat([d, _cross(xp, x, d)], axis=-1))

    @property
    def shape(self) -> tuple[int, ...]:
        return tuple(self.components.shape[:-1])

    def __getitem__(self, index: Any) -> Line:
        return Line._unit(self.components[_index(index)])

    def __repr__(self) -> str:
        return f"Line(shape={self.shape}, components (d, m)=\n{self.components!r})"

    @property
    def direction(self) -> Array:
        """Unit direction d (..., 3)."""
        return self.components[..., :3]

    @property
    def moment(self) -> Array:
        """Moment m = p x d (..., 3)."""
        return self.components[..., 3:]

    @property
    def point(self) -> Array:
        """The point of the line closest to the origin, d x m (..., 3)."""
        xp = namespace(self.components)
        return _cross(xp, self.direction, self.moment)

    def distance_to_point(self, points: Array) -> Array:
        """|x x d - m| (...): the distance from points (..., 3) to the line."""
        c, x = as_floats(("line", "points"), self.components, points)
        check_last_dim(x, "points", 3)
        check_finite(x, "points")
        xp = namespace(c, x)
        return xp.linalg.vector_norm(_cross(xp, x, c[..., :3]) - c[..., 3:], axis=-1)

    def distance(self, other: Line) -> Array:
        """Distance between two lines (...): |d1 . m2 + d2 . m1| / |d1 x d2|, and
        |m1 - s m2| (s = sign(d1 . d2)) for parallel lines (|d1 x d2| <= 1e-12 scale)."""
        if not isinstance(other, Line):
            raise ShapeError(f"other: expected a Line, got {type(other).__name__}")
        a, b = as_floats(("self", "other"), self.components, other.components)
        broadcast_batch(("self", "other"), tuple(a.shape[:-1]), tuple(b.shape[:-1]))
        xp = namespace(a, b)
        d1, m1, d2, m2 = a[..., :3], a[..., 3:], b[..., :3], b[..., 3:]
        c = xp.linalg.vector_norm(_cross(xp, d1, d2), axis=-1)
        par = c <= 1e3 * eps(a)
        skew = xp.abs(_dot(xp, d1, m2) + _dot(xp, d2, m1)) / xp.where(par, xp.ones_like(c), c)
        s = xp.where(_dot(xp, d1, d2) < 0, -xp.ones_like(c), xp.ones_like(c))
        para = xp.linalg.vector_norm(m1 - s[..., None] * m2, axis=-1)
        return xp.where(par, para, skew)


@dataclass(frozen=True, eq=False)
class Plane:
    """A batch of oriented planes n . x = d, components (..., 4) = (n, d), |n| = 1.

    The constructor normalises raw (n, d) by |n| (zero raises :class:`NotUnitError`).

    Examples
    --------
    >>> P = Plane.from_points([0.0, 0.0, 1.0], [1.0, 0.0, 1.0], [0.0, 1.0, 1.0])
    >>> P.components
    array([0., 0., 1., 1.])
    """

    components: Array

    __array_ufunc__ = None

    def __post_init__(self) -> None:
        c = as_float(self.components, "components")
        check_last_dim(c, "components", 4)
        check_finite(c, "components")
        xp = namespace(c)
        n = xp.linalg.vector_norm(c[..., :3], axis=-1)
        if c.size and not bool(xp.all(n > 0)):
            raise NotUnitError("components: zero normal (n1, n2, n3) = 0")
        object.__setattr__(self, "components", c / n[..., None])

    @classmethod
    def _unit(cls, c: Array) -> Plane:
        p = object.__new__(cls)
        object.__setattr__(p, "components", c)
        return p

    @classmethod
    def from_normal_offset(cls, normal: Array, offset: Array) -> Plane:
        """The plane normal . x = offset: normal (..., 3) (any non-zero length; the
        equation is divided by |normal|), offset (...); batch shapes broadcast."""
        n, d = as_floats(("normal", "offset"), normal, offset)
        check_last_dim(n, "normal", 3)
        check_finite(n, "normal")
        check_finite(d, "offset")
        shape = broadcast_batch(("normal", "offset"), tuple(n.shape[:-1]), tuple(d.shape))
        xp = namespace(n, d)
        ln = xp.linalg.vector_norm(n, axis=-1)
        if n.size and not bool(xp.all(ln > 0)):
            raise NotUnitError("normal: zero normal")
        c = xp.concat([n / ln[..., None], (d / ln)[..., None]], axis=-1)
        return cls._unit(xp.broadcast_to(c, shape + (4,)))

    @classmethod
    def from_point_normal(cls, point: Array, normal: Array) -> Plane:
        """The plane through ``point`` with normal ``normal`` (both (..., 3))."""
        x, n, _ = _pair(("point", "normal"), point, normal)
        xp = namespace(x, n)
        ln = xp.linalg.vector_norm(n, axis=-1)
        if n.size and not bool(xp.all(ln > 0)):
            raise NotUnitError("normal: zero normal")
        u = n / ln[..., None]
        return cls._unit(xp.concat([u, _dot(xp, u, x)[..., None]], axis=-1))

    @classmethod
    def from_points(cls, a: Array, b: Array, c: Array) -> Plane:
        """The plane through a, b, c (..., 3), normal (b - a) x (c - a) (right-handed);
        collinear points raise :class:`NotUnitError`."""
        x, y, _ = _pair(("a", "b"), a, b)
        x, z, _ = _pair(("a", "c"), x, c)
        xp = namespace(x, y, z)
        n = _cross(xp, y - x, z - x)
        ln = xp.linalg.vector_norm(n, axis=-1)
        if n.size and not bool(xp.all(ln > 0)):
            raise NotUnitError("a, b, c: collinear points span no plane")
        u = n / ln[..., None]
        return cls._unit(xp.concat([u, _dot(xp, u, x)[..., None]], axis=-1))

    @property
    def shape(self) -> tuple[int, ...]:
        return tuple(self.components.shape[:-1])

    def __getitem__(self, index: Any) -> Plane:
        return Plane._unit(self.components[_index(index)])

    def __repr__(self) -> str:
        return f"Plane(shape={self.shape}, components (n, d)=\n{self.components!r})"

    @property
    def normal(self) -> Array:
        """Unit normal n (..., 3)."""
        return self.components[..., :3]

    @property
    def offset(self) -> Array:
        """d (...) in n . x = d (the signed distance of the plane from the origin)."""
        return self.components[..., 3]

    def signed_distance(self, points: Array) -> Array:
        """n . x - d (...) for points (..., 3) (positive on the normal's side)."""
        c, x = as_floats(("plane", "points"), self.components, points)
        check_last_dim(x, "points", 3)
        check_finite(x, "points")
        xp = namespace(c, x)
        return _dot(xp, c[..., :3], x) - c[..., 3]

    def distance_to_point(self, points: Array) -> Array:
        """|n . x - d| (...)."""
        xp = namespace(self.components)
        return xp.abs(self.signed_distance(points))
