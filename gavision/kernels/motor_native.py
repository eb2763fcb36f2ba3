"""Native (C++) evaluation of the motor component kernels (cpp/include/gavision/motor.h),
behind the dispatch point.

Each function takes numpy arrays of any batch shape (motors ``(..., 8)``, points
``(..., 3)``, bivectors ``(..., 6)``) and returns the reference kernel's result of
:mod:`gavision.motor` (to rounding; ``tests/test_motor_native.py``), or ``None`` when the
native module does not take the call (not numpy float32 / float64, mixed dtypes, batch
shapes other than "equal, or one operand a single element", native off): the caller then
runs the reference kernel. Values are not validated here.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from .rotor_native import _batch2, _mod, _rows

Array = Any

__all__ = ["apply", "estimate_motor", "exp", "log", "mul", "point_to_plane", "ransac_motor",
           "refine_point_to_plane", "translation"]

LOSS_CODES = {"l2": 0, "huber": 1, "cauchy": 2}
# input flags of motor_refine_point_to_plane (cpp/include/gavision/point_to_plane.h)
SRC_NONFINITE, DST_NONFINITE, NORMALS_NONFINITE, ZERO_NORMAL = 1, 2, 4, 8
WEIGHTS_NONFINITE, WEIGHTS_NEGATIVE = 16, 32


def _two(name: str, a: Array, b: Array, ta: int, tb: int, out: int) -> Array | None:
    nat = _mod(a, b)
    batch = None if nat is None or a.dtype != b.dtype else _batch2(a, 1, b, 1)
    if batch is None:
        return None
    return getattr(nat, name)(_rows(a, 1), _rows(b, 1)).reshape(batch + (out,))


def _one(name: str, a: Array, out: int) -> Array | None:
    nat = _mod(a)
    if nat is None:
        return None
    return getattr(nat, name)(_rows(a, 1)).reshape(a.shape[:-1] + (out,))


def mul(a: Array, b: Array) -> Array | None:
    """Renormalised motor products a b (..., 8)."""
    return _two("motor_mul", a, b, 1, 1, 8)


def apply(c: Array, x: Array) -> Array | None:
    """R x R~ + t (..., 3)."""
    return _two("motor_apply", c, x, 1, 1, 3)


def translation(c: Array) -> Array | None:
    return _one("motor_translation", c, 3)


def exp(b: Array) -> Array | None:
    return _one("motor_exp", b, 8)


def log(c: Array) -> Array | None:
    return _one("motor_log", c, 6)


def point_to_plane(src: Array, dst: Array, normals: Array, weights: Array, r0: Array,
                   t0: Array, max_iterations: int, tol: float) -> tuple | None:
    """Least-squares point-to-plane Gauss-Newton on float64 numpy problems (..., N, 3):
    (rotor (..., 4), t (..., 3), iterations (...), converged (...), H (..., 6, 6),
    squared residuals (..., N)), or None (not float64 numpy, native off)."""
    arrs = (src, dst, normals, weights, r0, t0)
    if any(type(a) is not np.ndarray or a.dtype != np.float64 for a in arrs):
        return None
    nat = _mod(*arrs)
    if nat is None:
        return None
    batch, n = src.shape[:-2], src.shape[-2]

    def flat(a: np.ndarray, tail: tuple) -> np.ndarray:
        if a.shape == batch + tail and a.flags.c_contiguous:  # the common case: no copy
            return a.reshape((-1,) + tail)
        return np.ascontiguousarray(np.broadcast_to(a, batch + tail).reshape((-1,) + tail))

    out = nat.motor_point_to_plane(flat(src, (n, 3)), flat(dst, (n, 3)), flat(normals, (n, 3)),
                                   flat(weights, (n,)), flat(r0, (4,)), flat(t0, (3,)),
                                   int(max_iterations), float(tol))
    tails = ((4,), (3,), (), (), (6, 6), (n,))
    return tuple(o.reshape(batch + tl) for o, tl in zip(out, tails))


def _lead(x: np.ndarray, batch: tuple, tail: tuple) -> np.ndarray:
    """x (..., *tail) as C-contiguous rows (count, *tail), count = prod(batch) or 1."""
    xb = x.shape[: x.ndim - len(tail)]
    if xb != batch and math.prod(xb) != 1:
        x = np.broadcast_to(x, batch + tail)
        xb = batch
    if not x.flags.c_contiguous:
        x = np.ascontiguousarray(x)
    return x.reshape((math.prod(xb),) + tail)


def refine_point_to_plane(nat: Any, src: np.ndarray, dst: np.ndarray, normals: np.ndarray,
                          weights: np.ndarray | None, init: tuple | None, batch: tuple, loss: str,
                          scale: float, max_iterations: int, tol: float, degenerate_tol: float) -> tuple:
    """The whole point-to-plane refinement in one native call on float64 numpy arrays
    checked in structure (values are checked in C++): (F (..., 11) = rotor, t, rmse,
    conditioning, 1, 0; I (..., 3) = status, iterations, num_inliers; weights (..., N);
    inliers (..., N); input flags)."""
    n = src.shape[-2]
    r0 = t0 = None
    if init is not None:
        r0, t0 = _lead(init[0], batch, (4,)), _lead(init[1], batch, (3,))
    F, I, w, inl, flags = nat.motor_refine_point_to_plane(
        _lead(src, batch, (n, 3)), _lead(dst, batch, (n, 3)), _lead(normals, batch, (n, 3)),
        None if weights is None else _lead(weights, batch, (n,)), r0, t0, LOSS_CODES[loss],
        float(scale), int(max_iterations), float(tol), float(degenerate_tol))
    if batch == ():
        return F[0], I[0], w[0], inl[0], flags
    return (F.reshape(batch + (11,)), I.reshape(batch + (3,)), w.reshape(batch + (n,)),
            inl.reshape(batch + (n,)), flags)


def _rows_of(x: np.ndarray, batch: tuple, tail: tuple) -> np.ndarray:
    """(count, *tail) rows of x (batch + tail), count 1 when x is one broadcast problem."""
    nb = len(batch)
    if nb and all(st == 0 for st in x.strides[:nb]):
        x = x[(0,) * nb]
        return np.ascontiguousarray(x).reshape((1,) + tail)
    return np.ascontiguousarray(x).reshape((math.prod(batch),) + tail)


def estimate_motor(nat: Any, sets: list, batch: tuple, loss: str, scale: float, max_iterations: int,
                   tol: float, ridge_tol: float, degenerate_tol: float) -> tuple:
    """estimate_motor (no RANSAC) in one native call. sets: for points, lines, planes,
    point_to_plane, None or (src, dst, weights) float64 numpy of the batch shape (checked,
    lines / planes normalised). Returns (F (..., 10) = rotor, t, cost, rmse, conditioning;
    I (..., 3) = status, iterations, num_inliers; [weights per kind]; [inliers per kind])."""
    arrays = _set_arrays(sets, batch)
    F, I, wo, io = nat.motor_estimate(arrays, math.prod(batch), LOSS_CODES[loss], float(scale),
                                      int(max_iterations), float(tol), float(ridge_tol), float(degenerate_tol))
    rs = lambda x: x.reshape(batch + x.shape[1:])
    return rs(F), rs(I), [rs(x) for x in wo], [rs(x) for x in io]


def _set_arrays(sets: list, batch: tuple) -> list:
    """The binding's flat list: (src, dst, weights) rows per kind, three Nones for a kind not
    given (weights None: ones)."""
    arrays: list = []
    for st in sets:
        if st is None:
            arrays += [None, None, None]
            continue
        a, b, w = st
        n = a.shape[-2]
        arrays += [_rows_of(a, batch, (n, a.shape[-1])), _rows_of(b, batch, (n, b.shape[-1])),
                   None if w is None else _rows_of(w, batch, (n,))]
    return arrays


def ransac_motor(nat: Any, sets: list, batch: tuple, p2p_pool: bool, opts: Any, loss: str, scale: float,
                 max_iterations: int, tol: float, ridge_tol: float, degenerate_tol: float) -> tuple:
    """estimate_motor(ransac=opts) in one native call (sets as :func:`estimate_motor`'s;
    ``p2p_pool``: sample the point-to-plane pairs). Returns (F (..., 12) = rotor, t, cost,
    rmse, conditioning, score, chance rate; I (..., 5) = status, iterations, num_inliers,
    RANSAC iterations, LO steps; [weights per kind]; [inliers per kind])."""
    F, I, wo, io = nat.motor_ransac(
        _set_arrays(sets, batch), math.prod(batch), bool(p2p_pool), float(opts.threshold),
        float(opts.confidence), int(opts.min_iterations), int(opts.max_iterations), int(opts.seed),
        int(opts.problem_offset), opts.score == "msac", bool(opts.local_optimization),
        int(opts.local_optimization_iterations), -1 if opts.min_inliers is None else int(opts.min_inliers),
        float(opts.significance), int(opts.hypotheses_per_round), int(opts.max_round_elements),
        LOSS_CODES[loss], float(scale), int(max_iterations), float(tol), float(ridge_tol), float(degenerate_tol))
    rs = lambda x: x.reshape(batch + x.shape[1:])
    return rs(F), rs(I), [rs(x) for x in wo], [rs(x) for x in io]


def available() -> bool:
    """True when the compiled core takes float64 numpy motor calls here."""
    return _mod(np.zeros((1, 8))) is not None
