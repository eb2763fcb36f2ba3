"""The rigid / similarity transform and its residual (reference kernels, no validation).

    transform:  x' = s R x R~ + t
    residual:   |dst - (s R src R~ + t)|^2

Shapes: rotor components (..., 4), t (..., 3) or None (zero), s (...) or None (one),
points (..., N, 3); the pose broadcasts over the point axis. Scoring many hypotheses at
once uses the GEMM forms of :mod:`gavision.robust.estimators` (same formula expanded).
"""

from __future__ import annotations

from typing import Any

import array_api_compat
import numpy as np

from .rotor import rotor_apply

__all__ = ["rigid_residuals", "rigid_transform"]

Array = Any


def _ns(*arrays: Array) -> Any:
    if all(type(x) is np.ndarray for x in arrays):
        return np
    return array_api_compat.array_namespace(*arrays)


def rigid_transform(comps: Array, t: Array | None, s: Array | None, points: Array) -> Array:
    """s R p R~ + t for points (..., N, 3)."""
    x = rotor_apply(comps[..., None, :], points)
    if s is not None:
        x = s[..., None, None] * x
    if t is not None:
        x = x + t[..., None, :]
    return x


def rigid_residuals(comps: Array, t: Array | None, s: Array | None, src: Array, dst: Array) -> Array:
    """|dst - (s R src R~ + t)| (..., N) (the distance, not squared)."""
    xp = _ns(src, dst)
    return xp.linalg.vector_norm(dst - rigid_transform(comps, t, s, src), axis=-1)
