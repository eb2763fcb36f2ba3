"""Motors of projective geometric algebra Cl(3,0,1): rigid motions as one even element.

Algebra and basis
-----------------
Cl(3,0,1) has basis vectors e0, e1, e2, e3 with e1^2 = e2^2 = e3^2 = 1 and e0^2 = 0
(the degenerate, "projective" direction). Blades are written e01 = e0 e1, e23 = e2 e3,
e31 = e3 e1, e12 = e1 e2, e123 = e1 e2 e3, e0123 = e0 e1 e2 e3 (the pseudoscalar).
The plane-based convention (Gunn; De Keninck & Dorst, "Geometric algebra for computer
science", the bivector.net tables) is used throughout:

* a **plane** n . x = d (unit normal n) is the vector  p = n1 e1 + n2 e2 + n3 e3 - d e0;
  :class:`~gavision.Plane` stores (..., 4) = (n1, n2, n3, d);
* a **point** x is the trivector  X = e123 + x1 e032 + x2 e013 + x3 e021
  (= I (1 + e0 x), I = e123, e032 = -e023, ...);
* a **line** through a point p with unit direction d is the bivector
  L = d1 e23 + d2 e31 + d3 e12 + m1 e01 + m2 e02 + m3 e03 with the Plücker moment
  m = p x d; :class:`~gavision.Line` stores (..., 6) = (d1, d2, d3, m1, m2, m3).

Motor components
----------------
A motor is an even element, components (..., 8) =
(s, b23, b31, b12, b01, b02, b03, p) for
M = s + b23 e23 + b31 e31 + b12 e12 + b01 e01 + b02 e02 + b03 e03 + p e0123.
Its first four components are gavision's rotor R = (s, b23, b31, b12). With
eps = e0123 (eps^2 = 0, eps commutes with every even element) the motor is the dual
quaternion  M = R + eps E  with E = (p, -b01, -b02, -b03) in rotor coordinates, so
(M1 M2) = R1 R2 + eps (R1 E2 + E1 R2) and M~ = R~ + eps E~ (reverse).
Unit motors satisfy R R~ = 1 and <E R~>_0 = E . R = 0; a motor given by raw components is
normalised at construction (R / |R|, then E minus its component along R), as
:class:`~gavision.Rotor` normalises.

Action and conventions
----------------------
Every element transforms by the sandwich X -> M X M~; with M = T R, R the rotor and
T = 1 - (1/2) e0 t = 1 - (t1 e01 + t2 e02 + t3 e03) / 2 the translator, a point maps as
x -> R x R~ + t (tgt_from_src, the convention of :class:`~gavision.Pose`). Hence

* E = (1/2) (0, t) R (rotor-coordinate product) and t = 2 <E R~>_2;
* directions d -> R d R~; lines (d, m) -> (R d R~, R m R~ + t x R d R~);
  planes (n, d) -> (R n R~, d + (R n R~) . t).

``M1 * M2`` applies M2 first; ``M.inv()`` = M~. ``Motor.exp(B)`` takes the bivector
(..., 6) = (b23, b31, b12, b01, b02, b03); the rotation by theta about the unit line L
(components (d, m) as above) followed by the translation h theta along d (a screw of
pitch h) is exp(-(theta / 2) (L + h (0, 0, 0, d))) = :meth:`Motor.from_screw`.
``M.log()`` is the principal logarithm (the motor is first given the sign with s >= 0;
M and -M are the same motion).

Dual quaternions (scipy ``RigidTransform.as_dual_quat``): the real part is the Hamilton
quaternion q_r = (s, -b23, -b31, -b12) (wxyz) and the dual part q_d = (1/2) (0, t) q_r =
(-p, -b01, -b02, -b03) (wxyz).

Native path: for numpy float32 / float64 inputs, composition, ``apply`` to points,
``translation``, ``exp`` and ``log`` run the C++ kernels of ``cpp/include/gavision/motor.h``
(through :mod:`gavision.kernels.motor_native`, parity-tested against the array-API
kernels here, which serve torch and every other case).

Tests tie all of this to ``clifford.pga`` (blades e0, e1, e2, e3 with e0^2 = 0) and to the
product table of :mod:`gavision.ga_reference`.

Examples
--------
>>> import numpy as np
>>> from gavision import Rotor
>>> M = Motor.from_rotor_translation(Rotor.from_rotvec([0.0, 0.0, np.pi / 2]), [1.0, 0.0, 0.0])
>>> np.round(M.apply([1.0, 0.0, 0.0]), 12) + 0.0
array([1., 1., 0.])
>>> bool(np.allclose((M.inv() * M).as_matrix(), np.eye(4)))
True
>>> bool(np.allclose(Motor.exp(M.log()).components, M.components))
True
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from ._backend import as_float, as_floats, broadcast_batch, check_finite, check_last_dim, eps, is_torch, namespace
from .errors import DTypeError, NotUnitError, OptionError, ShapeError
from .kernels import motor_native as _nat
from .kernels.rotor import _ew, _k_apply, _k_cross, _k_mul, _xp
from .pose import Pose, _homogeneous
from .primitives import Line, Plane
from .rotor import Rotor, _k_exp, _k_log

Array = Any

__all__ = ["Motor", "MotorSpline", "sclerp"]


# ----------------------------------------------------------------- component kernels
# Every kernel takes / returns lists of component arrays (array-API operations only) and
# runs through the block driver ``_ew`` shared with the rotor kernels.

def _split(c: list[Array]) -> tuple[list[Array], list[Array]]:
    """Motor components -> (R, E) in rotor coordinates."""
    return c[0:4], [c[7], -c[4], -c[5], -c[6]]


def _join(r: list[Array], e: list[Array]) -> list[Array]:
    return [r[0], r[1], r[2], r[3], -e[1], -e[2], -e[3], e[0]]


def _rev(q: list[Array]) -> list[Array]:
    return [q[0], -q[1], -q[2], -q[3]]


def _k_motor_mul(a: list[Array], b: list[Array]) -> list[Array]:
    """(R1 + eps E1)(R2 + eps E2) = R1 R2 + eps (R1 E2 + E1 R2)."""
    r1, e1 = _split(a)
    r2, e2 = _split(b)
    x, y = _k_mul(r1, e2), _k_mul(e1, r2)
    return _join(_k_mul(r1, r2), [u + v for u, v in zip(x, y)])


def _k_translation(c: list[Array]) -> list[Array]:
    """t = 2 <E R~>_2 (the bivector coordinates of E R~)."""
    r, e = _split(c)
    u = _k_mul(e, _rev(r))
    return [2.0 * u[1], 2.0 * u[2], 2.0 * u[3]]


def _k_from_rt(r: list[Array], t: list[Array]) -> list[Array]:
    """E = (1/2) (0, t) R."""
    zero = t[0] * 0.0
    e = _k_mul([zero, t[0], t[1], t[2]], r)
    return _join(r, [0.5 * x for x in e])


def _k_apply_points(c: list[Array], x: list[Array]) -> list[Array]:
    r = c[0:4]
    t = _k_translation(c)
    y = _k_apply(r, x)
    return [y[0] + t[0], y[1] + t[1], y[2] + t[2]]


def _k_apply_line(c: list[Array], ln: list[Array]) -> list[Array]:
    """(d, m) -> (R d R~, R m R~ + t x R d R~)."""
    r = c[0:4]
    t = _k_translation(c)
    d = _k_apply(r, ln[0:3])
    m = _k_apply(r, ln[3:6])
    tx = _k_cross(t, d)
    return d + [m[0] + tx[0], m[1] + tx[1], m[2] + tx[2]]


def _k_apply_plane(c: list[Array], pl: list[Array]) -> list[Array]:
    """(n, d) -> (R n R~, d + (R n R~) . t)."""
    r = c[0:4]
    t = _k_translation(c)
    n = _k_apply(r, pl[0:3])
    return n + [pl[3] + n[0] * t[0] + n[1] * t[1] + n[2] * t[2]]


def _small(theta: Array) -> tuple[Array, Array]:
    """(mask theta < 1e-3, a safe theta that is 1 there): Taylor branches below 1e-3 keep
    values exact to rounding and gradients finite (the exact branch never sees 0)."""
    xp = _xp(theta)
    m = theta < 1e-3
    return m, xp.where(m, xp.ones_like(theta), theta)


def _sinc(theta: Array, m: Array, ts: Array) -> Array:
    xp = _xp(theta)
    t2 = theta * theta
    return xp.where(m, 1.0 - t2 / 6.0 + t2 * t2 / 120.0, xp.sin(ts) / ts)


def _k_motor_exp(b: list[Array]) -> list[Array]:
    """exp(A + eps V) = exp(A) + eps [v sinc(th) + (u.v) u g(th) - (u.v) sinc(th)] with
    A = (0, u), V = (0, v) pure (rotor coordinates), th = |u|, g = (cos th - sinc th)/th^2;
    the dual part is the derivative of the series: components of V along A change the
    angle, perpendicular ones anticommute with A and sum to sinc(th) V."""
    xp = _xp(*b)
    u = b[0:3]
    v = [-b[3], -b[4], -b[5]]
    th2 = u[0] * u[0] + u[1] * u[1] + u[2] * u[2]
    th = xp.sqrt(th2)
    m, ts = _small(th)
    sc = _sinc(th, m, ts)
    g = xp.where(m, -1.0 / 3.0 + th2 / 30.0, (xp.cos(ts) - xp.sin(ts) / ts) / (ts * ts))
    uv = u[0] * v[0] + u[1] * v[1] + u[2] * v[2]
    r = _k_exp(u)
    e = [-uv * sc] + [v[k] * sc + uv * g * u[k] for k in range(3)]
    return _join(r, e)


def _k_canonical_motor(c: list[Array]) -> list[Array]:
    xp = _xp(*c)
    neg = c[0] < 0
    return [xp.where(neg, -x, x) for x in c]


def _k_motor_log(c: list[Array]) -> list[Array]:
    """Inverse of :func:`_k_motor_exp` for s >= 0 (th = |u| <= pi/2):
    v = E_v / sinc(th) + f(th) (u . E_v) u - E_s sinc(th) u, f = (cos th - th / sin th) / th^2."""
    xp = _xp(*c)
    c = _k_canonical_motor(c)
    r, e = _split(c)
    u = _k_log(r)
    th2 = u[0] * u[0] + u[1] * u[1] + u[2] * u[2]
    th = xp.sqrt(th2)
    m, ts = _small(th)
    sc = _sinc(th, m, ts)
    f = xp.where(m, -2.0 / 3.0 + th2 / 45.0, (xp.cos(ts) - ts / xp.sin(ts)) / (ts * ts))
    ue = u[0] * e[1] + u[1] * e[2] + u[2] * e[3]
    v = [e[k + 1] / sc + f * ue * u[k] - e[0] * sc * u[k] for k in range(3)]
    return [u[0], u[1], u[2], -v[0], -v[1], -v[2]]


def _k_normalise(c: list[Array]) -> list[Array]:
    """R / |R|, then E / |R| minus its component along R (so <E R~>_0 = 0)."""
    xp = _xp(*c)
    r, e = _split(c)
    n = xp.sqrt(r[0] * r[0] + r[1] * r[1] + r[2] * r[2] + r[3] * r[3])
    r = [x / n for x in r]
    e = [x / n for x in e]
    d = e[0] * r[0] + e[1] * r[1] + e[2] * r[2] + e[3] * r[3]
    return _join(r, [x - d * y for x, y in zip(e, r)])


def _k_motor_mul_unit(a: list[Array], b: list[Array]) -> list[Array]:
    return _k_normalise(_k_motor_mul(a, b))


def _run(kernel: Any, arrays: tuple[Array, ...], out: int) -> Array:
    return _ew(lambda *a: (kernel(*a),), arrays, (1,) * len(arrays), ((out,),))[0]


_UNIT_TOL = 8.0


def _unit_motor(c: Any, name: str) -> Array:
    """Validated unit motor components (..., 8): finite, R != 0, normalised."""
    c = as_float(c, name)
    check_last_dim(c, name, 8)
    check_finite(c, name)
    xp = namespace(c)
    if c.size == 0:
        return c
    r2 = xp.sum(c[..., :4] * c[..., :4], axis=-1)
    if not bool(xp.all(r2 > 0)):
        raise NotUnitError(f"{name}: the rotor part (s, b23, b31, b12) is zero, not a motor")
    tol = _UNIT_TOL * eps(c)
    dot = (c[..., 7] * c[..., 0] - c[..., 4] * c[..., 1] - c[..., 5] * c[..., 2]
           - c[..., 6] * c[..., 3])
    grad = is_torch(c) and c.requires_grad
    if not grad and bool(xp.all((xp.abs(r2 - 1.0) <= tol) & (xp.abs(dot) <= tol * (1.0 + xp.sum(c * c, axis=-1))))):
        return c
    return _run(_k_normalise, (c,), 8)


def _index(idx: Any) -> tuple[Any, ...]:
    idx = idx if isinstance(idx, tuple) else (idx,)
    return idx + ((slice(None),) if any(i is Ellipsis for i in idx) else (Ellipsis, slice(None)))


def _np(x: Array) -> np.ndarray:
    return x.detach().cpu().numpy() if is_torch(x) else np.asarray(x)


# --------------------------------------------------------------------------- Motor
@dataclass(frozen=True, eq=False)
class Motor:
    """A batch of unit motors of Cl(3,0,1), batch shape (...), components (..., 8).

    Components (s, b23, b31, b12, b01, b02, b03, p) (see the module docstring for the
    basis, the sign conventions and the dual-quaternion view). The constructor validates
    (last dim 8, finite, non-zero rotor part) and normalises, like :class:`Rotor`.
    ``M1 * M2`` applies M2 first; ``M.apply`` maps points, and also :class:`Line` /
    :class:`Plane` values; ``M >> x`` is ``M.apply(x)``.

    Examples
    --------
    >>> import numpy as np
    >>> M = Motor.from_matrix(np.array([[0., -1, 0, 1], [1, 0, 0, 2], [0, 0, 1, 3], [0, 0, 0, 1]]))
    >>> np.round(M.translation, 12) + 0.0
    array([1., 2., 3.])
    >>> np.round(M.apply([1.0, 0.0, 0.0]), 12) + 0.0
    array([1., 3., 3.])
    """

    components: Array

    __array_ufunc__ = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "components", _unit_motor(self.components, "components"))

    @classmethod
    def _unit(cls, c: Array) -> Motor:
        m = object.__new__(cls)
        object.__setattr__(m, "components", c)
        return m

    # ---- structure ---------------------------------------------------------------
    @property
    def shape(self) -> tuple[int, ...]:
        """Batch shape (...)."""
        return tuple(self.components.shape[:-1])

    def __len__(self) -> int:
        if not self.shape:
            raise TypeError("Single motor has no len().")
        return int(self.components.shape[0])

    def __getitem__(self, index: Any) -> Motor:
        if not self.shape:
            raise TypeError("Single motor is not subscriptable.")
        return Motor._unit(self.components[_index(index)])

    def __repr__(self) -> str:
        return f"Motor(shape={self.shape}, components (s, b23, b31, b12, b01, b02, b03, p)=\n{self.components!r})"

    @property
    def rotor(self) -> Rotor:
        """The rotation part R (s, b23, b31, b12), batch (...)."""
        return Rotor._unit(self.components[..., :4])

    @property
    def translation(self) -> Array:
        """t (..., 3) with M(x) = R x R~ + t, t = 2 <E R~>_2."""
        out = _nat.translation(self.components)
        return out if out is not None else _run(_k_translation, (self.components,), 3)

    # ---- factories ---------------------------------------------------------------
    @classmethod
    def identity(cls, num: int | None = None, *, shape: int | tuple[int, ...] | None = None,
                 like: Array | None = None) -> Motor:
        """Identity motor(s), batch () / (num,) / shape (as :meth:`Rotor.identity`)."""
        r = Rotor.identity(num, shape=shape, like=like).components
        xp = namespace(r)
        return cls._unit(xp.concat([r, xp.zeros_like(r)], axis=-1))

    @classmethod
    def from_rotor_translation(cls, rotor: Rotor, translation: Array) -> Motor:
        """M = T R: x -> R x R~ + t; rotor batch (...) and translation (..., 3) broadcast."""
        p = Pose(rotor, translation)
        return cls._unit(_run(_k_from_rt, (p.rotor.components, p.translation), 8))

    @classmethod
    def from_translation(cls, translation: Array) -> Motor:
        """The translator T = 1 - (1/2) e0 t, translations (..., 3)."""
        t = as_float(translation, "translation")
        check_last_dim(t, "translation", 3)
        xp = namespace(t)
        one = xp.ones_like(t[..., :1])
        return cls.from_rotor_translation(Rotor._unit(xp.concat([one, 0.0 * t], axis=-1)), t)

    @classmethod
    def from_pose(cls, pose: Pose) -> Motor:
        """From a :class:`~gavision.Pose` (x -> R x R~ + t): the same map."""
        if not isinstance(pose, Pose):
            raise DTypeError(f"pose: expected a Pose, got {type(pose).__name__}")
        return cls.from_rotor_translation(pose.rotor, pose.translation)

    @classmethod
    def from_matrix(cls, matrix: Array) -> Motor:
        """From homogeneous transforms (..., 4, 4) or (..., 3, 4) [M | t] (M projected
        onto SO(3) as :meth:`Pose.from_matrix`)."""
        return cls.from_pose(Pose.from_matrix(matrix))

    @classmethod
    def from_pycolmap(cls, rigid: Any) -> Motor:
        """From a ``pycolmap.Rigid3d`` (tgt_from_src)."""
        return cls.from_pose(Pose.from_pycolmap(rigid))

    @classmethod
    def from_rigid_transform(cls, transform: Any) -> Motor:
        """From a ``scipy.spatial.transform.RigidTransform`` (any batch shape)."""
        try:
            m = transform.as_matrix()
        except AttributeError:
            raise DTypeError(
                f"transform: expected a scipy RigidTransform, got {type(transform).__name__}"
            ) from None
        return cls.from_matrix(m)

    @classmethod
    def from_dual_quat(cls, dual_quat: Array, *, scalar_first: bool = False) -> Motor:
        """From unit dual quaternions (..., 8) as scipy ``RigidTransform.from_dual_quat``:
        (real, dual) Hamilton quaternions, each xyzw (default) or wxyz."""
        q = as_float(dual_quat, "dual_quat")
        check_last_dim(q, "dual_quat", 8)
        check_finite(q, "dual_quat")
        xp = namespace(q)
        if scalar_first:
            qr, qd = q[..., 0:4], q[..., 4:8]
        else:
            qr = xp.concat([q[..., 3:4], q[..., 0:3]], axis=-1)
            qd = xp.concat([q[..., 7:8], q[..., 4:7]], axis=-1)
        # R = (w, -x, -y, -z); q_d = (-p, -b01, -b02, -b03)
        c = xp.concat([qr[..., :1], -qr[..., 1:4], -qd[..., 1:4], -qd[..., :1]], axis=-1)
        return cls(c)

    @classmethod
    def from_screw(cls, line: Line, angle: Array, pitch: Array = 0.0) -> Motor:
        """Rotation by ``angle`` (rad, right-handed about the line's direction d) about
        ``line`` combined with the translation pitch * angle along d:
        M = exp(-(angle / 2) (L + pitch (0, 0, 0, d))) (the two factors commute)."""
        if not isinstance(line, Line):
            raise DTypeError(f"line: expected a Line, got {type(line).__name__}")
        lc = line.components
        a, h = as_floats(("angle", "pitch"), angle, pitch)
        if is_torch(lc) and not is_torch(a):
            a, h = as_float(a, "angle", like=lc), as_float(h, "pitch", like=lc)
        elif is_torch(a) and not is_torch(lc):
            lc = as_float(lc, "line", like=a)
        check_finite(a, "angle")
        check_finite(h, "pitch")
        xp = namespace(lc, a)
        shape = broadcast_batch(("line", "angle", "pitch"), tuple(lc.shape[:-1]), tuple(a.shape), tuple(h.shape))
        d = lc[..., :3]
        b = xp.concat([d, lc[..., 3:] + h[..., None] * d], axis=-1) * (-0.5 * a[..., None])
        if tuple(b.shape[:-1]) != shape:
            b = xp.broadcast_to(b, shape + (6,))
        return cls.exp(b)

    @classmethod
    def exp(cls, bivector: Array) -> Motor:
        """exp(B) for bivectors (..., 6) = (b23, b31, b12, b01, b02, b03).

        Branch-free (a Taylor branch below |(b23, b31, b12)| = 1e-3), exact for pure
        translations exp(e0 v) = 1 + e0 v; finite gradients everywhere.
        """
        b = as_float(bivector, "bivector")
        check_last_dim(b, "bivector", 6)
        check_finite(b, "bivector")
        out = _nat.exp(b)
        return cls._unit(out if out is not None else _run(_k_motor_exp, (b,), 8))

    # ---- conversions -------------------------------------------------------------
    def log(self) -> Array:
        """The principal logarithm (..., 6) (b23, b31, b12, b01, b02, b03):
        exp(log(M)) = +-M (the sign with s >= 0), |(b23, b31, b12)| <= pi / 2."""
        out = _nat.log(self.components)
        return out if out is not None else _run(_k_motor_log, (self.components,), 6)

    def as_pose(self) -> Pose:
        """The same map as a :class:`~gavision.Pose` (rotor, translation)."""
        return Pose(self.rotor, self.translation)

    def as_matrix(self) -> Array:
        """Homogeneous matrices (..., 4, 4) [[R, t], [0, 1]]."""
        return _homogeneous(self.rotor.as_matrix(), self.translation)

    def to_pycolmap(self) -> Any:
        """A ``pycolmap.Rigid3d`` (single motors only)."""
        return self.as_pose().to_pycolmap()

    def as_rigid_transform(self) -> Any:
        """A ``scipy.spatial.transform.RigidTransform`` (scipy imported here), built from
        the dual quaternion."""
        from scipy.spatial.transform import RigidTransform

        return RigidTransform.from_dual_quat(_np(self.as_dual_quat(scalar_first=True)), scalar_first=True)

    def as_dual_quat(self, *, scalar_first: bool = False) -> Array:
        """Unit dual quaternions (..., 8) as scipy ``RigidTransform.as_dual_quat``
        (real part then dual part q_d = (1/2) (0, t) q_r; xyzw or wxyz)."""
        c = self.components
        xp = namespace(c)
        w, v = c[..., :1], -c[..., 1:4]
        dw, dv = -c[..., 7:8], -c[..., 4:7]
        if scalar_first:
            return xp.concat([w, v, dw, dv], axis=-1)
        return xp.concat([v, w, dv, dw], axis=-1)

    def canonical(self) -> Motor:
        """The same motions with s >= 0."""
        return Motor._unit(_run(_k_canonical_motor, (self.components,), 8))

    # ---- group operations --------------------------------------------------------
    def __mul__(self, other: Any) -> Motor:
        """Composition (self * other applies other first); batch shapes broadcast."""
        if not isinstance(other, Motor):
            return NotImplemented
        a, b = self.components, other.components
        if type(a) is not type(b) or a.dtype != b.dtype:
            a, b = as_floats(("self", "other"), a, b)
        if a.shape != b.shape:
            broadcast_batch(("self", "other"), tuple(a.shape[:-1]), tuple(b.shape[:-1]))
        # renormalised inside the block kernel (as Rotor products are), so long chains do
        # not drift from the unit motors, without a second validating pass
        out = _nat.mul(a, b)
        return Motor._unit(out if out is not None else _run(_k_motor_mul_unit, (a, b), 8))

    def inv(self) -> Motor:
        """The inverse M~ = R~ + eps E~ (x -> R~ (x - t) R)."""
        c = self.components
        xp = namespace(c)
        sign = xp.asarray([1.0, -1.0, -1.0, -1.0, -1.0, -1.0, -1.0, 1.0], dtype=c.dtype)
        if is_torch(c):
            sign = sign.to(c.device)
        return Motor._unit(c * sign)

    __invert__ = inv

    def apply(self, x: Any) -> Any:
        """M x M~ for points (..., 3) (R x R~ + t), or a :class:`Line` / :class:`Plane`
        (returned as the same type); batch shapes broadcast."""
        if isinstance(x, Line):
            return Line._unit(self._apply(_k_apply_line, x.components, "line", 6))
        if isinstance(x, Plane):
            return Plane._unit(self._apply(_k_apply_plane, x.components, "plane", 4))
        return self._apply(_k_apply_points, x, "points", 3, _nat.apply)

    def apply_direction(self, directions: Array) -> Array:
        """R d R~ for directions (..., 3) (points at infinity: no translation)."""
        return self.rotor.apply(directions)

    def _apply(self, kernel: Any, x: Any, name: str, size: int, native: Any = None) -> Array:
        c, v = as_floats(("motor", name), self.components, x)
        check_last_dim(v, name, size)
        check_finite(v, name)
        broadcast_batch(("motor", name), tuple(c.shape[:-1]), tuple(v.shape[:-1]))
        out = native(c, v) if native is not None else None
        return out if out is not None else _run(kernel, (c, v), size)

    def __rshift__(self, x: Any) -> Any:
        return self.apply(x)


def sclerp(m0: Motor, m1: Motor, tau: Array) -> Motor:
    """Screw linear interpolation M0 exp(tau log(M0~ M1)): the constant-screw path from
    M0 (tau = 0) to M1 (tau = 1). tau: shape (...) broadcasting with the motors' batch."""
    if not (isinstance(m0, Motor) and isinstance(m1, Motor)):
        raise DTypeError("m0, m1: expected Motors")
    rel = (m0.inv() * m1).log()
    t = as_float(tau, "tau", like=rel if is_torch(rel) else None)
    check_finite(t, "tau")
    return m0 * Motor.exp(t[..., None] * rel)


_SERIES_TERMS = 30  # ad-series terms: |ad_theta| <= pi for principal logs, pi^30 / 31! ~ 1e-19


def _cross3(a: Array, b: Array) -> Array:
    xp = namespace(a, b)
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return xp.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], axis=-1)


def _ad(a: Array, b: Array) -> Array:
    """ad_a(b) = a b - b a of bivectors (..., 6) (Motor.exp(a) = sum a^n / n!), in
    components: -2 (u_a x u_b, u_a x v_b + v_a x u_b), u = b[:3], v = b[3:]
    (tests/test_motor.py ties it to the motor product)."""
    xp = namespace(a, b)
    ua, va, ub, vb = a[..., :3], a[..., 3:], b[..., :3], b[..., 3:]
    return -2.0 * xp.concat([_cross3(ua, ub), _cross3(ua, vb) + _cross3(va, ub)], axis=-1)


def _series(n: int) -> float:
    """c_n = (-1)^n / (n + 1)! of the right Jacobian J(theta) = sum c_n ad_theta^n."""
    return (-1.0) ** n / math.factorial(n + 1)


def _jac_apply(theta: Array, w: Array) -> Array:
    """J(theta) w, the body velocity M~ dM/dt of M = exp(theta(t)) with w = dtheta/dt."""
    out, u = w * _series(0), w
    for n in range(1, _SERIES_TERMS):
        u = _ad(theta, u)
        out = out + _series(n) * u
    return out


def _jac_dot(theta: Array, w: Array) -> Array:
    """(d/de J(theta + e w)) w: the extra body acceleration of exp(theta(t)),
    d/dt (J(theta) dtheta/dt) = J(theta) theta'' + _jac_dot(theta, theta')."""
    K = _SERIES_TERMS
    u = [w]  # u_j = ad_theta^j w
    for _ in range(1, K):
        u.append(_ad(theta, u[-1]))
    z = [_ad(w, uj) for uj in u]  # ad_w ad_theta^j w
    # sum_n c_n sum_m ad_theta^m z_{n-1-m}, by Horner over m
    acc = None
    for m in range(K - 2, -1, -1):  # y_{K-1} is an empty sum
        y = sum(_series(n) * z[n - 1 - m] for n in range(m + 1, K))
        acc = y if acc is None else y + _ad(theta, acc)
    return acc


def _jac_matrix(theta: Array) -> Array:
    """J(theta) as a (..., 6, 6) matrix (columns: J applied to the basis)."""
    xp = namespace(theta)
    eye = xp.eye(6, dtype=theta.dtype)
    if is_torch(theta):
        eye = eye.to(theta.device)
    cols = _jac_apply(xp.broadcast_to(theta[..., None, :], tuple(theta.shape[:-1]) + (6, 6)),
                      xp.broadcast_to(eye, tuple(theta.shape[:-1]) + (6, 6)))
    return xp.matrix_transpose(cols)


class MotorSpline:
    """A C^2 constant-screw motor curve through keyframes: M(t) with M(times[k]) = motors[k].

    On each interval [t_k, t_{k+1}] (h_k = t_{k+1} - t_k, s = t - t_k)

        M(t) = M_k exp(theta_k(s)),   theta_k a cubic in the bivectors (the Lie algebra),
        theta_k(0) = 0, theta_k(h_k) = Delta_k = log(M_k~ M_{k+1}),

    so every interval is a screw motion with a polynomially varying screw, and with
    theta_k linear it is exactly :func:`sclerp` (one constant screw). The body velocity
    Omega = M~ dM/dt = J(theta) theta' (J(theta) = sum_n (-1)^n ad_theta^n / (n + 1)!,
    ad_a(b) = a b - b a) and the body acceleration dOmega/dt = J(theta) theta'' +
    (dJ[theta'])theta' are continuous at every key (C^2), with zero acceleration at the
    two ends (natural end conditions). The key velocities solve a block-tridiagonal
    system (the cubic-spline equations carried by J(Delta_k)); its one nonlinear term
    (dJ[theta'])theta' is iterated to convergence, as scipy's ``RotationSpline`` does
    for rotations. Two keyframes give exactly the constant screw (ScLERP); keyframes on
    one screw axis with uniform motion along it too.

    Parameters
    ----------
    times : (N,) strictly increasing, N >= 2.
    motors : :class:`Motor` of batch (..., N) (the keys, tgt_from_src at each time).

    ``spline(t)`` with t of shape S in [times[0], times[-1]] returns a Motor of batch
    (..., *S); ``spline(t, order=1)`` the body velocity Omega (..., *S, 6) and
    ``order=2`` its derivative, bivectors in the convention of :meth:`Motor.exp`.

    Examples
    --------
    >>> import numpy as np
    >>> from gavision import Motor, Rotor, sclerp
    >>> m0 = Motor.identity()
    >>> m1 = Motor.from_rotor_translation(Rotor.from_rotvec([0.0, 0.0, 1.0]), [1.0, 0.0, 2.0])
    >>> keys = Motor(np.stack([m0.components, m1.components]))
    >>> sp = MotorSpline([0.0, 2.0], keys)
    >>> bool(np.allclose(sp(0.5).as_matrix(), sclerp(m0, m1, 0.25).as_matrix(), atol=1e-12))
    True
    """

    def __init__(self, times: Any, motors: Motor, *, max_iterations: int = 50) -> None:
        if not isinstance(motors, Motor):
            raise DTypeError(f"motors: expected a Motor, got {type(motors).__name__}")
        c = motors.components
        tt = as_float(times, "times", like=c if is_torch(c) else None)
        check_finite(tt, "times")
        xp = namespace(c)
        if tt.ndim != 1 or tt.shape[0] < 2:
            raise ShapeError(f"times: expected shape (N,) with N >= 2, got {tuple(tt.shape)}")
        if c.ndim < 2 or c.shape[-2] != tt.shape[0]:
            raise ShapeError(f"motors: expected batch (..., {tt.shape[0]}) to match times, "
                             f"got batch {tuple(c.shape[:-1])}")
        h = tt[1:] - tt[:-1]
        if not bool(xp.all(h > 0)):
            raise ShapeError("times: must be strictly increasing")
        self.times = tt
        self._keys = c
        n = tt.shape[0]
        m0, m1 = Motor._unit(c[..., :-1, :]), Motor._unit(c[..., 1:, :])
        delta = (m0.inv() * m1).log()  # (..., N-1, 6)
        jac = _jac_matrix(delta)  # J(Delta_k)
        ainv = xp.linalg.inv(jac)  # A_k = J(Delta_k)^-1
        hh = h[:, None]
        xi = xp.broadcast_to(xp.concat([delta / hh, delta[..., -1:, :] / hh[-1:]], axis=-2),
                             tuple(delta.shape[:-2]) + (n, 6))
        eye = xp.eye(6, dtype=c.dtype)
        if is_torch(c):
            eye = eye.to(c.device)
        scale = float(xp.max(xp.abs(delta))) / float(xp.min(h)) + 1.0
        for _ in range(max_iterations):
            w = xp.matmul(ainv, xi[..., 1:, :, None])[..., 0]  # theta_k'(h_k)
            dj = _jac_dot(delta, w)
            new = self._solve(xp, delta, jac, ainv, h, dj, eye)
            step = float(xp.max(xp.abs(new - xi)))
            xi = new
            if step <= 1e-14 * scale:
                break
        self._delta, self._xi0 = delta, xi[..., :-1, :]
        self._w = xp.matmul(ainv, xi[..., 1:, :, None])[..., 0]

    @staticmethod
    def _solve(xp: Any, delta: Array, jac: Array, ainv: Array, h: Array, dj: Array, eye: Array) -> Array:
        """Block Thomas solve of the C^2 + natural-end equations for the key velocities."""
        n = int(h.shape[0]) + 1
        hf = [float(v) for v in h]
        lower, diag, upper, rhs = [None], [], [], []
        for k in range(n):
            if k == 0:
                diag.append(4.0 / hf[0] * eye)
                rhs.append(6.0 * delta[..., 0, :] / hf[0] ** 2)
            elif k == n - 1:
                lower.append(2.0 / hf[k - 1] * jac[..., k - 1, :, :])
                diag.append(4.0 / hf[k - 1] * eye)
                rhs.append(6.0 * delta[..., k - 1, :] / hf[k - 1] ** 2 - dj[..., k - 1, :])
            else:
                lower.append(2.0 / hf[k - 1] * jac[..., k - 1, :, :])
                diag.append((4.0 / hf[k - 1] + 4.0 / hf[k]) * eye)
                rhs.append(6.0 * delta[..., k, :] / hf[k] ** 2 + 6.0 * delta[..., k - 1, :] / hf[k - 1] ** 2
                           - dj[..., k - 1, :])
            if k < n - 1:
                upper.append(2.0 / hf[k] * ainv[..., k, :, :])
        bs, rs = [diag[0]], [rhs[0]]
        for k in range(1, n):
            m = xp.matmul(lower[k], xp.linalg.inv(bs[-1]))
            bs.append(diag[k] - xp.matmul(m, upper[k - 1]))
            rs.append(rhs[k] - xp.matmul(m, rs[-1][..., None])[..., 0])
        out = [xp.linalg.solve(bs[-1], rs[-1][..., None])[..., 0]]
        for k in range(n - 2, -1, -1):
            v = rs[k] - xp.matmul(upper[k], out[0][..., None])[..., 0]
            out.insert(0, xp.linalg.solve(bs[k], v[..., None])[..., 0])
        return xp.stack(out, axis=-2)

    def __call__(self, t: Any, order: int = 0) -> Any:
        if order not in (0, 1, 2):
            raise OptionError(f"order: must be 0, 1 or 2, got {order!r}")
        tt = as_float(t, "t", like=self.times if is_torch(self.times) else None)
        check_finite(tt, "t")
        xp = namespace(self.times)
        shape = tuple(tt.shape)
        tf = xp.reshape(tt, (-1,))
        keys = self.times
        if bool(xp.any((tf < keys[0]) | (tf > keys[-1]))):
            raise OptionError(f"t: must be within [{float(keys[0])}, {float(keys[-1])}], both inclusive")
        idx = xp.clip(xp.searchsorted(keys, tf, side="right") - 1, 0, keys.shape[0] - 2)
        h = xp.take(keys[1:] - keys[:-1], idx)[:, None]
        s = (tf - xp.take(keys, idx))[:, None]
        d = xp.take(self._delta, idx, axis=-2)
        v0 = xp.take(self._xi0, idx, axis=-2)
        v1 = xp.take(self._w, idx, axis=-2)
        # Hermite cubic: theta(0) = 0, theta'(0) = v0, theta(h) = d, theta'(h) = v1
        c2 = 3.0 * d / h**2 - (2.0 * v0 + v1) / h
        c3 = (v0 + v1) / h**2 - 2.0 * d / h**3
        theta = v0 * s + c2 * s**2 + c3 * s**3
        lead = tuple(self._keys.shape[:-2])
        if order == 0:
            base = xp.take(self._keys, idx, axis=-2)
            comps = (Motor._unit(base) * Motor.exp(theta)).components
            return Motor._unit(xp.reshape(comps, lead + shape + (8,)))
        dtheta = v0 + 2.0 * c2 * s + 3.0 * c3 * s**2
        if order == 1:
            out = _jac_apply(theta, dtheta)
        else:
            out = _jac_apply(theta, 2.0 * c2 + 6.0 * c3 * s) + _jac_dot(theta, dtheta)
        return xp.reshape(out, lead + shape + (6,))
