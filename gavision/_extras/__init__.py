"""Where the benchmark harness and the synthetic-data generators live once installed.

In a repository checkout they are the top-level folders ``benchmarks/`` and ``data_synth/``
(run them as ``python -m benchmarks`` / ``python -m data_synth``). A wheel ships them as
``gavision._extras.benchmarks`` and ``gavision._extras.data_synth`` instead of installing
generic top-level packages into site-packages; :func:`load_extra` finds either. The public
faces are :mod:`gavision.synth` and the ``gavision bench`` command.
"""

from __future__ import annotations

import importlib
from types import ModuleType

__all__ = ["load_extra"]


def load_extra(name: str) -> ModuleType:
    """Import ``benchmarks`` / ``data_synth`` (or a submodule) from the wheel or the checkout."""
    top = name.split(".")[0]
    if top not in ("benchmarks", "data_synth"):
        raise ValueError(f"name: unknown extra {name!r}")
    try:
        return importlib.import_module(f"{__name__}.{name}")
    except ModuleNotFoundError as exc:
        if exc.name is None or not exc.name.startswith(f"{__name__}.{top}"):
            raise
    return importlib.import_module(name)
