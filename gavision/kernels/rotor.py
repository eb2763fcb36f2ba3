"""Branch-free kernels on raw component arrays (array API, any backend).

Rotor / even-element components are ``(..., 4) = (s, b23, b31, b12)``, i.e.
psi = s + b23 e23 + b31 e31 + b12 e12 = s + I v with v = (b23, b31, b12)
(because I e1 = e23, I e2 = e31, I e3 = e12).  The Hamilton quaternion with
the same rotation matrix is q = (s, -b23, -b31, -b12) (docs/conventions.md).

These functions do no validation; the public layer validates once.

Implementation
--------------
Every formula is written once, as a *component kernel* ``_k_*``: a function of lists of
component arrays (e.g. a rotor is ``[s, b23, b31, b12]``, each of batch shape) using
only element-wise array-API operations and ``where``. The driver :func:`_ew` feeds them:

* torch: component views ``x[..., k]`` of the whole batch (one call; autograd works);
* numpy, one element: numpy scalars (a few hundred ns an operation instead of ~1 us
  for a one-element array), so single rotors cost microseconds;
* numpy, larger: blocks of ``_CHUNK`` rows transposed to contiguous component rows, so
  all temporaries stay in cache (2-4x faster than whole-array numpy at 10^6 elements).

The public functions below (``even_mul``, ``rotor_apply``, ...) and :mod:`gavision.rotor`
both run these kernels, so there is one implementation of each formula.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .._backend import is_torch, namespace
from . import rotor_native
from .tuning import ROTOR_CHUNK

Array = Any

_CHUNK = ROTOR_CHUNK


# ----------------------------------------------------------------------------- driver
def _prod(shape: tuple[int, ...]) -> int:
    n = 1
    for s in shape:
        n *= int(s)
    return n


class _ScalarNamespace:
    """numpy for kernels running on numpy *scalars* (the one-element fast path of
    :func:`_ew`): ``where``/``ones_like``/``zeros_like`` become Python selections
    (~50 ns instead of ~2 us on a scalar), every other name is numpy's."""

    @staticmethod
    def where(cond: Any, a: Any, b: Any) -> Any:
        return a if cond else b

    @staticmethod
    def ones_like(x: Any) -> Any:
        return type(x)(1)

    @staticmethod
    def zeros_like(x: Any) -> Any:
        return type(x)(0)

    def __getattr__(self, name: str) -> Any:
        return getattr(np, name)


_SCALAR_NS = _ScalarNamespace()


def _xp(*comps: Array) -> Any:
    """Namespace of kernel operands: numpy for numpy arrays, :class:`_ScalarNamespace`
    for numpy scalars, the array-API namespace otherwise (torch)."""
    x = comps[0]
    if type(x) is np.ndarray:
        return np
    if isinstance(x, np.generic) and all(isinstance(y, np.generic) for y in comps):
        return _SCALAR_NS
    for y in comps:
        if is_torch(y):
            return namespace(*comps)
    return np


def _assemble(xp: Any, comps: Any, batch: tuple[int, ...], tail: tuple[int, ...]) -> Array:
    if tail == ():
        return comps if tuple(comps.shape) == batch else xp.broadcast_to(comps, batch)
    comps = [c if tuple(c.shape) == batch else xp.broadcast_to(c, batch) for c in comps]
    out = xp.stack(comps, axis=-1)
    return out if len(tail) == 1 else xp.reshape(out, batch + tail)


def _ew(
    kernel: Any, arrays: tuple[Array, ...], tails: tuple[int, ...],
    out_tails: tuple[tuple[int, ...], ...],
) -> tuple[Array, ...]:
    """Run ``kernel(comps_0, comps_1, ...)`` over the broadcast batch of ``arrays``.

    ``tails[i]``: number of trailing component axes of ``arrays[i]`` (its components are
    the flattened trailing block). The kernel returns one entry per output: a list of
    component arrays (stacked to ``out_tails[j]``) or, for ``out_tails[j] == ()``, one
    array. Returns the tuple of outputs, batch shape leading, in the inputs' library.
    """
    a = arrays[0]
    if (type(a) is np.ndarray and a.ndim >= 2 and 2 * a.shape[-1] <= a.size <= 2048 * a.shape[-1]
            and all(t == 1 for t in tails)):
        # small numpy batch of equal shapes: strided component views, no bookkeeping
        batch = a.shape[:-1]
        if all(type(x) is np.ndarray and x.shape[:-1] == batch for x in arrays):
            res = kernel(*[[x[..., i] for i in range(x.shape[-1])] for x in arrays])
            outs = []
            for r, t in zip(res, out_tails):
                if t == ():
                    o = r if np.shape(r) == batch else np.broadcast_to(r, batch).copy()
                else:
                    try:
                        o = np.stack(r, axis=-1)
                    except ValueError:  # a broadcast or constant component
                        o = None
                    if o is None or o.shape[:-1] != batch:
                        o = np.stack([np.broadcast_to(np.asarray(x), batch) for x in r], axis=-1)
                    if len(t) > 1:
                        o = o.reshape(batch + t)
                outs.append(o)
            return tuple(outs)
    if len(arrays) == 1:  # the common case, without the generic bookkeeping
        t = tails[0]
        batch = tuple(a.shape[: a.ndim - t]) if t else tuple(a.shape)
        shapes = [batch]
        sizes = [_prod(tuple(a.shape[a.ndim - t:]))]
    else:
        shapes = [tuple(a.shape[: a.ndim - t]) for a, t in zip(arrays, tails)]
        batch = shapes[0] if all(s == shapes[0] for s in shapes) else tuple(np.broadcast_shapes(*shapes))
        sizes = [_prod(tuple(a.shape[a.ndim - t:])) for a, t in zip(arrays, tails)]
    for a in arrays:
        if type(a) is not np.ndarray:
            if any(is_torch(x) for x in arrays):
                return _ew_torch(kernel, arrays, shapes, sizes, batch, out_tails)
            break
    n = _prod(batch)
    flats = []
    for a, s, k in zip(arrays, shapes, sizes):
        if s == batch:
            flats.append(a.reshape((n, k)))
        elif _prod(s) == 1:
            flats.append(a.reshape((1, k)))
        else:
            flats.append(np.broadcast_to(a, batch + tuple(a.shape[len(s):])).reshape((n, k)))
    if n == 1:
        # numpy scalars: ~10x cheaper per operation than one-element arrays
        dt = np.result_type(*flats)
        res = kernel(*[list(f[0]) for f in flats])
        outs = []
        for r, t in zip(res, out_tails):
            o = np.asarray(r) if t == () else np.array(r)
            if o.dtype.kind == "O":  # pragma: no cover - a 0-d array among the scalars
                o = np.array([np.asarray(x) for x in r])
            if o.dtype.kind == "f" and o.dtype != dt:  # a Python float crept in
                o = o.astype(dt)
            outs.append(o.reshape(batch + t))
        return tuple(outs)
    if n <= _CHUNK:
        # up to ~2k rows strided component views beat a transposed copy
        if n <= 2048:
            res = kernel(*[[f[:, i] for i in range(f.shape[1])] for f in flats])
        else:
            res = kernel(*[list(f.T) if f.shape[0] == 1 else list(np.ascontiguousarray(f.T))
                           for f in flats])
        outs = []
        for r, t in zip(res, out_tails):
            if t == ():
                o = r if np.shape(r) == (n,) else np.broadcast_to(r, (n,)).copy()
            else:
                try:
                    o = np.stack(r, axis=-1)
                except ValueError:  # a broadcast or constant component
                    o = np.stack(_full(r, n), axis=-1)
                if o.shape != (n, len(r)):
                    o = np.stack(_full(r, n), axis=-1)
            outs.append(o if len(batch) == 1 and len(t) == 1 else o.reshape(batch + t))
        return tuple(outs)
    outs: list[np.ndarray] = []
    blocks: list[np.ndarray] = []
    for i in range(0, n, _CHUNK):
        j = min(i + _CHUNK, n)
        comps = []
        for f in flats:
            block = f[i:j] if f.shape[0] == n else f
            comps.append(list(np.ascontiguousarray(block.T)))
        res = kernel(*comps)
        if not outs:
            for r, t in zip(res, out_tails):
                dt = np.asarray(r).dtype if t == () else np.result_type(*r)
                outs.append(np.empty((n, _prod(t)) if t else (n,), dtype=dt))
                blocks.append(np.empty((_prod(t), _CHUNK), dtype=dt) if t else None)
        for o, r, t, blk in zip(outs, res, out_tails, blocks):
            if t == ():
                o[i:j] = r
            elif len(r) > 8:
                # many components: gather into a contiguous block, one transpose copy
                m = j - i
                for c, x in enumerate(r):
                    blk[c, :m] = x
                o[i:j] = blk[:, :m].T
            else:  # a few components: strided column writes are cheapest
                for c, x in enumerate(r):
                    o[i:j, c] = x
    return tuple(o.reshape(batch + t) for o, t in zip(outs, out_tails))


def _full(r: list[Array], m: int) -> list[Array]:
    """Kernel outputs as arrays of shape (m,) (a broadcast or constant one is expanded)."""
    if all(np.shape(x) == (m,) for x in r):
        return r
    return [np.broadcast_to(np.asarray(x), (m,)) for x in r]


def _ew_torch(
    kernel: Any, arrays: tuple[Array, ...], shapes: list[tuple[int, ...]], sizes: list[int],
    batch: tuple[int, ...], out_tails: tuple[tuple[int, ...], ...],
) -> tuple[Array, ...]:
    xp = namespace(*arrays)
    comps = []
    for a, s, k in zip(arrays, shapes, sizes):
        f = xp.reshape(a, s + (k,))
        comps.append([f[..., i] for i in range(k)])
    res = kernel(*comps)
    return tuple(_assemble(xp, r, batch, t) for r, t in zip(res, out_tails))


# ----------------------------------------------------------------------------- kernels
def _k_mul(a: list[Array], b: list[Array]) -> list[Array]:
    """Even product (w1 + I v1)(w2 + I v2) = (w1 w2 - v1.v2) + I (w1 v2 + w2 v1 - v1 x v2)."""
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return [
        w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
        w1 * x2 + w2 * x1 - (y1 * z2 - z1 * y2),
        w1 * y2 + w2 * y1 - (z1 * x2 - x1 * z2),
        w1 * z2 + w2 * z1 - (x1 * y2 - y1 * x2),
    ]


def _k_reverse(c: list[Array]) -> list[Array]:
    return [c[0], -c[1], -c[2], -c[3]]


def _k_cross(a: list[Array], b: list[Array]) -> list[Array]:
    a1, a2, a3 = a
    b1, b2, b3 = b
    return [a2 * b3 - a3 * b2, a3 * b1 - a1 * b3, a1 * b2 - a2 * b1]


def _k_apply(r: list[Array], v: list[Array], inverse: bool = False) -> list[Array]:
    """R v R~ = v + w t + u x t with u = -b (Hamilton vector part), t = 2 u x v."""
    w, b1, b2, b3 = r
    if inverse:
        b1, b2, b3 = -b1, -b2, -b3
    v1, v2, v3 = v
    t1 = 2.0 * (b3 * v2 - b2 * v3)
    t2 = 2.0 * (b1 * v3 - b3 * v1)
    t3 = 2.0 * (b2 * v1 - b1 * v2)
    return [
        v1 + w * t1 - (b2 * t3 - b3 * t2),
        v2 + w * t2 - (b3 * t1 - b1 * t3),
        v3 + w * t3 - (b1 * t2 - b2 * t1),
    ]


def _apply_numpy(r: np.ndarray, v: np.ndarray, inverse: bool = False) -> np.ndarray:
    """numpy R v R~ (R~ v R if ``inverse``) for r (..., 4), v (..., 3), broadcasting:
    :func:`_k_apply` evaluated on
    cache blocks of stacked components, bit-identical to it (same products, same order).

    The cross products run on (3, m) blocks via the cyclic extension x5 = (x1, x2, x3,
    x1, x2) (rows 1:4 and 2:5 are the two cyclic shifts), so each step is one numpy call
    on three rows instead of three calls; outputs are written once per block.
    """
    rs, vs = tuple(r.shape[:-1]), tuple(v.shape[:-1])
    batch = rs if rs == vs else tuple(np.broadcast_shapes(rs, vs))
    n = _prod(batch)
    dt = np.result_type(r.dtype, v.dtype, np.float32)

    def flat(a: np.ndarray, s: tuple[int, ...], k: int) -> np.ndarray:
        if s == batch:
            return a.reshape((n, k))
        if _prod(s) == 1:
            return a.reshape((1, k))
        return np.broadcast_to(a, batch + (k,)).reshape((n, k))

    rf, vf = flat(r, rs, 4), flat(v, vs, 3)
    out = np.empty((n, 3), dtype=dt)
    c = min(_CHUNK, max(n, 1))
    b5 = np.empty((5, c if rf.shape[0] == n else 1), dtype=dt)
    v5 = np.empty((5, c if vf.shape[0] == n else 1), dtype=dt)
    t5 = np.empty((5, c), dtype=dt)
    o = np.empty((3, c), dtype=dt)
    tmp = np.empty((3, c), dtype=dt)
    tmp2 = np.empty((3, c), dtype=dt)
    for i in range(0, n, _CHUNK):
        j = min(i + _CHUNK, n)
        m = j - i
        rb = rf[i:j] if rf.shape[0] == n else rf
        vb = vf[i:j] if vf.shape[0] == n else vf
        mr, mv = rb.shape[0], vb.shape[0]
        bb, vv = b5[:, :mr], v5[:, :mv]
        if inverse:
            np.negative(rb[:, 1:4].T, out=bb[0:3])
        else:
            bb[0:3] = rb[:, 1:4].T
        bb[3:5] = bb[0:2]
        w = np.ascontiguousarray(rb[:, 0])
        vv[0:3] = vb.T
        vv[3:5] = vv[0:2]
        t, oo, p, q = t5[:, :m], o[:, :m], tmp[:, :m], tmp2[:, :m]
        t3 = t[0:3]
        np.multiply(vv[1:4], bb[2:5], out=t3)  # t = 2 (v x b) = 2 u x v, u = -b
        np.multiply(vv[2:5], bb[1:4], out=p)
        t3 -= p
        t3 += t3
        t[3:5] = t[0:2]
        np.multiply(w, t3, out=oo)  # v + w t - b x t
        oo += vv[0:3]
        np.multiply(bb[1:4], t[2:5], out=p)
        np.multiply(bb[2:5], t[1:4], out=q)
        p -= q
        oo -= p
        out[i:j] = oo.T
    return out.reshape(batch + (3,))


def _k_matrix(r: list[Array], normalise: bool = True) -> list[Array]:
    """Rotation matrix (row-major 9 entries) of rotor components.

    The Hamilton formula with q = (w, -b); the signs of the vector part are folded in
    (xy = b1 b2, wx = -w b1, ...). ``normalise``: divide by |r|^2 (the rotation of any
    non-zero even element); otherwise the matrix of v -> v + 2w (u x v) + 2 u x (u x v),
    which is the sandwich for unit r (what :func:`rotor_apply` evaluates).
    """
    w, b1, b2, b3 = r
    if normalise:
        sc = 2.0 / (w * w + b1 * b1 + b2 * b2 + b3 * b3)
        x, y, z = b1 * sc, b2 * sc, b3 * sc
    else:
        x, y, z = b1 * 2.0, b2 * 2.0, b3 * 2.0
    xx, yy, zz = b1 * x, b2 * y, b3 * z
    xy, xz, yz = b1 * y, b1 * z, b2 * z
    wx, wy, wz = w * x, w * y, w * z
    return [
        1.0 - (yy + zz), xy + wz, xz - wy,
        xy - wz, 1.0 - (xx + zz), yz + wx,
        xz + wy, yz - wx, 1.0 - (xx + yy),
    ]


# Rotation matrix by one BLAS product per block: with a = r / |r| the entries are linear
# in the ten products P = (ww, b1b1, b2b2, b3b3, b1b2, b1b3, b2b3, wb1, wb2, wb3) (the
# homogeneous form of :func:`_k_matrix`, e.g. m00 = ww + b1b1 - b2b2 - b3b3 = 1 - 2(b2b2
# + b3b3)); (m, 10) @ (10, 9) writes each output row once, contiguously, which is what
# dominates at large batches (9 strided component writes cost more than the arithmetic).
_MATRIX_W = np.zeros((10, 9))
_MATRIX_W[[0, 1], 0] = _MATRIX_W[[0, 2], 4] = _MATRIX_W[[0, 3], 8] = 1.0
_MATRIX_W[[2, 3], 0] = _MATRIX_W[[1, 3], 4] = _MATRIX_W[[1, 2], 8] = -1.0
_MATRIX_W[[4, 9], 1] = _MATRIX_W[[5, 8], 6] = _MATRIX_W[[6, 7], 5] = 2.0
_MATRIX_W[5, 2] = _MATRIX_W[4, 3] = _MATRIX_W[6, 7] = 2.0
_MATRIX_W[8, 2] = _MATRIX_W[9, 3] = _MATRIX_W[7, 7] = -2.0


def _matrix_numpy(c: np.ndarray) -> np.ndarray:
    """numpy (..., 4) -> (..., 3, 3): the rotation of r / |r| (as :func:`_k_matrix`)."""
    f = c.reshape(-1, 4)
    n = f.shape[0]
    dt = np.result_type(c.dtype, np.float32)
    out = np.empty((n, 9), dtype=dt)
    w = _MATRIX_W.astype(dt, copy=False)
    p_all = np.empty((10, min(_CHUNK, n)), dtype=dt)
    for i in range(0, n, _CHUNK):
        j = min(i + _CHUNK, n)
        a = np.array(f[i:j].T, dtype=dt, order="C")
        s = np.einsum("ij,ij->j", a, a)
        np.divide(1.0, s, out=s)
        np.sqrt(s, out=s)
        a *= s
        p = p_all[:, : j - i]
        np.multiply(a, a, out=p[0:4])
        np.multiply(a[1], a[2:4], out=p[4:6])
        np.multiply(a[2], a[3], out=p[6])
        np.multiply(a[0], a[1:4], out=p[7:10])
        np.matmul(p.T, w, out=out[i:j])
    return out.reshape(tuple(c.shape[:-1]) + (3, 3))


def _k_shepperd(m: list[Array]) -> list[Array]:
    """Shepperd's rotation matrix (row-major 9 entries) -> unit rotor, branch-free.

    The four candidates 4 q_k q (Hamilton w, x, y, z) are formed and the one with the
    largest |q_k| is kept (first one on ties, like argmax) by ``where``, normalised, and
    the scalar part made >= 0. Returns rotor components (w, -x, -y, -z).
    """
    xp = _xp(*m)
    m00, m01, m02, m10, m11, m12, m20, m21, m22 = m
    tr = m00 + m11 + m22
    cands = [
        [1.0 + tr, m21 - m12, m02 - m20, m10 - m01],
        [m21 - m12, 1.0 + m00 - m11 - m22, m01 + m10, m02 + m20],
        [m02 - m20, m01 + m10, 1.0 - m00 + m11 - m22, m12 + m21],
        [m10 - m01, m02 + m20, m12 + m21, 1.0 - m00 - m11 + m22],
    ]
    diag = [cands[k][k] for k in range(4)]
    q = cands[0]
    best = diag[0]
    for k in (1, 2, 3):
        take = diag[k] > best
        best = xp.where(take, diag[k], best)
        q = [xp.where(take, a, b) for a, b in zip(cands[k], q)]
    w, x, y, z = q
    f = 1.0 / xp.sqrt(w * w + x * x + y * y + z * z)
    f = xp.where(w < 0, -f, f)
    return [w * f, -x * f, -y * f, -z * f]


def _k_normalize(c: list[Array]) -> list[Array]:
    xp = _xp(*c)
    f = 1.0 / xp.sqrt(sum(x * x for x in c[1:]) + c[0] * c[0])
    return [x * f for x in c]


# ----------------------------------------------------------------------------- public
def split4(r: Array) -> tuple[Array, Array, Array, Array]:
    """The four components r[..., k] of (..., 4) components (views)."""
    return r[..., 0], r[..., 1], r[..., 2], r[..., 3]


def _tiny_float64(*arrays: Array) -> bool:
    """numpy float64 operands with one element each: evaluate a division-free kernel on
    Python floats (tens of ns an operation; results identical to float64 numpy)."""
    for x in arrays:
        if type(x) is not np.ndarray or x.dtype != np.float64 or x.ndim == 0 or x.size != x.shape[-1]:
            return False
    return True


def _tiny_out(vals: list[float], *arrays: np.ndarray) -> np.ndarray:
    shape = np.broadcast_shapes(*(x.shape[:-1] for x in arrays)) if len(arrays) > 1 else arrays[0].shape[:-1]
    return np.array(vals).reshape(tuple(shape) + (len(vals),))


def even_mul(a: Array, b: Array) -> Array:
    """Geometric product of two even elements (s + I v), (..., 4) each, broadcasting.

    (w1 + I v1)(w2 + I v2) = (w1 w2 - v1.v2) + I (w1 v2 + w2 v1 - v1 x v2).
    """
    if type(a) is np.ndarray and type(b) is np.ndarray:
        out = rotor_native.mul(a, b)
        if out is not None:
            return out
        if a.size == 4 and b.size == 4 and a.dtype == b.dtype == np.float64:
            return _tiny_out(_k_mul(a.reshape(4).tolist(), b.reshape(4).tolist()), a, b)
        if a.size <= 8192 and b.size <= 8192:  # small: the kernel on (broadcasting) views
            return np.stack(_k_mul(split4(a), split4(b)), axis=-1)
    return _ew(_k_mul2, (a, b), (1, 1), ((4,),))[0]


def _k_mul2(a: list[Array], b: list[Array]) -> tuple[list[Array]]:
    return (_k_mul(a, b),)


def _flip_tail(a: np.ndarray, first: int) -> np.ndarray:
    """numpy: (..., k) with components ``first:`` negated, the rest copied (one pass each
    over cache-sized blocks)."""
    if a.size <= 4096:
        out = np.negative(a)
        out[..., :first] = a[..., :first]
        return out
    out = np.empty(a.shape, dtype=a.dtype)
    f = a.reshape(-1, a.shape[-1])
    o = out.reshape(f.shape)
    step = 32768
    for i in range(0, f.shape[0], step):
        np.negative(f[i:i + step], out=o[i:i + step])
        o[i:i + step, :first] = f[i:i + step, :first]
    return out


def even_reverse(a: Array) -> Array:
    """Reverse of an even element: s + I v -> s - I v (..., 4)."""
    if type(a) is np.ndarray and a.shape[-1] == 4:
        return _flip_tail(a, 1)
    xp = namespace(a)
    return xp.concat([a[..., :1], -a[..., 1:]], axis=-1)


def rotor_from_quat_wxyz(q: Array) -> Array:
    """Hamilton (w, x, y, z) -> rotor components (w, -x, -y, -z)."""
    return even_reverse(q)


def rotor_to_quat_wxyz(r: Array) -> Array:
    """Rotor components (s, b23, b31, b12) -> Hamilton (w, x, y, z) = (s, -b)."""
    return even_reverse(r)


def _k_apply2(r: list[Array], v: list[Array]) -> tuple[list[Array]]:
    return (_k_apply(r, v),)


def rotor_apply(r: Array, v: Array) -> Array:
    """Sandwich R v R~ for unit rotors, vectorised; r (..., 4), v (..., 3) broadcasting.

    With q = (w, u) = (s, -b) the Hamilton quaternion, R v R~ = v + 2w (u x v)
    + 2 u x (u x v). numpy, one rotor applied to several vectors: evaluated as
    v @ M^T with M the matrix of that same formula (one BLAS product instead of a
    per-vector kernel; rounding differs from the kernel's by a few ulp); otherwise
    bit-identical to the torch evaluation.
    """
    return _apply(r, v)


def _apply(r: Array, v: Array, inverse: bool = False) -> Array:
    """:func:`rotor_apply`, or R~ v R for ``inverse`` (the driver behind ``Rotor.apply``)."""
    if type(r) is np.ndarray and type(v) is np.ndarray and r.ndim >= 1 and v.ndim >= 1:
        out = rotor_native.apply(r, v, inverse)
        if out is not None:
            return out
        rs, vs = r.shape[:-1], v.shape[:-1]
        nr, nv = _prod(rs), _prod(vs)
        if nr == 1 and nv > 1 and len(rs) <= len(vs):
            rr = r.reshape(4)
            if inverse:
                rr = rr * np.array([1.0, -1.0, -1.0, -1.0], dtype=rr.dtype)
            m = _ew(_k_matrix_raw, (rr,), (1,), ((3, 3),))[0]
            out = v.reshape(-1, 3) @ m.T
            return out.reshape(tuple(np.broadcast_shapes(rs, vs)) + (3,))
        if max(nr, nv) > 1:
            return _apply_numpy(r, v, inverse)
        if _tiny_float64(r, v) and r.shape[-1] == 4 and v.shape[-1] == 3:
            rr = r.reshape(4).tolist()
            if inverse:
                rr = [rr[0], -rr[1], -rr[2], -rr[3]]
            return _tiny_out(_k_apply(rr, v.reshape(3).tolist()), r, v)
    if inverse:
        return _ew(_k_apply_inv, (r, v), (1, 1), ((3,),))[0]
    return _ew(_k_apply2, (r, v), (1, 1), ((3,),))[0]


def _k_apply_inv(r: list[Array], v: list[Array]) -> tuple[list[Array]]:
    return (_k_apply(r, v, inverse=True),)


def _k_matrix_raw(r: list[Array]) -> tuple[list[Array]]:
    return (_k_matrix(r, normalise=False),)


def _k_cross2(a: list[Array], b: list[Array]) -> tuple[list[Array]]:
    return (_k_cross(a, b),)


def cross(a: Array, b: Array) -> Array:
    """Cross product of (..., 3) vectors, broadcasting."""
    if _tiny_float64(a, b) and a.shape[-1] == b.shape[-1] == 3:
        return _tiny_out(_k_cross(a.reshape(3).tolist(), b.reshape(3).tolist()), a, b)
    if (type(a) is np.ndarray and type(b) is np.ndarray and a.shape == b.shape
            and a.size <= 3 * _CHUNK):
        # small: three strided columns and one output write beat the block driver
        a1, a2, a3 = a[..., 0], a[..., 1], a[..., 2]
        b1, b2, b3 = b[..., 0], b[..., 1], b[..., 2]
        out = np.empty(a.shape, dtype=np.result_type(a, b))
        np.multiply(a2, b3, out=out[..., 0])
        out[..., 0] -= a3 * b2
        np.multiply(a3, b1, out=out[..., 1])
        out[..., 1] -= a1 * b3
        np.multiply(a1, b2, out=out[..., 2])
        out[..., 2] -= a2 * b1
        return out
    return _ew(_k_cross2, (a, b), (1, 1), ((3,),))[0]


def _k_matrix2(r: list[Array]) -> tuple[list[Array]]:
    return (_k_matrix(r),)


def rotor_to_matrix(r: Array) -> Array:
    """Rotation matrix (..., 3, 3) of (not necessarily unit) rotor components (..., 4).

    Divides by |r|^2, so any non-zero even element gives its rotation.
    """
    if type(r) is np.ndarray:
        out = rotor_native.to_matrix(r)
        if out is not None:
            return out
    if type(r) is np.ndarray and r.ndim >= 1 and r.size > 4:
        return _matrix_numpy(r)
    return _ew(_k_matrix2, (r,), (1,), ((3, 3),))[0]


def _k_shepperd2(m: list[Array]) -> tuple[list[Array]]:
    return (_k_shepperd(m),)


def matrix_to_rotor(m: Array) -> Array:
    """Rotor (..., 4) of a rotation matrix (..., 3, 3), Shepperd's branch-free form.

    All four candidate (unnormalised) quaternions are formed and the one with
    the largest norm is kept (selection by ``where``), then normalised. The
    sign is made canonical (scalar >= 0).
    """
    if type(m) is np.ndarray:
        out = rotor_native.shepperd(m)
        if out is not None:
            return out
    return _ew(_k_shepperd2, (m,), (2,), ((4,),))[0]


def _k_normalize2(c: list[Array]) -> tuple[list[Array]]:
    return (_k_normalize(c),)


def normalize(r: Array) -> Array:
    """r / |r| along the last axis (..., k)."""
    if type(r) is np.ndarray and r.ndim >= 1 and r.shape[-1] == 4 and r.size > 4 * 2048:
        return _ew(_k_normalize2, (r,), (1,), ((4,),))[0]
    xp = namespace(r)
    return r / xp.linalg.vector_norm(r, axis=-1, keepdims=True)
