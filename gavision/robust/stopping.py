"""Stopping and acceptance rules of RANSAC.

* :func:`required_iterations`: the exact hypergeometric stopping rule (Schoenberger,
  Larsson & Pollefeys 2025; COLMAP, PoseLib): with I inliers among N points and sample
  size s, one sample is all-inlier with P = prod_{i<s} (I - i) / (N - i), and
  k_req = ceil(m log(1 - confidence) / log(1 - P)), m = ``DYN_TRIALS_MULTIPLIER``.
* :func:`significant`: the chance-support test: P[Bin(N - s, p0) >= I - s] <= alpha / K
  by the Chernoff bound exp(-n KL(k/n || p0)), K the hypotheses tried (Bonferroni),
  with p0 taken at the inliers' own scale (:func:`tight_chance`).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from ..kernels.tuning import DYN_TRIALS_MULTIPLIER

__all__ = ["required_iterations", "significant", "tight_chance"]


def required_iterations(
    num_inliers: Any, num_points: Any, sample_size: int, confidence: float,
    multiplier: float = DYN_TRIALS_MULTIPLIER,
) -> np.ndarray:
    """Hypotheses needed by the exact stopping rule (float64, inf if no all-inlier sample exists).

    ``ceil(multiplier * log(1 - confidence) / log(1 - P))`` with the hypergeometric
    ``P = prod_{i<s} (I - i) / (N - i)``; 1 when P = 1.
    """
    i = np.asarray(num_inliers, np.float64)
    n = np.asarray(num_points, np.float64)
    p = np.ones(np.broadcast_shapes(i.shape, n.shape))
    for j in range(sample_size):
        with np.errstate(divide="ignore", invalid="ignore"):
            p = p * np.clip(np.where(n - j > 0, (i - j) / np.where(n - j > 0, n - j, 1.0), 0.0), 0.0, 1.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        den = np.log1p(-np.minimum(p, 1.0))
        k = np.ceil(multiplier * math.log1p(-confidence) / np.where(den < 0, den, -1.0))
    k = np.where(p >= 1.0, 1.0, k)
    return np.where((p <= 0.0) | ~(den < 0) & (p < 1.0), np.inf, k)


def _chernoff_log_tail(k: np.ndarray, n: np.ndarray, p: np.ndarray) -> np.ndarray:
    """-log of the Chernoff bound of P[Bin(n, p) >= k]: n KL(k/n || p) if k/n > p, else 0."""
    with np.errstate(divide="ignore", invalid="ignore"):
        q = np.clip(k / np.maximum(n, 1.0), 0.0, 1.0)
        pc = np.clip(p, 1e-300, 1.0 - 1e-16)
        t1 = np.where(q > 0, q * np.log(np.where(q > 0, q, 1.0) / pc), 0.0)
        t2 = np.where(q < 1, (1 - q) * np.log(np.where(q < 1, 1 - q, 1.0) / (1 - pc)), 0.0)
        kl = t1 + t2
    return np.where((q > p) & (n > 0), n * kl, 0.0)


def tight_chance(chance: Any, max_inlier_residual_sq: Any, threshold_sq: float) -> np.ndarray:
    """The chance inlier rate at the support's own scale: p0 * min(1, r_max / tau).

    ``chance`` is p0, measured at the threshold tau; r_max is the largest residual among
    the model's inliers. Chance residuals have a density that does not vanish at 0, so
    the chance rate within rho <= tau is at most about p0 rho / tau for 1-D residuals
    (Sampson, point-line) and p0 (rho / tau)^2 for 2-D ones (reprojection): the linear
    factor is the conservative one. A model whose inliers all fit far below the threshold
    (exact data under a generous threshold, e.g. K = I with an 8 px default) is then not
    refused for a chance rate that only the threshold's size made large.
    """
    ratio = np.sqrt(np.clip(np.asarray(max_inlier_residual_sq, np.float64) / threshold_sq, 0.0, 1.0))
    return np.asarray(chance, np.float64) * ratio


def significant(num_inliers: np.ndarray, num_valid: np.ndarray, sample_size: int,
                chance: np.ndarray, tried: np.ndarray, significance: float) -> np.ndarray:
    """Whether each problem's support beats chance: -log P_tail >= log(K / alpha)."""
    s = sample_size
    lt = _chernoff_log_tail(
        (num_inliers - s).astype(np.float64), (num_valid - s).astype(np.float64), chance
    )
    return lt >= np.log(tried / significance)
