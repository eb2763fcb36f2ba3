"""Native (C++) evaluation of the rotor component kernels, behind the dispatch point.

Each function takes numpy component arrays of any batch shape (the rotor kernels'
conventions of :mod:`gavision.kernels.rotor`: rotors ``(..., 4) = (s, b23, b31, b12)``,
vectors ``(..., 3)``, matrices ``(..., 3, 3)``) and returns the same result as the
reference kernel (to rounding; ``tests/test_native_rotor.py``), or ``None`` when the call
is not one the native module takes (not numpy float32 / float64, mixed dtypes, batch
shapes that broadcast other than "equal or one of them a single element", native off):
the caller then runs the reference kernel. Values are not validated here (the public
layer has done that).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from .dispatch import native_for

Array = Any

__all__ = ["apply", "as_euler", "as_quat", "as_rotvec", "exp", "from_euler", "from_matrix",
           "from_quat", "log", "mul", "shepperd", "slerp", "to_matrix"]

_FLOATS = (np.dtype(np.float64), np.dtype(np.float32))


def _mod(*arrays: Array) -> Any:
    for x in arrays:
        if type(x) is not np.ndarray or x.dtype not in _FLOATS or x.ndim == 0:
            return None
    return native_for(*arrays)


def _rows(x: np.ndarray, tail: int) -> np.ndarray:
    """(..., *tail dims) -> contiguous (count, prod(tail))."""
    lead = x.shape[: x.ndim - tail]
    k = math.prod(x.shape[x.ndim - tail:])
    x = x if x.flags.c_contiguous else np.ascontiguousarray(x)
    return x.reshape((math.prod(lead), k))


def _batch2(a: np.ndarray, ta: int, b: np.ndarray, tb: int) -> tuple | None:
    """Common batch shape of two operands when it needs no copy (equal, or one is a single
    element), else None."""
    sa, sb = a.shape[: a.ndim - ta], b.shape[: b.ndim - tb]
    if sa == sb:
        return sa
    if math.prod(sa) == 1 and len(sa) <= len(sb):
        return sb
    if math.prod(sb) == 1 and len(sb) <= len(sa):
        return sa
    return None


def mul(a: Array, b: Array) -> Array | None:
    """Even products a b (..., 4)."""
    nat = _mod(a, b)
    batch = None if nat is None or a.dtype != b.dtype else _batch2(a, 1, b, 1)
    if batch is None:
        return None
    return nat.rotor_mul(_rows(a, 1), _rows(b, 1)).reshape(batch + (4,))


def apply(r: Array, v: Array, inverse: bool = False) -> Array | None:
    """R v R~ (R~ v R if inverse), (..., 3)."""
    nat = _mod(r, v)
    batch = None if nat is None or r.dtype != v.dtype else _batch2(r, 1, v, 1)
    if batch is None:
        return None
    return nat.rotor_apply(_rows(r, 1), _rows(v, 1), inverse).reshape(batch + (3,))


def to_matrix(r: Array) -> Array | None:
    """Rotation matrices (..., 3, 3) of (not necessarily unit) components."""
    nat = _mod(r)
    if nat is None:
        return None
    return nat.rotor_to_matrix(_rows(r, 1)).reshape(r.shape[:-1] + (3, 3))


def shepperd(m: Array) -> Array | None:
    """Shepperd's rotor (..., 4) of rotation matrices (..., 3, 3)."""
    nat = _mod(m)
    if nat is None:
        return None
    return nat.rotor_shepperd(_rows(m, 2).reshape(-1, 3, 3)).reshape(m.shape[:-2] + (4,))


def from_matrix(m: Array) -> tuple | None:
    """(rotors (..., 4), det (...)) with scipy's projection of non-orthogonal matrices."""
    nat = _mod(m)
    if nat is None:
        return None
    c, det = nat.rotor_from_matrix(_rows(m, 2).reshape(-1, 3, 3))
    return c.reshape(m.shape[:-2] + (4,)), det.reshape(m.shape[:-2])


def from_quat(q: Array, scalar_first: bool) -> tuple | None:
    nat = _mod(q)
    if nat is None:
        return None
    c, n2 = nat.rotor_from_quat(_rows(q, 1), scalar_first)
    return c.reshape(q.shape), n2.reshape(q.shape[:-1])


def as_quat(c: Array, canonical: bool, scalar_first: bool) -> Array | None:
    nat = _mod(c)
    if nat is None:
        return None
    return nat.rotor_as_quat(_rows(c, 1), canonical, scalar_first).reshape(c.shape)


def exp(v: Array, scale: float = 1.0) -> Array | None:
    """exp(I scale v) (..., 4); ``Rotor.from_rotvec`` is scale = -1/2."""
    nat = _mod(v)
    if nat is None:
        return None
    return nat.rotor_exp(_rows(v, 1), float(scale)).reshape(v.shape[:-1] + (4,))


def log(c: Array, scale: float = 1.0) -> Array | None:
    nat = _mod(c)
    if nat is None:
        return None
    return nat.rotor_log(_rows(c, 1), float(scale)).reshape(c.shape[:-1] + (3,))


def as_rotvec(c: Array, scale: float = -2.0) -> Array | None:
    nat = _mod(c)
    if nat is None:
        return None
    return nat.rotor_as_rotvec(_rows(c, 1), float(scale)).reshape(c.shape[:-1] + (3,))


def from_euler(a: Array, axes: list[int], intrinsic: bool, scale: float) -> Array | None:
    nat = _mod(a)
    if nat is None:
        return None
    return nat.rotor_from_euler(_rows(a, 1), list(axes), intrinsic, float(scale)).reshape(
        a.shape[:-1] + (4,))


def as_euler(c: Array, axes: list[int], intrinsic: bool, scale: float) -> tuple | None:
    """(angles (..., 3), not_locked (...) bool)."""
    nat = _mod(c)
    if nat is None:
        return None
    ang, ok = nat.rotor_as_euler(_rows(c, 1), list(axes), intrinsic, float(scale))
    return ang.reshape(c.shape[:-1] + (3,)), ok.reshape(c.shape[:-1]) > 0


def slerp(r0: Array, r1: Array, t: Array) -> Array | None:
    """R0 (R~0 R1)^t along the shortest arc, batches equal or single."""
    nat = _mod(r0, r1, t)
    if nat is None or not (r0.dtype == r1.dtype == t.dtype):
        return None
    shapes = [r0.shape[:-1], r1.shape[:-1], t.shape]
    big = max(shapes, key=math.prod)
    if any(s != big and math.prod(s) != 1 for s in shapes):
        return None
    tt = t if t.flags.c_contiguous else np.ascontiguousarray(t)
    return nat.rotor_slerp(_rows(r0, 1), _rows(r1, 1), tt.reshape(-1)).reshape(big + (4,))
