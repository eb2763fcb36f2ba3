"""The README's tour must run as written."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

README = Path(__file__).resolve().parents[1] / "README.md"


def test_readme_tour_runs():
    pytest.importorskip("torch")
    text = README.read_text()
    code = text.split("```python", 1)[1].split("```", 1)[0]
    ns: dict = {}
    exec(compile(code, str(README), "exec"), ns)
    # the tour's claims, checked
    np.testing.assert_allclose(ns["R"].apply([1.0, 0.0, 0.0]), [0.0, 1.0, 0.0], atol=1e-15)
    assert bool(np.all(ns["est"].success))
    assert ns["src"].grad is not None and bool(ns["src"].grad.isfinite().all())
