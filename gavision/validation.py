"""Input validation and status assembly: the one way user input becomes checked arrays.

Every entry point (registration, absolute pose, the robust adapters) turns its arguments
into arrays here, before any kernel runs, so a kernel (reference or native) never sees an
unchecked shape, dtype or value:

* :func:`correspondences` converts two point sets ``(..., N, d_a)`` / ``(..., N, d_b)``
  plus optional per-point arrays ``(..., N)`` (weights, PROSAC quality), checks shapes,
  point counts, finiteness and non-negative weights, broadcasts the batch shapes, and
  raises typed errors from :mod:`gavision.errors` naming the argument;
* :func:`as_checked` does the same for plain component arrays (``(..., size)``);
* :func:`status_codes` builds the per-problem :class:`gavision.Status` array from
  prioritised failure conditions (the first condition that holds wins, OK otherwise).

The conversion rules themselves (numpy -> float64, torch keeps float32/float64 and its
device) live in :mod:`gavision._backend`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import array_api_compat
import numpy as np

from ._backend import as_checked, as_floats, broadcast_batch, check_finite, check_last_dim
from .errors import NonFiniteError, OptionError, ShapeError
from .status import Status

__all__ = ["as_checked", "check_weights", "correspondences", "status_codes"]

Array = Any


def _fast_namespace(*arrays: Array) -> Any:
    for x in arrays:
        if type(x) is not np.ndarray:
            return array_api_compat.array_namespace(*arrays)
    return np


def check_weights(w: Array, name: str = "weights") -> None:
    """Raise :class:`NonFiniteError` for NaN/inf and :class:`OptionError` for w < 0."""
    xp = _fast_namespace(w)
    # one fused pass on the common (valid) path; the detailed diagnosis only on failure
    if not bool(xp.all((w >= 0) & (w < math.inf))):
        if not bool(xp.all(xp.isfinite(w))):
            raise NonFiniteError(f"{name}: contains NaN or infinity")
        raise OptionError(f"{name}: expected non-negative values, got a negative weight")


def correspondences(
    a: Any,
    b: Any,
    *,
    names: tuple[str, str] = ("src", "dst"),
    dims: tuple[int, int] = (3, 3),
    weights: Any = None,
    per_point: Mapping[str, Any] | None = None,
    min_points: int = 1,
    what: str = "",
    finite: bool = True,
    broadcast: bool = True,
    default_weights: bool = False,
) -> tuple[Array, Array, Array | None, dict[str, Array], tuple[int, ...]]:
    """Convert and check a correspondence problem.

    Args:
        a, b: (..., N, dims[0]) and (..., N, dims[1]) arrays (lists, numpy or torch),
            batch dims broadcast.
        names: the argument names used in error messages.
        weights: None or (..., N) non-negative finite weights.
        per_point: other optional (..., N) finite arrays by name (e.g. ``quality``);
            entries that are None are skipped.
        min_points: N below it raises :class:`ShapeError` (``what`` names the caller).
        finite: check a and b for NaN/inf here (callers that check finiteness on the
            moments, one pass instead of two, pass False).
        broadcast: broadcast a, b (and the per-point arrays) to the common batch;
            weights are always broadcast.
        default_weights: return ones (batch + (N,)) when ``weights`` is None.

    Returns:
        ``(a, b, w, extra, batch)``: converted arrays in one library / device / dtype,
        ``w`` None when not given (and not defaulted), ``extra`` the per-point arrays by
        name, ``batch`` the broadcast batch shape.
    """
    na, nb = names
    extra_in = {k: v for k, v in (per_point or {}).items() if v is not None}
    arg_names = [na, nb] + (["weights"] if weights is not None else []) + list(extra_in)
    rest = ([weights] if weights is not None else []) + list(extra_in.values())
    arrs = as_floats(arg_names, a, b, *rest)
    a, b = arrs[0], arrs[1]
    check_last_dim(a, na, dims[0], min_ndim=2)
    check_last_dim(b, nb, dims[1], min_ndim=2)
    n = int(a.shape[-2])
    if b.shape[-2] != n:
        raise ShapeError(
            f"{na}, {nb}: numbers of points differ ({n} vs {b.shape[-2]}); {nb} must have "
            f"the same number of points N as {na}, got shape {tuple(b.shape)}"
        )
    if n < min_points:
        raise ShapeError(
            f"{na}, {nb}: {what} needs at least {min_points} points (N >= {min_points}), "
            f"got N = {n}"
        )
    if finite:
        check_finite(a, na)
        check_finite(b, nb)
    shapes = [tuple(a.shape[:-2]), tuple(b.shape[:-2])]
    pp = dict(zip(arg_names[2:], arrs[2:]))
    for name, x in pp.items():
        if x.ndim < 1 or x.shape[-1] != n:
            raise ShapeError(f"{name}: expected shape (..., N) with N = {n}, got {tuple(x.shape)}")
        if name == "weights":
            check_weights(x)
        else:
            check_finite(x, name)
        shapes.append(tuple(x.shape[:-1]))
    if all(s == shapes[0] for s in shapes):
        batch = shapes[0]
    else:
        batch = broadcast_batch(arg_names, *shapes)
    xp = _fast_namespace(a, b)
    if broadcast:
        if tuple(a.shape[:-2]) != batch:
            a = xp.broadcast_to(a, batch + (n, dims[0]))
        if tuple(b.shape[:-2]) != batch:
            b = xp.broadcast_to(b, batch + (n, dims[1]))
    for name, x in pp.items():
        if (broadcast or name == "weights") and tuple(x.shape[:-1]) != batch:
            pp[name] = xp.broadcast_to(x, batch + (n,))
    w = pp.pop("weights", None)
    if w is None and default_weights:
        w = xp.ones(batch + (n,), dtype=a.dtype, device=array_api_compat.device(a))
    return a, b, w, pp, batch


def status_codes(
    xp: Any, checks: Sequence[tuple[Any, Status]], like: Array | None = None
) -> Array:
    """Per-problem status: the code of the first condition that holds, else ``Status.OK``.

    ``checks`` lists ``(condition, code)`` from the highest priority down; conditions
    are bool arrays that broadcast to the batch shape (or Python / numpy bools for one
    numpy problem, which give a numpy int64 scalar). ``like`` fixes the output shape
    and device when every condition is a scalar.
    """
    if all(isinstance(c, (bool, np.bool_)) for c, _ in checks):
        for cond, code in checks:
            if cond:
                return np.int64(int(code))
        return np.int64(int(Status.OK))
    shape = None
    dev = None
    for cond, _ in checks:
        if not isinstance(cond, (bool, np.bool_)):
            shape = tuple(cond.shape) if shape is None else tuple(np.broadcast_shapes(shape, tuple(cond.shape)))
            dev = array_api_compat.device(cond)
    if like is not None:
        dev = array_api_compat.device(like)
    st = xp.full(shape, int(Status.OK), dtype=xp.int64, device=dev)
    for cond, code in reversed(list(checks)):
        st = xp.where(cond, xp.full_like(st, int(code)), st)
    return st
