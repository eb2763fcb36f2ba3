"""Array-API plumbing: one implementation for numpy and torch.

Rules (used by every public function):

* numpy arrays, Python scalars and (nested) lists compute in float64 and come
  back as numpy float64 arrays (numpy float16 raises :class:`DTypeError`, as torch
  float16 does);
* torch tensors keep their device and their dtype when it is float32 or
  float64; integer/bool tensors are promoted to float64; other floating dtypes
  (float16, bfloat16) and complex inputs raise :class:`DTypeError`;
* when numpy and torch inputs are mixed, the numpy ones are moved to the
  torch tensor's device and dtype (float64 wins over float32).

The rule for results (every public entry point, every field; tests/test_contract.py
``test_mixed_input_rule`` checks it call by call): a call whose array arguments (points,
weights, an ``init`` estimate or (rotor, translation) pair, rotors, a torch ``K``, times,
dt, r0) hold no torch tensor returns numpy, floating fields float64. A call with any torch
tensor among them returns torch tensors in every array field, on that tensor's device;
floating fields (``ransac_report`` included) are float64 if any torch input is float64,
else float32 (numpy inputs never decide the dtype); integer fields int64, masks bool. The
shapes are those of the all-numpy call (one problem: shape ()). Arguments converted apart
from the points (``init``, ``K``, ``r0``) follow it through
:func:`gavision.validation.follow_torch`.

Algorithms obtain the namespace with :func:`namespace` and then only use
array-API functions on it (``xp.stack``, ``xp.where``, ``xp.sum``, ...).
"""

from __future__ import annotations

from typing import Any, Sequence

import array_api_compat
import numpy as np

from .errors import DTypeError, NonFiniteError, ShapeError

__all__ = [
    "namespace",
    "is_torch",
    "as_float",
    "as_floats",
    "check_last_dim",
    "check_finite",
    "broadcast_batch",
    "as_checked",
    "to_numpy",
    "eps",
]

Array = Any


def is_torch(x: Any) -> bool:
    if type(x) is np.ndarray:  # the common case, without array_api_compat's module lookups
        return False
    return array_api_compat.is_torch_array(x)


def namespace(*arrays: Array) -> Any:
    """The array-API namespace of the (already converted) arrays.

    Plain numpy arrays get ``numpy`` itself: NumPy >= 2 implements the array-API
    functions gavision uses, and skipping the compatibility wrappers saves tens of
    microseconds a call, which dominates small problems.
    """
    for x in arrays:
        if type(x) is not np.ndarray:
            return array_api_compat.array_namespace(*arrays)
    return np


def _torch_float_dtype(t: Any, name: str) -> Any:
    import torch

    if t.dtype in (torch.float32, torch.float64):
        return t.dtype
    if t.dtype.is_complex:
        raise DTypeError(f"{name}: complex tensors are not supported (got {t.dtype})")
    if t.dtype.is_floating_point:
        raise DTypeError(
            f"{name}: dtype {t.dtype} is not supported; use float32 or float64"
        )
    return torch.float64


def as_float(x: Any, name: str, *, like: Array | None = None) -> Array:
    """Convert one input to a floating array following the module rules.

    ``like``: an already converted array whose library, device and dtype the
    result must follow (used to bring numpy inputs onto a torch device).
    """
    if like is not None and is_torch(like):
        import torch

        if is_torch(x):
            _torch_float_dtype(x, name)
            return x.to(device=like.device, dtype=like.dtype)
        arr = _numpy_float(x, name)
        return torch.as_tensor(arr, dtype=like.dtype, device=like.device)
    if is_torch(x):
        dt = _torch_float_dtype(x, name)
        return x if x.dtype == dt else x.to(dt)
    return _numpy_float(x, name)


def _numpy_float(x: Any, name: str) -> np.ndarray:
    if isinstance(x, np.ndarray):
        arr = x
    else:
        try:
            arr = np.asarray(x)
        except (ValueError, TypeError) as exc:  # ragged lists etc.
            raise DTypeError(f"{name}: cannot convert to an array ({exc})") from None
    if arr.dtype.kind in "biu" or (arr.dtype.kind == "f" and arr.dtype.itemsize >= 4):
        return np.asarray(arr, dtype=np.float64)
    if arr.dtype.kind == "f":
        # float16 has 3 significant digits: computing on it silently would promise an
        # accuracy the data cannot have (torch float16 is refused the same way)
        raise DTypeError(f"{name}: dtype {arr.dtype} is not supported; use float32 or float64")
    raise DTypeError(f"{name}: expected real numbers, got dtype {arr.dtype}")


def as_floats(names: Sequence[str], *xs: Any) -> tuple[Array, ...]:
    """Convert several inputs to one common library / device / dtype.

    If any input is a torch tensor, all become torch tensors on that tensor's
    device, in float64 if any tensor is float64 and float32 otherwise.
    """
    if len(names) != len(xs):
        raise ValueError("as_floats: one name per input")
    tensors = [x for x in xs if is_torch(x)]
    if not tensors:
        return tuple(_numpy_float(x, n) for x, n in zip(xs, names))
    import torch

    dts = [_torch_float_dtype(t, n) for t, n in zip(xs, names) if is_torch(t)]
    dtype = torch.float64 if torch.float64 in dts else torch.float32
    like = torch.empty((), dtype=dtype, device=tensors[0].device)
    return tuple(as_float(x, n, like=like) for x, n in zip(xs, names))


def check_last_dim(x: Array, name: str, size: int, *, min_ndim: int = 1) -> None:
    """Raise :class:`ShapeError` unless ``x.shape[-1] == size``."""
    shape = tuple(x.shape)
    if len(shape) < min_ndim or shape[-1] != size:
        want = "(..., " + ", ".join(["N"] * (min_ndim - 1) + [str(size)]) + ")"
        raise ShapeError(f"{name}: expected shape {want}, got {shape}")


def check_finite(x: Array, name: str) -> None:
    """Raise :class:`NonFiniteError` if ``x`` holds NaN or infinity."""
    xp = namespace(x)
    if not bool(xp.all(xp.isfinite(x))):
        raise NonFiniteError(f"{name}: contains NaN or infinity")


def broadcast_batch(names: Sequence[str], *shapes: tuple[int, ...]) -> tuple[int, ...]:
    """Broadcast batch shapes; :class:`ShapeError` naming the arguments if impossible."""
    try:
        return tuple(np.broadcast_shapes(*shapes))
    except ValueError:
        got = ", ".join(f"{n} {tuple(s)}" for n, s in zip(names, shapes))
        raise ShapeError(f"batch shapes do not broadcast: {got}") from None


def as_checked(names: Sequence[str], *xs: Any, size: int = 3) -> tuple[Array, ...]:
    """:func:`as_floats`, then check each last dimension is ``size``, that the batch
    shapes broadcast and that every value is finite (errors name the argument)."""
    arrs = as_floats(names, *xs)
    for a, n in zip(arrs, names):
        check_last_dim(a, n, size)
    broadcast_batch(names, *(tuple(a.shape[:-1]) for a in arrs))
    for a, n in zip(arrs, names):
        check_finite(a, n)
    return arrs


def to_numpy(x: Array) -> np.ndarray:
    """A numpy copy/view of an array from either backend (for tests and benchmarks)."""
    if is_torch(x):
        return x.detach().cpu().numpy()
    return np.asarray(x)


def eps(x: Array) -> float:
    """Machine epsilon of the array's dtype."""
    if is_torch(x):
        import torch

        return float(torch.finfo(x.dtype).eps)
    return float(np.finfo(x.dtype).eps)
