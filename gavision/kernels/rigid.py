"""The rigid / similarity transform and its residual (reference kernels, no validation).

    transform:  x' = s R x R~ + t
    residual:   |dst - (s R src R~ + t)|^2

    covariance: sigma^2 (sum_i w_i J_i^T J_i)^-1 over (dtheta, dt[, dsigma])

Shapes: rotor components (..., 4), t (..., 3) or None (zero), s (...) or None (one),
points (..., N, 3); the pose broadcasts over the point axis. Scoring many hypotheses at
once uses the GEMM forms of :mod:`gavision.robust.estimators` (same formula expanded).
"""

from __future__ import annotations

from typing import Any

import array_api_compat
import numpy as np

from .rotor import rotor_apply

__all__ = ["COVARIANCE_DIM", "rigid_covariance", "rigid_residuals", "rigid_transform"]

#: tangent dimension d of the covariance: rotation (dtheta), rigid (dtheta, dt), similarity
#: (dtheta, dt, dsigma)
COVARIANCE_DIM = {"rotation": 3, "rigid": 6, "similarity": 7}
#: J^T W J counts as singular below this relative pivot / eigenvalue (rigid.h covariance)
_SINGULAR = 1e-12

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


def rigid_covariance(comps: Array, t: Array | None, s: Array | None, src: Array, dst: Array,
                     w: Array | None, kind: str, ok: Array) -> Array:
    """Covariance (..., d, d) of a 3D-3D estimate over its tangent coordinates.

    With R <- exp(dtheta) R (radians, dst frame; the convention of
    :func:`gavision.absolute_pose_covariance`), t <- t + dt and s <- s exp(dsigma) (the
    log-scale last, similarity only), p_i = s R src_i R~ and the prediction's Jacobian
    J_i = [-[p_i]x, I, p_i] (3 x d),

        C = sigma^2 (sum_i w_i J_i^T J_i)^-1,   sigma^2 = sum_i w_i r_i^2 / (3 n - d),

    r_i = dst_i - (s R src_i R~ + t), n the number of positive weights, d = 3 (``kind``
    "rotation": dtheta only), 6 ("rigid"), 7 ("similarity"). Zeros where ``ok`` (...) is
    False, 3 n <= d, or J^T W J is singular (smallest eigenvalue below 1e-12 times the
    largest). The definition, assembled point by point: the reference of the closed form
    in ``cpp/include/gavision/rigid.h`` (``covariance``).

    Examples
    --------
    >>> import numpy as np
    >>> rng = np.random.default_rng(0)
    >>> a = rng.normal(size=(20, 3))
    >>> b = a + [1.0, 0.0, 0.0] + 0.01 * rng.normal(size=(20, 3))
    >>> q, t = np.array([1.0, 0.0, 0.0, 0.0]), np.array([1.0, 0.0, 0.0])
    >>> c = rigid_covariance(q, t, None, a, b, None, "rigid", np.asarray(True))
    >>> c.shape, bool(np.all(np.linalg.eigvalsh(c) > 0))
    ((6, 6), True)
    """
    xp = _ns(src, dst)
    d = COVARIANCE_DIM[kind]
    p = rotor_apply(comps[..., None, :], src)
    if s is not None and kind == "similarity":
        p = s[..., None, None] * p
    shape = tuple(p.shape[:-1])
    dev = array_api_compat.device(p)
    z = xp.zeros(shape, dtype=p.dtype, device=dev)
    one = xp.ones(shape, dtype=p.dtype, device=dev)
    # rows of J_i: d pred_k / d(dtheta, dt, dsigma); d(dtheta x p)/d dtheta = -[p]x
    p0, p1, p2 = p[..., 0], p[..., 1], p[..., 2]
    rows = [[z, p2, -p1], [-p2, z, p0], [p1, -p0, z]]
    if d > 3:
        eye = [[one, z, z], [z, one, z], [z, z, one]]
        rows = [rows[k] + eye[k] for k in range(3)]
    if d == 7:
        rows = [rows[0] + [p0], rows[1] + [p1], rows[2] + [p2]]
    jac = xp.stack([xp.stack(r, axis=-1) for r in rows], axis=-2)  # (..., N, 3, d)
    pred = p if t is None or kind == "rotation" else p + t[..., None, :]
    r = dst - pred
    sq = xp.sum(r * r, axis=-1)
    wb = one if w is None else xp.broadcast_to(w, shape)
    rss = xp.sum(wb * sq, axis=-1)
    nnz = xp.sum(xp.astype(wb > 0, p.dtype), axis=-1)
    jw = jac * wb[..., None, None]
    a = xp.sum(xp.matmul(xp.matrix_transpose(jw), jac), axis=-3)  # (..., d, d)
    dof = 3.0 * nnz - d
    ev = xp.linalg.eigvalsh(a)
    good = ok & (dof > 0) & (ev[..., 0] > _SINGULAR * ev[..., -1])
    eye_d = xp.eye(d, dtype=p.dtype, device=dev)
    safe = xp.where(good[..., None, None], a, eye_d)
    sigma2 = rss / xp.where(dof > 0, dof, xp.ones_like(dof))
    cov = xp.linalg.inv(safe) * sigma2[..., None, None]
    return xp.where(good[..., None, None], cov, xp.zeros_like(cov))
