"""3D-3D registration: rotation, rigid motion and similarity from correspondences.

All entry points solve (tgt_from_src, docs/conventions.md)

    dst_i ~ s R src_i R~ + t

for batches of problems: ``src``, ``dst`` are ``(..., N, 3)`` with leading
batch axes that broadcast, ``weights`` ``(..., N)`` (non-negative; zero weights
pad ragged batches). Results are frozen dataclasses whose arrays have the
batch shape and come back in the input's library, device and dtype.

Direction: ``estimate_rotation(src, dst)`` returns R with dst ~ R src R~. This
is the opposite argument order from ``scipy.spatial.transform.Rotation.
align_vectors(a, b)``, which maps b onto a: ``align_vectors(dst, src)``
gives the same rotation.

Solvers (:mod:`gavision.solvers.rigid`): the least-squares rotor is the
largest eigenvector of Horn's K(H), found by QCP Newton iteration (branch-free,
batched, float32-safe), element-wise on the entries of the moments: (P,)
arrays for a batch, Python floats for one numpy problem (the same code; it
saves the ~1 us per numpy call that dominates small problems). Tests pin QCP or a
batched LAPACK ``eigh`` of K through the internal ``_closed_form`` (they agree to
~1e-15);
``method="reciprocal"`` is the exact reciprocal-frame
construction for three pairs. Degenerate data (collinear points, parallel
vectors) give ``success=False`` and ``status=Status.DEGENERATE``, never an
exception.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any
from types import SimpleNamespace

import array_api_compat
import numpy as np

from .kernels import rotor as K
from ._backend import as_float, broadcast_batch, check_finite, eps, is_torch
from .errors import DTypeError, NonFiniteError, OptionError, ShapeError
from .kernels import native3d
from . import _native
from .kernels import dispatch as _dispatch
from .kernels.dispatch import native_enabled, native_for
from .kernels.rigid import COVARIANCE_DIM, rigid_covariance
from .losses import check_loss, robust_weights
from .metrics import noise_ratio, relative_angle
from .motor_estimation import refine_point_to_plane
from .optim import compiled, implicit
from .pose import Pose, Similarity
from .results import RigidEstimate, RotationEstimate
from .robust.estimators import robust_estimate_rigid, robust_estimate_rotation
from .robust.options import as_ransac_options
from .rotor import Rotor
from .solvers import rigid as _rigid
from .solvers.rigid import fast_namespace
from .status import Status
from .validation import (
    follow_torch,
    check_bool,
    check_choice,
    check_int,
    check_noise,
    check_tolerance,
    check_weights,
    correspondences,
    normalise_weights,
    scale_factors,
    status_codes,
)

Array = Any

__all__ = [
    "METHODS",
    "RigidEstimate",
    "RotationEstimate",
    "estimate_rigid",
    "estimate_rotation",
    "refine_rigid",
]

METHODS = ("lsq", "reciprocal")
# solvers of the internal fit (:func:`_closed_form`, tests pin one): "auto" / "qcp" run QCP
# on the moment entries (gavision.solvers.rigid.qcp_entries), "eigh" the batched LAPACK
# reference path
_SOLVERS = ("auto", "qcp", "eigh")


# --------------------------------------------------------------------------
# validation
# --------------------------------------------------------------------------
def _device(x: Array) -> Any:
    return array_api_compat.device(x)


def _prepare(src: Any, dst: Any, weights: Any, min_points: int, what: str):
    """Convert and check shapes cheaply (O(1) in the data): the finiteness of src / dst
    and the weights' values (:func:`check_weights`) are left to the native kernel's input
    pass or to the reference path (:func:`_reference_weights`)."""
    a, b, w, _, batch = correspondences(
        src, dst, weights=weights, min_points=min_points, what=what, finite=False,
        broadcast=False, check_weight_values=False,
    )
    return a, b, w, batch


def _reference_weights(w: Array | None) -> None:
    """The reference path's weights check (OptionError / NonFiniteError naming ``weights``)."""
    if w is not None:
        check_weights(w)


def _check_entries_finite(xp: Any, a: Array, b: Array) -> None:
    # on the inputs, so a finite scene whose squares overflow is rescaled, not refused
    if not bool(xp.all(xp.isfinite(a))):
        raise NonFiniteError("src: contains NaN or infinity")
    if not bool(xp.all(xp.isfinite(b))):
        raise NonFiniteError("dst: contains NaN or infinity")


def _check_sums(ga: Array, gb: Array) -> None:
    xp = fast_namespace(ga, gb)
    if not bool(xp.all(xp.isfinite(ga))):
        raise NonFiniteError("src: contains NaN or infinity (or values whose squares overflow)")
    if not bool(xp.all(xp.isfinite(gb))):
        raise NonFiniteError("dst: contains NaN or infinity (or values whose squares overflow)")


# --------------------------------------------------------------------------
# shared pieces
# --------------------------------------------------------------------------
def _weighted_rmse(
    a: Array, b: Array, w: Array | None, comps: Array, s: Array | None,
    ma: Array | None, mb: Array | None, wsum: Array,
) -> Array:
    """sqrt(sum w |b - (s R a + t)|^2 / sum w), evaluated on centred data.

    With centred points the residual is (b - mb) - s R (a - ma) (t = mb - s R ma),
    so large offsets cancel before the rotation, not after.
    """
    xp = fast_namespace(a, b)
    rt = xp.matrix_transpose(K.rotor_to_matrix(comps))
    n = a.shape[-2]
    total = None
    block = _rigid._BLOCK
    for lo in range(0, n, block):
        hi = min(lo + block, n)
        ab, bb = (a, b) if hi - lo == n else (a[..., lo:hi, :], b[..., lo:hi, :])
        if ma is not None:
            ab = ab - ma[..., None, :]
            bb = bb - mb[..., None, :]
        pred = xp.matmul(ab, rt)
        if s is not None:
            pred = pred * s[..., None, None]
        r = bb - pred
        sq = r * r
        if w is not None:
            sq = sq * (w if hi - lo == n else w[..., lo:hi])[..., None]
        # one reduction over a contiguous axis (numpy reduces a length-3 last axis slowly)
        part = xp.sum(xp.reshape(sq, tuple(sq.shape[:-2]) + (3 * (hi - lo),)), axis=-1)
        total = part if total is None else total + part
    safe = xp.where(wsum > 0, wsum, xp.ones_like(wsum))
    return xp.sqrt(xp.where(wsum > 0, total / safe, xp.zeros_like(total)))


def _solve(m: Any, solver: str, tol: float, grad: bool) -> tuple:
    """Rotor entries, lambda_1 and conditioning of moment entries ``m``."""
    size = 1 if m.scalar else math.prod(m.batch)
    if solver == "qcp" or m.scalar or (solver == "auto" and not _rigid.use_eigh(m.ga, size)):
        return _rigid.qcp_entries(m, tol, grad)
    h, _, _, _, ga, gb = m.arrays()
    comps, lam, cond = _rigid.rotor_from_covariance(h, ga, gb, method="eigh")
    if m.scalar:
        return comps.tolist(), float(lam), float(cond)
    xp = m.xp
    return (_rigid._columns(xp, comps, size), xp.reshape(lam, (size,)),
            xp.reshape(cond, (size,)))


def _check_entries(m: Any) -> None:
    if not m.scalar:
        return _check_sums(m.ga, m.gb)
    ok_a, ok_b = math.isfinite(m.ga), math.isfinite(m.gb)
    if not ok_a:
        raise NonFiniteError("src: contains NaN or infinity (or values whose squares overflow)")
    if not ok_b:
        raise NonFiniteError("dst: contains NaN or infinity (or values whose squares overflow)")


def _pack(m: Any, entries: list) -> Array:
    """Entries -> (..., k) array of the batch shape."""
    if m.scalar:
        return np.array(entries)
    xp = m.xp
    return xp.reshape(xp.stack(entries, axis=-1), m.batch + (len(entries),))


def _unpack(m: Any, x: Any) -> Array:
    """A (P,) entry -> array of the batch shape (numpy scalar for one numpy problem)."""
    if m.scalar:
        return np.float64(x)
    return m.xp.reshape(x, m.batch)


def _fit(a: Array, b: Array, w: Array | None, scale: bool, solver: str, rmse: bool,
         center: bool) -> tuple:
    """Weighted rotation / rigid / similarity solve on moment entries.

    Returns arrays of the batch shape: (components, translation or None, scale,
    rmse or None, conditioning, finite). rmse: from the moments,
    sum w |b - s R a|^2 = G_b - 2 s lambda_1 + s^2 G_a (centred for rigid
    problems), which costs nothing but carries an absolute error ~eps G; it is
    used when the residual exceeds 1e8 eps G for every problem (relative rmse
    error below ~1e-5 even with sqrt(N) growth of the summation error), i.e.
    noisy float64 data. Otherwise (noise-free data, float32) the residuals are
    evaluated point by point (one more blocked pass). Performance branch only:
    both give the rmse to the stated accuracy.
    """
    m = _rigid.moment_entries(a, b, w, center=center)
    _check_entries(m)
    o = m.o
    grad = type(a) is not np.ndarray and bool(
        is_torch(a) and (a.requires_grad or b.requires_grad
                         or (w is not None and w.requires_grad)))
    e = eps(a)
    q, lam, cond = _solve(m, solver, _rigid.degenerate_tolerance(a), grad)
    ga, gb = m.ga, m.gb
    if scale:
        s = o.where(ga > 0, lam / o.where(ga > 0, ga, 1.0), 1.0)
    else:
        s = 1.0 if m.scalar else m.xp.ones_like(ga)
    t = None
    if center:
        rm = K._k_apply(q, m.ma)  # R abar R~ on the entries (floats or (P,) arrays)
        t = [mb - s * r for mb, r in zip(m.mb, rm)]
    comps = _pack(m, q)
    err = None
    if rmse:
        scl = gb + s * s * ga
        res = gb - 2.0 * s * lam + s * s * ga
        enough = res >= 1e8 * e * scl
        if m.scalar:
            wsum = m.wsum
            if enough:
                err = math.sqrt(res / wsum) if wsum > 0 else 0.0
        elif bool(m.xp.all(enough)):
            pos = m.wsum > 0
            err = m.xp.sqrt(o.where(pos, res / o.where(pos, m.wsum, 1.0), 0.0))
        if err is None:
            arr = m.arrays()
            err = _weighted_rmse(a, b, w, comps, None if not scale else _unpack(m, s),
                                 arr[1] if center else None, arr[2] if center else None,
                                 arr[3])
        else:
            err = _unpack(m, err)
    if m.scalar:
        vals = q + ([] if t is None else t) + [s, lam]
        finite = all(map(math.isfinite, vals)) and (err is None or math.isfinite(err))
        return comps, None if t is None else np.array(t), np.float64(s), err, np.float64(cond), finite
    xp = m.xp
    tt = None if t is None else _pack(m, t)
    fin = xp.isfinite(q[0]) & xp.isfinite(q[1]) & xp.isfinite(q[2]) & xp.isfinite(q[3])
    if t is not None:
        fin = fin & xp.isfinite(t[0]) & xp.isfinite(t[1]) & xp.isfinite(t[2])
    fin = xp.reshape(fin & xp.isfinite(s), m.batch)
    if err is not None:
        fin = fin & xp.isfinite(err)
    return comps, tt, _unpack(m, s), err, _unpack(m, cond), fin


def _status(xp: Any, cond: Array, nnz: Array, need: int, tol: float, finite: Any,
            reflection: Any = False) -> Array:
    # ``finite`` is a Python bool for one numpy problem (then so is every condition)
    return status_codes(xp, [
        ((not finite) if type(finite) is bool else ~finite, Status.NON_FINITE),
        (nnz < need, Status.INSUFFICIENT_WEIGHT),
        (cond < tol, Status.DEGENERATE),
        (reflection, Status.REFLECTION),
    ], like=cond)


def _reflection(a: Array, b: Array, w: Array | None, center: bool, scale: bool) -> Any:
    """Post-solve check: True where the best improper orthogonal map (a reflection)
    explains the data markedly better than the best rotation returned.

    With H = sum w (a - ma)(b - mb)^T (uncentred for rotations) and singular values
    s1 >= s2 >= s3, the best rotation attains lambda_p = s1 + s2 + sign(det H) s3 and the
    best reflection lambda_r = s1 + s2 - sign(det H) s3 (Umeyama 1991, section III), with
    residuals G_a + G_b - 2 lambda (rigid) or G_b - lambda^2 / G_a (similarity). Flagged
    where det H < 0, the reflection's residual is below a quarter of the rotation's and
    the difference is above 1e3 eps (G_a + G_b) (so a noise-free planar scene, which a
    reflection through its plane fits equally well, is never flagged).
    """
    xp = fast_namespace(a, b)
    # cheap gate: sign of det H from the raw moments (one batched matmul); only problems
    # whose determinant looks negative (reflections, and near-planar scenes, where the
    # raw-moment sign is noise) pay for the exact centred test below
    aw = a if w is None else a * w[..., None]
    h = xp.matmul(xp.matrix_transpose(aw), b)
    if center:
        # column sums as matmuls: numpy reduces a length-3 last axis slowly
        if w is None:
            row = xp.ones((1, int(a.shape[-2])), dtype=a.dtype, device=_device(a))
            ws = float(a.shape[-2])
        else:
            row = w[..., None, :]
            ws = xp.where(xp.sum(w, axis=-1) > 0, xp.sum(w, axis=-1), 1.0)[..., None, None]
        sa, sb = xp.matmul(row, a), xp.matmul(row, b)  # (..., 1, 3)
        h = h - xp.matrix_transpose(sa) * sb / ws
    neg = _det_sign(xp, h) < 0
    if not bool(xp.any(neg)):
        return False if (xp is np and neg.ndim == 0) else neg
    wcol = None if w is None else w[..., None]
    if center:
        ws = xp.sum(w, axis=-1) if w is not None else float(a.shape[-2])
        wsafe = xp.where(ws > 0, ws, xp.ones_like(ws)) if w is not None else ws
        ma = (xp.sum(a * wcol, axis=-2) if w is not None else xp.sum(a, axis=-2))
        mb = (xp.sum(b * wcol, axis=-2) if w is not None else xp.sum(b, axis=-2))
        if w is not None:
            ma, mb = ma / wsafe[..., None], mb / wsafe[..., None]
        else:
            ma, mb = ma / wsafe, mb / wsafe
        a = a - ma[..., None, :]
        b = b - mb[..., None, :]
    aw = a if w is None else a * wcol
    h = xp.matmul(xp.matrix_transpose(aw), b)
    neg = _det_sign(xp, h) < 0
    ga = xp.sum(aw * a, axis=(-2, -1))
    gb = xp.sum((b * b) if w is None else (b * b) * wcol, axis=(-2, -1))
    sv = xp.linalg.svdvals(h)
    lam_r = xp.sum(sv, axis=-1)
    lam_p = lam_r - 2.0 * sv[..., 2]
    if scale:
        gsafe = xp.where(ga > 0, ga, xp.ones_like(ga))
        res_p, res_r = gb - lam_p * lam_p / gsafe, gb - lam_r * lam_r / gsafe
    else:
        res_p, res_r = ga + gb - 2.0 * lam_p, ga + gb - 2.0 * lam_r
    out = neg & (res_r < 0.25 * res_p) & (res_p - res_r > 1e3 * eps(a) * (ga + gb))
    return bool(out) if (xp is np and out.ndim == 0) else out


def _det_sign(xp: Any, h: Array) -> Array:
    """det of (..., 3, 3) H after dividing by its largest entry (no overflow): the sign."""
    hm = xp.max(xp.reshape(xp.abs(h), tuple(h.shape[:-2]) + (9,)), axis=-1)
    h = h / xp.where(hm > 0, hm, xp.ones_like(hm))[..., None, None]
    return (h[..., 0, 0] * (h[..., 1, 1] * h[..., 2, 2] - h[..., 1, 2] * h[..., 2, 1])
            - h[..., 0, 1] * (h[..., 1, 0] * h[..., 2, 2] - h[..., 1, 2] * h[..., 2, 0])
            + h[..., 0, 2] * (h[..., 1, 0] * h[..., 2, 1] - h[..., 1, 1] * h[..., 2, 0]))


def _empty_fields(xp: Any, a: Array, batch: tuple, n: int) -> tuple[dict[str, Any], Array, Array]:
    """Result fields of an empty batch (some batch dim 0): arrays of the right shapes."""
    dev = _device(a)
    z = xp.zeros(batch, dtype=a.dtype, device=dev)
    zi = xp.zeros(batch, dtype=xp.int64, device=dev)
    fields = dict(
        rotor=Rotor(xp.zeros(batch + (4,), dtype=a.dtype, device=dev) + xp.asarray(
            [1.0, 0.0, 0.0, 0.0], dtype=a.dtype, device=dev)),
        rmse=z, success=xp.zeros(batch, dtype=xp.bool, device=dev), status=zi,
        conditioning=z, weights=xp.zeros(batch + (n,), dtype=a.dtype, device=dev),
        inliers=xp.zeros(batch + (n,), dtype=xp.bool, device=dev), num_inliers=zi,
        num_iterations=zi,
    )
    return fields, xp.zeros(batch + (3,), dtype=a.dtype, device=dev), xp.ones(
        batch, dtype=a.dtype, device=dev)


def _zeros_int(xp: Any, batch: tuple, like: Array) -> Array:
    if batch == () and xp is np:
        return np.int64(0)
    return xp.zeros(batch, dtype=xp.int64, device=_device(like))


_ONE = np.ones(1)
_TRUE = np.ones(1, dtype=bool)
_ONE.flags.writeable = False  # so no view of them can be made writeable
_TRUE.flags.writeable = False
_VIEWS: dict = {}  # read-only constant views, shared (they cannot be written)


def _constant_view(xp: Any, one: np.ndarray, like: Array, batch: tuple, n: int) -> Array:
    """A read-only (batch..., n) view of one value (no O(batch x N) write)."""
    if xp is np:
        key = (one.dtype, batch, n)
        view = _VIEWS.get(key)
        if view is None:
            if len(_VIEWS) > 64:
                _VIEWS.clear()
            view = np.ndarray(batch + (n,), dtype=one.dtype, buffer=one,
                              strides=(0,) * (len(batch) + 1))
            view.flags.writeable = False
            _VIEWS[key] = view
        return view
    dtype = xp.bool if one.dtype == bool else like.dtype
    return xp.broadcast_to(xp.ones((), dtype=dtype, device=_device(like)), batch + (n,))


def _weights_out(xp: Any, w: Array | None, like: Array, batch: tuple, n: int) -> Array:
    # without weights: a read-only broadcast view of 1.0
    if w is None:
        return _constant_view(xp, _ONE, like, batch, n)
    return w


def _rigid_core(a: Array, b: Array, w: Array | None, scale: bool, solver: str, rmse: bool = True):
    """Weighted rigid / similarity solve: (rotor, t, s, rmse or None, conditioning)."""
    comps, t, s, err, cond, _ = _fit(a, b, w, scale, solver, rmse, True)
    return comps, t, s, err, cond


def _count(xp: Any, w: Array | None, batch: tuple, n: int, like: Array) -> tuple[Array, Array]:
    if w is None:  # read-only broadcast views: no O(batch x N) pass
        inl = _constant_view(xp, _TRUE, like, batch, n)
        if batch == () and xp is np:
            return inl, np.int64(n)
        return inl, xp.full(batch, n, dtype=xp.int64, device=_device(like))
    inl = w > 0
    return inl, xp.sum(xp.astype(inl, xp.int64), axis=-1)


# Rotors the kernels return are unit by construction: skip Rotor's validating pass.
_rotor = Rotor._unit


_NP_FLOATS = (np.dtype(np.float64), np.dtype(np.float32))


def _result(cls: type, fields: dict) -> Any:
    """A frozen result built without its generated ``__init__`` (one ``object.__setattr__``
    per field costs ~4 us for these 12 fields, a quarter of a whole N = 10 fit); only for
    the native fast path, whose fields are complete and already of the right types."""
    obj = object.__new__(cls)
    obj.__dict__.update(fields)
    return obj


def _lead(shape: tuple, tail: int, batch: tuple) -> int | None:
    """Rows of an operand of batch ``shape[:-tail]`` in a call of batch ``batch``: its
    element count when it equals ``batch`` (or is one element, shared), else None."""
    lead = shape[: len(shape) - tail]
    if lead == batch:
        return math.prod(lead)
    return 1 if math.prod(lead) == 1 and len(lead) <= len(batch) else None


def _native_call(src: Any, dst: Any, weights: Any, min_points: int) -> tuple | None:
    """The inputs of the native fast path, or None when the call must take the general
    path (which then converts, checks and raises as the reference does).

    O(1): types, dtypes, ndim, shapes, contiguity; every pass over the data (finiteness,
    weight checks, magnitudes, the fit) happens inside the one native call. Returns
    ``(nat, a, b, w, batch, like)`` with numpy views ``a``, ``b``, ``w`` (CPU tensors
    through ``.numpy()``) and ``like`` the torch tensor to convert results back to, or
    None for numpy input.
    """
    ts = type(src)
    if (ts is np.ndarray and type(dst) is np.ndarray and weights is None and src.ndim == 2
            and src.shape == dst.shape and src.shape[1] == 3 and src.shape[0] >= min_points
            and src.dtype in _NP_FLOATS and dst.dtype == src.dtype and native_enabled()):
        # one plain numpy problem (the binding copies non-contiguous input itself)
        nat = _native.get()
        return None if nat is None else (nat, src, dst, None, (), None)
    like = None
    if ts is np.ndarray:
        if type(dst) is not np.ndarray or (weights is not None and type(weights) is not np.ndarray):
            return None
        a, b, w = src, dst, weights
    elif ts.__module__.startswith("torch"):
        if type(dst) is not ts or (weights is not None and type(weights) is not ts):
            return None
        for x in (src, dst, weights):
            if x is not None and (x.device.type != "cpu" or x.requires_grad):
                return None
        if not (src.dtype == dst.dtype and str(src.dtype) in ("torch.float32", "torch.float64")):
            return None
        like = src
        a, b = src.numpy(), dst.numpy()
        w = None if weights is None else weights.numpy()
    else:
        return None
    dt = a.dtype
    if dt not in _NP_FLOATS or b.dtype != dt or (w is not None and w.dtype != dt):
        return None
    sa, sb = a.shape, b.shape
    if len(sa) < 2 or len(sb) < 2 or sa[-1] != 3 or sb[-1] != 3:
        return None
    n = sa[-2]
    if sb[-2] != n or n < min_points or (w is not None and (w.ndim < 1 or w.shape[-1] != n)):
        return None
    ba, bb = sa[:-2], sb[:-2]
    batch = ba if len(ba) >= len(bb) else bb
    if w is not None and w.ndim - 1 > len(batch):
        batch = w.shape[:-1]
    if math.prod(batch) == 0 or _lead(sa, 2, batch) is None or _lead(sb, 2, batch) is None or (
            w is not None and _lead(w.shape, 1, batch) is None):
        return None
    nat = _native.get() if native_enabled() else None
    if nat is None:
        return None
    if not a.flags.c_contiguous:
        a = np.ascontiguousarray(a)
    if not b.flags.c_contiguous:
        b = np.ascontiguousarray(b)
    if w is not None and not w.flags.c_contiguous:
        w = np.ascontiguousarray(w)
    return nat, a, b, w, batch, like


_ND = np.ndarray
_KINDS = ("rotation", "rigid", "similarity")  # by native mode
_UNWEIGHTED: dict = {}  # n -> read-only (weights, inliers) views of one problem
_UNWEIGHTED1: dict = {}  # n -> the same of a (1, n) batch of one


def _unweighted_views(cache: dict, batch: tuple, n: int) -> tuple:
    v = cache.get(n)
    if v is None:
        if len(cache) > 256:
            cache.clear()
        v = cache[n] = (_constant_view(np, _ONE, None, batch, n),
                        _constant_view(np, _TRUE, None, batch, n))
    return v


def _frozen(x: np.ndarray) -> np.ndarray:
    x.flags.writeable = False
    return x


def _single_layouts() -> tuple:
    """What ``rigid_single`` builds the two result layouts from (cpp/bind/rigid_single.cpp):
    np.empty shapes of the output block (10 floats [q (4), t (3), s, rmse, conditioning],
    then the d x d covariance), the keys that cut it into fields, the covariance shapes, and
    the shared values of the int fields (immutable numpy scalars for one (N, 3) problem;
    read-only (1,) arrays for a (1, N, 3) batch, as the constant weight views)."""
    dims = [COVARIANCE_DIM[k] for k in _KINDS]
    scalar = ((10,) + tuple(10 + d * d for d in dims),
              (slice(0, 4), slice(4, 7), 7, 8, 9, slice(10, None)),
              tuple((d, d) for d in dims),
              tuple(np.int64(k) for k in range(64)),
              (np.True_,) + (np.False_,) * 63,
              tuple(np.int64(k) for k in range(1025)),
              np.int64, np.int64(0), np.float64(0.0),
              _UNWEIGHTED, lambda n: _unweighted_views(_UNWEIGHTED, (), n))
    all_ = slice(None)
    one = ((1, 10),) + tuple((1, 10 + d * d) for d in dims)
    batch = (one,
             ((all_, slice(0, 4)), (all_, slice(4, 7)), (all_, 7), (all_, 8), (all_, 9),
              (0, slice(10, None))),
             tuple((1, d, d) for d in dims),
             tuple(_frozen(np.array([k], dtype=np.int64)) for k in range(64)),
             (_frozen(np.array([True])),) + (_frozen(np.array([False])),) * 63,
             tuple(_frozen(np.array([k], dtype=np.int64)) for k in range(1025)),
             lambda k: np.array([k], dtype=np.int64), _frozen(np.zeros(1, dtype=np.int64)),
             _frozen(np.zeros(1)),
             _UNWEIGHTED1, lambda n: _unweighted_views(_UNWEIGHTED1, (1,), n))
    return scalar, batch


_SINGLE: list = [None, None]  # [native module, its rigid_single once set up]


def _single_fn(nat: Any) -> Any:
    nat.rigid_single_setup(Rotor, RotationEstimate, RigidEstimate, _native_failed, np.empty,
                           *_single_layouts())
    _SINGLE[:] = [nat, nat.rigid_single]
    return _SINGLE[1]


def _single(src: Any, dst: Any, weights: Any, mode: int, cov: bool) -> Any:
    """One numpy problem, src and dst (N, 3) (weights None or (N,)) or a batch of one
    (1, N, 3) (weights None or (1, N)), by one native call that also builds the result
    (``rigid_single``), or None when the inputs do not have that exact structure
    (C-contiguous float32 / float64 of one dtype, N large enough): then the general path
    converts or raises. Callers pass numpy arrays (or None weights).

    O(1) in Python: the binding checks the structure, fits, and fills the result's
    ``__dict__`` from one float64 output array (views: rotor components, translation;
    numpy scalars or (1,) views: scale, rmse, conditioning) and shared int values; a
    (1, N, 3) batch gets the batched call's (1,)-shaped fields. NaN / inf data raise the
    reference path's typed error (``_native_failed``).
    """
    nat = _native.get()
    if nat is None:
        return None
    fn = _SINGLE[1] if _SINGLE[0] is nat else _single_fn(nat)
    return fn(src, dst, weights, mode, cov)


def _native_failed(a: np.ndarray, b: np.ndarray, w: np.ndarray | None, bad_weights: bool) -> None:
    """Raise the reference path's error for data the kernel reported as invalid."""
    if bad_weights and w is not None:
        check_weights(w)  # raises OptionError / NonFiniteError naming ``weights``
    native3d.raise_non_finite(a, b)


def _native_call_converted(src: Any, dst: Any, weights: Any, min_points: int, what: str
                           ) -> tuple | None:
    """:func:`_native_call` on inputs it does not take as given (lists, integer or mixed
    dtypes) after the general path's conversion and shape checks (``correspondences``,
    which raises the typed errors): such a call gets the one native call a numpy float
    caller gets, not the reference path with numpy passes around a kernel. None where the
    converted inputs still do not fit (a device tensor, broadcasting it cannot express):
    the reference path."""
    call = _native_call(src, dst, weights, min_points)
    if call is not None or not native_enabled():
        return call
    a, b, w, _ = _prepare(src, dst, weights, min_points, what)
    return _native_call(a, b, w, min_points)


def _native_estimate(call: tuple, mode: int, cls: type, cov: bool = False) -> Any:
    """estimate_rotation / estimate_rigid (least squares) by one native call
    (``rigid::estimate``: the checks, the rescaling, the fit, the reflection check and the
    statuses), the result built from its outputs with no pass over the points."""
    nat, a, b, w, batch, like = call
    n = a.shape[-2]
    if batch == () and like is None:  # one numpy problem: numpy scalars back
        one = _single(np.ascontiguousarray(a), np.ascontiguousarray(b),
                      None if w is None else np.ascontiguousarray(w), mode, cov)
        if one is not None:
            return one
    A = a.reshape((_lead(a.shape, 2, batch), n, 3))
    Bm = b.reshape((_lead(b.shape, 2, batch), n, 3))
    W = None if w is None else w.reshape((_lead(w.shape, 1, batch), n))
    tol32 = like is not None and str(like.dtype) == "torch.float32"
    q, t, s, rmse, cond, st, nnz, pos, kw, flags, cv = nat.rigid_estimate(A, Bm, W, mode, tol32,
                                                                          covariance=cov)
    if flags & 3:  # 1: bad weights, 2: some problem NON_FINITE
        _native_failed(A, Bm, W, bool(flags & 1))  # raises for NaN / inf data; an overflowing
        big = np.finfo(rmse.dtype).max  # result (finite data) keeps NON_FINITE, finite numbers
        rmse, s = (np.where(np.isfinite(x), x, big) for x in (rmse, s))
    wshape = batch + (n,)
    if W is None:
        wout = _constant_view(np, _ONE, a, batch, n)
        inl = _constant_view(np, _TRUE, a, batch, n)
    else:
        wout = np.broadcast_to(w, wshape)
        if flags & 4:  # some weights were rescaled by a power of two
            wout = wout / kw.reshape(batch)[..., None]
        if pos.shape[0] == math.prod(batch):
            inl = pos.reshape(wshape)
        else:  # one weight vector shared by every problem
            inl = np.broadcast_to(pos.reshape(n), wshape)
    st = st.reshape(batch)
    nnz = nnz.reshape(batch)
    fields = dict(
        rotor=q.reshape(batch + (4,)), rmse=rmse.reshape(batch), success=None, status=st,
        conditioning=cond.reshape(batch), weights=wout, inliers=inl, num_inliers=nnz,
        num_iterations=np.zeros(batch, dtype=np.int64), ransac_report=None,
        covariance=None if cv is None else cv.reshape(batch + cv.shape[1:]),
    )
    if cls is RigidEstimate:
        fields.update(translation=t.reshape(batch + (3,)), scale=s.reshape(batch))
    if like is not None:
        fields = _to_torch(fields, like)
    fields["success"] = fields["status"] == 0
    fields["rotor"] = _rotor(fields["rotor"])
    fields["noise_ratio"] = _zeros_like_field(fields["rmse"])
    return _result(cls, fields)


def _zeros_like_field(x: Any) -> Any:
    if type(x) is np.ndarray:
        return np.zeros(x.shape)
    return x.new_zeros(x.shape)


def _to_torch(fields: dict, like: Any) -> dict:
    """Numpy kernel outputs -> tensors of the input's dtype (bool / int64 kept)."""
    import torch

    out = {}
    for k, v in fields.items():
        if v is None or not isinstance(v, np.ndarray):
            out[k] = v
            continue
        if not v.flags.writeable or v.strides and 0 in v.strides:
            v = np.ascontiguousarray(v) if v.dtype == bool else np.array(v)
        x = torch.from_numpy(v)
        out[k] = x.to(like.dtype) if x.is_floating_point() else x
    return out


# --------------------------------------------------------------------------
# public entry points
# --------------------------------------------------------------------------
def _closed_form(
    src: Array, dst: Array, weights: Array | None, min_points: int, name: str,
    scale: bool, solver: str, rigid: bool,
) -> tuple[dict[str, Any], Array, Array]:
    """The closed-form least-squares fit shared by :func:`estimate_rotation` and
    :func:`estimate_rigid`: the common result fields, the translation and the scale."""
    a, b, w, batch = _prepare(src, dst, weights, min_points, name)
    _reference_weights(w)
    xp = fast_namespace(a, b)
    n = a.shape[-2]
    if math.prod(batch) == 0:
        return _empty_fields(xp, a, batch, n)
    # scale-invariant numerics: 1e-160 or 1e150 scenes are solved as unit scenes
    k = scale_factors(a, b)
    if k is not None:
        a, b = a / k[..., None, None], b / k[..., None, None]
    w = normalise_weights(w)
    comps, t, s, rmse, cond, finite = _fit(a, b, w, scale, solver, True, rigid)
    inl, nnz = _count(xp, w, batch, n, a)
    if k is not None:
        rmse = rmse * k
        t = None if t is None else t * k[..., None]
    refl = _reflection(a, b, w, rigid, scale)
    st = _status(xp, cond, nnz, min_points, _rigid.degenerate_tolerance(a), finite, refl)
    if not bool(xp.all(xp.isfinite(rmse))):  # an overflowing result: NON_FINITE, finite numbers
        ok = xp.isfinite(rmse)
        st = xp.where(ok, st, xp.asarray(int(Status.NON_FINITE), dtype=st.dtype))
        rmse = xp.where(ok, rmse, xp.asarray(xp.finfo(rmse.dtype).max, dtype=rmse.dtype))
    fields = dict(
        rotor=_rotor(comps),
        rmse=rmse,
        success=st == int(Status.OK),
        status=st,
        conditioning=cond,
        weights=_weights_out(xp, w, a, batch, n),
        inliers=inl,
        num_inliers=nnz,
        num_iterations=_zeros_int(xp, batch, a),
    )
    return fields, t, s


def estimate_rotation(
    src: Array,
    dst: Array,
    weights: Array | None = None,
    *,
    method: str = "lsq",
    ransac: Any = None,
    noise: Any = None,
    return_covariance: bool = False,
) -> RotationEstimate:
    """Rotor R with dst_i ~ R src_i R~ (a rotation about the origin, no translation).

    ``method="lsq"`` minimises sum_i w_i |dst_i - R src_i R~|^2 (equivalently
    the linearised rotor equation sum_i w_i |dst_i psi - psi src_i|^2 over
    |psi| = 1, which loses nothing): the largest eigenvector of Horn's K(H),
    H = sum w src dst^T, by QCP (Horn 1987; Theobald 2005). This equals Kabsch
    with the reflection fix and scipy's ``Rotation.align_vectors(dst, src,
    weights)`` -- note the order: scipy's ``align_vectors(a, b)`` maps b onto a.

    ``method="reciprocal"``: exactly three pairs, the exact reciprocal-frame
    solution psi_X = X + dst_k X src^k with the best of X in {1, e23, e31, e12}
    (docs/primer.md): exact for noise-free data at every angle including
    180 degrees; with noise it is not the least-squares rotor.

    Args:
        src: (..., N, 3) vectors in the source frame (any unit).
        dst: (..., N, 3) the matching vectors in the target frame.
        weights: (..., N) non-negative weights, or None for all ones. Zero
            weights remove points (padding for ragged batches).
        method: ``"lsq"`` (N >= 2) or ``"reciprocal"`` (N == 3).
        ransac: a :class:`gavision.robust.RansacOptions` to estimate robustly
            (delegates to ``gavision.robust.estimators.robust_estimate_rotation``).
        noise: None, or the noise standard deviation sigma per coordinate of dst
            (scalar or (...)): fills ``noise_ratio`` (reduced chi-square, ~1 when the
            residual is that noise). Least squares without RANSAC cannot tell noise
            from signal: unrelated point sets still give the best rotor, a finite rmse
            and success=True; ``noise_ratio`` >> 1 (or RANSAC) is how to tell.
        return_covariance: fill ``covariance`` (..., 3, 3) over d theta (R <- exp(d theta)
            R, radians): sigma^2 (J^T W J)^-1, sigma^2 = sum w r^2 / (3 n - 3); see
            :class:`RotationEstimate` (one more pass over src, hence opt-in).

    Returns:
        :class:`RotationEstimate`. Failures, per problem, never raise:
        DEGENERATE where the rotor is not unique (all vectors parallel, or
        conditioning below :func:`gavision.solvers.rigid.degenerate_tolerance`);
        the rotor is then still a unit rotor that attains the minimum (one
        member of the optimal family, from an ``eigh`` of K), or the identity
        when all weights or vectors are zero. INSUFFICIENT_WEIGHT with fewer
        than 2 (lsq) or 3 (reciprocal) non-zero weights. REFLECTION
        (reciprocal only) where det(dst frame) and det(src frame) differ in
        sign; the rotor is then Shepperd's rotor of M = B A^-1 (meaningless).
        For lsq the best proper rotation is returned and, where the best
        reflection fits markedly better (det H < 0, residual below a quarter of
        the rotation's), status REFLECTION and success=False.

    Raises:
        ShapeError: bad shapes, mismatched N, N < 2 (lsq) or N != 3 (reciprocal).
        NonFiniteError: NaN or infinity in src, dst or weights.
        OptionError: unknown method, negative weights.
        DTypeError: non-numeric input.

    Example:
        >>> import numpy as np
        >>> from gavision import Rotor
        >>> R = Rotor.from_quat([0.0, 0.0, np.sin(0.4), np.cos(0.4)])
        >>> a = np.random.default_rng(0).normal(size=(10, 3))
        >>> est = estimate_rotation(a, R.apply(a))
        >>> bool(est.success), round(float(est.rmse), 12)
        (True, 0.0)
    """
    if (ransac is None and type(src) is _ND and type(dst) is _ND and method == "lsq"
            and _dispatch._ENABLED and (weights is None or type(weights) is _ND)
            and (return_covariance is False or return_covariance is True)):
        # one numpy problem: O(1) Python around one native call
        est = _single(src, dst, weights, 0, return_covariance)
        if est is not None:
            return est if noise is None else _with_noise(est, noise, 3)
    check_choice("method", method, METHODS)
    cov = check_bool("return_covariance", return_covariance)
    ransac = as_ransac_options(ransac)
    if method == "lsq" and implicit.wants_grad(src, dst, weights):  # analytic backward
        est = implicit.rotation_with_grad(estimate_rotation, src, dst, weights, ransac=ransac)
        return _with_covariance(est, src, dst, "rotation") if cov else est
    if ransac is not None:
        est = _with_noise(robust_estimate_rotation(src, dst, weights, ransac), noise, 3)
        return _with_covariance(est, src, dst, "rotation") if cov else est
    if method == "lsq":
        call = _native_call_converted(src, dst, weights, 2, "estimate_rotation(method='lsq')")
        if call is not None:
            return _with_noise(_native_estimate(call, native3d.ROTATION, RotationEstimate, cov),
                               noise, 3)
    solver = "auto"
    if method == "reciprocal":
        est = _with_noise(_rotation_reciprocal(src, dst, weights), noise, 3)
        return _with_covariance(est, src, dst, "rotation") if cov else est
    fields, _, _ = _closed_form(
        src, dst, weights, 2, "estimate_rotation(method='lsq')", False, solver, False
    )
    est = _with_noise(RotationEstimate(**fields), noise, 3)
    return _with_covariance(est, src, dst, "rotation") if cov else est


def _with_noise(est: Any, noise: Any, params: int) -> Any:
    """The estimate with ``noise_ratio`` filled in from ``noise=`` (unchanged without)."""
    if noise is None:
        return est
    rm = est.rmse
    sig = check_noise(noise, rm if not isinstance(rm, np.generic) else np.asarray(rm),
                      tuple(getattr(rm, "shape", ())))
    ratio = noise_ratio(rm, est.num_inliers, sig, 3, params)
    return dataclasses.replace(est, noise_ratio=ratio)


def _with_covariance(est: Any, src: Any, dst: Any, kind: str) -> Any:
    """The estimate with ``covariance`` filled in by the reference formula
    (:func:`gavision.kernels.rigid.rigid_covariance`) at its rotor, translation, scale and
    final weights (``est.weights``: the inliers' weights after RANSAC, the IRLS weights
    after :func:`refine_rigid`); zeros for failed problems."""
    a, b = as_float(src, "src"), as_float(dst, "dst")
    like = est.rotor.components
    xp = fast_namespace(like)
    if fast_namespace(a, b) is not xp or a.dtype != like.dtype:
        a, b = (xp.asarray(x, dtype=like.dtype) for x in (a, b))
    t = getattr(est, "translation", None)
    sc = getattr(est, "scale", None)
    w = est.weights
    batch = tuple(like.shape[:-1])
    cv = rigid_covariance(est.rotor.components, None if t is None else xp.asarray(t),
                          None if sc is None else xp.asarray(sc), a, b,
                          xp.asarray(w, dtype=a.dtype), kind, xp.asarray(est.success))
    cv = xp.reshape(cv, batch + tuple(cv.shape[-2:]))
    return dataclasses.replace(est, covariance=cv)


def _rotation_reciprocal(src: Any, dst: Any, weights: Any) -> RotationEstimate:
    a, b, w, batch = _prepare(src, dst, weights, 3, "estimate_rotation(method='reciprocal')")
    _reference_weights(w)
    if a.shape[-2] != 3:
        raise ShapeError(
            f"src: method='reciprocal' needs exactly 3 pairs, got N = {a.shape[-2]}"
        )
    xp = fast_namespace(a, b)
    a = xp.broadcast_to(a, batch + (3, 3))
    b = xp.broadcast_to(b, batch + (3, 3))
    _check_entries_finite(xp, a, b)  # on the (tiny) inputs directly
    comps, valid, reflection = _rigid._rotor_from_frames(a, b)
    _num, det, size = _rigid._frame_det(a)
    pos = size > 0
    cond = xp.where(pos, xp.abs(det) / xp.where(pos, size, xp.ones_like(size)), xp.zeros_like(det))
    wsum = xp.sum(w, axis=-1) if w is not None else xp.full(batch, 3.0, dtype=a.dtype, device=_device(a))
    rmse = _weighted_rmse(a, b, w, comps, None, None, None, wsum)
    inl, nnz = _count(xp, w, batch, 3, a)
    finite = xp.all(xp.isfinite(comps), axis=-1) & xp.isfinite(rmse)
    st = status_codes(xp, [
        (~finite, Status.NON_FINITE),
        (nnz < 3, Status.INSUFFICIENT_WEIGHT),
        (reflection, Status.REFLECTION),
        (~valid, Status.DEGENERATE),
    ], like=a)
    return RotationEstimate(
        rotor=Rotor(comps),
        rmse=rmse,
        success=st == int(Status.OK),
        status=st,
        conditioning=cond,
        weights=_weights_out(xp, w, a, batch, 3),
        inliers=inl,
        num_inliers=nnz,
        num_iterations=xp.zeros(batch, dtype=xp.int64, device=_device(a)),
    )


def estimate_rigid(
    src: Array,
    dst: Array,
    weights: Array | None = None,
    *,
    scale: bool = False,
    ransac: Any = None,
    noise: Any = None,
    return_covariance: bool = False,
) -> RigidEstimate:
    """Rigid motion (or similarity) with dst_i ~ s R src_i R~ + t, least squares.

    Minimises sum_i w_i |dst_i - (s R src_i R~ + t)|^2 in closed form: centre
    with the weighted means (two-pass with a correction, so offsets of 1e6
    cost no accuracy), take the least-squares rotor of the centred points
    (QCP on Horn's K, see :func:`estimate_rotation`), then
    t = mean(dst) - s R mean(src) R~. With ``scale=True`` the scale is
    Umeyama's s = lambda_max(K) / sum w |src - mean(src)|^2 (Umeyama 1991,
    with the reflection fix); otherwise s = 1.

    Args:
        src: (..., N, 3) points in the source frame (any length unit).
        dst: (..., N, 3) matching points in the target frame (same unit).
        weights: (..., N) non-negative weights, or None; zeros pad ragged batches.
        scale: estimate a similarity (Umeyama) instead of a rigid motion.
        ransac: a :class:`gavision.robust.RansacOptions` to estimate robustly
            (delegates to ``gavision.robust.estimators.robust_estimate_rigid``).
        noise: None or the per-coordinate noise sigma of dst: fills ``noise_ratio``
            (see :func:`estimate_rotation`; least squares alone cannot tell noise
            from signal).
        return_covariance: fill ``covariance`` (..., 6, 6) (similarity: (..., 7, 7),
            log-scale last) over (d theta, d t[, d sigma]): sigma^2 (J^T W J)^-1 at the
            estimate, sigma^2 = sum w r^2 / (3 n - d), in closed form from the moments
            (one more pass over src, hence opt-in); see :class:`RigidEstimate`. With
            ``ransac=`` it is that of the final inliers' weights.

    Returns:
        :class:`RigidEstimate` (translation in dst units, rmse in dst units).
        Per-problem failures: DEGENERATE for collinear (or coincident) points
        (the rotor about the line is not determined; the rotor returned
        attains the minimum, from an ``eigh`` of K), INSUFFICIENT_WEIGHT with
        fewer than 3 non-zero weights, REFLECTION where the best reflection
        fits markedly better than the best rotation (which is returned).
        Failed problems have finite values.

    Raises:
        ShapeError: bad shapes, mismatched N, N < 3 (too few points).
        NonFiniteError: NaN or infinity in src, dst or weights.
        OptionError: negative weights.

    Example:
        >>> import numpy as np
        >>> from gavision import Rotor
        >>> R = Rotor.from_quat([0.0, np.sin(1.0), 0.0, np.cos(1.0)])
        >>> a = np.random.default_rng(0).normal(size=(10, 3))
        >>> est = estimate_rigid(a, 2.0 * R.apply(a) + [1.0, 2.0, 3.0], scale=True)
        >>> np.round(est.translation, 10).tolist(), round(float(est.scale), 10)
        ([1.0, 2.0, 3.0], 2.0)
    """
    if (ransac is None and type(src) is _ND and type(dst) is _ND and _dispatch._ENABLED
            and (weights is None or type(weights) is _ND) and (scale is False or scale is True)
            and (return_covariance is False or return_covariance is True)):
        # one numpy problem: O(1) Python around one native call (no gradients, no compiling)
        est = _single(src, dst, weights, 2 if scale else 1, return_covariance)
        if est is not None:
            return est if noise is None else _with_noise(est, noise, 7 if scale else 6)
    check_bool("scale", scale)
    cov = check_bool("return_covariance", return_covariance)
    params = 7 if scale else 6
    ransac = as_ransac_options(ransac)
    mode = native3d.SIMILARITY if scale else native3d.RIGID
    numpy_in = type(src) is _ND and type(dst) is _ND and (weights is None or type(weights) is _ND)
    if ransac is None and numpy_in:  # numpy: no gradients, no compilation; one native try
        call = _native_call_converted(src, dst, weights, 3, "estimate_rigid")
        if call is not None:
            return _with_noise(_native_estimate(call, mode, RigidEstimate, cov), noise, params)
    kind = "similarity" if scale else "rigid"
    if ransac is None and compiled.compiling(src, dst, weights) and not cov:  # one node
        return compiled.estimate_rigid(src, dst, weights, scale)
    if implicit.wants_grad(src, dst, weights):  # analytic backward
        est = implicit.rigid_with_grad(estimate_rigid, src, dst, weights, scale=scale,
                                       ransac=ransac)
        return _with_covariance(est, src, dst, kind) if cov else est
    if ransac is not None:
        est = _with_noise(robust_estimate_rigid(src, dst, weights, scale, ransac), noise, params)
        return _with_covariance(est, src, dst, kind) if cov else est
    call = None if numpy_in else _native_call_converted(src, dst, weights, 3, "estimate_rigid")
    if call is not None:
        return _with_noise(_native_estimate(call, mode, RigidEstimate, cov), noise, params)
    solver = "auto"
    fields, t, s = _closed_form(src, dst, weights, 3, "estimate_rigid", scale, solver, True)
    est = _with_noise(RigidEstimate(**fields, translation=t, scale=s), noise, params)
    return _with_covariance(est, src, dst, kind) if cov else est


_LOSS_CODES = {"l2": 0, "huber": 1, "cauchy": 2}  # rigid::Loss in cpp/include/gavision/rigid.h


def _refine_native(nat: Any, a: Array, b: Array, w0: Array | None, batch: tuple, init: Any,
                   scale: bool, loss: str, loss_scale: float, max_iterations: int,
                   tol: float) -> RigidEstimate:
    """:func:`refine_rigid`'s IRLS by the native kernel (kernels/native3d.py), same fields."""
    out = native3d.refine(nat, a, b, w0, batch, init, scale, _LOSS_CODES[loss],
                          float(loss_scale), max_iterations, tol, check_weights)
    comps, t, s, rmse, cond, st, iters, w, inl, ninl = out
    return RigidEstimate(
        rotor=_rotor(comps), rmse=rmse, success=st == int(Status.OK), status=st,
        conditioning=cond, weights=w, inliers=inl, num_inliers=ninl, num_iterations=iters,
        translation=t, scale=s,
    )


def refine_rigid(
    src: Array,
    dst: Array,
    init: RigidEstimate | None = None,
    weights: Array | None = None,
    *,
    loss: str = "cauchy",
    loss_scale: float = 1.0,
    scale: bool = False,
    max_iterations: int = 50,
    tolerance: float | None = None,
    noise: Any = None,
    dst_normals: Array | None = None,
    return_covariance: bool = False,
) -> RigidEstimate:
    """Robust rigid / similarity fit by iteratively reweighted least squares.

    Minimises sum_i w_i rho(|dst_i - (s R src_i R~ + t)|^2) for a robust loss
    rho of :mod:`gavision.losses` ("l2", "huber", "cauchy", scale
    ``loss_scale`` in dst units). Each iteration sets the weights
    w_i rho'(r_i^2) at the current estimate and solves the weighted problem in
    closed form (:func:`estimate_rigid`); every IRLS step does not increase
    the robust cost. Iteration stops per problem (converged problems are
    frozen while the others continue) when the step
    angle(R_new, R_old) + |t_new - t_old| / L + |s_new - s_old| / s_old
    is at most ``tolerance`` (L = weighted RMS radius of the centred dst).

    Args:
        src, dst: (..., N, 3) correspondences, as :func:`estimate_rigid`.
        init: a :class:`RigidEstimate` to start from (its rotor, translation
            and scale are used), or None to start from ``estimate_rigid``.
            IRLS converges to the nearest minimum of a non-convex robust cost:
            with many gross outliers start from a RANSAC estimate.
        weights: (..., N) non-negative prior weights (multiplying the robust ones).
        loss: "l2", "huber" or "cauchy".
        loss_scale: positive residual scale c of the loss, units of dst.
        scale: estimate a similarity.
        max_iterations: IRLS iterations at most (>= 1).
        tolerance: step size at which a problem has converged; None means
            max(1e-10, 100 eps) (1e-10 in float64, 1.2e-5 in float32).
        noise: None or the per-coordinate noise sigma: fills ``noise_ratio`` from the
            final weighted rmse and the inlier count (see :func:`estimate_rotation`).
        dst_normals: None, or (..., N, 3) normals at dst: then the cost is point-to-plane,
            sum_i w_i rho((n_i . (R src_i R~ + t - dst_i))^2), solved by
            :func:`gavision.motor_estimation.refine_point_to_plane` (Gauss-Newton / IRLS
            to convergence; rigid only, ``scale=True`` raises OptionError; ``noise`` is
            not used there).
        return_covariance: fill ``covariance`` as :func:`estimate_rigid` does, with the
            final weights (prior x robust) as W (point-to-point only).

    Returns:
        :class:`RigidEstimate` with ``weights`` = prior x robust weights at the
        final estimate, ``rmse`` = sqrt(sum weights r^2 / sum weights) with those
        weights, ``inliers`` = prior weight > 0 and residual <= 3 loss_scale,
        ``num_iterations`` = IRLS iterations per problem. A problem still moving
        after ``max_iterations`` gets ``status=NO_CONVERGENCE`` and
        ``success=False`` (its values are the last iterate, finite and usually
        close); DEGENERATE / INSUFFICIENT_WEIGHT as :func:`estimate_rigid`, from
        the final weighted solve.

    Raises:
        as :func:`estimate_rigid`; OptionError for a bad loss, loss_scale,
        max_iterations or tolerance; DTypeError for an init of the wrong type.
    """
    if check_bool("return_covariance", return_covariance):
        if dst_normals is not None:
            raise OptionError("return_covariance: not available for point-to-plane (dst_normals)")
        est = refine_rigid(src, dst, init, weights, loss=loss, loss_scale=loss_scale, scale=scale,
                           max_iterations=max_iterations, tolerance=tolerance, noise=noise)
        return _with_covariance(est, src, dst, "similarity" if scale is True else "rigid")
    if dst_normals is not None:  # point-to-plane (motor module; it checks the options)
        check_bool("scale", scale)
        if scale:
            raise OptionError("scale: point-to-plane refinement (dst_normals) is rigid only")
        if init is not None and not (type(getattr(init, "components", None)) is np.ndarray
                                     and type(src) is np.ndarray and type(dst) is np.ndarray
                                     and (weights is None or type(weights) is np.ndarray)):
            # a torch init with numpy points gives torch results (an all-numpy call, e.g. a
            # Motor init, has nothing to follow)
            src, dst, weights = follow_torch(("src", "dst", "weights"), (src, dst, weights), init)
        return refine_point_to_plane(src, dst, dst_normals, init, weights, loss=loss,
                                     loss_scale=loss_scale, max_iterations=max_iterations,
                                     tolerance=tolerance)
    loss_scale = check_loss(loss, loss_scale)
    max_iterations = check_int("max_iterations", max_iterations, 1)
    check_bool("scale", scale)
    tolerance = check_tolerance("tolerance", tolerance)
    # mixed inputs: a torch init with numpy points gives torch results, like torch points
    src, dst, weights = follow_torch(("src", "dst", "weights"), (src, dst, weights), init)
    if implicit.wants_grad(src, dst, weights):  # implicit-function backward
        return implicit.refine_rigid_with_grad(
            refine_rigid, src, dst, init, weights, loss=loss, loss_scale=loss_scale,
            scale=scale, max_iterations=max_iterations, tolerance=tolerance)
    if isinstance(init, Similarity):
        init = SimpleNamespace(rotor=init.rotor, translation=init.translation, scale=init.scale)
    elif isinstance(init, Pose):
        one = np.ones(tuple(init.translation.shape[:-1]))
        init = SimpleNamespace(rotor=init.rotor, translation=init.translation, scale=one)
    elif init is not None and not isinstance(init, RigidEstimate):
        raise DTypeError(
            f"init: expected a RigidEstimate, Pose, Similarity or None, got {type(init).__name__}"
        )
    if init is not None:  # a NaN start would otherwise be iterated into a "converged" fit
        for name, v in (("init.rotor", init.rotor.components),
                        ("init.translation", init.translation), ("init.scale", init.scale)):
            check_finite(as_float(v, name), name)
    solver = "auto"
    a, b, w0, batch = _prepare(src, dst, weights, 3, "refine_rigid")
    xp = fast_namespace(a, b)
    n = a.shape[-2]
    if math.prod(batch) == 0:
        fields, t0, s0 = _empty_fields(xp, a, batch, n)
        return RigidEstimate(**fields, translation=t0, scale=s0)
    tol = max(1e-10, 100.0 * eps(a)) if tolerance is None else tolerance
    if init is None:
        nat = native_for(a, b, w0)
        if nat is not None:  # the whole IRLS loop, initial fit included, in one native call
            # the kernel also makes the reflection check (rigid.h refine)
            return _with_noise(_refine_native(
                nat, a, b, w0, batch, None, scale, loss, loss_scale, max_iterations, tol),
                noise, 7 if scale else 6)
    if init is None:  # the reference path from here on
        _reference_weights(w0)
        comps, t, s, _, cond = _rigid_core(a, b, w0, scale, solver, rmse=False)
    else:
        comps = as_float(init.rotor.components, "init.rotor", like=a)
        t = as_float(init.translation, "init.translation", like=a)
        s = as_float(init.scale, "init.scale", like=a)
        if fast_namespace(comps) is not xp or comps.dtype != a.dtype:
            comps, t, s = (xp.asarray(x, dtype=a.dtype) for x in (comps, t, s))
        if not scale:
            s = xp.ones_like(s)
        got = broadcast_batch(
            ("init.rotor", "init.translation", "init.scale", "src/dst/weights"),
            tuple(comps.shape[:-1]), tuple(t.shape[:-1]), tuple(s.shape), batch,
        )
        if got != batch:
            raise ShapeError(f"init: batch shape {got} is larger than the problems' {batch}")
        cond = xp.ones(batch, dtype=a.dtype, device=_device(a))
    comps = xp.broadcast_to(comps, batch + (4,))
    t = xp.broadcast_to(t, batch + (3,))
    s = xp.broadcast_to(s, batch)
    wprior = _weights_out(xp, w0, a, batch, n)
    if init is not None:
        nat = native_for(a, b, w0, comps, t, s)
        if nat is not None:  # the whole IRLS loop in one native call
            return _with_noise(_refine_native(
                nat, a, b, w0, batch, (comps, t, s), scale, loss, loss_scale, max_iterations,
                tol), noise, 7 if scale else 6)
    if init is not None:  # (with init None, checked before the first fit)
        _reference_weights(w0)
    # length scale of the translation step: weighted RMS radius of dst
    _, _, _, wsum0, ga0, gb0 = _rigid.weighted_moments(a, b, w0, center=True)
    _check_sums(ga0, gb0)
    length = xp.sqrt(gb0 / xp.where(wsum0 > 0, wsum0, xp.ones_like(wsum0)))
    length = xp.where(length > 0, length, xp.ones_like(length))

    def sq_residuals(c: Array, tt: Array, ss: Array) -> Array:
        pred = ss[..., None, None] * K.rotor_apply(c[..., None, :], a) + tt[..., None, :]
        r = b - pred
        return xp.sum(r * r, axis=-1)

    active = xp.ones(batch, dtype=xp.bool, device=_device(a))
    iters = xp.zeros(batch, dtype=xp.int64, device=_device(a))
    for _ in range(max_iterations):
        wk = wprior * robust_weights(sq_residuals(comps, t, s), loss, loss_scale)
        c_new, t_new, s_new, _, cond_new = _rigid_core(a, b, wk, scale, solver, rmse=False)
        step = relative_angle(c_new, comps)
        step = step + xp.linalg.vector_norm(t_new - t, axis=-1) / length
        step = step + xp.abs(s_new - s) / xp.where(s != 0, xp.abs(s), xp.ones_like(s))
        comps = xp.where(active[..., None], c_new, comps)
        t = xp.where(active[..., None], t_new, t)
        s = xp.where(active, s_new, s)
        cond = xp.where(active, cond_new, cond)
        iters = iters + xp.astype(active, xp.int64)
        active = active & ~(step <= tol)
        if not bool(xp.any(active)):
            break
    sq = sq_residuals(comps, t, s)
    wfin = wprior * robust_weights(sq, loss, loss_scale)
    wsum = xp.sum(wfin, axis=-1)
    rmse = xp.sqrt(
        xp.where(wsum > 0, xp.sum(wfin * sq, axis=-1) / xp.where(wsum > 0, wsum, xp.ones_like(wsum)),
                 xp.zeros_like(wsum))
    )
    inl = (wprior > 0) & (sq <= (3.0 * float(loss_scale)) ** 2)
    nnz_w = xp.sum(xp.astype(wfin > 0, xp.int64), axis=-1)
    finite = xp.all(xp.isfinite(comps), axis=-1) & xp.all(xp.isfinite(t), axis=-1)
    finite = finite & xp.isfinite(rmse) & xp.isfinite(s)
    st = _status(xp, cond, nnz_w, 3, _rigid.degenerate_tolerance(a), finite)
    st = xp.where(active & (st == int(Status.OK)), xp.full_like(st, int(Status.NO_CONVERGENCE)), st)
    return _with_noise(_refine_reflection(RigidEstimate(
        rotor=Rotor(comps),
        rmse=rmse,
        success=st == int(Status.OK),
        status=st,
        conditioning=cond,
        weights=wfin,
        inliers=inl,
        num_inliers=xp.sum(xp.astype(inl, xp.int64), axis=-1),
        num_iterations=iters,
        translation=t,
        scale=s,
    ), a, b, scale), noise, 7 if scale else 6)


def _refine_reflection(est: RigidEstimate, a: Array, b: Array, scale: bool) -> RigidEstimate:
    """refine_rigid's post-solve reflection check, as :func:`estimate_rigid`'s: where the
    best reflection explains the final weighted problem markedly better than the rotation
    found, status REFLECTION and success=False (IRLS cannot leave the rotations)."""
    st = est.status
    xp = fast_namespace(a, b)
    refl = _reflection(a, b, est.weights, True, scale)
    # REFLECTION outranks NO_CONVERGENCE: IRLS started from a rotation may wander
    # without converging on mirrored data; the reflection is the reason
    movable = (st == int(Status.OK)) | (st == int(Status.NO_CONVERGENCE))
    if not bool(xp.any(xp.asarray(refl) & movable)):
        return est
    st = xp.where(xp.asarray(refl) & movable, xp.full_like(xp.asarray(st), int(Status.REFLECTION)),
                  st)
    return dataclasses.replace(est, status=st, success=st == int(Status.OK))


compiled.set_forward("estimate_rigid", estimate_rigid)
