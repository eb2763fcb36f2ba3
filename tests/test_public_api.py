"""The public surface: every exported name resolves, and importing stays lean."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

import gavision


def test_all_names_resolve():
    assert set(gavision.__all__) >= set(gavision._LAZY)
    for name in gavision.__all__:
        assert getattr(gavision, name) is not None, name


def test_unknown_attribute_raises():
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        gavision.nope  # noqa: B018


def test_py_typed_and_version():
    assert (Path(gavision.__file__).parent / "py.typed").is_file()
    assert gavision.__version__.count(".") == 2


def test_import_does_not_pull_optional_dependencies():
    code = (
        "import sys, gavision; gavision.Rotor.identity(); "
        "bad = [m for m in ('torch', 'cv2', 'scipy', 'pycolmap', 'kornia') if m in sys.modules]; "
        "print(','.join(bad))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == ""


def test_synth_face_and_extras_loader():
    """gavision.synth reaches the generators from a checkout (top-level data_synth) or a wheel."""
    import data_synth
    import gavision.synth as synth
    from gavision._extras import load_extra

    assert synth.make_3d3d is data_synth.make_3d3d
    assert load_extra("benchmarks.runner").__name__.endswith("benchmarks.runner")
    import pytest

    with pytest.raises(ValueError, match="name"):
        load_extra("os")
