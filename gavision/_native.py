"""Loader of the compiled CPU core.

The extension is built twice from the same C++ sources (``cpp/``): ``_native_base``
(baseline x86-64) and, on x86-64, ``_native_v3`` (AVX2 + FMA). :func:`get` imports
the base module on first use, asks it whether the CPU supports AVX2/FMA, and then
prefers ``_native_v3``. ``import gavision`` never loads either.

Environment: ``GAVISION_NATIVE=auto`` (default), ``baseline`` (force the baseline build:
results then match a machine without AVX2 to the last bit) or ``off`` (reference
array-API path everywhere; for debugging and parity checks).

Without a compiled module (a source tree used without ``pip install``), :func:`get`
returns ``None`` after one :class:`RuntimeWarning`, and every function falls back to
the reference implementation (correct, but slower).
"""

from __future__ import annotations

import importlib
import os
import warnings
from types import ModuleType

from .errors import OptionError

__all__ = ["get", "available", "set_num_threads", "get_num_threads", "build_info"]

_UNSET = object()
_module: object = _UNSET
_num_threads = 1


def _load() -> ModuleType | None:
    mode = os.environ.get("GAVISION_NATIVE", "auto").strip().lower()
    if mode in ("off", "0", "none", "reference"):
        return None
    try:
        base = importlib.import_module("gavision._native_base")
    except ImportError as exc:  # pragma: no cover - only without a build
        warnings.warn(
            f"gavision's compiled core is not available ({exc}); using the slower reference "
            "path. Reinstall with a C++17 compiler: pip install -e .",
            RuntimeWarning,
            stacklevel=3,
        )
        return None
    if mode != "baseline" and base.cpu_supports_avx2_fma():
        try:
            return importlib.import_module("gavision._native_v3")
        except ImportError:
            pass
    return base


def get() -> ModuleType | None:
    """The native module (or ``None``: use the reference path)."""
    global _module
    if _module is _UNSET:
        _module = _load()
        if _module is not None:
            _module.set_num_threads(_num_threads)  # type: ignore[attr-defined]
    return _module  # type: ignore[return-value]


def available() -> bool:
    return get() is not None


def set_num_threads(n: int) -> None:
    """Threads used by native batched kernels above their size threshold (default 1).

    Single problems and small batches never spawn threads.

    Examples
    --------
    >>> import gavision as gv
    >>> gv.set_num_threads(2)
    >>> gv.get_num_threads()
    2
    >>> gv.set_num_threads(1)
    """
    global _num_threads
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise OptionError(f"num_threads must be a positive int, got {n!r}")
    _num_threads = n
    mod = get()
    if mod is not None:
        mod.set_num_threads(n)


def get_num_threads() -> int:
    return _num_threads


def build_info() -> dict[str, object]:
    """Which build is loaded and how (recorded by the benchmarks)."""
    mod = get()
    return {
        "native": None if mod is None else mod.build_name,
        "avx2_fma": False if mod is None else bool(mod.uses_avx2_fma),
        "num_threads": _num_threads,
        "mode": os.environ.get("GAVISION_NATIVE", "auto"),
    }
