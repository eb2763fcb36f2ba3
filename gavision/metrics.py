"""Error metrics between estimated and reference poses.

* :func:`rotation_error`: angle (rad) of the relative rotation, sign-invariant
  (R and -R are the same rotation), accurate near 0 and near pi:
  2 atan2(|<R2~ R1>_2|, |<R2~ R1>_0|).
* :func:`translation_error`: Euclidean distance between translations.
* :func:`noise_ratio`: reduced chi-square of a fit's residual against a known noise level.
"""

from __future__ import annotations

from typing import Any

from .kernels import rotor as K
from ._backend import as_checked, namespace
from .rotor import Rotor

Array = Any

__all__ = ["noise_ratio", "relative_angle", "rotation_error", "translation_error"]


def noise_ratio(rmse: Array, num: Array, sigma: Array | None, dim: int, params: int) -> Array:
    """Reduced chi-square chi2 / dof = rmse^2 n / (sigma^2 (dim n - params)).

    ``rmse`` (...) is the root mean square residual norm over ``num`` (...) points, each
    residual of ``dim`` coordinates with independent noise of standard deviation
    ``sigma`` (a scalar or (...) array, the residual's units); ``params`` is the number
    of fitted parameters. E[ratio] = 1 when the model holds and the noise is what
    ``sigma`` says; a ratio far above 1 says the residual is not noise of that size
    (outliers, wrong correspondences, unrelated point sets). Returns zeros (finite)
    where ``sigma`` is None or there is no redundancy (dim n <= params).
    """
    xp = namespace(rmse)
    if sigma is None:
        return xp.zeros_like(rmse) if getattr(rmse, "ndim", 0) else xp.asarray(rmse) * 0.0
    n = xp.astype(xp.asarray(num), rmse.dtype) if hasattr(num, "dtype") else float(num)
    dof = dim * n - params
    pos = dof > 0
    safe = xp.where(pos, dof, xp.ones_like(dof) if hasattr(dof, "dtype") else 1.0)
    out = xp.where(pos, rmse * rmse * n / (sigma * sigma * safe), xp.zeros_like(rmse))
    return out



def relative_angle(r1: Array, r2: Array) -> Array:
    """Kernel of :func:`rotation_error` on raw (unit) components (..., 4), no validation."""
    xp = namespace(r1, r2)
    rel = K.even_mul(K.even_reverse(r2), r1)
    return 2.0 * xp.atan2(xp.linalg.vector_norm(rel[..., 1:], axis=-1), xp.abs(rel[..., 0]))


def _components(r: Any) -> Any:
    return r.components if isinstance(r, Rotor) else r


def rotation_error(r1: Rotor | Array, r2: Rotor | Array) -> Array:
    """Angle in radians, in [0, pi], of the rotation taking R2 to R1, up to sign.

    theta = 2 atan2(|<R2~ R1>_2|, |<R2~ R1>_0|), which is the geodesic distance
    on SO(3) between the two rotations (the same for R1 and -R1) and, unlike
    arccos of a dot product, keeps full precision near 0 and near pi.

    Args:
        r1, r2: :class:`Rotor` or rotor components (..., 4) (s, b23, b31, b12);
            batch shapes broadcast. Components are normalised first, so
            non-unit (non-zero) input is accepted.

    Returns:
        (...) angles in radians, in the common library / dtype.

    Example:
        >>> import numpy as np
        >>> from gavision import Rotor
        >>> a = Rotor.from_quat([0.0, 0.0, 0.0, 1.0])
        >>> b = Rotor.from_quat([0.0, 0.0, np.sin(0.25), np.cos(0.25)])
        >>> round(float(rotation_error(a, b)), 12)
        0.5
    """
    a, b = as_checked(("r1", "r2"), _components(r1), _components(r2), size=4)
    xp = namespace(a, b)
    a = a / xp.linalg.vector_norm(a, axis=-1, keepdims=True)
    b = b / xp.linalg.vector_norm(b, axis=-1, keepdims=True)
    return relative_angle(a, b)


def translation_error(t1: Array, t2: Array) -> Array:
    """Euclidean distance |t1 - t2| between translations (..., 3), in their units."""
    a, b = as_checked(("t1", "t2"), t1, t2)
    xp = namespace(a, b)
    return xp.linalg.vector_norm(a - b, axis=-1)
