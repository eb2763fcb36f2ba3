"""3D-3D registration: rotation, rigid motion and similarity from correspondences.

All entry points solve (tgt_from_src, REFERENCE section 1)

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

import math
from typing import Any

import array_api_compat
import numpy as np

from . import _kernels as K
from ._backend import as_float, broadcast_batch, eps, is_torch
from .errors import DTypeError, NonFiniteError, OptionError, ShapeError
from .losses import check_loss, robust_weights
from .metrics import relative_angle
from .results import RigidEstimate, RotationEstimate
from .robust.estimators import robust_estimate_rigid, robust_estimate_rotation
from .rotor import Rotor
from .solvers import rigid as _rigid
from .solvers.rigid import fast_namespace
from .status import Status
from .validation import correspondences, status_codes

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
    """Convert and check shapes cheaply (finiteness of src/dst is checked on the sums)."""
    a, b, w, _, batch = correspondences(
        src, dst, weights=weights, min_points=min_points, what=what, finite=False,
        broadcast=False,
    )
    return a, b, w, batch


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
    xp, size = m.xp, math.prod(m.batch)
    return (_rigid._columns(xp, comps, size), xp.reshape(lam, (size,)),
            xp.reshape(cond, (size,)))


def _check_entries(m: Any) -> None:
    if m.scalar:
        ok_a, ok_b = math.isfinite(m.ga), math.isfinite(m.gb)
    else:
        xp = m.xp
        ok_a, ok_b = bool(xp.all(xp.isfinite(m.ga))), bool(xp.all(xp.isfinite(m.gb)))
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


def _status(xp: Any, cond: Array, nnz: Array, need: int, tol: float, finite: Any) -> Array:
    # ``finite`` is a Python bool for one numpy problem (then so is every condition)
    return status_codes(xp, [
        ((not finite) if type(finite) is bool else ~finite, Status.NON_FINITE),
        (nnz < need, Status.INSUFFICIENT_WEIGHT),
        (cond < tol, Status.DEGENERATE),
    ], like=cond)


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
    xp = fast_namespace(a, b)
    n = a.shape[-2]
    comps, t, s, rmse, cond, finite = _fit(a, b, w, scale, solver, True, rigid)
    inl, nnz = _count(xp, w, batch, n, a)
    st = _status(xp, cond, nnz, min_points, _rigid.degenerate_tolerance(a), finite)
    fields = dict(
        rotor=Rotor(comps),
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
    (REFERENCE section 2): exact for noise-free data at every angle including
    180 degrees; with noise it is not the least-squares rotor.

    Args:
        src: (..., N, 3) vectors in the source frame (any unit).
        dst: (..., N, 3) the matching vectors in the target frame.
        weights: (..., N) non-negative weights, or None for all ones. Zero
            weights remove points (padding for ragged batches).
        method: ``"lsq"`` (N >= 2) or ``"reciprocal"`` (N == 3).
        ransac: a :class:`gavision.robust.RansacOptions` to estimate robustly
            (delegates to ``gavision.robust.estimators.robust_estimate_rotation``).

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
        For lsq the best proper rotation is returned even when the data are
        a reflection (the rmse shows it).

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
    if method not in METHODS:
        raise OptionError(f"method: expected one of {METHODS}, got {method!r}")
    if ransac is not None:
        return robust_estimate_rotation(src, dst, weights, ransac)
    solver = "auto"
    if method == "reciprocal":
        return _rotation_reciprocal(src, dst, weights)
    fields, _, _ = _closed_form(
        src, dst, weights, 2, "estimate_rotation(method='lsq')", False, solver, False
    )
    return RotationEstimate(**fields)


def _rotation_reciprocal(src: Any, dst: Any, weights: Any) -> RotationEstimate:
    a, b, w, batch = _prepare(src, dst, weights, 3, "estimate_rotation(method='reciprocal')")
    if a.shape[-2] != 3:
        raise ShapeError(
            f"src: method='reciprocal' needs exactly 3 pairs, got N = {a.shape[-2]}"
        )
    xp = fast_namespace(a, b)
    a = xp.broadcast_to(a, batch + (3, 3))
    b = xp.broadcast_to(b, batch + (3, 3))
    # finiteness on the (tiny) inputs directly
    if not bool(xp.all(xp.isfinite(a))):
        raise NonFiniteError("src: contains NaN or infinity")
    if not bool(xp.all(xp.isfinite(b))):
        raise NonFiniteError("dst: contains NaN or infinity")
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

    Returns:
        :class:`RigidEstimate` (translation in dst units, rmse in dst units).
        Per-problem failures: DEGENERATE for collinear (or coincident) points
        (the rotor about the line is not determined; the rotor returned
        attains the minimum, from an ``eigh`` of K), INSUFFICIENT_WEIGHT with
        fewer than 3 non-zero weights. Failed problems have finite values.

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
    if not isinstance(scale, bool):
        raise OptionError(f"scale: expected a bool, got {scale!r}")
    if ransac is not None:
        return robust_estimate_rigid(src, dst, weights, scale, ransac)
    solver = "auto"
    fields, t, s = _closed_form(src, dst, weights, 3, "estimate_rigid", scale, solver, True)
    return RigidEstimate(**fields, translation=t, scale=s)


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
    check_loss(loss, loss_scale)
    if isinstance(max_iterations, bool) or not isinstance(max_iterations, int) or max_iterations < 1:
        raise OptionError(f"max_iterations: expected an integer >= 1, got {max_iterations!r}")
    if not isinstance(scale, bool):
        raise OptionError(f"scale: expected a bool, got {scale!r}")
    if init is not None and not isinstance(init, RigidEstimate):
        raise DTypeError(f"init: expected a RigidEstimate or None, got {type(init).__name__}")
    solver = "auto"
    a, b, w0, batch = _prepare(src, dst, weights, 3, "refine_rigid")
    xp = fast_namespace(a, b)
    n = a.shape[-2]
    if tolerance is None:
        tol = max(1e-10, 100.0 * eps(a))
    else:
        try:
            tol = float(tolerance)
        except (TypeError, ValueError):
            tol = -1.0
        if not (tol > 0 and math.isfinite(tol)):
            raise OptionError(f"tolerance: expected a positive number, got {tolerance!r}")
    # length scale of the translation step: weighted RMS radius of dst
    _, _, _, wsum0, ga0, gb0 = _rigid.weighted_moments(a, b, w0, center=True)
    _check_sums(ga0, gb0)
    length = xp.sqrt(gb0 / xp.where(wsum0 > 0, wsum0, xp.ones_like(wsum0)))
    length = xp.where(length > 0, length, xp.ones_like(length))
    if init is None:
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
    return RigidEstimate(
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
    )

