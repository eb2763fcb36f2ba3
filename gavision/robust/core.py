"""Generic, vectorised RANSAC: the round loop and the report; knows no geometry.

The pieces live beside it: :mod:`.sampling` (counter-based generator, uniform and
PROSAC samplers), :mod:`.scoring` (MSAC, inlier counting), :mod:`.stopping` (the
hypergeometric stopping rule, the chance-support test), :mod:`.local_optimization`.

An :class:`Estimator` solves minimal samples, computes residuals and refits;
:func:`ransac` draws samples, scores hypotheses (MSAC or inlier counting),
applies the stopping rule, runs local optimisation (LO) and the final
refinement, and decides success honestly.

Vectorisation. A *round* solves and scores ``H`` hypotheses of every unfinished
problem at once. The first round has ``hypotheses_per_round`` hypotheses; each later
round is 4 times larger (fewer Python-level rounds when many hypotheses remain),
bounded by what the stopping rule can still need and by ``max_round_elements``
(problems x H x candidates x points, shared by the active problems). Problems of a
batch share the rounds; each stops when its own stopping rule fires, and later
rounds only carry the unfinished ones.

Only the valid candidates of a round are scored (padded to the largest count of the
chunk), and the core scores squared residuals (``squared_residuals`` when the estimator
offers it), so no square root is taken in the loop. The candidates are scored in
blocks of about ``SCORE_BLOCK`` residuals, so the residual temporaries stay in cache
instead of streaming whole (problems, H x candidates, N) arrays through memory.

Sequential semantics. Inside a round the stopping rule is applied hypothesis by
hypothesis (running best with strict improvement, then the first hypothesis at
which the iteration count reaches the required number), so with LO off the
result and ``num_iterations`` are exactly those of sequential RANSAC on the same
samples, whatever ``hypotheses_per_round`` and the block size are. LO runs once a
round on the new best model; when LO raised its support enough, the problem stops
at ``max(required(LO support), position of that best + 1)`` within the round (the
later hypotheses of the round did not beat the best).

Final step. The best model's residuals and, when the estimator's ``refine`` is its
``refit``, LO's last (rejected) refit on the same inliers are reused instead of being
recomputed (bit-identical on numpy).

Sampling. Indices come from a counter-based generator (SplitMix64 of
``(seed, problem, hypothesis, draw)``) evaluated with numpy, then moved to the
backend: numpy and torch see the same samples, the same seed gives bit-identical
results, and a problem's samples do not depend on the round size nor on when the
other problems of its batch finish. (A sequential ``np.random.Generator`` could
not give the last two properties once problems stop at different rounds.)
Each hypothesis draws ``sample_size`` distinct indices among the points of
positive weight (the ``r``-th unselected index, an exact uniform draw without
replacement).

Stopping rule (Schönberger, Larsson & Pollefeys 2025; COLMAP, PoseLib). With I
inliers of the best model among N points and sample size s, the probability that
one sample is all-inlier is exactly the hypergeometric
``P = prod_{i<s} (I - i) / (N - i)`` (not ``(I/N)^s``), and

    k_req = ceil(3 * log(1 - confidence) / log(1 - P)),

the factor 3 being COLMAP's ``dyn_num_trials_multiplier`` and PoseLib's
``dyn_num_trials_mult``. A problem stops at the first hypothesis k (1-based) with
``k >= max(min_iterations, min(k_req, max_iterations))``.

Honest failure. A problem succeeds only if its best model has at least
``min_inliers`` inliers and, when the estimator can break correspondences, that
support is significant against chance: p0, the model's inlier rate on randomly
re-paired data, gives ``P[Bin(N - s, p0) >= I - s] <= significance / K`` by the
Chernoff bound ``exp(-n KL(k/n || p0))``, with K the hypotheses tried. On pure
noise this fails in at least ``1 - significance`` of trials; on a real model the
margin is enormous.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any, Protocol, runtime_checkable

import array_api_compat
import numpy as np

from .._backend import as_float, check_finite, is_torch, namespace
from ..errors import DTypeError, NonFiniteError, OptionError, ShapeError
from ..kernels import tuning
from ..kernels.tuning import (
    CHANCE_PAIRS,
    DYN_TRIALS_MULTIPLIER,
    MAX_SHUFFLES,
    MIN_INLIERS_BEYOND_SAMPLE,
    MIN_SHUFFLES,
)
from ..results import RansacResult
from ..status import Status
from ._trees import _leaves, _np, _tmap, _twhere
from .local_optimization import local_optimization
from .options import RansacOptions
from .sampling import _uniform, make_sampler, sample_indices
from .scoring import make_scorer
from .stopping import required_iterations, significant, tight_chance

Array = Any
Model = Any  # an array, or a tuple of arrays, with the problem axes leading

__all__ = [
    "DYN_TRIALS_MULTIPLIER",
    "Estimator",
    "RansacResult",
    "ransac",
    "required_iterations",
    "sample_indices",
]



@runtime_checkable
class Estimator(Protocol):
    """What :func:`ransac` needs from a model family (geometry lives here, not in the core).

    ``data`` is a tuple of arrays whose leading axis is the problem axis ``A``
    (the core flattens batch dims and selects unfinished problems); the first
    array is ``(A, N, ...)`` with N points. Models are arrays (or tuples of
    arrays) whose leading axes are the problem / hypothesis axes.

    Attributes:
        sample_size: s, points in a minimal sample.
        max_candidates: S, most models a minimal sample yields (1 for rigid, 4 for P3P).

    Methods:
        solve(data, sample_indices): ``sample_indices`` (A, H, s) int on the data's
            backend; returns ``(models (A, H, S, ...), valid (A, H, S) bool)``.
        residuals(data, models): models (A, M, ...) -> (A, M, N) residuals in the
            estimator's units, NOT squared (non-finite = outlier).
        refit(data, weights, model): weights (A, N) (zero = excluded), model (A, ...)
            the current model (a starting point for iterative refits) -> model (A, ...).

    Optional:
        squared_residuals(data, models) -> (A, M, N): the squares of ``residuals``, used
            instead of squaring them when present (the core scores squared residuals).
        point_ndim: trailing per-point dims of ``data[0]`` (default 1: ``(..., N, d)``).
        refine(data, weights, model) -> model: final refinement on the inliers
            (defaults to no refinement); kept only if it does not lose inliers.
        cache_features(on) -> None: called with True when :func:`ransac` starts and
            False when it ends; an estimator may cache per-point features of the data
            arrays (by identity) in between, since the core never modifies them.
        break_correspondences(data, permutation) -> data: the data with one side's
            points re-paired by ``permutation`` (A, N) int, used to measure the
            chance inlier rate; without it only ``min_inliers`` guards against noise.
        default_threshold: used when ``options.threshold`` is None.
    """

    sample_size: int
    max_candidates: int

    def solve(self, data: tuple[Array, ...], sample_indices: Array) -> tuple[Model, Array]: ...

    def residuals(self, data: tuple[Array, ...], models: Model) -> Array: ...

    def refit(self, data: tuple[Array, ...], weights: Array, model: Model) -> Model: ...


# ----------------------------------------------------------------------------
# model trees (an array or a tuple of arrays)


def ransac(
    estimator: Estimator,
    data: Sequence[Array] | Array,
    options: RansacOptions | None = None,
    *,
    weights: Array | None = None,
    quality: Array | None = None,
) -> RansacResult:
    """Robustly fit ``estimator`` to batched data (RANSAC / MSAC with LO, vectorised).

    Args:
        estimator: an :class:`Estimator`.
        data: tuple of arrays, all of batch shape ``(...)``: the first is ``(..., N, ...)``
            (N points); the others are ``(..., n_k, ...)`` with the same leading batch
            dims (broadcast by the caller). numpy or torch; the core never looks inside.
        options: :class:`RansacOptions` (default ``RansacOptions()``).
        weights: optional (..., N) non-negative point weights: zero-weight points are never
            sampled nor counted; positive weights scale the score and are passed to refit.
        quality: optional (..., N) quality scores (larger = better) for
            ``sampler="prosac"``; defaults to ``weights``.

    Returns:
        :class:`RansacResult`. Data-dependent failure (fewer valid points than a sample:
        ``INSUFFICIENT_WEIGHT``; too little or insignificant support:
        ``TOO_FEW_INLIERS``) is reported per problem, never raised.

    Raises:
        OptionError: invalid options (e.g. no threshold and no estimator default, PROSAC
            without quality). ShapeError: inconsistent data/weights shapes.

    Example: a 1D location estimator (sample of one point; refit = weighted mean).

    >>> import numpy as np
    >>> from gavision.robust import ransac, RansacOptions
    >>> class Mean1D:
    ...     sample_size, max_candidates = 1, 1
    ...     def solve(self, data, idx):              # idx (A, H, 1)
    ...         x = data[0][..., 0]                  # (A, N)
    ...         m = np.take_along_axis(x, idx[..., 0], axis=1)
    ...         return m[..., None], np.ones(m.shape + (1,), bool)
    ...     def residuals(self, data, models):       # models (A, M)
    ...         return np.abs(data[0][:, None, :, 0] - models[:, :, None])
    ...     def refit(self, data, w, model):
    ...         return np.sum(w * data[0][..., 0], -1) / np.maximum(np.sum(w, -1), 1e-300)
    >>> x = np.concatenate([np.full(60, 2.0), np.linspace(10, 100, 40)])[:, None]
    >>> res = ransac(Mean1D(), (x,), RansacOptions(threshold=0.5, significance=0.0))
    >>> float(res.model), int(res.num_inliers), bool(res.success)
    (2.0, 60, True)
    """
    hook = getattr(estimator, "cache_features", None)
    if callable(hook):
        hook(True)
    try:
        return _ransac(estimator, data, options, weights=weights, quality=quality)
    finally:
        if callable(hook):
            hook(False)


def _ransac(
    estimator: Estimator,
    data: Sequence[Array] | Array,
    options: RansacOptions | None = None,
    *,
    weights: Array | None = None,
    quality: Array | None = None,
    reuse_lo: bool = True,
    sampler: Any = None,
    scorer: Any = None,
) -> RansacResult:
    """Body of :func:`ransac` (the wrapper sets up the estimator's feature cache).

    ``reuse_lo``: the final step reuses LO's last evaluations (bit-identical to
    recomputing them; the tests call this function with False to check that).
    ``sampler`` / ``scorer``: objects of :mod:`.sampling` / functions of :mod:`.scoring`
    (default: the ones named by ``options.sampler`` / ``options.score``)."""
    if not all(callable(getattr(estimator, k, None)) for k in ("solve", "refit")) or not (
        hasattr(estimator, "sample_size") and hasattr(estimator, "max_candidates")
    ):
        raise DTypeError(
            "estimator: expected an Estimator (sample_size, max_candidates, solve, "
            f"residuals or squared_residuals, refit), got {type(estimator).__name__}"
        )
    if not (callable(getattr(estimator, "residuals", None))
            or callable(getattr(estimator, "squared_residuals", None))):
        raise DTypeError(
            f"estimator: {type(estimator).__name__} has neither residuals nor squared_residuals"
        )
    opts = RansacOptions() if options is None else options
    if not isinstance(opts, RansacOptions):
        raise OptionError(f"options: expected a RansacOptions, got {type(opts).__name__}")
    arrays = tuple(data) if isinstance(data, (tuple, list)) else (data,)
    if len(arrays) == 0 or getattr(arrays[0], "ndim", 0) < 2:
        raise ShapeError("data: the first array must have shape (..., N, ...) with ndim >= 2")
    s = int(estimator.sample_size)
    ncand = int(estimator.max_candidates)
    tau = opts.threshold if opts.threshold is not None else getattr(estimator, "default_threshold", None)
    if tau is None:
        raise OptionError(
            "threshold: this estimator has no default threshold; set RansacOptions(threshold=...) "
            "in the residual's units (not squared)"
        )
    tau = float(tau)
    xp = namespace(*arrays)
    first = arrays[0]
    # batch = all dims before the point axis of the first array; infer from the ndim of
    # the per-point trailing shape declared by the estimator (default 1 trailing dim).
    point_ndim = int(getattr(estimator, "point_ndim", 1))
    batch = tuple(first.shape[: first.ndim - 1 - point_ndim])
    n = int(first.shape[len(batch)])
    if n == 0:
        raise ShapeError(f"data[0]: no points (N = 0 in shape {tuple(first.shape)})")
    b_count = int(np.prod(batch)) if batch else 1
    nb = len(batch)

    def flat(x: Array, name: str) -> Array:
        if x.ndim < nb or tuple(x.shape[:nb]) != batch:
            raise ShapeError(f"{name}: expected leading batch shape {batch}, got {tuple(x.shape)}")
        return xp.reshape(x, (b_count,) + tuple(x.shape[nb:]))

    fdata = tuple(flat(x, f"data[{i}]") for i, x in enumerate(arrays))

    def to_b(x: np.ndarray) -> Array:
        if is_torch(first):
            import torch

            return torch.as_tensor(x, device=first.device)
        return x

    # weights / validity
    if weights is not None:
        weights = as_float(weights, "weights", like=first)
        check_finite(weights, "weights")
        if tuple(weights.shape) != batch + (n,):
            raise ShapeError(f"weights: expected shape {batch + (n,)}, got {tuple(weights.shape)}")
        w_b = xp.reshape(weights, (b_count, n))
        w_np = _np(w_b).astype(np.float64)
        if np.any(w_np < 0):
            raise OptionError("weights: must be non-negative")
    else:
        w_b = None
        w_np = np.ones((b_count, n))
    valid_np = w_np > 0
    all_valid = bool(valid_np.all())
    valid_b = to_b(valid_np)
    nv = valid_np.sum(axis=1).astype(np.int64)
    tau2 = tau * tau
    sq_fn = getattr(estimator, "squared_residuals", None)

    def sqres(dat: tuple[Array, ...], models: Model) -> Array:
        if sq_fn is not None:
            return sq_fn(dat, models)
        r = estimator.residuals(dat, models)
        return r * r

    def vmask(pb: Array) -> Array | None:
        return None if all_valid else valid_b[pb]

    q_np = None
    if opts.sampler == "prosac":
        q = quality if quality is not None else weights
        if q is not None:
            q_np = np.asarray(_np(q), dtype=np.float64)
            if q_np.shape != batch + (n,):
                raise ShapeError(f"quality: expected shape {batch + (n,)}, got {q_np.shape}")
            if not np.all(np.isfinite(q_np)):
                raise NonFiniteError("quality: contains NaN or infinity")
            q_np = q_np.reshape(b_count, n)
    sampler = make_sampler(opts.sampler, opts.seed, opts.problem_offset) if sampler is None else sampler
    sampler.prepare(valid_np, nv, s, q_np, opts.max_iterations)
    score_fn = make_scorer(opts.score) if scorer is None else scorer

    min_inl = opts.min_inliers if opts.min_inliers is not None else s + MIN_INLIERS_BEYOND_SAMPLE
    mn_it, mx_it = opts.min_iterations, opts.max_iterations

    done = nv < s
    n_iter = np.zeros(b_count, np.int64)
    best_cost = np.full(b_count, np.inf)
    best_count = np.zeros(b_count, np.int64)
    best_model: Model = None
    n_lo = np.zeros(b_count, np.int64)
    limit_now = np.full(b_count, mx_it, np.int64)  # current stopping limit per problem

    per_hyp = max(1, ncand * n)  # residual elements of one hypothesis
    hyp_cap = max(1, opts.max_round_elements // per_hyp)  # most hypotheses a round can hold
    hyp = max(1, min(opts.hypotheses_per_round, hyp_cap))

    def take(tree: Model, idx: Array) -> Model:
        return _tmap(lambda x: x[idx], tree)

    def put(idx_np: np.ndarray, values: Model) -> None:
        nonlocal best_model
        if best_model is None:
            # every row starts as a copy of a solved model (finite for a sane estimator),
            # so problems that are never solved still hold a well-formed model
            best_model = _tmap(
                lambda v: xp.asarray(
                    xp.broadcast_to(v[0:1], (b_count,) + tuple(v.shape[1:])), copy=True
                ),
                values,
            )
        ib = to_b(idx_np)

        def f(dst: Array, v: Array) -> Array:
            dst[ib] = v
            return dst

        best_model = _tmap(f, best_model, values)

    def eval_one(dat: tuple[Array, ...], model: Model, w: Array | None, vp: Array | None):
        r2 = sqres(dat, _tmap(lambda x: x[:, None], model))
        cost, cnt = score_fn(r2, w, vp, tau2, xp)
        return r2[:, 0], cost[:, 0], cnt[:, 0]

    def inlier_weights(r2: Array, w: Array | None, vp: Array | None) -> tuple[Array, Array]:
        inl = r2 <= tau2
        if vp is not None:
            inl = inl & vp
        wl = xp.astype(inl, r2.dtype) if w is None else w * xp.astype(inl, w.dtype)
        return inl, wl

    def local_opt(prob: np.ndarray, dat, model: Model, r: Array, cost: np.ndarray, cnt: np.ndarray):
        w = None if w_b is None else w_b[to_b(prob)]
        out = local_optimization(
            estimator.refit, eval_one, inlier_weights, dat, model, r, cost, cnt, w,
            vmask(to_b(prob)), iterations=opts.local_optimization_iterations, xp=xp, to_b=to_b,
        )
        n_lo[prob] += out[-1]
        return out[:-1]

    # caches for the final step (bit-identical reuse of LO's last evaluations)
    cache: dict[str, Any] = {}
    have_r = np.zeros(b_count, bool)  # best_r holds eval_one residuals of the best model
    have_rej = np.zeros(b_count, bool)  # rej_* hold refit(inliers(best)) and its evaluation
    rej_cost = np.zeros(b_count)
    rej_cnt = np.zeros(b_count, np.int64)

    def store(name: str, idx_np: np.ndarray, values: Model) -> None:
        ib = to_b(idx_np)
        if name not in cache:
            cache[name] = _tmap(
                lambda v: xp.zeros((b_count,) + tuple(v.shape[1:]), dtype=v.dtype,
                                   device=array_api_compat.device(v)),
                values,
            )

        def f(dst: Array, v: Array) -> Array:
            dst[ib] = v
            return dst

        cache[name] = _tmap(f, cache[name], values)

    # ------------------------------------------------------------------ rounds
    h_round = hyp  # round size: starts at hypotheses_per_round, x4 each round
    while True:
        act = np.flatnonzero(~done)
        if act.size == 0:
            break
        # the memory budget is shared by the active problems: grow the round (fewer
        # Python-level rounds when many hypotheses remain) only as far as it allows
        h_mem = max(hyp, opts.max_round_elements // max(1, act.size * per_hyp))
        h_now = max(1, min(h_round, hyp_cap, h_mem))
        chunk = max(1, opts.max_round_elements // max(1, h_now * per_hyp))
        h_round = 4 * h_round
        for start in range(0, act.size, chunk):
            prob = act[start : start + chunk]
            a = prob.shape[0]
            t0 = n_iter[prob]
            # no more hypotheses than the stopping rule can still need
            h = int(max(1, min(h_now, np.max(np.maximum(limit_now[prob], mn_it) - t0))))
            tt = t0[:, None] + np.arange(h, dtype=np.int64)[None, :]
            idx_np = sampler.draw(prob, tt)
            pb = to_b(prob)
            # all problems: the data arrays themselves (no copy, and the same objects in
            # every round, so estimators may cache per-point features across rounds)
            dat = fdata if a == b_count else tuple(x[pb] for x in fdata)
            models, valid = estimator.solve(dat, to_b(idx_np))
            mtot = h * ncand
            mflat = _tmap(lambda x, a=a, m=mtot: xp.reshape(x, (a, m) + tuple(x.shape[3:])), models)
            val_np = _np(xp.reshape(valid, (a, mtot))).astype(bool)
            mv = max(int(val_np.sum(axis=1).max()), 1)
            w = None if w_b is None else w_b[pb]
            vp_c = vmask(pb)
            ia_col = np.arange(a)[:, None]
            rows_b = to_b(ia_col)
            # score only the valid candidates (padded to the largest count in the chunk)
            # when that saves enough; the costs are scattered back, so nothing downstream
            # changes. Columns are scored in blocks of about SCORE_BLOCK residuals, so the
            # residual temporaries stay in cache instead of streaming (A, M, N) arrays.
            cols = np.argsort(~val_np, axis=1, kind="stable")[:, :mv] if mv <= 0.75 * mtot else None
            ncol = mtot if cols is None else mv
            blk = max(8, tuning.SCORE_BLOCK // max(1, a * n))
            nblk = max(1, min(-(-ncol // blk), ncol // 8))  # blocks of >= 8 models
            bounds = [(ncol * i) // nblk for i in range(nblk + 1)]
            c_cols = np.empty((a, ncol))
            k_cols = np.empty((a, ncol), np.int64)
            r = None
            for j0, j1 in zip(bounds[:-1], bounds[1:]):
                if cols is None:
                    mb = mflat if nblk == 1 else _tmap(lambda x, j0=j0, j1=j1: x[:, j0:j1], mflat)
                else:
                    cb = to_b(cols[:, j0:j1])
                    mb = _tmap(lambda x, i=rows_b, j=cb: x[i, j], mflat)
                r = sqres(dat, mb)
                cost_s, cnt_s = score_fn(r, w, vp_c, tau2, xp)
                c_cols[:, j0:j1] = _np(cost_s)
                k_cols[:, j0:j1] = _np(cnt_s)
            if nblk > 1:
                r = None  # residuals of the best are recomputed for LO (one model each)
            if cols is None:
                c_np = np.where(val_np & np.isfinite(c_cols), c_cols, np.inf)
                k_np = k_cols
                rpos = np.broadcast_to(np.arange(mtot)[None, :], (a, mtot))
            else:
                cs = np.where(val_np[ia_col, cols] & np.isfinite(c_cols), c_cols, np.inf)
                c_np = np.full((a, mtot), np.inf)
                k_np = np.zeros((a, mtot), np.int64)
                c_np[ia_col, cols] = cs
                k_np[ia_col, cols] = k_cols
                rpos = np.zeros((a, mtot), np.int64)
                rpos[ia_col, cols] = np.arange(mv)[None, :]
            c_np = c_np.reshape(a, h, ncand)
            k_np = k_np.reshape(a, h, ncand)
            kbest = np.argmin(c_np, axis=2)  # first minimal candidate
            hc = np.take_along_axis(c_np, kbest[..., None], 2)[..., 0]
            hk = np.take_along_axis(k_np, kbest[..., None], 2)[..., 0]
            prev = best_cost[prob]
            run = np.minimum.accumulate(np.concatenate([prev[:, None], hc], 1), axis=1)
            improved = hc < run[:, :-1]
            ar = np.arange(h)[None, :]
            rec = np.maximum.accumulate(np.where(improved, ar, -1), axis=1)
            rec_cnt = np.where(rec >= 0, np.take_along_axis(hk, np.maximum(rec, 0), 1),
                               best_count[prob][:, None])
            req = required_iterations(rec_cnt, nv[prob][:, None], s, opts.confidence)
            limit = np.maximum(mn_it, np.minimum(req, mx_it))
            stop = (tt + 1) >= limit
            any_stop = stop.any(axis=1)
            jstop = np.where(any_stop, np.argmax(stop, axis=1), h - 1)
            ia = np.arange(a)
            frec = rec[ia, jstop]
            n_iter[prob] = t0 + jstop + 1
            done[prob] = any_stop
            upd = frec >= 0
            if best_model is None:
                # initialise with something of the right shape (first hypothesis)
                put(prob, _tmap(lambda x: x[:, 0], mflat))
            if not upd.any():
                continue
            sel = ia[upd]
            col = frec[upd] * ncand + kbest[sel, frec[upd]]
            sel_b, col_b = to_b(sel), to_b(col)
            new_model = _tmap(lambda x, i=sel_b, j=col_b: x[i, j], mflat)
            new_cost = c_np[sel, frec[upd], kbest[sel, frec[upd]]]
            new_cnt = k_np[sel, frec[upd], kbest[sel, frec[upd]]]
            if opts.local_optimization:
                dsel = tuple(x[sel_b] for x in dat)
                if r is not None:
                    r_sel = r[sel_b, to_b(rpos[sel, col])]
                else:
                    r_sel = eval_one(dsel, new_model, None if w is None else w[sel_b],
                                     None if vp_c is None else vp_c[sel_b])[0]
                new_model, new_cost, new_cnt, r_lo, imp, rej, rjd = local_opt(
                    prob[sel], dsel, new_model, r_sel, new_cost, new_cnt
                )
                ps = prob[sel]
                have_r[ps] = imp
                have_rej[ps] = rjd
                if imp.any():
                    store("r", ps[imp], r_lo[to_b(np.flatnonzero(imp))])
                if rjd.any():
                    jj = np.flatnonzero(rjd)
                    store("rej_model", ps[jj], take(rej[0], to_b(jj)))
                    store("rej_r", ps[jj], rej[1][to_b(jj)])
                    rej_cost[ps[jj]] = rej[2][jj]
                    rej_cnt[ps[jj]] = rej[3][jj]
            else:
                have_r[prob[sel]] = False
                have_rej[prob[sel]] = False
            best_cost[prob[sel]] = new_cost
            best_count[prob[sel]] = new_cnt
            put(prob[sel], new_model)
            lim = np.minimum(required_iterations(new_cnt, nv[prob[sel]], s, opts.confidence), mx_it)
            limit_now[prob[sel]] = lim.astype(np.int64)
            if opts.local_optimization:
                # LO may have raised the support: the hypotheses of this round after the
                # new best did not beat it, so the problem may stop as soon as the
                # LO-updated rule allows (never before the new best was drawn)
                ps = prob[sel]
                lim_lo = np.maximum(mn_it, lim).astype(np.int64)
                stop_lo = ~done[ps] & (n_iter[ps] >= lim_lo)
                n_iter[ps] = np.where(stop_lo, np.maximum(lim_lo, t0[sel] + frec[upd] + 1),
                                      n_iter[ps])
                done[ps] = done[ps] | stop_lo

    # ------------------------------------------------------------- final step
    found = np.isfinite(best_cost)
    final_cost = np.full(b_count, np.inf)
    final_cnt = np.zeros(b_count, np.int64)
    rmax2 = np.zeros(b_count)  # largest squared residual among the final inliers
    chance = np.ones(b_count)
    refine = getattr(estimator, "refine", None)
    refine_is_refit = refine is not None and refine == getattr(estimator, "refit", None)
    breaker = getattr(estimator, "break_correspondences", None)
    # re-pairings for the chance rate: about CHANCE_PAIRS random pairs per problem
    n_shuf = int(min(MAX_SHUFFLES, max(MIN_SHUFFLES, math.ceil(CHANCE_PAIRS / max(n, 1)))))
    fchunk = max(1, opts.max_round_elements // max(1, n * (1 + n_shuf)))

    def chance_rate(prob: np.ndarray, dat: tuple[Array, ...], model: Model, vp: Array | None):
        """Inlier rate of each problem's model on randomly re-paired data (all shuffles at once).

        The valid points are put in a random order pi once; shuffle j pairs pi_i with
        pi_{(i + k_j) mod N_valid} for random shifts k_j in [1, N_valid) (no point is paired
        with itself). The problems are tiled n_shuf times along the problem axis,
        so one residual call scores every shuffle. Rate = (hits + 1) / (pairs + 1) > 0.
        """
        a = prob.shape[0]
        nvp = nv[prob]
        u = _uniform(opts.seed, 1, prob[:, None] + opts.problem_offset, np.zeros((1, 1), np.int64), np.arange(n)[None, :])
        pos = np.argsort(np.where(valid_np[prob], u, 2.0), axis=1, kind="stable")  # (a, n)
        # shifts uniform in 1..nv-1 (independent draws: a repeated shift only repeats pairs)
        us = _uniform(opts.seed, 2, prob[:, None] + opts.problem_offset, np.zeros((1, 1), np.int64),
                      np.arange(n_shuf)[None, :])
        m1 = np.maximum(nvp - 1, 1)[:, None]
        shifts = 1 + np.minimum(np.floor(us * m1).astype(np.int64), m1 - 1)
        ii = np.arange(n)[None, None, :]
        nvr = nvp[:, None, None]
        nxt = np.where(ii < nvr, (ii + shifts[:, :, None]) % np.maximum(nvr, 1), ii)  # (a, J, n)
        posr = np.repeat(pos[:, None, :], n_shuf, axis=1)
        partner = np.take_along_axis(posr, nxt, axis=2)
        perm = np.empty_like(posr)
        np.put_along_axis(perm, posr, partner, axis=2)
        perm = perm.reshape(a * n_shuf, n)
        rep = to_b(np.repeat(np.arange(a), n_shuf))
        dat_r = tuple(x[rep] for x in dat)
        model_r = take(model, rep)
        vp_r = None if vp is None else vp[rep]
        _, _, kn = eval_one(breaker(dat_r, to_b(perm)), model_r, None, vp_r)
        hits = _np(kn).astype(np.int64).reshape(a, n_shuf).sum(axis=1)
        return (hits + 1.0) / (n_shuf * np.maximum(nvp, 1) + 1.0)

    refined = np.zeros(b_count, bool)
    inl_parts = []
    model_parts = []
    if best_model is None:  # nothing was ever solved (every problem too small)
        model_final = None
    for start in range(0, b_count, fchunk) if best_model is not None else []:
        prob = np.arange(start, min(b_count, start + fchunk))
        pb = to_b(prob)
        dat = fdata if prob.shape[0] == b_count else tuple(x[pb] for x in fdata)
        w = None if w_b is None else w_b[pb]
        vp = vmask(pb)
        model = take(best_model, pb)
        cached_r = reuse_lo and bool(have_r[prob].all())
        if cached_r:  # LO's last accepted evaluation of exactly this model
            r, c_np, k_np = cache["r"][pb], best_cost[prob], best_count[prob]
        else:
            r, c, k = eval_one(dat, model, w, vp)
            c_np, k_np = _np(c).astype(np.float64), _np(k).astype(np.int64)
        if refine is not None:
            if cached_r and refine_is_refit and bool(have_rej[prob].all()):
                # LO already refitted on these very inliers (and rejected it): reuse
                new, r2 = take(cache["rej_model"], pb), cache["rej_r"][pb]
                c2_np, k2_np = rej_cost[prob], rej_cnt[prob]
            else:
                _, wl = inlier_weights(r, w, vp)
                new = refine(dat, wl, model)
                r2, c2, k2 = eval_one(dat, new, w, vp)
                c2_np, k2_np = _np(c2).astype(np.float64), _np(k2).astype(np.int64)
            fin = np.ones(prob.shape[0], bool)
            for leaf in _leaves(new):
                fin &= np.all(np.isfinite(_np(leaf).reshape(prob.shape[0], -1)), axis=1)
            acc = fin & np.isfinite(c2_np) & (k2_np >= k_np) & found[prob]
            accb = to_b(acc)
            model = _twhere(accb, new, model, xp)
            r = xp.where(accb[:, None], r2, r)
            c_np = np.where(acc, c2_np, c_np)
            k_np = np.where(acc, k2_np, k_np)
            refined[prob] = acc
        inl, _ = inlier_weights(r, None, vp)
        rmax2[prob] = _np(xp.max(xp.where(inl, r, xp.zeros_like(r)), axis=-1)).astype(np.float64)
        final_cost[prob] = c_np
        final_cnt[prob] = k_np
        if breaker is not None and opts.significance > 0:
            chance[prob] = chance_rate(prob, dat, model, vp)
        inl_parts.append(inl)
        model_parts.append(model)

    if best_model is not None:
        inliers = xp.concat(inl_parts, axis=0) if len(inl_parts) > 1 else inl_parts[0]
        model_final = _tmap(lambda *xs: xp.concat(xs, axis=0), *model_parts) if len(
            model_parts
        ) > 1 else model_parts[0]
    else:
        inliers = to_b(np.zeros((b_count, n), bool))

    # significance (Chernoff bound with a Bonferroni correction over the hypotheses)
    tried = np.maximum(n_iter * ncand + n_lo, 1).astype(np.float64)
    # no more distinct minimal samples exist than C(N, s): cap the Bonferroni factor there
    distinct = np.ones(b_count)
    for i in range(s):
        distinct = distinct * np.maximum(nv - i, 0) / (i + 1)
    tried = np.minimum(tried, np.maximum(distinct * ncand + n_lo, 1.0))
    if breaker is not None and opts.significance > 0:
        sig = significant(final_cnt, nv, s, tight_chance(chance, rmax2, tau2), tried,
                          opts.significance)
    else:
        sig = np.ones(b_count, bool)
    # no model at all (nothing solvable): the score of "every point an outlier", the worst
    # possible, rather than infinity (results hold finite numbers)
    worst = w_np.sum(axis=1) * (tau2 if opts.score == "msac" else 1.0)
    final_cost = np.where(np.isfinite(final_cost), final_cost, worst)
    success = found & (nv >= s) & (final_cnt >= min_inl) & sig
    status = np.where(
        success, int(Status.OK),
        np.where(nv < s, int(Status.INSUFFICIENT_WEIGHT), int(Status.TOO_FEW_INLIERS)),
    ).astype(np.int64)

    def unflat(x: Array) -> Array:
        return xp.reshape(x, batch + tuple(x.shape[1:]))

    if model_final is None:
        model_out = None
    else:
        model_out = _tmap(unflat, model_final)
    return RansacResult(
        model=model_out,
        inliers=unflat(inliers),
        num_inliers=unflat(to_b(final_cnt)),
        num_iterations=unflat(to_b(n_iter)),
        success=unflat(to_b(success)),
        status=unflat(to_b(status)),
        score=unflat(to_b(final_cost)),
        chance_rate=unflat(to_b(chance)),
        num_local_optimization_steps=unflat(to_b(n_lo)),
        refined=unflat(to_b(refined)),
    )
