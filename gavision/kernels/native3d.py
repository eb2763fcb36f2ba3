"""Glue between the 3D-3D entry points and the native kernels (cpp/include/gavision/rigid.h,
qcp.h, rigid_ransac.h): array layout in, result arrays out. No numerics here.

The least-squares ``estimate_rotation`` / ``estimate_rigid`` on numpy or CPU torch input
call ``rigid_estimate`` / ``rigid_estimate1`` directly from ``registration`` (one native call
does the checks, rescaling, fit, reflection test and statuses). The helpers here serve the
general path (inputs converted by ``validation.correspondences``), ``refine_rigid`` and
RANSAC. Those entry points validate (``validation.correspondences``), ask
:func:`gavision.kernels.dispatch.native_for` for the module and, when it gives one, call
these helpers instead of the reference kernels. Inputs are the validated arrays (numpy
float64, or CPU torch float32 / float64 without gradient); batch axes are flattened to
one leading axis of extent B (or 1 where an input is shared by every problem, which the
kernels broadcast without a copy), made C-contiguous, and the outputs come back reshaped
to the batch shape, in the input's library and dtype.

A NaN or infinity in the data gives the kernel's status NON_FINITE; the public functions
keep the reference behaviour (``NonFiniteError`` naming the argument) by checking the
status, which costs nothing on the valid path.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from ..errors import NonFiniteError
from ..status import Status

Array = Any

__all__ = ["fit", "is_torch_input", "ransac", "refine"]

ROTATION, RIGID, SIMILARITY = 0, 1, 2
_NON_FINITE = int(Status.NON_FINITE)


def is_torch_input(x: Array) -> bool:
    return type(x).__module__.startswith("torch")


def _np(x: Array) -> np.ndarray:
    """A C-contiguous numpy view (or copy) of a numpy array or CPU tensor."""
    if type(x) is not np.ndarray:
        x = x.detach().numpy()
    return x if x.flags.c_contiguous else np.ascontiguousarray(x)


def _rows(x: Array, batch: tuple, tail: tuple) -> np.ndarray:
    """x (..., *tail) as (count, *tail) with count = prod(batch) or 1 (shared by all)."""
    xb = tuple(x.shape[: x.ndim - len(tail)])
    size = math.prod(batch)
    if xb == batch or math.prod(xb) == 1:
        return _np(x).reshape((math.prod(xb),) + tail)
    return _np(np.broadcast_to(_np(x), batch + tail)).reshape((size,) + tail)


def raise_non_finite(a: Array, b: Array) -> None:
    """The reference path's error for non-finite data. Finite data whose result does not
    fit in floating point (e.g. a similarity scale near the float range) is data-dependent:
    nothing is raised and the problem keeps its NON_FINITE status, as on the reference path."""
    for name, x in (("src", a), ("dst", b)):
        if not bool(np.all(np.isfinite(_np(x)))):
            raise NonFiniteError(f"{name}: contains NaN or infinity")


def _back(like: Array, x: np.ndarray, shape: tuple, float_out: bool = True) -> Array:
    x = x.reshape(shape)
    if is_torch_input(like):
        import torch

        t = torch.from_numpy(x)
        return t.to(like.dtype) if float_out and t.is_floating_point() else t
    return x


def fit(nat: Any, a: Array, b: Array, w: Array | None, batch: tuple, mode: int) -> tuple:
    """Batched closed-form fits: (rotor (..., 4), t (..., 3), s, rmse, cond, status int64,
    nnz int64) of the batch shape, in the input's library and dtype."""
    n = int(a.shape[-2])
    tol32 = str(a.dtype).endswith("float32")
    A, Bm = _rows(a, batch, (n, 3)), _rows(b, batch, (n, 3))
    W = None if w is None else _rows(w, batch, (n,))
    q, t, s, rmse, cond, st, nnz = nat.rigid_fit(A, Bm, W, mode, tol32)
    if np.any(st == _NON_FINITE):
        raise_non_finite(A, Bm)
    return (_back(a, q, batch + (4,)), _back(a, t, batch + (3,)), _back(a, s, batch),
            _back(a, rmse, batch), _back(a, cond, batch), _back(a, st.astype(np.int64), batch, False),
            _back(a, nnz, batch, False))


def refine(nat: Any, a: Array, b: Array, w: Array | None, batch: tuple, init: tuple | None,
           scale: bool, loss: int, loss_scale: float, max_iterations: int, tol: float,
           check_weights: Any = None) -> tuple:
    """IRLS of refine_rigid: (rotor, t, s, rmse, cond, status, iterations, weights (..., N),
    inliers (..., N), num_inliers). The kernel checks the weights (>= 0, finite) and the
    points; on a flag, ``check_weights(w)`` and then the points' check raise the typed error
    naming the argument (no pass over the data on the valid path)."""
    n = int(a.shape[-2])
    tol32 = str(a.dtype).endswith("float32")
    A, Bm = _rows(a, batch, (n, 3)), _rows(b, batch, (n, 3))
    W = None if w is None else _rows(w, batch, (n,))
    if init is None:
        iq = it = isc = None
    else:
        iq = _rows(_f64(init[0]), batch, (4,))
        it = _rows(_f64(init[1]), batch, (3,))
        isc = _rows(_f64(init[2]), batch, ())
    out = nat.rigid_refine(A, Bm, W, iq, it, isc, scale, loss, float(loss_scale),
                           int(max_iterations), float(tol), tol32)
    q, t, s, rmse, cond, st, iters, wout, inl, ninl, nonfinite = out
    if nonfinite or np.any(st == _NON_FINITE):  # NaN / inf points poison their IRLS weights
        if W is not None and check_weights is not None:
            check_weights(W)  # a weight the kernel refused (negative, NaN, inf)
        raise_non_finite(A, Bm)
    return (_back(a, q, batch + (4,)), _back(a, t, batch + (3,)), _back(a, s, batch),
            _back(a, rmse, batch), _back(a, cond, batch), _back(a, st.astype(np.int64), batch, False),
            _back(a, iters, batch, False), _back(a, wout, batch + (n,)), _back(a, inl, batch + (n,), False),
            _back(a, ninl, batch, False))


def _f64(x: Array) -> np.ndarray:
    x = _np(x)
    return x if x.dtype == np.float64 else x.astype(np.float64)


def ransac(nat: Any, a: Array, b: Array, w: Array | None, batch: tuple, mode: int, opts: Any) -> tuple:
    """The native RANSAC loop with the robust adapters' fields: (non-finite input (B,),
    (rotor, t, s, rmse, cond, status, success, num_inliers, num_iterations, inliers (..., N),
    weights (..., N), score, chance_rate, num_local_optimization_steps, refined)); the
    caller raises NonFiniteError where the first is set."""
    n = int(a.shape[-2])
    tol32 = str(a.dtype).endswith("float32")
    A, Bm = _rows(a, batch, (n, 3)), _rows(b, batch, (n, 3))
    W = None if w is None else _rows(w, batch, (n,))
    size = math.prod(batch)
    if A.shape[0] != size or Bm.shape[0] != size:  # the loop reads every problem's data
        A = np.ascontiguousarray(np.broadcast_to(A, (size, n, 3)))
        Bm = np.ascontiguousarray(np.broadcast_to(Bm, (size, n, 3)))
    out = nat.rigid_ransac(
        A, Bm, W, mode, float(opts.threshold), float(opts.confidence), int(opts.min_iterations),
        int(opts.max_iterations), int(opts.seed), opts.score == "msac", bool(opts.local_optimization),
        int(opts.local_optimization_iterations), -1 if opts.min_inliers is None else int(opts.min_inliers),
        float(opts.significance), int(opts.hypotheses_per_round), int(opts.max_round_elements), tol32,
        problem_offset=int(opts.problem_offset))
    # the kernel writes the result's weights, flags non-finite input per problem and gives
    # a problem without any model the score of "every point an outlier" (as robust.core)
    q, t, s, rmse, cond, st, ok, ninl, nit, score, chance, inl, nlo, refined, wf, bad = out
    return bad, (_back(a, q, batch + (4,)), _back(a, t, batch + (3,)), _back(a, s, batch),
            _back(a, rmse, batch), _back(a, cond, batch), _back(a, st.astype(np.int64), batch, False),
            _back(a, ok, batch, False), _back(a, ninl, batch, False), _back(a, nit, batch, False),
            _back(a, inl, batch + (n,), False), _back(a, wf, batch + (n,)),
            _back(a, score, batch), _back(a, chance, batch), _back(a, nlo, batch, False),
            _back(a, refined, batch, False))
