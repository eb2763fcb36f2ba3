"""Doctest collection for ``python -m pytest --doctest-modules gavision``.

Modules whose optional dependencies are not installed are skipped (their doctests need
them); everything else is collected. The test suite's own fixtures live in tests/conftest.py.
"""

from __future__ import annotations

import importlib.util

# module (relative to the repository root) -> the optional packages its import needs
_OPTIONAL = {
    "gavision/cv.py": ("cv2",),
    "gavision/cv_two_view.py": ("cv2",),
    "gavision/colmap.py": ("pycolmap",),
    "gavision/colmap_two_view.py": ("pycolmap",),
    "gavision/dask.py": ("dask", "distributed"),
    "gavision/io.py": ("dask",),
    "gavision/autograd": ("torch",),
    "gavision/optim/implicit.py": ("torch",),
    "gavision/optim/compiled.py": ("torch",),
}

collect_ignore = [
    path for path, mods in _OPTIONAL.items()
    if any(importlib.util.find_spec(m) is None for m in mods)
]
# never collect the compiled extension or build folders
collect_ignore_glob = ["build/*", "docs/_build/*", "docs/auto_examples/*"]
