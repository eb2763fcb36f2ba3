"""Ragged batches: pad problems with different numbers of correspondences into one batch.

Every estimator takes ``weights`` (..., N); a zero weight removes a correspondence from
the cost, so problems of sizes N_1, ..., N_B solve as one (B, max N_i) batch whose padding
rows carry weight 0:

    padded[b, :N_b] = arrays[b],   padded[b, N_b:] = fill,   weights[b, n] = [n < N_b]

>>> import numpy as np
>>> a, b = np.ones((3, 3)), np.zeros((5, 3))
>>> (src,), w = pad_batch([a, b])
>>> src.shape, w.tolist()
((2, 5, 3), [[1.0, 1.0, 1.0, 0.0, 0.0], [1.0, 1.0, 1.0, 1.0, 1.0]])
"""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np

from .errors import ShapeError

__all__ = ["pad_batch", "unpad"]


def pad_batch(
    *groups: Sequence[Any],
    weights: Sequence[Any] | None = None,
    fill: float | Sequence[float] = 0.0,
) -> tuple[list[np.ndarray], np.ndarray]:
    """Pad ragged lists of per-problem arrays into (B, N_max, k) arrays plus (B, N_max)
    weights (1, or the given per-point weights, on real rows; 0 on padding).

    Args:
        *groups: one or more sequences of B arrays each, problem b of every group having
            the same number of rows N_b: e.g. ``pad_batch(points2d_list, points3d_list)``.
            Each array is (N_b, k) with the same k within a group.
        weights: optional sequence of B arrays (N_b,) of non-negative weights.
        fill: the value written into padding rows, a scalar or one value per group. Zero
            is safe for 3D-3D; for PnP pick a point in front of the camera for the world
            points (e.g. ``fill=(0.0, 1.0)`` fills pixels with 0 and points with 1, so the
            padded depth is non-zero): padding rows have weight 0 and never enter a
            cost, but must stay finite.

    Returns:
        ``(padded, weights)``: a list with one (B, N_max, k) float64 array per group, and
        (B, N_max) float64 weights.

    Known limitation (core, to be fixed): ``estimate_absolute_pose`` seeds from every P3P
    triplet when N <= 6 but from two spread triplets when N > 6, and decides by the padded
    N_max rather than by the number of non-zero weights; a 4- or 5-point problem padded
    into a larger batch then tries fewer triplets and can end in a wrong minimum. Keep tiny
    PnP problems in their own batch until then (3D-3D is unaffected: its closed forms are
    weighted sums).

    Raises:
        ShapeError: empty groups, groups of different lengths B, a problem whose arrays
        disagree on N_b, or arrays that are not 2-D.

    Examples
    --------
    >>> import numpy as np
    >>> (src, dst), w = pad_batch([np.ones((2, 3)), np.ones((3, 3))],
    ...                           [np.ones((2, 3)), np.ones((3, 3))])
    >>> src.shape, w
    ((2, 3, 3), array([[1., 1., 0.],
           [1., 1., 1.]]))
    """
    if not groups:
        raise ShapeError("groups: expected at least one sequence of arrays")
    B = len(groups[0])
    if B == 0:
        raise ShapeError("groups: expected at least one problem")
    for g, grp in enumerate(groups):
        if len(grp) != B:
            raise ShapeError(f"groups[{g}]: {len(grp)} problems, groups[0] has {B}")
    fills = list(fill) if isinstance(fill, (list, tuple)) else [fill] * len(groups)
    if len(fills) != len(groups):
        raise ShapeError(f"fill: expected {len(groups)} values (one per group), got {len(fills)}")
    arrays = [[np.asarray(a, dtype=np.float64) for a in grp] for grp in groups]
    sizes = []
    for b in range(B):
        ns = set()
        for g, grp in enumerate(arrays):
            if grp[b].ndim != 2:
                raise ShapeError(
                    f"groups[{g}][{b}]: expected a 2-D (N, k) array, got {grp[b].shape}"
                )
            ns.add(grp[b].shape[0])
        if len(ns) != 1:
            raise ShapeError(f"problem {b}: the groups have different numbers of rows {sorted(ns)}")
        sizes.append(ns.pop())
    n_max = max(sizes)
    out = []
    for g, grp in enumerate(arrays):
        ks = {a.shape[1] for a in grp}
        if len(ks) != 1:
            raise ShapeError(f"groups[{g}]: arrays have different widths {sorted(ks)}")
        P = np.full((B, n_max, ks.pop()), float(fills[g]))
        for b, a in enumerate(grp):
            P[b, : len(a)] = a
        out.append(P)
    W = np.zeros((B, n_max))
    for b, n in enumerate(sizes):
        if weights is None:
            W[b, :n] = 1.0
        else:
            w = np.asarray(weights[b], dtype=np.float64).reshape(-1)
            if w.shape != (n,):
                raise ShapeError(f"weights[{b}]: expected {n} values, got {w.shape}")
            W[b, :n] = w
    return out, W


def unpad(values: Any, sizes: Sequence[int]) -> list[np.ndarray]:
    """Cut a padded per-point result (B, N_max, ...) (e.g. ``est.inliers``) back to each
    problem's N_b rows: ``[values[b, :sizes[b]] for b]``.

    Raises:
        ShapeError: ``len(sizes)`` is not B, or a size exceeds N_max.
    """
    v = np.asarray(values)
    if v.ndim < 2 or len(sizes) != v.shape[0]:
        raise ShapeError(f"sizes: expected {v.shape[0] if v.ndim else 0} sizes for values of shape "
                         f"{v.shape}, got {len(sizes)}")
    if any(int(n) > v.shape[1] or int(n) < 0 for n in sizes):
        raise ShapeError(f"sizes: every size must be in [0, {v.shape[1]}], got {list(sizes)}")
    return [v[b, : int(n)] for b, n in enumerate(sizes)]
