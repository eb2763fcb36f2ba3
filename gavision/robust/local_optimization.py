"""Local optimisation (LO-RANSAC, Chum, Matas & Kittler 2003) of a new best model.

Iterated refits on the inliers: refit the model on the inlier set of the current one
(``estimator.refit``: IRLS on the truncated quadratic loss, whose IRLS weights are
exactly the inlier indicator), keep the refit while it lowers the score, and stop
iterating once a refit gains only a rounding-level amount (relative ``LO_RTOL``).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from ..kernels.tuning import LO_RTOL
from ._trees import _np, _twhere

__all__ = ["local_optimization"]

Array = Any
Model = Any


def local_optimization(
    refit: Callable[..., Model],
    evaluate: Callable[..., tuple[Array, Array, Array]],
    inlier_weights: Callable[..., tuple[Array, Array]],
    dat: tuple[Array, ...],
    model: Model,
    r: Array,
    cost: np.ndarray,
    cnt: np.ndarray,
    w: Array | None,
    vp: Array | None,
    *,
    iterations: int,
    xp: Any,
    to_b: Callable[[np.ndarray], Array],
    rtol: float = LO_RTOL,
) -> tuple:
    """LO of the models of A problems; also returns what the final step can reuse.

    Args:
        refit: ``refit(dat, weights, model) -> model`` (the estimator's).
        evaluate: ``evaluate(dat, model, w, vp) -> (r2 (A, N), cost (A,), count (A,))``.
        inlier_weights: ``inlier_weights(r2, w, vp) -> (inliers, weights)``.
        dat, model, r, cost, cnt: data, current models, their squared residuals, costs
            (numpy float64) and inlier counts (numpy int64).
        w, vp: point weights and validity mask of the problems (or None).
        iterations: cap on refits (``local_optimization_iterations``).

    Returns:
        ``(model, cost, cnt, r, improved, rej, rejected, steps)``: ``r`` the residuals of
        the returned model; for problems whose LO ended on a rejected refit
        (``rejected``), that refit with its evaluation ``rej = (model, r, cost, cnt)``
        (exactly what a final refinement equal to ``refit`` would compute from the same
        inliers); ``steps`` (A,) int64 the refits run per problem.
    """
    a = int(cost.shape[0])
    active = np.ones(a, bool)
    improved = np.zeros(a, bool)
    rejected = np.zeros(a, bool)
    steps = np.zeros(a, np.int64)
    rej = None
    for _ in range(iterations):
        _, wl = inlier_weights(r, w, vp)
        new = refit(dat, wl, model)
        r_new, c_new, k_new = evaluate(dat, new, w, vp)
        c_np, k_np = _np(c_new).astype(np.float64), _np(k_new).astype(np.int64)
        better = active & np.isfinite(c_np) & (c_np < cost)
        steps += active
        prev_cost = cost
        rj = active & ~better
        if rj.any():
            if rej is None:
                rej = (new, r_new, c_np, k_np)
            else:
                rb = to_b(rj)
                rej = (_twhere(rb, new, rej[0], xp), xp.where(rb[:, None], r_new, rej[1]),
                       np.where(rj, c_np, rej[2]), np.where(rj, k_np, rej[3]))
            rejected |= rj
        if not better.any():
            break
        bb = to_b(better)
        model = _twhere(bb, new, model, xp)
        r = xp.where(bb[:, None], r_new, r)
        cost = np.where(better, c_np, cost)
        cnt = np.where(better, k_np, cnt)
        improved |= better
        # iterate only while LO still gains meaningfully: a refit that improves the
        # cost by a rounding-level amount is kept but not iterated on
        active = better & (c_np < prev_cost * (1.0 - rtol))
        if not active.any():
            break
    return model, cost, cnt, r, improved, rej, rejected, steps
