"""Input validation and status assembly: the one way user input becomes checked arrays.

Every entry point (registration, absolute pose, the robust adapters) turns its arguments
into arrays here, before any kernel runs, so a kernel (reference or native) never sees an
unchecked shape, dtype or value:

* :func:`correspondences` converts two point sets ``(..., N, d_a)`` / ``(..., N, d_b)``
  plus optional per-point arrays ``(..., N)`` (weights, PROSAC quality), checks shapes,
  point counts, finiteness and non-negative weights, broadcasts the batch shapes, and
  raises typed errors from :mod:`gavision.errors` naming the argument;
* :func:`as_checked` does the same for plain component arrays (``(..., size)``);
* :func:`check_int`, :func:`check_real`, :func:`check_bool`, :func:`check_choice`,
  :func:`check_tolerance`, :func:`check_noise` check scalar options (type, range,
  finiteness, integer-ness, enum membership) and raise :class:`OptionError` naming the
  option and the value it got;
* :func:`follow_torch` applies the mixed-input rule to arguments that are not converted
  together (an ``init`` estimate, rotors, a torch ``K``): any torch tensor among them moves
  the numpy arrays onto torch;
* :func:`status_codes` builds the per-problem :class:`gavision.Status` array from
  prioritised failure conditions (the first condition that holds wins, OK otherwise).

The conversion rules themselves (numpy -> float64, torch keeps float32/float64 and its
device) live in :mod:`gavision._backend`.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Mapping, Sequence
from typing import Any

import array_api_compat
import numpy as np

from ._backend import (
    as_checked,
    as_float,
    as_floats,
    broadcast_batch,
    check_finite,
    check_last_dim,
    is_torch,
)
from .errors import NonFiniteError, OptionError, ShapeError
from .status import Status

__all__ = [
    "as_checked",
    "check_bool",
    "check_choice",
    "check_int",
    "check_noise",
    "check_real",
    "check_tolerance",
    "check_weights",
    "correspondences",
    "distinct_points",
    "follow_torch",
    "normalise_weights",
    "scale_factors",
    "status_codes",
]

Array = Any


def _fast_namespace(*arrays: Array) -> Any:
    for x in arrays:
        if type(x) is not np.ndarray:
            return array_api_compat.array_namespace(*arrays)
    return np


def _tensors_in(obj: Any, depth: int = 0) -> list:
    """The torch tensors held by an argument: a tensor, a Rotor / Multivector (its
    components), an estimate or other dataclass (its fields), a tuple or list."""
    if obj is None or depth > 3:
        return []
    if is_torch(obj):
        return [obj]
    if isinstance(obj, (np.ndarray, np.generic, numbers.Number, str)):
        return []
    comps = getattr(obj, "components", None)
    if comps is not None and not callable(comps):
        return _tensors_in(comps, depth + 1)
    if isinstance(obj, (tuple, list)):
        return [t for x in obj for t in _tensors_in(x, depth + 1)]
    fields = getattr(obj, "__dataclass_fields__", None)
    if fields is not None:
        return [t for f in fields for t in _tensors_in(getattr(obj, f, None), depth + 1)]
    return []


def follow_torch(names: Sequence[str], arrays: Sequence[Any], *others: Any) -> tuple:
    """The mixed-input rule for arguments that are not converted together.

    If any of ``arrays`` or ``others`` (an ``init`` estimate, a Rotor, a (rotor,
    translation) pair, a torch ``K``...) holds a torch tensor, the numpy / list entries of
    ``arrays`` become torch tensors on that tensor's device, in float64 if any of those
    tensors is float64 and float32 otherwise (the rule of :func:`gavision._backend.as_floats`);
    torch entries and None are returned unchanged. Without a tensor, ``arrays`` come back
    as they are. So a torch ``init`` with numpy points gives torch results, like torch
    points would.
    """
    arrays = tuple(arrays)
    tensors = [t for x in (*arrays, *others) for t in _tensors_in(x)]
    if not tensors or all(x is None or is_torch(x) for x in arrays):
        return arrays
    import torch

    floating = [t.dtype for t in tensors if t.dtype.is_floating_point]
    for t, n in zip(arrays, names):  # float16 / bfloat16 / complex refused by name
        if is_torch(t):
            as_float(t, n)
    dtype = torch.float32 if floating and torch.float64 not in floating else torch.float64
    like = torch.empty((), dtype=dtype, device=tensors[0].device)
    return tuple(x if x is None or is_torch(x) else as_float(x, n, like=like)
                 for x, n in zip(arrays, names))


def check_int(name: str, value: Any, lo: int = 1, hi: int | None = None) -> int:
    """An integer option in [lo, hi] (bools, floats such as 2.5 or 2.0 and strings are
    rejected: ``max_iterations=True`` is a mistake, not 1)."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (numbers.Integral, np.integer)):
        raise OptionError(f"{name}: expected an integer >= {lo}, got {value!r}")
    v = int(value)
    if v < lo or (hi is not None and v > hi):
        rng = f">= {lo}" if hi is None else f"in [{lo}, {hi}]"
        raise OptionError(f"{name}: expected an integer {rng}, got {value!r}")
    return v


def check_real(name: str, value: Any, *, positive: bool = True, allow_zero: bool = False) -> float:
    """A finite real option (> 0 when ``positive``, >= 0 with ``allow_zero``); strings,
    bools, complex, NaN and infinity raise :class:`OptionError`."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (numbers.Real, np.floating, np.integer)):
        raise OptionError(f"{name}: expected a finite real number, got {value!r}")
    v = float(value)
    bad = not math.isfinite(v) or (positive and (v < 0 or (v == 0 and not allow_zero)))
    if bad:
        want = "a finite number" if not positive else (
            "a finite number >= 0" if allow_zero else "a positive finite number")
        raise OptionError(f"{name}: expected {want}, got {value!r}")
    return v


def check_bool(name: str, value: Any) -> bool:
    """A flag: only ``True`` / ``False`` (``refine='no'`` or ``refine=2`` is a mistake)."""
    if not isinstance(value, (bool, np.bool_)):
        raise OptionError(f"{name}: expected True or False, got {value!r}")
    return bool(value)


def check_choice(name: str, value: Any, choices: Sequence[str]) -> str:
    """An enum option: one of ``choices`` (exact string match)."""
    if not isinstance(value, str) or value not in choices:
        raise OptionError(f"{name}: expected one of {tuple(choices)}, got {value!r}")
    return value


def check_tolerance(name: str, value: Any) -> float | None:
    """A convergence tolerance: None (the default) or a finite number > 0 (a zero step is
    not reached in floating point: 0 would only ever mean "run max_iterations")."""
    if value is None:
        return None
    return check_real(name, value, positive=True, allow_zero=False)


def check_noise(value: Any, like: Array, batch: tuple[int, ...]) -> Array | None:
    """``noise=``: None, or the per-coordinate noise standard deviation sigma > 0 (a
    scalar or an array broadcasting to the batch shape), in the residual's units."""
    if value is None:
        return None
    (sig,) = as_floats(("noise",), value)
    check_finite(sig, "noise")
    xp = _fast_namespace(sig)
    if not bool(xp.all(sig > 0)):
        raise OptionError("noise: expected positive standard deviations, got a value <= 0")
    try:
        ok = np.broadcast_shapes(tuple(sig.shape), batch) == tuple(batch)
    except ValueError:
        ok = False
    if not ok:
        raise ShapeError(f"noise: shape {tuple(sig.shape)} does not broadcast to the batch {batch}")
    if type(like) is np.ndarray:
        return np.asarray(sig, dtype=like.dtype)
    import torch

    return torch.as_tensor(sig, dtype=like.dtype, device=like.device)


def _magnitude(xp: Any, x: Array, axes: tuple[int, int]) -> Array:
    # max |x| without an |x| temporary (two reductions instead of a copy)
    return xp.maximum(xp.max(x, axis=axes), -xp.min(x, axis=axes))


def scale_factors(*xs: Array, bounds: tuple[float, float] | None = None) -> Array | None:
    """Per-problem power-of-two scale k that brings point sets ``(..., N, d)`` (batch
    shapes broadcasting) into the range where their squares and products neither
    overflow nor underflow, or None when every problem is already there (the common
    case: then nothing is copied and results are bit-identical to the unscaled solve).

    Powers of two make x / k exact, so rotations, conditioning and scale ratios are
    unchanged and lengths (translations, rmse) are recovered by one multiplication.
    Range: max |x| in [1e-100, 1e100] for float64, [1e-12, 1e12] for float32, or
    ``bounds`` (solvers with absolute tolerances, e.g. P3P, need a narrower one).
    """
    xp = _fast_namespace(*xs)
    f64 = xs[0].dtype == np.float64 or str(xs[0].dtype).endswith("float64")
    lo, hi = bounds if bounds is not None else ((1e-100, 1e100) if f64 else (1e-12, 1e12))
    m = None
    for x in xs:
        mx = _magnitude(xp, x, (-2, -1))
        m = mx if m is None else xp.maximum(m, mx)
    # NaN / infinity are left for the kernel's finiteness check (it names the argument)
    out = xp.isfinite(m) & ((m > hi) | ((m < lo) & (m > 0)))
    if not bool(xp.any(out)):
        return None
    e = xp.round(xp.log2(xp.where(out, m, xp.ones_like(m))))
    return xp.where(out, 2.0 ** e, xp.ones_like(m))


def distinct_points(X: Array, w: Array) -> Array:
    """(...) int64: number of distinct points X (..., N, 3) among those of weight w > 0
    (..., N), counted up to 4.

    Number of distinct world points among those of positive weight (..., ), counted up
    to 4 (more is never needed): three distinct points repeated any number of times still
    leave the four-fold P3P ambiguity, so they cannot make a pose unique."""
    if type(X) is np.ndarray and X.ndim == 2 and type(w) is np.ndarray and w.ndim == 1:
        # one numpy problem: pick up to four distinct points greedily (no sort)
        A = X[w > 0]
        if A.shape[0] == 0:
            return np.int64(0)
        new = np.ones(A.shape[0], bool)
        count = 0
        while count < 4:
            idx = int(np.argmax(new))
            if not new[idx]:
                break
            count += 1
            new &= np.any(A != A[idx], axis=1)
        return np.int64(count)
    xp = _fast_namespace(X)
    # sort on a fixed generic projection; equal points are then adjacent
    v = xp.asarray([0.5772156649, 0.7071067812, 0.4142135624], dtype=X.dtype, device=array_api_compat.device(X))
    key = xp.where(w > 0, xp.sum(X * v, axis=-1), xp.inf)
    order = xp.argsort(key, axis=-1)
    Xs = xp.take_along_axis(X, xp.broadcast_to(order[..., None], tuple(order.shape) + (3,)), axis=-2)
    act = xp.take_along_axis(w > 0, order, axis=-1)
    step = xp.any(Xs[..., 1:, :] != Xs[..., :-1, :], axis=-1) & act[..., 1:]
    n = xp.sum(xp.astype(step, xp.int64), axis=-1) + xp.astype(act[..., 0], xp.int64)
    return xp.minimum(n, 4)


def normalise_weights(w: Array | None) -> Array | None:
    """Weights ``(..., N)`` divided per problem by a power of two near their maximum where
    that maximum lies outside [1e-100, 1e100] (float64; [1e-12, 1e12] float32): the
    weighted least-squares solution does not depend on the weights' overall scale, but
    products with huge or tiny weights overflow or underflow. Unchanged (the same object)
    otherwise."""
    if w is None:
        return None
    xp = _fast_namespace(w)
    f64 = w.dtype == np.float64 or str(w.dtype).endswith("float64")
    lo, hi = (1e-100, 1e100) if f64 else (1e-12, 1e12)
    m = xp.max(w, axis=-1) if w.shape[-1] else None
    if m is None:
        return w
    out = (m > hi) | ((m < lo) & (m > 0))
    if not bool(xp.any(out)):
        return w
    e = xp.round(xp.log2(xp.where(out, m, xp.ones_like(m))))
    return w / xp.where(out, 2.0 ** e, xp.ones_like(m))[..., None]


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
    check_weight_values: bool = True,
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
        check_weight_values: check the weights' values here (:func:`check_weights`);
            callers whose native kernel checks them in its input pass, and whose reference
            path calls :func:`check_weights` itself, pass False (the shape is checked anyway).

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
    # OpenCV's (N, 1, k) layout of one problem reads as a batch of N 1-point problems: take
    # it as N points where that cannot be meant (N-point minimum, or an (N, k) partner)
    def opencv(x: Array, other: Array) -> Array:
        single = x.ndim == 3 and x.shape[1] == 1 and x.shape[0] > 1
        partner = other.ndim == 2 and other.shape[0] == x.shape[0]
        return x[:, 0] if single and (min_points > 1 or partner) else x

    a, b = opencv(a, b), opencv(b, a)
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
            if check_weight_values:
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
        if isinstance(cond, (bool, np.bool_)):  # a scalar condition among array ones
            if cond:
                st = xp.full_like(st, int(code))
            continue
        st = xp.where(cond, xp.full_like(st, int(code)), st)
    return st
