"""Smoke test of examples/train_weights.py: a few steps train, the loss falls, the PNG is
written, and the learned weights beat uniform weights on held-out outlier-ridden problems."""

from __future__ import annotations

import importlib.util
import math
from pathlib import Path

import pytest

pytest.importorskip("torch")
pytest.importorskip("matplotlib")

ROOT = Path(__file__).resolve().parents[1]


def test_train_weights_example_smoke(tmp_path):
    spec = importlib.util.spec_from_file_location("train_weights",
                                                  ROOT / "examples" / "train_weights.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    out = tmp_path / "loss.png"
    res = mod.main(steps=15, batch=16, num_points=30, lr=3e-2, out=str(out), verbose=False)
    loss = res["loss"]
    assert len(loss) == 15 and all(math.isfinite(x) for x in loss)
    assert min(loss[-5:]) < 0.5 * loss[0]
    assert res["learned_error"] < res["uniform_error"]
    assert out.stat().st_size > 1000
