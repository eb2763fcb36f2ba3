"""Rotation-vector maps (reference kernels, array API, no validation).

For w = theta n (..., 3), theta = |w|:

    rotvec_to_matrix(w) = (1 - b theta^2) I + a [w]x + b w w^T,
    a = sin(theta) / theta,  b = (1 - cos(theta)) / theta^2      (Rodrigues),

the rotation matrix of the rotor exp(-I w / 2) (docs/conventions.md). One small-angle
strategy: below ``tuning.ROTVEC_SMALL_ANGLE`` the coefficients are their Taylor series
to second order (a = 1 - theta^2/6, b = 1/2 - theta^2/24; the truncation error theta^4/120
is below float64 rounding there), selected with ``where`` on a safe denominator, so the
kernel is branch-free and differentiable at theta = 0.
"""

from __future__ import annotations

from typing import Any

import array_api_compat
import numpy as np

from .tuning import ROTVEC_SMALL_ANGLE

__all__ = ["rotvec_to_matrix"]

Array = Any


def _ns(x: Array) -> Any:
    return np if type(x) is np.ndarray else array_api_compat.array_namespace(x)


def rotvec_to_matrix(w: Array) -> Array:
    """Rotation matrices (..., 3, 3) of rotation vectors w (..., 3) (see module docstring)."""
    xp = _ns(w)
    th2 = xp.sum(w * w, axis=-1)
    th = xp.sqrt(th2)
    small = th < ROTVEC_SMALL_ANGLE
    ths = xp.where(small, 1.0, th)
    a = xp.where(small, 1.0 - th2 / 6.0, xp.sin(ths) / ths)
    b = xp.where(small, 0.5 - th2 / 24.0, (1.0 - xp.cos(ths)) / (ths * ths))
    w1, w2, w3 = w[..., 0], w[..., 1], w[..., 2]
    zero = xp.zeros_like(w1)
    kw = xp.reshape(
        xp.stack([zero, -w3, w2, w3, zero, -w1, -w2, w1, zero], axis=-1),
        tuple(w.shape[:-1]) + (3, 3),
    )
    eye = xp.eye(3, dtype=w.dtype, device=array_api_compat.device(w))
    return ((1.0 - b * th2)[..., None, None] * eye + a[..., None, None] * kw
            + b[..., None, None] * (w[..., :, None] * w[..., None, :]))
