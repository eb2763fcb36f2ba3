"""The one dispatch point between the reference kernels and the native (C++) module.

:func:`native_for` decides, from the (already validated and converted) arrays of one call,
whether the compiled module :mod:`gavision._native` may run it:

* numpy float32 / float64 arrays -> the native module;
* CPU torch tensors of float32 / float64 that need no gradient -> the native module
  (the caller converts with ``tensor.numpy()`` and back; no copy);
* anything else (torch with ``requires_grad``, CUDA / MPS tensors, other array
  libraries, mixed dtypes) -> ``None``: run the array-API reference kernel.

``GAVISION_NATIVE=off`` in the environment (read by :mod:`gavision._native`), or
:func:`set_native_enabled(False) <set_native_enabled>`, forces the reference path
(the parity tests use it to run both).

Wiring a native kernel into an entry point is one line in the single-problem path::

    nat = native_for(a, b, w)
    out = nat.rigid_fit(a, b, w) if nat is not None else reference_fit(a, b, w)

(see ARCHITECTURE.md, "Adding a native kernel").
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .. import _native

__all__ = ["native_enabled", "native_for", "set_native_enabled"]

_ENABLED = True
_FLOATS = (np.dtype(np.float32), np.dtype(np.float64))


def set_native_enabled(enabled: bool) -> None:
    """Allow (True, the default) or forbid (False) the native module process-wide."""
    global _ENABLED
    _ENABLED = bool(enabled)


def native_enabled() -> bool:
    """Whether :func:`native_for` may return the native module at all."""
    return _ENABLED


def _eligible(x: Any) -> Any:
    """The array's dtype when the native module can take it, else None."""
    if type(x) is np.ndarray:
        return x.dtype if x.dtype in _FLOATS else None
    mod = type(x).__module__
    if mod.startswith("torch"):
        if x.device.type != "cpu" or x.requires_grad:
            return None
        name = str(x.dtype)
        return np.dtype(name[len("torch."):]) if name in ("torch.float32", "torch.float64") else None
    return None


def native_for(*arrays: Any) -> Any:
    """``gavision._native.get()`` when every array may take the native path, else None.

    All arrays must be eligible (numpy, or CPU torch without gradient) and share one
    float dtype (float32 or float64); ``None`` entries (absent optional inputs) are
    skipped. Returns None as well when the extension is not built or is disabled.
    """
    if not _ENABLED:
        return None
    dtype = None
    for x in arrays:
        if x is None:
            continue
        dt = _eligible(x)
        if dt is None or (dtype is not None and dt != dtype):
            return None
        dtype = dt
    return _native.get()
