"""Weighted moments and the least-squares rotor from them (QCP): reference kernels.

Problem. Given points a_i (source frame) and b_i (target frame), weights w_i >= 0,
the weighted moments are the cross-covariance H = sum_i w_i a_i b_i^T (centred for rigid
problems), G_a = sum w |a|^2, G_b = sum w |b|^2, the centroids and sum w; the rotor
maximising sum w b . (R a R~) is the largest eigenvector of Horn's K(H).

* **Least squares** (any N). b psi - psi a = 0 is linear in psi; its
  weighted least-squares solution is the largest eigenvector of Horn's 4x4
  matrix K(H) built from the cross-covariance H = sum_i w_i a_i b_i^T
  (Horn 1987; identical to Kabsch with the reflection fix). It is found by
  QCP (Theobald 2005; Liu, Agrafiotis and Theobald 2010): Newton's method on
  the characteristic polynomial  lambda^4 + c2 lambda^2 + c1 lambda + c0
  (c2 = -2 |H|_F^2, c1 = -8 det H, c0 = det K = 2 tr(M^2) - (tr M)^2 with
  M = H^T H), started above the largest root (where P/P' never overshoots
  and shrinks every step; each step is clipped to [0, previous step], so
  rounding noise near the root cannot push lambda up or far past it), then the eigenvector as the row of
  adj(K - lambda I) with the largest diagonal entry (adj = c v v^T at the
  root, so that row is the largest; any single row can vanish). H is divided
  by sqrt(G_a G_b) >= lambda_1 first, so float32 data neither overflow nor
  underflow, and float32 input runs this O(batch) stage in float64
  (measured: 5e-6 rad worst error on coplanar float32 problems without it,
  5e-7 with). The whole stage is element-wise on the entries of H (one (P,)
  array each, ~280 operations), so one problem on numpy runs the very same
  code on Python floats.

Conditioning is the eigengap lambda_1 - lambda_2 of K, normalised as
``0.75 (lambda_1 - lambda_2) / sqrt(G_a G_b)`` with G_a = sum w |a|^2,
G_b = sum w |b|^2 (centred for rigid problems): 1 for a noise-free isotropic
cloud, 3/4 at most for a noise-free planar one, 0 when the rotor is not unique
(collinear points, a point reflection of an isotropic cloud). The gap comes
from the deflated characteristic polynomial (no SVD): with e1 = 4 lambda_1,
e2 = P''(lambda_1)/2 and e3 = P'(lambda_1), the gaps g_j = lambda_1 - lambda_j
are the roots of g^3 - e1 g^2 + e2 g - e3 (all real, >= 0), and the smallest
is taken from the trigonometric form. At an exact degeneracy lambda_1 is a
double root, so the computed gap is ~sqrt(eps) rather than 0; the threshold
:func:`degenerate_tolerance` accounts for that. Degenerate problems (and only
they) take their rotor from ``eigh`` of K (one member of the optimal family).

Rotor components are (s, b23, b31, b12); the Hamilton quaternion of the rotor is
(s, -b23, -b31, -b12) (docs/conventions.md). No validation here: the entry points
validate once (:mod:`gavision.validation`). The tuning thresholds are in
:mod:`gavision.kernels.tuning`.
"""

from __future__ import annotations

import math
from typing import Any

import array_api_compat
import numpy as np

from .._backend import eps, is_torch, namespace
from ..errors import OptionError
from . import rotor as K
from .tuning import (
    EIGH_BELOW_NUMPY,
    EIGH_BELOW_TORCH,
    MOMENT_CANCEL,
    MOMENT_MASK_BELOW,
    MOMENT_ONE_GEMM_BELOW,
    QCP_MAX_NEWTON,
    RIGID_BLOCK,
)

Array = Any

__all__ = [
    "Moments",
    "degenerate_tolerance",
    "fast_namespace",
    "horn_matrix",
    "moment_entries",
    "qcp_entries",
    "rotor_from_covariance",
    "rotor_from_covariance_eigh",
    "use_eigh",
    "weighted_moments",
]

# Points per block when accumulating moments over long point sets: the shifted
# block stays in cache, so the points are read from memory once, not once per
# temporary.
_BLOCK = RIGID_BLOCK
_MAX_NEWTON = QCP_MAX_NEWTON


def degenerate_tolerance(x: Array) -> float:
    """Normalised eigengap below which a problem is reported DEGENERATE.

    An exact degeneracy makes lambda_1 a double root, which Newton resolves to
    ~sqrt(eps) only, so the computed gap of exactly collinear data is
    ~sqrt(eps) in float64 (~20 eps in float32); the threshold is
    10 sqrt(eps): 1.5e-7 in float64, 3.5e-3 in float32 (where a smaller gap
    leaves the rotor with fewer than ~4 correct digits anyway).
    """
    return 10.0 * math.sqrt(eps(x))


def fast_namespace(*arrays: Array) -> Any:
    """``numpy`` itself for numpy inputs (NumPy >= 2 implements the array API
    functions used here, without the compatibility wrappers' per-call cost),
    the array-API-compat namespace otherwise."""
    if all(type(x) is np.ndarray for x in arrays):
        return np
    return namespace(*arrays)


def _stop_gradient(x: Array) -> Array:
    return x.detach() if is_torch(x) else x


def _device(x: Array) -> Any:
    return array_api_compat.device(x)



# --------------------------------------------------------------------------
# moments
# --------------------------------------------------------------------------
# A problem takes the shifted (second-pass) route when sum w |a|^2 exceeds this
# many times the centred sum w |a - abar|^2 (or the same for b): the raw
# moments would then lose more than log10(_CANCEL) ~ 1.8 digits. Below it the
# centred raw moments carry an error ~ sqrt(kappa_a kappa_b) eps |H| <= 64 eps |H|.
# float32 has no digits to spare (64 eps is 4e-6): it always takes two passes
# (:func:`_float32_moments`).
_CANCEL = MOMENT_CANCEL


def weighted_moments(
    a: Array, b: Array, w: Array | None, *, center: bool
) -> tuple[Array, Array, Array, Array, Array, Array]:
    """Weighted cross-covariance and norms of paired point sets.

    Args:
        a, b: (..., N, 3) broadcast-compatible point sets (validated).
        w: (..., N) non-negative weights, or None (all ones).
        center: subtract the weighted means (rigid / similarity).

    Returns:
        (H (..., 3, 3) = sum w (a - abar)(b - bbar)^T, abar (..., 3),
        bbar (..., 3), W (...) = sum w, G_a (...) = sum w |a - abar|^2,
        G_b (...)). Without centring the means are zero and nothing is
        subtracted.

    One pass over the points forms the raw moments sum w a b^T, sum w a,
    sum w b, sum w |a|^2 and sum w |b|^2 (a batched matrix product, a product
    of the flattened points with a 0/1 matrix for the sums, a batched dot
    product: all BLAS; blocks of 2^14 points keep long point sets in cache),
    then centres them: H = sum w a b^T - (sum w a)(sum w b)^T / W. That is
    exact algebra but loses a factor kappa = sum w |a|^2 / sum w |a - abar|^2
    of eps, so the problems with kappa > 64 on either side (offsets beyond ~8
    times the spread) are redone on the shifted data a - abar, b - bbar, the
    residual means correcting H, G and the means (two-pass shifted-data
    algorithm, Chan, Golub and LeVeque 1983): offsets of any size then cancel
    before the products. Only those problems are read a second time. float32
    data always take the classic two passes (the weighted means, then the
    moments of the shifted data).
    """
    # Non-finite input is reported by the caller from the (finite or not) sums;
    # numpy must not warn on the way (inf - inf while centring).
    with np.errstate(invalid="ignore", over="ignore", divide="ignore"):
        return _weighted_moments(a, b, w, center)


_MASKS: dict = {}


def _sum_mask(xp: Any, n: int, like: Array) -> Array:
    """Summing matrix of n flattened points: (3n, 3) 0/1 for short point sets
    (one GEMM over the batch), a (n,) vector of ones for long ones (a GEMV on
    the unflattened points; the mask would outweigh the data)."""
    key = (n, like.dtype) if xp is np else (id(xp), n, like.dtype, str(_device(like)))
    m = _MASKS.get(key)
    if m is None:
        if len(_MASKS) > 16:
            _MASKS.clear()
        v = np.tile(np.eye(3), (n, 1)) if n <= _MASK_BELOW else np.ones(n)
        m = xp.asarray(v, dtype=like.dtype, device=_device(like))
        _MASKS[key] = m
    return m


_MASK_BELOW = MOMENT_MASK_BELOW
_ONE_GEMM_BELOW = MOMENT_ONE_GEMM_BELOW  # points: one problem up to this size takes the 7x7 product


def _flat(x: Array) -> Array:
    return x.reshape(tuple(x.shape[:-2]) + (3 * x.shape[-2],))


def _dot(xp: Any, x: Array, y: Array) -> Array:
    if x.ndim == 1 and xp is np:
        return np.vdot(x, y)
    return xp.matmul(x[..., None, :], y[..., :, None])[..., 0, 0]


def _raw_block(xp: Any, a: Array, b: Array, w: Array | None, whole: bool = False) -> list:
    """[G, sum w a, sum w b, sum w |a|^2, sum w |b|^2] of one block of points
    (leading axes broadcast), with G = sum w a b^T (..., 3, 3) or, for an even
    number of points, its two-point form (..., 6, 6) (pairs of points as rows
    of 6: a better GEMM shape, ~30% faster; H = G[:3, :3] + G[3:, 3:], see
    :func:`_fold`). BLAS products on the (flattened) points: one read of the
    data (numpy is slow on a length-3 last axis)."""
    n = a.shape[-2]
    if (whole and xp is np and a.ndim == 2 and b.ndim == 2 and (w is None or w.ndim == 1)
            and n <= _ONE_GEMM_BELOW):
        # one short problem: all moments from one 7x7 product of [a, b, 1]
        # (fewer numpy calls; ~1 us each dominates here)
        c = np.concatenate((a, b, np.ones((n, 1))), axis=1)
        return [(c if w is None else c * w[:, None]).T @ c, None, None, None, None]
    mask = _sum_mask(xp, n, a)
    a2, b2 = _flat(a), _flat(b)
    if w is None:
        wa, wa2, wb, wb2 = a, a2, b, b2
    else:
        wa = a * w[..., None]
        wb = b * w[..., None]
        wa2, wb2 = _flat(wa), _flat(wb)
    if n % 2 == 0:
        lead = tuple(wa.shape[:-2])
        g = xp.matmul(wa.reshape(lead + (n // 2, 6)).mT,
                      b.reshape(tuple(b.shape[:-2]) + (n // 2, 6)))
    else:
        g = xp.matmul(wa.mT, b)
    if n <= _MASK_BELOW:
        sa, sb = xp.matmul(wa2, mask), xp.matmul(wb2, mask)
    else:
        sa, sb = xp.matmul(mask, wa), xp.matmul(mask, wb)
    return [g, sa, sb, _dot(xp, wa2, a2), _dot(xp, wb2, b2)]


def _fold(g: Array) -> Array:
    """H (..., 3, 3) from the two-point form (..., 6, 6) (identity on H)."""
    return g if g.shape[-1] == 3 else g[..., :3, :3] + g[..., 3:, 3:]


def _raw_moments(xp: Any, a: Array, b: Array, w: Array | None,
                 pa: Array | None = None, pb: Array | None = None) -> list:
    """Raw moments summed over blocks of 2^14 points (of a - pa, b - pb when
    pivots are given: the shifted copies are made a block at a time)."""
    n = a.shape[-2]
    acc = None
    for lo in range(0, n, _BLOCK):
        hi = min(lo + _BLOCK, n)
        full = hi - lo == n
        ab, bb = (a, b) if full else (a[..., lo:hi, :], b[..., lo:hi, :])
        wb = w if w is None or full else w[..., lo:hi]
        if pa is not None:
            ab = ab - pa[..., None, :]
            bb = bb - pb[..., None, :]
        part = _raw_block(xp, ab, bb, wb, full)
        if acc is not None and acc[0].shape[-1] != part[0].shape[-1]:
            acc[0], part[0] = _fold(acc[0]), _fold(part[0])
        acc = part if acc is None else [x + y for x, y in zip(acc, part)]
    return acc


def _columns(xp: Any, x: Array, size: int) -> list:
    """The trailing entries of x (size, k) as k contiguous (size,) arrays (one
    transposed copy): element-wise work on them runs at full speed, where numpy
    is slow on short trailing axes."""
    cols = xp.permute_dims(xp.reshape(x, (size, -1)), (1, 0))
    cols = cols.contiguous() if is_torch(cols) else np.ascontiguousarray(cols)
    return [cols[i] for i in range(cols.shape[0])]


def _raw_columns(xp: Any, raw: list, batch: tuple, scalar: bool) -> tuple[list, Any, Any]:
    """Raw moments as 15 entries (H row-major, sum w a, sum w b) + the two sums
    of squares: Python floats for one numpy problem, (P,) arrays otherwise."""
    g = raw[0]
    k = g.shape[-1]
    if k == 7:  # [a, b, 1]^T W [a, b, 1] of one short problem
        e = g.ravel().tolist()
        return ([e[7 * i + 3 + j] for i in range(3) for j in range(3)]
                + [e[7 * i + 6] for i in range(3)] + [e[7 * i + 27] for i in range(3)],
                e[0] + e[8] + e[16], e[24] + e[32] + e[40])
    if scalar:
        e = g.ravel().tolist()
        if k == 6:
            e = [e[6 * i + j] + e[6 * i + j + 21] for i in range(3) for j in range(3)]
        return e + raw[1].tolist() + raw[2].tolist(), float(raw[3]), float(raw[4])
    size = math.prod(batch)
    # strided (P,) views: the first operation on each (the fold or the centring)
    # writes it contiguous, so no transposed copy is needed
    g, sa, sb = (xp.reshape(xp.broadcast_to(x, batch + tail), (size,) + tail)
                 for x, tail in zip(raw[:3], ((k, k), (3,), (3,))))
    if k == 6:
        c = [g[:, i, j] + g[:, i + 3, j + 3] for i in range(3) for j in range(3)]
    else:
        c = [g[:, i, j] for i in range(3) for j in range(3)]
    c += [sa[:, i] for i in range(3)] + [sb[:, i] for i in range(3)]
    sq = [xp.reshape(xp.broadcast_to(x, batch), (size,)) for x in raw[3:]]
    return c, sq[0], sq[1]


def _centre(o: Any, c: list, sqa: Any, sqb: Any, wsum: Any) -> tuple:
    """Centred moments from raw ones (entries): H - sa sb^T / W, G - |s|^2 / W,
    means s / W."""
    pos = wsum > 0
    inv = o.where(pos, 1.0 / o.where(pos, wsum, 1.0), 0.0)
    sa, sb = c[9:12], c[12:15]
    ma = [x * inv for x in sa]
    mb = [x * inv for x in sb]
    h = [c[3 * i + j] - ma[i] * sb[j] for i in range(3) for j in range(3)]
    ga = sqa - (ma[0] * sa[0] + ma[1] * sa[1] + ma[2] * sa[2])
    gb = sqb - (mb[0] * sb[0] + mb[1] * sb[1] + mb[2] * sb[2])
    return h, ma, mb, ga, gb


def _scatter(xp: Any, base: Array, idx: Array, values: Array) -> Array:
    """base with rows idx (along axis 0) replaced by values, out of place."""
    if is_torch(base):
        return base.index_put((idx,), values)
    out = xp.asarray(base, copy=True)
    out[idx] = values
    return out


class Moments:
    """Centred (or raw) moments as entries: ``h`` 9 (row-major), ``ma``, ``mb``
    3 each, ``wsum``, ``ga``, ``gb``; Python floats when ``scalar`` (one numpy
    problem), (P,) arrays of the flattened ``batch`` otherwise."""

    __slots__ = ("batch", "ga", "gb", "h", "ma", "mb", "o", "scalar", "wsum", "xp")

    def __init__(self, *, h: list, ga: Any, gb: Any, batch: tuple, scalar: bool, o: Any,
                 xp: Any, ma: list | None = None, mb: list | None = None,
                 wsum: Any = None) -> None:
        self.h, self.ga, self.gb, self.batch, self.scalar = h, ga, gb, batch, scalar
        self.o, self.xp, self.ma, self.mb, self.wsum = o, xp, ma, mb, wsum

    def arrays(self) -> tuple:
        """(H (..., 3, 3), abar, bbar, W, G_a, G_b) as arrays of the batch shape."""
        xp, batch = self.xp, self.batch
        if self.scalar:
            return (np.array(self.h).reshape(3, 3), np.array(self.ma), np.array(self.mb),
                    np.float64(self.wsum), np.float64(self.ga), np.float64(self.gb))
        return (xp.reshape(xp.stack(self.h, axis=-1), batch + (3, 3)),
                xp.reshape(xp.stack(self.ma, axis=-1), batch + (3,)),
                xp.reshape(xp.stack(self.mb, axis=-1), batch + (3,)),
                xp.reshape(self.wsum, batch), xp.reshape(self.ga, batch),
                xp.reshape(self.gb, batch))


def _weighted_moments(a: Array, b: Array, w: Array | None, center: bool):
    return moment_entries(a, b, w, center=center).arrays()


def moment_entries(a: Array, b: Array, w: Array | None, *, center: bool) -> Moments:
    """:func:`weighted_moments` as entries (:class:`Moments`), for the callers that
    go on element-wise (QCP, translations, residuals) without re-stacking."""
    with np.errstate(invalid="ignore", over="ignore", divide="ignore"):
        return _moment_entries(a, b, w, center)


def _moment_entries(a: Array, b: Array, w: Array | None, center: bool) -> Moments:
    xp = fast_namespace(a, b)
    n = a.shape[-2]
    batch = tuple(a.shape[:-2])
    if tuple(b.shape[:-2]) != batch or (w is not None and tuple(w.shape[:-1]) != batch):
        shapes = [batch, tuple(b.shape[:-2])] + ([] if w is None else [tuple(w.shape[:-1])])
        batch = tuple(np.broadcast_shapes(*shapes))
    scalar = batch == () and xp is np and (w is None or type(w) is np.ndarray)
    o = _ScalarOps if scalar else _ArrayOps(xp)
    size = math.prod(batch)
    if center and a.dtype != xp.float64:
        return _float32_moments(xp, a, b, w, batch)
    raw = _raw_moments(xp, a, b, w)
    c, sqa, sqb = _raw_columns(xp, raw, batch, scalar)
    if w is None:
        wsum = float(n) if scalar else xp.full((size,), float(n), dtype=a.dtype, device=_device(a))
    else:
        wsum = xp.sum(w, axis=-1)
        wsum = float(wsum) if scalar else xp.reshape(xp.broadcast_to(wsum, batch), (size,))
    if not center:
        zero = 0.0 if scalar else xp.zeros((size,), dtype=a.dtype, device=_device(a))
        return Moments(h=c[:9], ma=[zero] * 3, mb=[zero] * 3, wsum=wsum, ga=sqa, gb=sqb,
                       batch=batch, scalar=scalar, o=o, xp=xp)
    h, ma, mb, ga, gb = _centre(o, c, sqa, sqb, wsum)
    # problems whose raw moments cancel too much: second pass on shifted data
    need = (sqa > _CANCEL * ga) | (sqb > _CANCEL * gb)
    if o.any(need):
        h, ma, mb, ga, gb = _shifted(xp, o, a, b, w, batch, need, (h, ma, mb, ga, gb), wsum)
    ga = o.where(ga < 0, 0.0, ga)  # rounding; NaN stays NaN for the caller's check
    gb = o.where(gb < 0, 0.0, gb)
    return Moments(h=h, ma=ma, mb=mb, wsum=wsum, ga=ga, gb=gb, batch=batch, scalar=scalar,
                   o=o, xp=xp)


def _float32_moments(xp: Any, a: Array, b: Array, w: Array | None, batch: tuple) -> Moments:
    """float32 has no digits to spare for the one-pass centring (64 eps is 4e-6;
    measured 8.6e-6 rad worst error on coplanar problems): classic two passes,
    the means (sums only) and then the moments of the shifted data."""
    n = a.shape[-2]
    size = math.prod(batch)
    mask = _sum_mask(xp, n, a) if n <= _BLOCK else None
    wsum = xp.full(batch, float(n), dtype=a.dtype, device=_device(a)) if w is None else \
        xp.broadcast_to(xp.sum(w, axis=-1), batch)
    sums = []
    for x in (a, b):
        s = None
        for lo in range(0, n, _BLOCK):
            hi = min(lo + _BLOCK, n)
            xb = x if hi - lo == n else x[..., lo:hi, :]
            if w is not None:
                xb = xb * (w if hi - lo == n else w[..., lo:hi])[..., None]
            m = mask if hi - lo == n else _sum_mask(xp, hi - lo, xb)
            part = xp.matmul(_flat(xb), m) if hi - lo <= _MASK_BELOW else xp.matmul(m, xb)
            s = part if s is None else s + part
        sums.append(xp.broadcast_to(s, batch + (3,)))
    pos = wsum > 0
    inv = xp.where(pos, 1.0 / xp.where(pos, wsum, 1.0), 0.0)[..., None]
    pa, pb = sums[0] * inv, sums[1] * inv
    raw = _raw_moments(xp, a, b, w, pa, pb)
    c, sqa, sqb = _raw_columns(xp, raw, batch, False)
    ws = xp.reshape(wsum, (size,))
    h, da, db, ga, gb = _centre(_ArrayOps(xp), c, sqa, sqb, ws)
    pa2, pb2 = xp.reshape(pa, (size, 3)), xp.reshape(pb, (size, 3))
    ma = [pa2[:, i] + da[i] for i in range(3)]
    mb = [pb2[:, i] + db[i] for i in range(3)]
    ga = xp.where(ga < 0, 0.0, ga)
    gb = xp.where(gb < 0, 0.0, gb)
    return Moments(h=h, ma=ma, mb=mb, wsum=ws, ga=ga, gb=gb, batch=batch, scalar=False,
                   o=_ArrayOps(xp), xp=xp)


def _shifted(xp: Any, o: Any, a: Array, b: Array, w: Array | None, batch: tuple, need: Any,
             first: tuple, wsum: Any) -> tuple:
    """Redo the moments of the problems in ``need`` on data shifted by their
    first-pass means (which are accurate: only second moments cancel)."""
    n = a.shape[-2]
    if o is _ScalarOps:
        pa, pb = np.array(first[1]), np.array(first[2])
        c, sqa, sqb = _raw_columns(xp, _raw_moments(xp, a, b, w, pa, pb), (), True)
        h, da, db, ga, gb = _centre(o, c, sqa, sqb, wsum)
        return h, [p + d for p, d in zip(first[1], da)], [p + d for p, d in zip(first[2], db)], ga, gb
    size = math.prod(batch)
    idx = xp.nonzero(need)[0]
    every = int(idx.shape[0]) == size

    def pick(x: Array, tail: tuple) -> Array:
        x = xp.reshape(xp.broadcast_to(x, batch + tail), (size,) + tail)
        return x if every else xp.take(x, idx, axis=0)

    pa = pick(xp.stack(first[1], axis=-1), (3,))
    pb = pick(xp.stack(first[2], axis=-1), (3,))
    sw = None if w is None else pick(w, (n,))
    raw = _raw_moments(xp, pick(a, (n, 3)), pick(b, (n, 3)), sw, pa, pb)
    m = int(pa.shape[0])
    c, sqa, sqb = _raw_columns(xp, raw, (m,), False)
    ws = wsum if every else xp.take(wsum, idx, axis=0)
    h, da, db, ga, gb = _centre(o, c, sqa, sqb, ws)
    ma = [pa[:, i] + da[i] for i in range(3)]
    mb = [pb[:, i] + db[i] for i in range(3)]
    new = h + ma + mb + [ga, gb]
    old = first[0] + first[1] + first[2] + [first[3], first[4]]
    out = new if every else [_scatter(xp, x, idx, v) for x, v in zip(old, new)]
    return out[:9], out[9:12], out[12:15], out[15], out[16]


# --------------------------------------------------------------------------
# least-squares rotor from H: QCP
# --------------------------------------------------------------------------
# Horn's matrix (the eigh reference path)
def _horn_flat(h: Array, xp: Any) -> Array:
    # Horn's K(H) flattened (..., 16), quaternion order (w, x, y, z); built
    # element-wise (a (9 x 16) matmul goes through BLAS, which threads badly here)
    sxx, sxy, sxz = h[..., 0, 0], h[..., 0, 1], h[..., 0, 2]
    syx, syy, syz = h[..., 1, 0], h[..., 1, 1], h[..., 1, 2]
    szx, szy, szz = h[..., 2, 0], h[..., 2, 1], h[..., 2, 2]
    k01, k02, k03 = syz - szy, szx - sxz, sxy - syx
    k12, k13, k23 = sxy + syx, szx + sxz, syz + szy
    k00 = sxx + syy + szz
    k11 = sxx - syy - szz
    k22 = syy - sxx - szz
    k33 = szz - sxx - syy
    return xp.stack(
        [k00, k01, k02, k03, k01, k11, k12, k13, k02, k12, k22, k23, k03, k13, k23, k33], axis=-1
    )


def horn_matrix(h: Array) -> Array:
    """Horn's 4x4 matrix K(H) (..., 4, 4); its top eigenvector is the Hamilton quaternion
    (w, x, y, z) of the rotation maximising sum w b . (R a)."""
    xp = fast_namespace(h)
    k16 = _horn_flat(h, xp)
    return xp.reshape(k16, tuple(h.shape[:-2]) + (4, 4))


class _ScalarOps:
    """Python-float stand-ins for the few array functions QCP uses, so one
    problem on numpy runs the same code on ~300 floats instead of ~300 array
    operations (each ~1 us of numpy overhead)."""

    @staticmethod
    def where(c: Any, x: Any, y: Any) -> Any:
        return x if c else y

    @staticmethod
    def sqrt(x: float) -> float:
        return math.sqrt(x) if x >= 0 else math.nan

    acos = staticmethod(math.acos)
    cos = staticmethod(math.cos)
    abs = staticmethod(abs)

    @staticmethod
    def any(x: Any) -> bool:
        return bool(x)

    @staticmethod
    def div(x: float, y: float) -> float:
        return x / y if y != 0 else 0.0

    maximum = staticmethod(max)
    minimum = staticmethod(min)


class _ArrayOps:
    """The same functions on arrays of one namespace (numpy division by zero is
    masked by the callers: run under ``np.errstate``)."""

    def __init__(self, xp: Any) -> None:
        self.where, self.sqrt, self.acos, self.cos, self.abs = (
            xp.where, xp.sqrt, xp.acos, xp.cos, xp.abs)
        self.maximum, self.minimum = xp.maximum, xp.minimum
        self._xp = xp

    def any(self, x: Array) -> bool:
        return bool(self._xp.any(x))

    @staticmethod
    def div(x: Array, y: Array) -> Array:
        return x / y


def _newton_lambda(o: Any, c2: Any, c1: Any, c0: Any, lam: Any, tol: float) -> Any:
    """Largest root of l^4 + c2 l^2 + c1 l + c0 by Newton from an upper bound.

    All roots are real (eigenvalues of a symmetric K), so from above the
    largest root the step P/P' = 1 / sum_j 1/(l - l_j) is positive, never
    overshoots and shrinks at every step. Each step is clipped to
    [0, previous step] (the first to [0, lambda_0], as lambda_1 >= 0 for a
    traceless K), and no step is taken where P is below the rounding error of
    its evaluation (8 eps times the sum of the magnitudes of its terms): there
    P/P' is noise over noise (at a double root both vanish), which could
    otherwise jump anywhere below lambda_0. The loop ends when every step is at most ``tol`` (the
    root is O(1) after the scaling by sqrt(G_a G_b)): one reduction per
    iteration; 2-4 iterations on typical data, ~9 on pure noise.
    """
    c2x2 = 2.0 * c2
    # rounding error of evaluating P (Horner, 4 steps): below it P is noise and
    # P/P' meaningless (at a double root, where P and P' both vanish)
    e2, e1, e0 = 8.0 * _EPS64 * o.abs(c2), 8.0 * _EPS64 * o.abs(c1), 8.0 * _EPS64 * o.abs(c0)
    prev = lam
    for _ in range(_MAX_NEWTON):
        l2 = lam * lam
        p = ((l2 + c2) * lam + c1) * lam + c0
        dp = (4.0 * l2 + c2x2) * lam + c1
        noise = ((8.0 * _EPS64) * l2 + e2) * l2 + e1 * lam + e0
        step = o.where((dp > 0) & (p > noise), o.div(p, dp), 0.0)  # > 0 where taken
        step = o.minimum(step, prev)
        lam = lam - step
        prev = step
        if not o.any(step > tol):
            break
    return lam


def _smallest_gap(o: Any, lam: Any, c2: Any, c1: Any) -> Any:
    """Smallest gap lambda_1 - lambda_2 from the deflated characteristic polynomial.

    The gaps g_j = lambda_1 - lambda_j (j = 2, 3, 4) are the roots of
    g^3 - e1 g^2 + e2 g - e3 with e1 = 4 lambda_1 (K is traceless),
    e2 = P''(lambda_1)/2, e3 = P'(lambda_1); all real and >= 0, so the
    trigonometric form gives the smallest without iteration.
    """
    e1 = 4.0 * lam
    l2 = lam * lam
    e2 = 6.0 * l2 + c2
    e3 = (4.0 * l2 + 2.0 * c2) * lam + c1
    e3 = o.where(e3 > 0, e3, 0.0)
    m = e1 / 3.0
    p = e2 - e1 * m  # depressed cubic x^3 + p x + q, g = x + e1/3, p <= 0
    q = (m * e2 - 2.0 * m * m * m) - e3
    neg = p < 0
    r = o.sqrt(o.where(neg, p, -1.0) / -3.0)
    arg = o.where(neg, (-0.5 * q) / (r * r * r), 0.0)
    arg = o.where(arg > 1.0, 1.0, o.where(arg < -1.0, -1.0, arg))
    g = m + o.where(neg, 2.0 * r * o.cos((o.acos(arg) + 2.0 * math.pi) / 3.0), 0.0)
    return o.where(g > 0, g, 0.0)


def _qcp_core(o: Any, h: list, ga: Any, gb: Any, tol: float, detach: Any, grad: bool) -> tuple:
    """QCP on the nine entries of H (arrays of one batch shape, or floats).

    Returns the Hamilton quaternion (w, x, y, z) of the top eigenvector of
    K(H) (unit, w >= 0; zero where H = 0 or no column of the adjugate
    survives), lambda_1, the conditioning and the 16 entries of K / s (for the
    degenerate fallback). All data-dependent choices are ``where`` selections.
    """
    norm = o.sqrt(ga) * o.sqrt(gb)  # >= lambda_1 (Cauchy-Schwarz); no overflow
    pos = norm > 0
    inv = 1.0 / o.where(pos, norm, 1.0)
    h00, h01, h02, h10, h11, h12, h20, h21, h22 = (x * inv for x in h)
    # M = H^T H: |H|_F^2 = tr M and det K = 2 tr(M^2) - (tr M)^2 (the product
    # of K's eigenvalues +-s1 +-s2 +-s3 in terms of the s_i^2; fewer operations
    # than the 4x4 determinant)
    m00 = h00 * h00 + h10 * h10 + h20 * h20
    m11 = h01 * h01 + h11 * h11 + h21 * h21
    m22 = h02 * h02 + h12 * h12 + h22 * h22
    m01 = h00 * h01 + h10 * h11 + h20 * h21
    m02 = h00 * h02 + h10 * h12 + h20 * h22
    m12 = h01 * h02 + h11 * h12 + h21 * h22
    fro2 = m00 + m11 + m22
    nonzero = fro2 > 0
    # Horn's K(H / s), quaternion order (w, x, y, z)
    k00 = h00 + h11 + h22
    k11 = h00 - h11 - h22
    k22 = h11 - h00 - h22
    k33 = h22 - h00 - h11
    k01, k02, k03 = h12 - h21, h20 - h02, h01 - h10
    k12, k13, k23 = h01 + h10, h20 + h02, h12 + h21
    # characteristic polynomial l^4 + c2 l^2 + c1 l + c0
    c2 = -2.0 * fro2
    c1 = -8.0 * (h00 * (h11 * h22 - h12 * h21) - h01 * (h10 * h22 - h12 * h20)
                 + h02 * (h10 * h21 - h11 * h20))
    c0 = 2.0 * (m00 * m00 + m11 * m11 + m22 * m22
                + 2.0 * (m01 * m01 + m02 * m02 + m12 * m12)) - fro2 * fro2
    # Newton from min(1, sqrt(3) |H / s|_F) >= lambda_1 (sqrt(3)|H| >= s1 + s2 + s3)
    fro3 = o.sqrt(3.0 * fro2)
    lam0 = o.where(pos & (fro3 > 1.0), 1.0, fro3) * (1.0 + 2.0 * tol)
    c2d, c1d, c0d = detach(c2), detach(c1), detach(c0)
    lam = _newton_lambda(o, c2d, c1d, c0d, detach(lam0), tol)
    if grad:  # zero-valued step carrying d lambda = -dP / P' (implicit function)
        l2 = lam * lam
        p = (l2 + c2) * l2 + c1 * lam + c0
        dp = (4.0 * l2 + 2.0 * c2d) * lam + c1d
        step = p / o.where(dp != 0, dp, 1.0)
        lam = lam - (step - detach(step))
    # adjugate of A = K - lambda I (symmetric, rank 3 at the root): every row is
    # a multiple of the eigenvector, row k's multiple ~ its diagonal entry
    a00, a11, a22, a33 = k00 - lam, k11 - lam, k22 - lam, k33 - lam
    s01, s02, s03 = a00 * a11 - k01 * k01, a00 * k12 - k02 * k01, a00 * k13 - k03 * k01
    s12, s13, s23 = k01 * k12 - k02 * a11, k01 * k13 - k03 * a11, k02 * k13 - k03 * k12
    t02, t03 = k02 * k23 - a22 * k03, k02 * a33 - k23 * k03
    t12, t13, t23 = k12 * k23 - a22 * k13, k12 * a33 - k23 * k13, a22 * a33 - k23 * k23
    d0 = a11 * t23 - k12 * t13 + k13 * t12
    d1 = a00 * t23 - k02 * t03 + k03 * t02
    d2 = k03 * s13 - k13 * s03 + a33 * s01
    d3 = k02 * s12 - k12 * s02 + a22 * s01
    e01 = k02 * t13 - k01 * t23 - k03 * t12
    e02 = k13 * s23 - k23 * s13 + a33 * s12
    e03 = a22 * s13 - k12 * s23 - k23 * s12
    e12 = k23 * s03 - k03 * s23 - a33 * s02
    e13 = k02 * s23 - a22 * s03 + k23 * s02
    e23 = k12 * s03 - k02 * s13 - k23 * s01
    rows = ((d0, e01, e02, e03), (e01, d1, e12, e13), (e02, e12, d2, e23), (e03, e13, e23, d3))
    if o is _ScalarOps:  # the same choice, in plain Python
        mags = (abs(d0), abs(d1), abs(d2), abs(d3))
        q = rows[mags.index(max(mags))]
    else:
        best = o.abs(detach(d0))
        q = rows[0]
        for k in (1, 2, 3):
            mag = o.abs(detach(rows[k][k]))
            better = mag > best
            q = tuple(o.where(better, x, y) for x, y in zip(rows[k], q))
            best = o.where(better, mag, best)
    nq = q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]
    ok = nq > 0
    scale = o.where(q[0] < 0, -1.0, 1.0) / o.sqrt(o.where(ok, nq, 1.0))
    q = tuple(x * scale for x in q)
    gap = _smallest_gap(o, detach(lam), c2d, c1d)
    cond = o.where(pos & nonzero, 0.75 * gap, 0.0)
    cond = o.where(cond < 1.0, cond, 1.0)
    kflat = (k00, k01, k02, k03, k01, k11, k12, k13, k02, k12, k22, k23, k03, k13, k23, k33)
    return q, ok, lam * norm, cond, nonzero, kflat


def rotor_from_covariance(
    h: Array, ga: Array, gb: Array, *, method: str = "auto"
) -> tuple[Array, Array, Array]:
    """Least-squares rotor from a cross-covariance H (batched, branch-free).

    Args:
        h: (..., 3, 3) H = sum w a b^T (a source, b target).
        ga, gb: (...) sum w |a|^2 and sum w |b|^2 (sqrt(G_a G_b) bounds
            lambda_1, scales the problem and normalises the gap).
        method: ``"qcp"`` (element-wise Newton on the characteristic
            polynomial, module docstring), ``"eigh"`` (batched 4x4 ``eigh`` of
            K, the reference path) or ``"auto"``: QCP, except ``eigh`` for small
            CPU batches where one LAPACK call beats QCP's fixed cost of ~350
            array operations (2 to 99 numpy problems, fewer than 400 torch
            ones; see ``use_eigh``). One numpy problem (H of shape (3, 3)) runs
            QCP on Python floats (~10 us against ~45 us for ``eigh``); large
            batches cost ~0.25 us a problem against ~3 us.

    Returns:
        (components (..., 4) unit, scalar >= 0; lambda_1 (...) the largest
        eigenvalue of K (= s1 + s2 + sign(det H) s3, units of H); conditioning
        (...) in [0, 1], module docstring).

    Maximises sum w b . (R a R~) = q^T K q. QCP works on H / sqrt(G_a G_b)
    (so lambda_1 <= 1 and float32 data neither overflow nor underflow) and
    starts Newton at min(1, sqrt(3) |H|_F / sqrt(G_a G_b)), an upper bound of
    lambda_1; the eigenvector is the row of adj(K - lambda_1 I) with the
    largest diagonal entry (adj = c v v^T at the root, so that is the largest
    row). Where the conditioning is below :func:`degenerate_tolerance` the
    adjugate is rounding noise, so a (detached) ``eigh`` of K on just those
    problems supplies the rotor: one member of the optimal family; the
    identity when H = 0. float32 input is solved in float64 (this stage is
    O(batch)) and returned in float32. Differentiable (torch): Newton runs
    without gradient, then a zero-valued Newton step carries lambda_1's exact
    derivative -dP/P' (implicit function), and the adjugate row carries the
    eigenvector's.
    """
    if method not in ("auto", "qcp", "eigh"):
        raise OptionError(f"method: expected 'auto', 'qcp' or 'eigh', got {method!r}")
    deg_tol = degenerate_tolerance(h)
    single = type(h) is np.ndarray and h.ndim == 2  # QCP on Python floats
    if method == "eigh" or (method == "auto" and not single
                            and use_eigh(h, math.prod(h.shape[:-2]))):
        return _eigh(h, ga, gb, deg_tol)
    xp = fast_namespace(h)
    if h.dtype == xp.float32 and _has_float64(h):
        # The per-problem 4x4 stage costs O(batch), not O(N): run it in float64.
        # Measured on 10^4 float32 problems: max error vs the optimum 5e-6 rad
        # (coplanar) in float32, 5e-7 rad with this promotion.
        out = _qcp(*(xp.astype(x, xp.float64) for x in (h, ga, gb)), deg_tol)
        return tuple(xp.astype(x, xp.float32) for x in out)
    return _qcp(h, ga, gb, deg_tol)


# rotor_from_covariance(method="auto"): batches of 2 to this many problems on the
# CPU use one LAPACK eigh (measured here: numpy 45 us + 3.3 us a problem against
# QCP's ~200 us of ~350 array operations + 0.25 us a problem; crossover ~100
# problems; torch 130 + 1.7 us against ~650 + 0.3 us, crossover ~400). One numpy
# problem runs QCP on Python floats (~10 us).
_EIGH_BELOW_NUMPY = EIGH_BELOW_NUMPY
_EIGH_BELOW_TORCH = EIGH_BELOW_TORCH


def use_eigh(like: Array, size: int) -> bool:
    """Whether ``method="auto"`` takes ``eigh`` for ``size`` problems like ``like``."""
    if type(like) is np.ndarray:
        return size < _EIGH_BELOW_NUMPY
    return size < _EIGH_BELOW_TORCH and like.device.type == "cpu"


def _has_float64(x: Array) -> bool:
    return not (is_torch(x) and x.device.type == "mps")


def _identity(x: Any) -> Any:
    return x


_EPS64 = float(np.finfo(np.float64).eps)


def qcp_entries(m: Moments, deg_tol: float, grad: bool = False) -> tuple:
    """QCP on :class:`Moments` entries: (rotor components as 4 entries
    (s, b23, b31, b12), lambda_1, conditioning), floats or (P,) arrays like
    ``m``; degenerate problems get their rotor from ``eigh`` (module docstring)."""
    o = m.o
    if m.scalar:
        q, ok, lam, cond, nonzero, kflat = _qcp_core(
            o, m.h, m.ga, m.gb, 4.0 * _EPS64, _identity, False)
        if not ok:
            q = (1.0, 0.0, 0.0, 0.0)
        if cond < deg_tol and nonzero:
            # near a double root Newton's lambda has ~sqrt(eps): take both from eigh
            vals, vecs = np.linalg.eigh(np.array(kflat).reshape(4, 4))
            q = vecs[:, 3].tolist()
            if q[0] < 0:
                q = [-x for x in q]
            lam = float(vals[3]) * math.sqrt(m.ga) * math.sqrt(m.gb)
        return [q[0], -q[1], -q[2], -q[3]], lam, cond
    xp = m.xp
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        q, ok, lam, cond, nonzero, kflat = _qcp_core(
            o, m.h, m.ga, m.gb, 4.0 * eps(m.ga), _stop_gradient, grad)
    q = [xp.where(ok, q[0], 1.0), q[1], q[2], q[3]]  # not ok: q[1:] are exactly 0
    deg = (cond < deg_tol) & nonzero
    if bool(xp.any(deg)):  # performance branch only: eigh on the degenerate problems
        idx = xp.nonzero(deg)[0]
        kmat = xp.reshape(xp.stack([xp.take(_stop_gradient(k), idx, axis=0) for k in kflat],
                                   axis=-1), (-1, 4, 4))
        vals, vecs = xp.linalg.eigh(kmat)
        vecs = vecs[..., :, 3]
        vecs = xp.where(vecs[..., 0:1] < 0, -vecs, vecs)
        q = [_scatter(xp, x, idx, vecs[:, i]) for i, x in enumerate(q)]
        # near a double root Newton's lambda has ~sqrt(eps): take it from eigh too
        # (the eigenvalues of K(H / s), times s = sqrt(G_a G_b))
        norm = xp.sqrt(xp.take(m.ga, idx, axis=0)) * xp.sqrt(xp.take(m.gb, idx, axis=0))
        lam = _scatter(xp, lam, idx, vals[:, 3] * _stop_gradient(norm))
    return [q[0], -q[1], -q[2], -q[3]], lam, cond


def _entries_of(h: Array, ga: Array, gb: Array) -> Moments:
    """:class:`Moments` holding just H, G_a, G_b (for :func:`rotor_from_covariance`)."""
    if type(h) is np.ndarray and h.ndim == 2:
        return Moments(h=h.ravel().tolist(), ga=float(ga), gb=float(gb), batch=(),
                       scalar=True, o=_ScalarOps, xp=np)
    xp = fast_namespace(h)
    batch = tuple(h.shape[:-2])
    size = math.prod(batch)
    ga1 = xp.reshape(xp.broadcast_to(ga, batch), (size,))
    gb1 = xp.reshape(xp.broadcast_to(gb, batch), (size,))
    return Moments(h=_columns(xp, h, size), ga=ga1, gb=gb1, batch=batch, scalar=False,
                   o=_ArrayOps(xp), xp=xp)


def _qcp(h: Array, ga: Array, gb: Array, deg_tol: float) -> tuple[Array, Array, Array]:
    m = _entries_of(h, ga, gb)
    grad = bool(is_torch(h) and (h.requires_grad or getattr(ga, "requires_grad", False)
                                 or getattr(gb, "requires_grad", False)))
    comps, lam, cond = qcp_entries(m, deg_tol, grad)
    if m.scalar:
        return np.array(comps), np.float64(lam), np.float64(cond)
    xp, batch = m.xp, m.batch
    return (xp.reshape(xp.stack(comps, axis=-1), batch + (4,)), xp.reshape(lam, batch),
            xp.reshape(cond, batch))


def rotor_from_covariance_eigh(h: Array, ga: Array, gb: Array) -> tuple[Array, Array, Array]:
    """Reference path: :func:`rotor_from_covariance` with ``method="eigh"``."""
    return rotor_from_covariance(h, ga, gb, method="eigh")


def _eigh(h: Array, ga: Array, gb: Array, deg_tol: float) -> tuple[Array, Array, Array]:
    xp = fast_namespace(h)
    vals, vecs = xp.linalg.eigh(horn_matrix(h))
    q = vecs[..., :, 3]
    q = xp.where(q[..., 0:1] < 0, -q, q)
    lam = vals[..., 3]
    gap = vals[..., 3] - vals[..., 2]
    norm = xp.sqrt(ga) * xp.sqrt(gb)
    pos = norm > 0
    cond = xp.where(pos, 0.75 * gap / xp.where(pos, norm, 1.0), 0.0)
    cond = xp.where(cond < 1.0, cond, 1.0)
    cond = xp.where(cond > 0.0, cond, 0.0)
    nonzero = xp.any(xp.reshape(h != 0, tuple(h.shape[:-2]) + (9,)), axis=-1)
    q = xp.where(nonzero[..., None], q, xp.asarray([1.0, 0.0, 0.0, 0.0], dtype=h.dtype, device=_device(h)))
    return K.rotor_from_quat_wxyz(q), lam, cond
