"""Scoring of RANSAC hypotheses: MSAC (truncated quadratic) and inlier counting.

A scorer maps squared residuals r2 (A, M, N), optional weights (A, N) and a validity
mask (A, N) to ``(cost (A, M), inlier count (A, M))``, lower cost better:

* :func:`msac_score`: cost = sum_i w_i min(r_i^2, tau^2) (Torr & Zisserman 2000);
* :func:`inlier_count_score`: cost = sum_i w_i [r_i^2 > tau^2] (classic RANSAC).

NaN residuals make the cost NaN (the model is then treated as invalid); infinite ones
are outliers. :func:`make_scorer` returns the one named by ``RansacOptions.score``.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from ..errors import OptionError

__all__ = ["inlier_count_score", "make_scorer", "msac_score"]

Array = Any


def _score(r2: Array, w: Array | None, valid_pt: Array | None, tau2: float, kind: str, xp: Any):
    """(cost, count) of squared residuals r2 (A, M, N); lower cost is better.

    NaN residuals make the cost NaN (the caller treats the model as invalid); infinite
    ones are outliers. ``valid_pt`` None means every point is valid (no mask pass).
    """
    inl = r2 <= tau2
    if valid_pt is not None:
        inl = inl & valid_pt[:, None, :]
    count = xp.sum(inl, axis=-1, dtype=xp.int64)
    if kind == "msac":
        # numpy: np.minimum is bit-identical to clip(max=) (NaN propagates in both) and
        # skips clip's ~20 us of argument handling per call
        c = np.minimum(r2, tau2) if type(r2) is np.ndarray else xp.clip(r2, max=tau2)
        if w is not None:
            c = c * w[:, None, :]
        elif valid_pt is not None:
            c = xp.where(valid_pt[:, None, :], c, 0.0)
        cost = xp.sum(c, axis=-1)
    else:
        out = xp.astype(~inl, r2.dtype)
        if w is not None:
            out = out * w[:, None, :]
        elif valid_pt is not None:
            out = xp.where(valid_pt[:, None, :], out, 0.0)
        cost = xp.sum(out, axis=-1)
        cost = xp.where(xp.any(xp.isnan(r2), axis=-1), xp.nan, cost)
    return cost, count




def msac_score(r2: Array, w: Array | None, valid_pt: Array | None, tau2: float, xp: Any):
    """MSAC (cost, count) of squared residuals r2 (A, M, N)."""
    return _score(r2, w, valid_pt, tau2, "msac", xp)


def inlier_count_score(r2: Array, w: Array | None, valid_pt: Array | None, tau2: float, xp: Any):
    """Inlier-counting (cost = weighted outliers, count) of squared residuals r2 (A, M, N)."""
    return _score(r2, w, valid_pt, tau2, "ransac", xp)


_SCORERS: dict[str, Callable[..., tuple[Array, Array]]] = {
    "msac": msac_score, "ransac": inlier_count_score,
}


def make_scorer(name: str) -> Callable[..., tuple[Array, Array]]:
    """The scorer named by ``RansacOptions.score`` ("msac" or "ransac")."""
    try:
        return _SCORERS[name]
    except KeyError:
        raise OptionError(f"score: expected one of {tuple(_SCORERS)}, got {name!r}") from None
