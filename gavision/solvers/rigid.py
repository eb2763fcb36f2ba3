"""Rotors, rigid motions and similarities from 3D-3D correspondences (kernels).

Problem. Given points a_i (source frame) and b_i (target frame), weights
w_i >= 0, find the rotor R (and optionally scale s, translation t) with

    b_i ~ s R a_i R~ + t        (tgt_from_src)

Two solvers live here, both branch-free and batched over leading axes:

* **Reciprocal frame** (exact, for three independent pairs). For a frame
  {a_k} with reciprocal frame {a^k} (a^k . a_j = delta_kj) and b_k = R a_k R~,
  for every even X

      psi_X = X + sum_k b_k X a^k = 4 <R~ X>_0 R.

  With M = sum_k b_k (a^k)^T (= B A^-1) the sum is sum_ij M_ij e_i X e_j, so
  the four choices X in {1, e23, e31, e12} give exactly the four candidates of
  Shepperd's method on M; the largest one is kept (``_kernels.matrix_to_rotor``)
  so the error stays near machine precision at every angle, exactly 180 degrees
  included (X = 1 alone gives psi = 4 cos(theta/2) R, which vanishes at pi).
  det M < 0 means a reflection: no rotor exists.

* **Least squares** (any N). b psi - psi a = 0 is linear in psi; its
  weighted least-squares solution is the largest eigenvector of Horn's 4x4
  matrix K(H) built from the cross-covariance H = sum_i w_i a_i b_i^T
  (Horn 1987; identical to Kabsch with the reflection fix). It is found by
  QCP (Theobald 2005; Liu, Agrafiotis and Theobald 2010): Newton's method on
  the characteristic polynomial  lambda^4 + c2 lambda^2 + c1 lambda + c0
  (c2 = -2 |H|_F^2, c1 = -8 det H, c0 = det K), started above the largest
  root (where P/P' never overshoots and shrinks every step; a step breaking
  that is rounding noise and ends the iteration), then the eigenvector as the
  largest of the four columns of adj(K - lambda I) (any single column can
  vanish). H is divided by |H|_F first so float32 neither overflows nor
  underflows, and float32 input runs this O(batch) stage in float64 (measured:
  5e-6 rad worst error on coplanar float32 problems without it, 5e-7 with).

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
:func:`degenerate_tolerance` accounts for that. Degenerate problems take their
rotor from ``eigh`` of K (one member of the optimal family).

Rotor components are (s, b23, b31, b12); the Hamilton quaternion of the
rotor is (s, -b23, -b31, -b12) (REFERENCE section 1).
"""

from __future__ import annotations

import math
from typing import Any, ClassVar

import array_api_compat
import numpy as np

from .. import _kernels as K
from .._backend import as_floats, eps, is_torch, namespace
from ..errors import OptionError, ShapeError

Array = Any

__all__ = [
    "adjugate4",
    "degenerate_tolerance",
    "fast_namespace",
    "horn_matrix",
    "rigid_from_three_points",
    "rotor_from_covariance",
    "rotor_from_covariance_eigh",
    "rotor_from_frames",
    "weighted_moments",
]

# Points per block when accumulating moments over long point sets: the shifted
# block stays in cache, so the points are read from memory once, not once per
# temporary.
_BLOCK = 1 << 15
_MAX_NEWTON = 30
_EIGH_BELOW = 256  # rotor_from_covariance(method="auto"): eigh below this many problems on CPU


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
# reciprocal frame
# --------------------------------------------------------------------------
def rotor_from_frames(a: Array, b: Array) -> tuple[Array, Array, Array]:
    """Exact rotor R with b_k = R a_k R~ from two frames, by the reciprocal frame.

    Args:
        a: (..., 3, 3) source frame, row k is the vector a_k.
        b: (..., 3, 3) target frame, row k is b_k (same units as ``a``).

    Returns:
        (components, valid, reflection): rotor components (..., 4) with scalar
        >= 0; ``valid`` (...) bool, False where either frame is (numerically)
        degenerate (|det| <= 1e3 eps |a_1||a_2||a_3|) or the frames have
        opposite handedness; ``reflection`` (...) bool, True where both frames
        are non-degenerate but det(A) det(B) < 0 (no rotor exists). Invalid
        problems still get finite components (from M = B A^-1 with a safe
        determinant, identity if M vanishes).

    psi_X = X + b_k X a^k for X in {1, e23, e31, e12} (module docstring),
    evaluated as Shepperd's method on M = sum_k b_k (a^k)^T; exact for exact
    data at every angle including 180 degrees. Noisy frames give a rotor close
    to, but not equal to, the least-squares one.
    """
    a, b = as_floats(("a", "b"), a, b)
    for name, x in (("a", a), ("b", b)):
        if x.ndim < 2 or tuple(x.shape[-2:]) != (3, 3):
            raise ShapeError(f"{name}: expected shape (..., 3, 3), got {tuple(x.shape)}")
    return _rotor_from_frames(a, b)


def _frame_det(a: Array) -> tuple[Array, Array, Array]:
    """Reciprocal-frame numerators (a2 x a3, a3 x a1, a1 x a2), det and a scale."""
    xp = fast_namespace(a)
    a1, a2, a3 = a[..., 0, :], a[..., 1, :], a[..., 2, :]
    c1, c2, c3 = K.cross(a2, a3), K.cross(a3, a1), K.cross(a1, a2)
    det = xp.sum(a1 * c1, axis=-1)
    n = xp.linalg.vector_norm
    size = n(a1, axis=-1) * n(a2, axis=-1) * n(a3, axis=-1)
    return xp.stack([c1, c2, c3], axis=-2), det, size


def _rotor_from_frames(a: Array, b: Array) -> tuple[Array, Array, Array]:
    xp = fast_namespace(a, b)
    tol = 1e3 * eps(a)
    num_a, det_a, size_a = _frame_det(a)
    _, det_b, size_b = _frame_det(b)
    ok_a = xp.abs(det_a) > tol * size_a
    ok_b = xp.abs(det_b) > tol * size_b
    reflection = ok_a & ok_b & ((det_a > 0) != (det_b > 0))
    valid = ok_a & ok_b & ~reflection
    safe = xp.where(ok_a, det_a, xp.ones_like(det_a))
    recip = num_a / safe[..., None, None]  # rows a^k
    # M_ij = sum_k b_k[i] a^k[j]
    m = xp.matmul(xp.matrix_transpose(b), recip)
    eye = xp.eye(3, dtype=m.dtype, device=_device(m))
    m = xp.where(ok_a[..., None, None], m, eye)
    return K.matrix_to_rotor(m), valid, reflection


def rigid_from_three_points(src3: Array, dst3: Array) -> tuple[Array, Array, Array]:
    """Minimal rigid solver: R, t with dst_k = R src_k R~ + t from three pairs.

    Args:
        src3: (..., 3, 3) three source points (rows), any length unit.
        dst3: (..., 3, 3) the three matching target points (same unit).

    Returns:
        (components (..., 4), translation (..., 3), valid (...)). The frames
        (p2 - p1, p3 - p1, (p2 - p1) x (p3 - p1)) are built on both sides (the
        centred points of a triangle are coplanar, so they cannot serve as a
        frame themselves) and passed to the reciprocal-frame solver;
        t = mean(dst) - R mean(src) R~. ``valid`` is False for (near-)collinear
        samples on either side; their outputs are finite but meaningless.
        Both frames are right-handed by construction, so no reflection arises.
        With noisy points the result is close to, but not, the least-squares
        fit (use it as a RANSAC hypothesis and refit on the inliers).
    """
    src3, dst3 = as_floats(("src3", "dst3"), src3, dst3)
    for name, x in (("src3", src3), ("dst3", dst3)):
        if x.ndim < 2 or tuple(x.shape[-2:]) != (3, 3):
            raise ShapeError(f"{name}: expected shape (..., 3, 3), got {tuple(x.shape)}")
    xp = fast_namespace(src3, dst3)

    def frame(p: Array) -> Array:
        d1 = p[..., 1, :] - p[..., 0, :]
        d2 = p[..., 2, :] - p[..., 0, :]
        return xp.stack([d1, d2, K.cross(d1, d2)], axis=-2)

    # For (d1, d2, d1 x d2), det = |d1 x d2|^2 and the size is |d1||d2||d1 x d2|,
    # so the validity test compares sin(angle) with 1e3 eps.
    comps, valid, _ = _rotor_from_frames(frame(src3), frame(dst3))
    ca = xp.mean(src3, axis=-2)
    cb = xp.mean(dst3, axis=-2)
    t = cb - K.rotor_apply(comps, ca)
    return comps, t, valid


# --------------------------------------------------------------------------
# moments
# --------------------------------------------------------------------------
# A problem takes the shifted (second-pass) route when sum w |a|^2 exceeds this
# many times the centred sum w |a - abar|^2 (or the same for b): the raw
# moments would then lose more than log10(_CANCEL) ~ 1.8 digits. Below it the
# centred raw moments carry an error ~ sqrt(kappa_a kappa_b) eps |H| <= 64 eps |H|.
_CANCEL = 64.0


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
    product: all BLAS; blocks of 2^15 points keep long point sets in cache),
    then centres them: H = sum w a b^T - (sum w a)(sum w b)^T / W. That is
    exact algebra but loses a factor kappa = sum w |a|^2 / sum w |a - abar|^2
    of eps, so the problems with kappa > 64 on either side (offsets beyond ~8
    times the spread) are redone on the shifted data a - abar, b - bbar, the
    residual means correcting H, G and the means (two-pass shifted-data
    algorithm, Chan, Golub and LeVeque 1983): offsets of any size then cancel
    before the products. Only those problems are read a second time.
    """
    # Non-finite input is reported by the caller from the (finite or not) sums;
    # numpy must not warn on the way (inf - inf while centring).
    with np.errstate(invalid="ignore", over="ignore", divide="ignore"):
        return _weighted_moments(a, b, w, center)


_MASKS: dict = {}


def _sum_mask(xp: Any, n: int, like: Array) -> Array:
    """(3n, 3) 0/1 matrix summing the x, y, z coordinates of n flattened points."""
    key = (id(xp), n, like.dtype, str(_device(like)))
    m = _MASKS.get(key)
    if m is None:
        if len(_MASKS) > 16:
            _MASKS.clear()
        m = xp.asarray(np.tile(np.eye(3), (n, 1)), dtype=like.dtype, device=_device(like))
        _MASKS[key] = m
    return m


def _flat(xp: Any, x: Array) -> Array:
    return xp.reshape(x, tuple(x.shape[:-2]) + (3 * x.shape[-2],))


def _dot(xp: Any, x: Array, y: Array) -> Array:
    return xp.matmul(x[..., None, :], y[..., :, None])[..., 0, 0]


def _raw_block(xp: Any, a: Array, b: Array, w: Array | None) -> list:
    """[sum w a b^T, sum w a, sum w b, sum w |a|^2, sum w |b|^2] of one block of
    points (leading axes broadcast). BLAS products on the flattened points: one
    read of the data (numpy is slow on a length-3 last axis)."""
    n = a.shape[-2]
    mask = _sum_mask(xp, n, a)
    a2, b2 = _flat(xp, a), _flat(xp, b)
    if w is None:
        wa2, wb2, wa = a2, b2, a
    else:
        wa = a * w[..., None]
        wa2 = _flat(xp, wa)
        wb2 = _flat(xp, b * w[..., None])
    return [
        xp.matmul(xp.matrix_transpose(wa), b),
        xp.matmul(wa2, mask),
        xp.matmul(wb2, mask),
        _dot(xp, wa2, a2),
        _dot(xp, wb2, b2),
    ]


def _raw_moments(xp: Any, a: Array, b: Array, w: Array | None) -> list:
    n = a.shape[-2]
    if n <= _BLOCK:
        return _raw_block(xp, a, b, w)
    acc = None
    for lo in range(0, n, _BLOCK):
        hi = min(lo + _BLOCK, n)
        part = _raw_block(
            xp, a[..., lo:hi, :], b[..., lo:hi, :], None if w is None else w[..., lo:hi]
        )
        acc = part if acc is None else [x + y for x, y in zip(acc, part)]
    return acc


def _centre(xp: Any, raw: list, wsum: Array) -> tuple:
    """Centred moments from raw ones: H - sa sb^T / W, G - |s|^2 / W, means s / W."""
    h, sa, sb, ga, gb = raw
    pos = wsum > 0
    inv = xp.where(pos, 1.0 / xp.where(pos, wsum, 1.0), 0.0)
    ma = sa * inv[..., None]
    mb = sb * inv[..., None]
    h = h - ma[..., :, None] * sb[..., None, :]
    ga = ga - xp.sum(ma * sa, axis=-1)
    gb = gb - xp.sum(mb * sb, axis=-1)
    return h, ma, mb, ga, gb


def _scatter(xp: Any, base: Array, idx: Array, values: Array) -> Array:
    """base with rows idx (along axis 0) replaced by values, out of place."""
    if is_torch(base):
        return base.index_put((idx,), values)
    out = xp.asarray(base, copy=True)
    out[idx] = values
    return out


def _weighted_moments(a: Array, b: Array, w: Array | None, center: bool):
    xp = fast_namespace(a, b)
    n = a.shape[-2]
    shapes = [tuple(a.shape[:-2]), tuple(b.shape[:-2])]
    if w is not None:
        shapes.append(tuple(w.shape[:-1]))
    batch = tuple(np.broadcast_shapes(*shapes))
    raw = _raw_moments(xp, a, b, w)
    if w is None:
        wsum = xp.full(batch, float(n), dtype=a.dtype, device=_device(a))
    else:
        wsum = xp.sum(w, axis=-1)
    raw = [xp.broadcast_to(x, batch + tuple(x.shape[len(x.shape) - k :]))
           for x, k in zip(raw, (2, 1, 1, 0, 0))]
    wsum = xp.broadcast_to(wsum, batch)
    if not center:
        h, _, _, ga, gb = raw
        zeros = xp.zeros(batch + (3,), dtype=a.dtype, device=_device(a))
        return h, zeros, zeros, wsum, ga, gb
    h, ma, mb, ga, gb = _centre(xp, raw, wsum)
    # problems whose raw moments cancel too much: second pass on shifted data
    need = (raw[3] > _CANCEL * ga) | (raw[4] > _CANCEL * gb)
    if bool(xp.any(need)):
        h, ma, mb, ga, gb = _shifted(xp, a, b, w, batch, need, (h, ma, mb, ga, gb), wsum)
    ga = xp.where(ga < 0, 0.0, ga)  # rounding; NaN stays NaN for the caller's check
    gb = xp.where(gb < 0, 0.0, gb)
    return h, ma, mb, wsum, ga, gb


def _shifted(xp: Any, a: Array, b: Array, w: Array | None, batch: tuple, need: Array,
             first: tuple, wsum: Array) -> tuple:
    """Redo the moments of the problems in ``need`` on data shifted by their
    first-pass means (which are accurate: only second moments cancel)."""
    n = a.shape[-2]
    size = math.prod(batch)
    flat_need = xp.reshape(need, (size,))
    idx = xp.nonzero(flat_need)[0]
    every = int(idx.shape[0]) == size

    def pick(x: Array, tail: tuple) -> Array:
        x = xp.reshape(xp.broadcast_to(x, batch + tail), (size,) + tail)
        return x if every else xp.take(x, idx, axis=0)

    pa, pb = pick(first[1], (3,)), pick(first[2], (3,))
    sa_, sb_ = pick(a, (n, 3)), pick(b, (n, 3))
    sw = None if w is None else pick(w, (n,))
    ws = pick(wsum, ())
    # a - p for each block of points (shifted copies stay in cache)
    raw = None
    for lo in range(0, n, _BLOCK):
        hi = min(lo + _BLOCK, n)
        full = hi - lo == n
        ab = (sa_ if full else sa_[:, lo:hi, :]) - pa[:, None, :]
        bb = (sb_ if full else sb_[:, lo:hi, :]) - pb[:, None, :]
        part = _raw_block(xp, ab, bb, None if sw is None else (sw if full else sw[:, lo:hi]))
        raw = part if raw is None else [x + y for x, y in zip(raw, part)]
    h, da, db, ga, gb = _centre(xp, raw, ws)
    new = (h, pa + da, pb + db, ga, gb)
    out = []
    for old, val, tail in zip(first, new, ((3, 3), (3,), (3,), (), ())):
        if every:
            out.append(xp.reshape(val, batch + tail))
        else:
            base = xp.reshape(xp.broadcast_to(old, batch + tail), (size,) + tail)
            out.append(xp.reshape(_scatter(xp, base, idx, val), batch + tail))
    return tuple(out)


# --------------------------------------------------------------------------
# least-squares rotor from H: QCP
# --------------------------------------------------------------------------
# 4x4 adjugate by 2x2 minors (the Laplace expansion along rows 0-1 / 2-3):
# s_k = A[0,i]A[1,j] - A[0,j]A[1,i], c_k = A[2,i]A[3,j] - A[2,j]A[3,i] for the
# pairs (i, j) below; det = sum_k sign_k s_k c_(5-k); every adjugate entry is a
# signed sum of three products A[p,q] m_k with m = (s_0..s_5, c_0..c_5).
_PAIRS = ((0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3))
_DET_SIGN = np.array([1.0, -1.0, 1.0, 1.0, -1.0, 1.0])
_ADJ_TEXT = """
+a11c5 -a12c4 +a13c3 | -a01c5 +a02c4 -a03c3 | +a31s5 -a32s4 +a33s3 | -a21s5 +a22s4 -a23s3
-a10c5 +a12c2 -a13c1 | +a00c5 -a02c2 +a03c1 | -a30s5 +a32s2 -a33s1 | +a20s5 -a22s2 +a23s1
+a10c4 -a11c2 +a13c0 | -a00c4 +a01c2 -a03c0 | +a30s4 -a31s2 +a33s0 | -a20s4 +a21s2 -a23s0
-a10c3 +a11c1 -a12c0 | +a00c3 -a01c1 +a02c0 | -a30s3 +a31s1 -a32s0 | +a20s3 -a21s1 +a22s0
"""


def _adj_tables() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    a_idx, m_idx, sign = [], [], []
    for line in _ADJ_TEXT.strip().splitlines():
        for entry in line.split("|"):
            for term in entry.split():
                sign.append(-1.0 if term[0] == "-" else 1.0)
                a_idx.append(4 * int(term[2]) + int(term[3]))
                m_idx.append(int(term[5]) + (6 if term[4] == "c" else 0))
    return np.array(a_idx), np.array(m_idx), np.array(sign)


_ADJ_A, _ADJ_M, _ADJ_SIGN = _adj_tables()
_S_I = np.array([4 * 0 + i for i, _ in _PAIRS] + [4 * 2 + i for i, _ in _PAIRS])
_S_J = np.array([4 * 1 + j for _, j in _PAIRS] + [4 * 3 + j for _, j in _PAIRS])
_S_I2 = np.array([4 * 0 + j for _, j in _PAIRS] + [4 * 2 + j for _, j in _PAIRS])
_S_J2 = np.array([4 * 1 + i for i, _ in _PAIRS] + [4 * 3 + i for i, _ in _PAIRS])


class _Consts:
    """The constant tables above as arrays of one library / device / dtype (cached)."""

    _cache: ClassVar[dict] = {}

    @classmethod
    def get(cls, xp: Any, like: Array) -> dict:
        key = (id(xp), _device(like), like.dtype)
        c = cls._cache.get(key)
        if c is None:
            dev = _device(like)

            def idx(v: np.ndarray) -> Array:
                return xp.asarray(v, dtype=xp.int64, device=dev)

            def flt(v: np.ndarray) -> Array:
                return xp.asarray(v, dtype=like.dtype, device=dev)

            c = {
                "eye": flt(np.eye(4).reshape(16)),
                "si": idx(_S_I), "sj": idx(_S_J), "si2": idx(_S_I2), "sj2": idx(_S_J2),
                "adj_a": idx(_ADJ_A), "adj_m": idx(_ADJ_M), "adj_sign": flt(_ADJ_SIGN),
                "det_sign": flt(_DET_SIGN), "arange4": idx(np.arange(4)),
                "ident": flt(np.array([1.0, 0.0, 0.0, 0.0])),
            }
            cls._cache[key] = c
        return c


def _horn_flat(h: Array, xp: Any, c: dict) -> Array:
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
    k16 = _horn_flat(h, xp, _Consts.get(xp, h))
    return xp.reshape(k16, tuple(h.shape[:-2]) + (4, 4))


def _minors(a16: Array, xp: Any, c: dict) -> Array:
    """(s_0..s_5, c_0..c_5) of flattened 4x4 matrices (..., 16) -> (..., 12)."""
    t = xp.take
    return t(a16, c["si"], axis=-1) * t(a16, c["sj"], axis=-1) - t(a16, c["si2"], axis=-1) * t(
        a16, c["sj2"], axis=-1
    )


def _det4(m: Array, xp: Any, c: dict) -> Array:
    return xp.sum(m[..., :6] * xp.flip(m[..., 6:], axis=-1) * c["det_sign"], axis=-1)


def adjugate4(a: Array) -> Array:
    """Adjugate of 4x4 matrices (..., 4, 4) by 2x2 minors (used by QCP; exposed for tests)."""
    xp = fast_namespace(a)
    c = _Consts.get(xp, a)
    a16 = xp.reshape(a, tuple(a.shape[:-2]) + (16,))
    return xp.reshape(_adj16(a16, _minors(a16, xp, c), xp, c), tuple(a.shape[:-2]) + (4, 4))


def _adj16(a16: Array, m: Array, xp: Any, c: dict) -> Array:
    terms = xp.take(a16, c["adj_a"], axis=-1) * xp.take(m, c["adj_m"], axis=-1) * c["adj_sign"]
    terms = xp.reshape(terms, tuple(terms.shape[:-1]) + (16, 3))
    return terms[..., 0] + terms[..., 1] + terms[..., 2]  # faster than a length-3 reduction


def _det3(h: Array) -> Array:
    return (
        h[..., 0, 0] * (h[..., 1, 1] * h[..., 2, 2] - h[..., 1, 2] * h[..., 2, 1])
        - h[..., 0, 1] * (h[..., 1, 0] * h[..., 2, 2] - h[..., 1, 2] * h[..., 2, 0])
        + h[..., 0, 2] * (h[..., 1, 0] * h[..., 2, 1] - h[..., 1, 1] * h[..., 2, 0])
    )


def _newton_lambda(c2: Array, c1: Array, c0: Array, lam: Array, tol: float) -> tuple[Array, Array]:
    """Largest root of l^4 + c2 l^2 + c1 l + c0 by Newton from an upper bound.

    All roots are real (eigenvalues of a symmetric K), so from above the
    largest root P/P' = 1 / sum_j 1/(l - l_j) is positive, never overshoots and
    shrinks at every step. A step that breaks this (rounding noise once P and P'
    are both at the noise floor, as at a double root) is refused and ends that
    problem's iteration.
    """
    xp = fast_namespace(lam)
    active = xp.ones(lam.shape, dtype=xp.bool, device=_device(lam))
    iters = xp.zeros(lam.shape, dtype=xp.int64, device=_device(lam))
    prev = xp.full_like(lam, math.inf)
    zero = xp.zeros_like(lam)
    for _ in range(_MAX_NEWTON):
        l2 = lam * lam
        p = (l2 + c2) * l2 + c1 * lam + c0
        dp = (4.0 * l2 + 2.0 * c2) * lam + c1
        pos = dp > 0
        step = p / xp.where(pos, dp, 1.0)
        active = active & pos & (step >= 0) & (step <= prev)
        step = xp.where(active, step, zero)
        lam = lam - step
        prev = step
        iters = iters + xp.astype(active, xp.int64)
        active = active & (step > tol)
        if not bool(xp.any(active)):
            break
    return lam, iters


def _smallest_gap(lam: Array, c2: Array, c1: Array) -> Array:
    """Smallest gap lambda_1 - lambda_2 from the deflated characteristic polynomial.

    The gaps g_j = lambda_1 - lambda_j (j = 2, 3, 4) are the roots of
    g^3 - e1 g^2 + e2 g - e3 with e1 = 4 lambda_1 (K is traceless),
    e2 = P''(lambda_1)/2, e3 = P'(lambda_1); all real and >= 0, so the
    trigonometric form gives the smallest without iteration.
    """
    xp = fast_namespace(lam)
    e1 = 4.0 * lam
    e2 = 6.0 * lam * lam + c2
    e3 = (4.0 * lam * lam + 2.0 * c2) * lam + c1
    e3 = xp.where(e3 > 0, e3, 0.0)
    m = e1 / 3.0
    p = e2 - e1 * m  # depressed cubic x^3 + p x + q, g = x + e1/3, p <= 0
    q = -2.0 * m * m * m + m * e2 - e3
    neg = p < 0
    p_safe = xp.where(neg, p, -1.0)
    r = xp.sqrt(-p_safe / 3.0)
    arg = xp.where(neg, (-q / 2.0) / (r * r * r), 0.0)
    arg = xp.where(arg > 1.0, 1.0, xp.where(arg < -1.0, -1.0, arg))
    phi = xp.acos(arg)
    g = m + xp.where(neg, 2.0 * r * xp.cos((phi + 2.0 * math.pi) / 3.0), 0.0)
    return xp.where(g > 0, g, 0.0)


def rotor_from_covariance(
    h: Array, ga: Array, gb: Array, *, method: str = "auto"
) -> tuple[Array, Array, Array]:
    """Least-squares rotor from a cross-covariance H (batched, branch-free).

    Args:
        h: (..., 3, 3) H = sum w a b^T (a source, b target).
        ga, gb: (...) sum w |a|^2 and sum w |b|^2 (bound lambda_1 and normalise
            the gap).
        method: ``"qcp"`` (element-wise Newton on the characteristic
            polynomial, module docstring), ``"eigh"`` (batched 4x4 ``eigh`` of
            K, the reference path) or ``"auto"``: ``eigh`` for fewer than 256
            problems on the CPU (where one LAPACK call beats QCP's ~100
            element-wise array operations: measured 40 vs 200 us for one
            problem, crossover at 128-512 problems), ``qcp`` otherwise.

    Returns:
        (components (..., 4) unit, scalar >= 0; lambda_1 (...) the largest
        eigenvalue of K (= s1 + s2 + sign(det H) s3, units of H); conditioning
        (...) in [0, 1], module docstring).

    Maximises sum w b . (R a R~) = q^T K q. QCP starts Newton at
    min(sqrt(G_a G_b), sqrt(3) |H|_F), an upper bound of lambda_1; the
    eigenvector is the largest of the four columns of adj(K - lambda_1 I).
    Where the conditioning is below :func:`degenerate_tolerance` the adjugate is
    rounding noise, so a (detached) ``eigh`` of K supplies the rotor: one
    member of the optimal family; the identity when H = 0. float32 input is
    solved in float64 (this stage is O(batch)) and returned in float32.
    Differentiable (torch): Newton runs without gradient, then a zero-valued
    Newton step carries lambda_1's exact derivative -dP/P' (implicit
    function), and the adjugate column carries the eigenvector's.
    """
    if method not in ("auto", "qcp", "eigh"):
        raise OptionError(f"method: expected 'auto', 'qcp' or 'eigh', got {method!r}")
    xp = fast_namespace(h)
    deg_tol = degenerate_tolerance(h)
    if method == "auto":
        size = math.prod(h.shape[:-2])
        cpu = not is_torch(h) or h.device.type == "cpu"
        method = "eigh" if cpu and size < _EIGH_BELOW else "qcp"
    solve = _qcp if method == "qcp" else _eigh
    if h.dtype == xp.float32 and _has_float64(h):
        # The per-problem 4x4 stage costs O(batch), not O(N): run it in float64.
        # Measured on 10^4 float32 problems: max error vs the optimum 5e-6 rad
        # (coplanar) in float32, 5e-7 rad with this promotion.
        out = solve(*(xp.astype(x, xp.float64) for x in (h, ga, gb)), deg_tol)
        return tuple(xp.astype(x, xp.float32) for x in out)
    return solve(h, ga, gb, deg_tol)


def _has_float64(x: Array) -> bool:
    return not (is_torch(x) and x.device.type == "mps")


def _qcp(h: Array, ga: Array, gb: Array, deg_tol: float) -> tuple[Array, Array, Array]:
    xp = fast_namespace(h)
    c = _Consts.get(xp, h)
    batch = tuple(h.shape[:-2])
    # |H|_F without over/underflow (float32 squares overflow beyond ~1e19)
    h9 = xp.reshape(h, batch + (9,))
    big = xp.max(xp.abs(h9), axis=-1)
    nonzero = big > 0
    big_safe = xp.where(nonzero, big, 1.0)
    fro = big * xp.sqrt(xp.sum(xp.square(h9 / big_safe[..., None]), axis=-1))
    fro_safe = xp.where(nonzero, fro, 1.0)
    hs = h / fro_safe[..., None, None]
    k16 = _horn_flat(hs, xp, c)
    c0 = _det4(_minors(k16, xp, c), xp, c)
    c2 = -2.0 * xp.astype(nonzero, h.dtype)
    c1 = -8.0 * _det3(hs)
    # upper bounds of lambda_1 = s1 + s2 +- s3: sqrt(ga gb) (Cauchy-Schwarz), sqrt(3)|H|
    norm = xp.sqrt(ga) * xp.sqrt(gb)
    bound = norm / fro_safe
    tol = 4.0 * eps(h)
    lam0 = xp.where(bound < math.sqrt(3.0), bound, math.sqrt(3.0)) * (1.0 + 2.0 * tol)
    c1d, c0d = _stop_gradient(c1), _stop_gradient(c0)
    lam, _ = _newton_lambda(c2, c1d, c0d, _stop_gradient(lam0), tol)
    if is_torch(h) and h.requires_grad:
        l2 = lam * lam
        p = (l2 + c2) * l2 + c1 * lam + c0
        dp = (4.0 * l2 + 2.0 * c2) * lam + c1d
        step = p / xp.where(dp != 0, dp, 1.0)
        lam = lam - (step - _stop_gradient(step))

    shifted = k16 - lam[..., None] * c["eye"]
    adj = xp.reshape(_adj16(shifted, _minors(shifted, xp, c), xp, c), batch + (4, 4))
    sq = adj * adj
    norms = sq[..., 0] + sq[..., 1] + sq[..., 2] + sq[..., 3]
    best = xp.argmax(_stop_gradient(norms), axis=-1)[..., None]
    q = xp.take_along_axis(adj, xp.broadcast_to(best[..., None], batch + (1, 4)), axis=-2)[..., 0, :]
    nq = xp.take_along_axis(norms, best, axis=-1)[..., 0]
    ok = nq > 0
    q = q / xp.sqrt(xp.where(ok, nq, 1.0))[..., None]
    q = xp.where(ok[..., None], q, c["ident"])

    gap = _smallest_gap(_stop_gradient(lam), c2, c1d)
    pos = (norm > 0) & nonzero
    cond = xp.where(pos, 0.75 * gap * fro / xp.where(pos, norm, 1.0), 0.0)
    cond = xp.where(cond < 1.0, cond, 1.0)
    deg = cond < deg_tol
    if bool(xp.any(deg)):  # performance branch only: blending always gives the same
        kmat = _stop_gradient(xp.reshape(k16, batch + (4, 4)))
        vecs = xp.linalg.eigh(kmat)[1][..., :, 3]
        q = xp.where((deg & nonzero)[..., None], vecs, q)
    q = xp.where(q[..., 0:1] < 0, -q, q)
    return K.rotor_from_quat_wxyz(q), lam * fro, cond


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
    q = xp.where(nonzero[..., None], q, _Consts.get(xp, h)["ident"])
    return K.rotor_from_quat_wxyz(q), lam, cond
