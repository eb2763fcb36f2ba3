"""examples/motor_room.py: mixed primitives register the corridor where point-only fits fail."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

pytest.importorskip("scipy")
EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "motor_room.py"


def test_room_example():
    spec = importlib.util.spec_from_file_location("motor_room", EXAMPLE)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    out = mod.main(per_face=200, seed=1, verbose=False)
    deg, m = out["planes + lines + markers (estimate_motor)"]
    assert deg < 0.5 and m < 0.05
    assert out["point-to-point ICP from identity"][1] > 10 * m
    assert out["planes + lines only (estimate_motor)"][1] > 10 * m
    assert out["3 markers only (estimate_motor)"][1] > m
