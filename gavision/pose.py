"""Rigid and similarity transforms built on rotors: :class:`Pose` and :class:`Similarity`.

A :class:`Pose` is the map x -> R x R~ + t (rotor R, translation t). Named the COLMAP
way it is a ``tgt_from_src`` transform; a PnP solution is ``cam_from_world``
(x_cam = R X R~ + t, OpenCV's rvec/tvec, pycolmap's ``Rigid3d``, PoseLib's
``CameraPose``). A :class:`Similarity` adds a positive scale: x -> s R x R~ + t
(Umeyama / pycolmap ``Sim3d``).

Both are frozen value objects, batched like :class:`~gavision.Rotor`: the rotor has
batch shape (...) and the translation (..., 3); the two batch shapes are broadcast at
construction. Composition ``P2 * P1`` applies P1 first:
(P2 P1)(x) = R2 (R1 x R1~ + t1) R2~ + t2, so R = R2 R1 and t = R2 t1 R2~ + t2.
Arrays follow the rotor's library: a numpy translation with a torch rotor (or the
reverse) is converted so both are torch, as everywhere in gavision.

Example
-------
>>> import numpy as np
>>> from gavision import Rotor
>>> P = Pose(Rotor.from_rotvec([0.0, 0.0, np.pi / 2]), [1.0, 0.0, 0.0])
>>> np.round(P.apply([1.0, 0.0, 0.0]), 12) + 0.0
array([1., 1., 0.])
>>> np.allclose((P.inv() * P).as_matrix(), np.eye(4))
True
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ._backend import as_float, as_floats, broadcast_batch, check_finite, is_torch, namespace
from .algebra import _writable
from .errors import DTypeError, NonFiniteError, OptionError, ShapeError
from .rotor import Rotor

Array = Any

__all__ = ["Pose", "Similarity"]


def _pair(rotor: Any, translation: Any, name: str) -> tuple[Rotor, Array]:
    """Validate (rotor, translation (..., 3)), one library, broadcast batch shapes."""
    if not isinstance(rotor, Rotor):
        raise DTypeError(f"rotor: expected a Rotor, got {type(rotor).__name__}")
    rc, t = as_floats(("rotor", name), _writable(rotor.components), _writable(translation))
    if t.ndim < 1 or t.shape[-1] != 3:
        raise ShapeError(f"{name}: expected shape (..., 3), got {tuple(t.shape)}")
    check_finite(t, name)
    shape = broadcast_batch(("rotor", name), tuple(rc.shape[:-1]), tuple(t.shape[:-1]))
    xp = namespace(rc, t)
    if tuple(rc.shape[:-1]) != shape:
        rc = xp.broadcast_to(rc, shape + (4,))
    if tuple(t.shape[:-1]) != shape:
        t = xp.broadcast_to(t, shape + (3,))
    return (rotor if rc is rotor.components else Rotor._unit(rc)), t


def _index(idx: Any) -> tuple[Any, ...]:
    idx = idx if isinstance(idx, tuple) else (idx,)
    return idx + ((slice(None),) if any(i is Ellipsis for i in idx) else (Ellipsis, slice(None)))


def _affine(m: Any, name: str) -> tuple[Array, Array]:
    """(..., 4, 4) or (..., 3, 4) -> the 3x3 block and the translation column."""
    a = as_float(m, name)
    if a.ndim < 2 or tuple(a.shape[-2:]) not in ((4, 4), (3, 4)):
        raise ShapeError(f"{name}: expected shape (..., 4, 4) or (..., 3, 4), got {tuple(a.shape)}")
    check_finite(a, name)
    if a.shape[-2] == 4:
        xp = namespace(a)
        last = a[..., 3, :]
        want = xp.asarray([0.0, 0.0, 0.0, 1.0], dtype=a.dtype)
        if is_torch(a):
            want = want.to(a.device)
        if not bool(xp.all(xp.abs(last - want) <= 1e-12)):
            raise ShapeError(f"{name}: the last row of a 4x4 transform must be [0, 0, 0, 1]")
    return a[..., :3, :3], a[..., :3, 3]


def _homogeneous(block: Array, t: Array) -> Array:
    xp = namespace(block, t)
    top = xp.concat([block, t[..., None]], axis=-1)
    row = xp.zeros_like(top[..., :1, :])
    row = xp.concat([row[..., :3], row[..., 3:] + 1.0], axis=-1)
    return xp.concat([top, row], axis=-2)


def _vec3(x: Any, name: str) -> Array:
    """(..., 3) or OpenCV's (..., 3, 1) -> (..., 3)."""
    a = as_float(x, name)
    if a.ndim >= 2 and tuple(a.shape[-2:]) == (3, 1):
        a = a[..., 0]
    if a.ndim < 1 or a.shape[-1] != 3:
        raise ShapeError(f"{name}: expected shape (..., 3) or (..., 3, 1), got {tuple(a.shape)}")
    check_finite(a, name)
    return a


@dataclass(frozen=True, eq=False)
class Pose:
    """A batch of rigid transforms x -> R x R~ + t, batch shape (...).

    Attributes
    ----------
    rotor : :class:`~gavision.Rotor`, batch shape (...).
    translation : (..., 3) array, in the rotor's library.

    covariance : optional (..., 6, 6) covariance over (d theta, d t) (keyword-only): the
        rotation perturbed on the left, R <- exp(d theta) R (d theta a rotation vector in
        radians), the translation additively, t <- t + d t (the convention of the
        estimators' ``covariance``). Composition and inversion propagate it to first
        order (independent factors): for C = A * B,
        Sigma_C = J_A Sigma_A J_A^T + J_B Sigma_B J_B^T with
        J_A = [[I, 0], [-[R_A t_B]x, I]] and J_B = [[R_A, 0], [0, R_A]]; for the inverse
        J = [[-R^T, 0], [-R^T [t]x, -R^T]]. ``None`` means exactly known.

    ``P2 * P1`` composes (P1 first); ``P.inv()`` inverts (R~, -R~ t R);
    ``P.apply(x)`` / ``P >> x`` maps points (..., 3). Construction validates (finite,
    (..., 3)) and broadcasts the two batch shapes.

    Examples
    --------
    >>> import numpy as np
    >>> from gavision import Rotor
    >>> P = Pose(Rotor.from_rotvec([0.0, 0.0, np.pi / 2]), [1.0, 0.0, 0.0])
    >>> np.round(P.apply([1.0, 0.0, 0.0]), 12) + 0.0
    array([1., 1., 0.])
    >>> np.round((P.inv() * P).apply([3.0, 4.0, 5.0]), 12) + 0.0
    array([3., 4., 5.])
    """

    rotor: Rotor
    translation: Array
    covariance: Array | None = field(default=None, kw_only=True)

    __array_ufunc__ = None

    def __post_init__(self) -> None:
        r, t = _pair(self.rotor, self.translation, "translation")
        object.__setattr__(self, "rotor", r)
        object.__setattr__(self, "translation", t)
        if self.covariance is not None:
            xp = namespace(t)
            c = as_float(self.covariance, "covariance") if not is_torch(t) else self.covariance
            c = xp.asarray(c, dtype=t.dtype) if not is_torch(t) else c.to(t.dtype)
            if c.ndim < 2 or tuple(c.shape[-2:]) != (6, 6):
                raise ShapeError(f"covariance: expected shape (..., 6, 6), got {tuple(c.shape)}")
            check_finite(c, "covariance")
            shape = tuple(t.shape[:-1])
            if tuple(c.shape[:-2]) != shape:
                try:
                    c = xp.broadcast_to(c, shape + (6, 6))
                except (ValueError, RuntimeError):
                    raise ShapeError(f"covariance: batch shape {tuple(c.shape[:-2])} does not match the "
                                     f"pose's {shape}") from None
            object.__setattr__(self, "covariance", c)

    # ---- structure ---------------------------------------------------------------
    @property
    def shape(self) -> tuple[int, ...]:
        """Batch shape (...)."""
        return self.rotor.shape

    def __len__(self) -> int:
        return len(self.rotor)

    def __getitem__(self, index: Any) -> Pose:
        cov = None if self.covariance is None else self.covariance[_index(index)]
        return Pose(self.rotor[index], self.translation[_index(index)], covariance=cov)

    def __repr__(self) -> str:
        return f"Pose(shape={self.shape},\n rotor={self.rotor.components!r},\n translation={self.translation!r})"

    # ---- factories ---------------------------------------------------------------
    @classmethod
    def identity(cls, num: int | None = None, *, shape: int | tuple[int, ...] | None = None,
                 like: Array | None = None) -> Pose:
        """Identity transform(s), batch () / (num,) / shape (as :meth:`Rotor.identity`)."""
        r = Rotor.identity(num, shape=shape, like=like)
        xp = namespace(r.components)
        return cls(r, xp.zeros_like(r.components[..., 1:]))

    @classmethod
    def from_matrix(cls, matrix: Array) -> Pose:
        """From homogeneous transforms (..., 4, 4) (last row [0, 0, 0, 1]) or (..., 3, 4)
        [M | t]; M goes through :meth:`Rotor.from_matrix` (projected onto SO(3))."""
        block, t = _affine(matrix, "matrix")
        return cls(Rotor.from_matrix(block), t)

    @classmethod
    def from_rvec_tvec(cls, rvec: Array, tvec: Array) -> Pose:
        """From OpenCV's rotation vector and translation ((..., 3) or (..., 3, 1)):
        x_cam = Rodrigues(rvec) X + tvec, i.e. a ``cam_from_world`` pose."""
        return cls(Rotor.from_rotvec(_vec3(rvec, "rvec")), _vec3(tvec, "tvec"))

    from_opencv = from_rvec_tvec

    @classmethod
    def from_pycolmap(cls, rigid: Any) -> Pose:
        """From a ``pycolmap.Rigid3d`` (quaternion xyzw, translation): the same map."""
        try:
            q = np.asarray(rigid.rotation.quat, dtype=float)
            t = np.asarray(rigid.translation, dtype=float)
        except AttributeError:
            raise DTypeError(
                f"rigid: expected a pycolmap.Rigid3d, got {type(rigid).__name__}"
            ) from None
        return cls(Rotor.from_quat(q), t)

    @classmethod
    def from_estimate(cls, est: Any) -> Pose:
        """The pose of an estimate with ``rotor`` and ``translation`` fields
        (:class:`~gavision.RigidEstimate`, :class:`~gavision.AbsolutePoseEstimate`), with
        its ``covariance`` when the estimate has one."""
        try:
            return cls(est.rotor, est.translation, covariance=getattr(est, "covariance", None))
        except AttributeError:
            raise DTypeError(
                f"est: expected a result with rotor and translation, got {type(est).__name__}"
            ) from None

    # ---- conversions -------------------------------------------------------------
    def as_matrix(self) -> Array:
        """Homogeneous matrices (..., 4, 4) [[M, t], [0, 1]] with M = ``rotor.as_matrix()``."""
        return _homogeneous(self.rotor.as_matrix(), self.translation)

    def as_rvec_tvec(self) -> tuple[Array, Array]:
        """OpenCV (rvec, tvec), each (..., 3) (``cv2`` also accepts (3,) arrays)."""
        return self.rotor.as_rotvec(), self.translation

    to_opencv = as_rvec_tvec

    def to_pycolmap(self) -> Any:
        """A ``pycolmap.Rigid3d`` (single poses only; pycolmap is imported here)."""
        import pycolmap

        if self.shape != ():
            raise ShapeError(f"self: to_pycolmap takes a single pose, got batch shape {self.shape}")
        q = np.asarray(_np(self.rotor.as_quat()), dtype=float)
        t = np.asarray(_np(self.translation), dtype=float)
        return pycolmap.Rigid3d(rotation=pycolmap.Rotation3d(q), translation=t)

    # ---- group operations --------------------------------------------------------
    def __mul__(self, other: Pose) -> Pose:
        """Composition (self * other applies other first), batch shapes broadcast."""
        if not isinstance(other, Pose):
            return NotImplemented
        tb = self.rotor.apply(other.translation)
        cov = None
        if self.covariance is not None or other.covariance is not None:
            xp = namespace(tb)
            RA = self.rotor.as_matrix()
            ZA = xp.zeros_like(RA)
            eye = xp.broadcast_to(xp.eye(3, dtype=RA.dtype), RA.shape)
            cov = 0
            if self.covariance is not None:
                JA = _blocks(xp, eye, ZA, -_skew(xp, tb), eye)
                cov = cov + JA @ self.covariance @ xp.matrix_transpose(JA)
            if other.covariance is not None:
                JB = _blocks(xp, RA, ZA, ZA, RA)
                cov = cov + JB @ other.covariance @ xp.matrix_transpose(JB)
        return Pose(self.rotor * other.rotor, tb + self.translation, covariance=cov)

    def inv(self) -> Pose:
        """The inverse x -> R~ (x - t) R (its covariance propagated, see the class)."""
        r = self.rotor.inv()
        cov = None
        if self.covariance is not None:
            xp = namespace(self.translation)
            Rt = r.as_matrix()
            J = _blocks(xp, -Rt, xp.zeros_like(Rt), -(Rt @ _skew(xp, self.translation)), -Rt)
            cov = J @ self.covariance @ xp.matrix_transpose(J)
        return Pose(r, -r.apply(self.translation), covariance=cov)

    def apply(self, points: Array, inverse: bool = False) -> Array:
        """R x R~ + t for points (..., 3) (or R~ (x - t) R if ``inverse``)."""
        x = _match_points(points, self.translation)
        if inverse:
            return self.rotor.apply(x - self.translation, inverse=True)
        return self.rotor.apply(x) + self.translation

    def __rshift__(self, points: Array) -> Array:
        return self.apply(points)

    @property
    def center(self) -> Array:
        """The origin's pre-image -R~ t R (for cam_from_world: the camera centre in world)."""
        return -self.rotor.apply(self.translation, inverse=True)


@dataclass(frozen=True, eq=False)
class Similarity:
    """A batch of similarity transforms x -> s R x R~ + t, batch shape (...).

    scale (...) > 0, finite; rotor and translation as in :class:`Pose`.
    Composition: (S2 S1) = (s2 s1, R2 R1, s2 R2 t1 R2~ + t2); inverse
    (1/s, R~, -R~ t R / s).

    Examples
    --------
    >>> import numpy as np
    >>> from gavision import Rotor
    >>> S = Similarity(2.0, Rotor.identity(), [0.0, 0.0, 1.0])
    >>> np.round(S.apply([1.0, 1.0, 1.0]), 12)
    array([2., 2., 3.])
    >>> np.round(S.inv().apply(S.apply([1.0, 1.0, 1.0])), 12)
    array([1., 1., 1.])
    """

    scale: Array
    rotor: Rotor
    translation: Array

    __array_ufunc__ = None

    def __post_init__(self) -> None:
        r, t = _pair(self.rotor, self.translation, "translation")
        s = as_float(self.scale, "scale", like=t if is_torch(t) else None)
        check_finite(s, "scale")
        xp = namespace(t)
        if not bool(xp.all(s > 0)):
            raise OptionError("scale: must be positive")
        shape = broadcast_batch(("scale", "translation"), tuple(s.shape), r.shape)
        if tuple(s.shape) != shape:
            s = xp.broadcast_to(s, shape)
        if r.shape != shape:
            r = Rotor._unit(xp.broadcast_to(r.components, shape + (4,)))
            t = xp.broadcast_to(t, shape + (3,))
        object.__setattr__(self, "scale", s)
        object.__setattr__(self, "rotor", r)
        object.__setattr__(self, "translation", t)

    @property
    def shape(self) -> tuple[int, ...]:
        return self.rotor.shape

    def __getitem__(self, index: Any) -> Similarity:
        return Similarity(self.scale[index], self.rotor[index], self.translation[_index(index)])

    def __repr__(self) -> str:
        return (f"Similarity(shape={self.shape},\n scale={self.scale!r},\n"
                f" rotor={self.rotor.components!r},\n translation={self.translation!r})")

    @classmethod
    def identity(cls, num: int | None = None, *, shape: int | tuple[int, ...] | None = None,
                 like: Array | None = None) -> Similarity:
        p = Pose.identity(num, shape=shape, like=like)
        xp = namespace(p.translation)
        return cls(xp.ones_like(p.translation[..., 0]), p.rotor, p.translation)

    @classmethod
    def from_pose(cls, pose: Pose, scale: Any = 1.0) -> Similarity:
        return cls(scale, pose.rotor, pose.translation)

    @classmethod
    def from_matrix(cls, matrix: Array) -> Similarity:
        """From (..., 4, 4) / (..., 3, 4) [sM | t]: s = det(sM)^(1/3) > 0, then M as
        :meth:`Rotor.from_matrix` (a non-positive determinant raises ``NotUnitError``)."""
        block, t = _affine(matrix, "matrix")
        xp = namespace(block)
        det = xp.linalg.det(block)
        s = xp.where(det > 0, xp.abs(det) ** (1.0 / 3.0), xp.ones_like(det))
        return cls(s, Rotor.from_matrix(block / s[..., None, None]), t)

    @classmethod
    def from_estimate(cls, est: Any) -> Similarity:
        """From an estimate with ``scale``, ``rotor`` and ``translation`` fields."""
        try:
            return cls(est.scale, est.rotor, est.translation)
        except AttributeError:
            raise DTypeError(
                f"est: expected a result with scale, rotor and translation, got {type(est).__name__}"
            ) from None

    def as_matrix(self) -> Array:
        """(..., 4, 4) [[s M, t], [0, 1]]."""
        return _homogeneous(self.scale[..., None, None] * self.rotor.as_matrix(), self.translation)

    @property
    def pose(self) -> Pose:
        """The rigid part (rotor, translation), scale dropped."""
        return Pose(self.rotor, self.translation)

    def __mul__(self, other: Any) -> Similarity:
        if isinstance(other, Pose):
            other = Similarity.from_pose(other)
        if not isinstance(other, Similarity):
            return NotImplemented
        t = self.scale[..., None] * self.rotor.apply(other.translation) + self.translation
        return Similarity(self.scale * other.scale, self.rotor * other.rotor, t)

    def inv(self) -> Similarity:
        r = self.rotor.inv()
        inv_s = 1.0 / self.scale
        return Similarity(inv_s, r, -inv_s[..., None] * r.apply(self.translation))

    def apply(self, points: Array, inverse: bool = False) -> Array:
        """s R x R~ + t for points (..., 3) (or the inverse map)."""
        x = _match_points(points, self.translation)
        if inverse:
            return self.rotor.apply(x - self.translation, inverse=True) / self.scale[..., None]
        return self.scale[..., None] * self.rotor.apply(x) + self.translation

    def __rshift__(self, points: Array) -> Array:
        return self.apply(points)


def _skew(xp: Any, v: Array) -> Array:
    """[v]x (..., 3, 3): [v]x w = v x w."""
    z = xp.zeros_like(v[..., 0])
    x, y, w = v[..., 0], v[..., 1], v[..., 2]
    return xp.stack([xp.stack([z, -w, y], axis=-1), xp.stack([w, z, -x], axis=-1),
                     xp.stack([-y, x, z], axis=-1)], axis=-2)


def _blocks(xp: Any, a: Array, b: Array, c: Array, d: Array) -> Array:
    """[[a, b], [c, d]] (..., 6, 6) from four (..., 3, 3) blocks."""
    return xp.concat([xp.concat([a, b], axis=-1), xp.concat([c, d], axis=-1)], axis=-2)


def _match_points(points: Any, like: Array) -> Array:
    x, _ = as_floats(("points", "translation"), _writable(points), _writable(like))
    if x.ndim < 1 or x.shape[-1] != 3:
        raise ShapeError(f"points: expected shape (..., 3), got {tuple(x.shape)}")
    if not bool(namespace(x).all(namespace(x).isfinite(x))):
        raise NonFiniteError("points: contains NaN or infinity")
    return x


def _np(x: Array) -> np.ndarray:
    return x.detach().cpu().numpy() if is_torch(x) else np.asarray(x)
