"""Fixtures and the documented exclusions for SciPy's ported Rotation tests.

``xp`` is numpy only (array_api_compat's numpy namespace, what scipy's own fixture yields
without SCIPY_ARRAY_API). Every excluded test is listed in ``EXCLUDED`` under one
category (see README.md for the counts); ``xfail`` categories run with ``strict=True`` so
that a test that starts passing is noticed; ``skip`` categories do not test gavision.
Error-message wording is handled separately (``_message_wording`` below).
"""

from __future__ import annotations

import re

import array_api_compat.numpy as np_compat
import pytest

HERE = __file__.rsplit("/", 1)[0]

_DAVENPORT = [
    "test_from_davenport_single_rotation", "test_from_davenport_one_or_two_axes",
    "test_from_davenport_shapes", "test_from_davenport_broadcast",
    "test_from_davenport_invalid_input", "test_from_davenport_array_like",
    "test_as_davenport", "test_as_davenport_nd", "test_as_davenport_degenerate",
    "test_compare_from_davenport_from_euler", "test_compare_as_davenport_as_euler",
    "test_zero_rotation_construction", "test_zero_rotation_representation",
]

# category -> (how, reason, ["module::test function" names])
EXCLUDED: dict[str, tuple[str, str, list[str]]] = {
    "array-API backends": (
        "skip", "runs only on array-API backends other than numpy (scipy marks it so)",
        ["test_rotation_spline::test_xp_errors"],
    ),
    "scipy private helpers": (
        "skip", "tests scipy's private spline helpers (vendored in _scipy_helpers.py), not gavision",
        ["test_rotation_spline::test_angular_rate_to_rotvec_conversions",
         "test_rotation_spline::test_angular_rate_nonlinear_term",
         "test_rotation_spline::test_create_block_3_diagonal_matrix"],
    ),
    "private attributes": (
        "xfail", "reads scipy's private Rotation._quat / ._backend",
        ["test_rotation::test_cython_backend_selection",
         "test_rotation::test_from_mrp_single_nd_input",
         "test_rotation::test_pow"],
    ),
    "Davenport angles": (
        "xfail", "gavision has no from_davenport / as_davenport",
        [f"test_rotation::{n}" for n in _DAVENPORT],
    ),
    "__setitem__ on an immutable type": (
        "xfail", "Rotor is a frozen value type: r[i] = ... raises TypeError",
        ["test_rotation::test_setitem_slice", "test_rotation::test_setitem_integer",
         "test_rotation::test_zero_rotation_get_set"],
    ),
    "repr text": (
        "xfail", "repr(Rotor) shows Rotor(shape=..., components ...), not "
        "Rotation.from_matrix(...)",
        ["test_rotation::test_repr_single_rotation", "test_rotation::test_repr_rotation_sequence"],
    ),
    "batched keys (gavision extension)": (
        "xfail", "Slerp / RotorSpline accept key rotors (..., N) and evaluation times of any "
        "shape, where scipy raises ValueError",
        ["test_rotation::test_slerp_tensor_rot", "test_rotation_spline::test_error_handling"],
    ),
}


def pytest_configure(config):
    for m in ("skip_xp_backends(*args, **kw): scipy array-API backend selection",
              "xfail_xp_backends(*args, **kw): scipy array-API backend selection",
              "array_api_backends: scipy array-API tests",
              "thread_unsafe: scipy free-threading marker"):
        config.addinivalue_line("markers", m)


@pytest.fixture
def xp():
    return np_compat


def _lookup() -> dict[str, tuple[str, str, str]]:
    out = {}
    for cat, (how, reason, names) in EXCLUDED.items():
        for n in names:
            out[n] = (cat, how, reason)
    return out


def pytest_collection_modifyitems(config, items):
    table = _lookup()
    for item in items:
        if not str(item.fspath).startswith(HERE):
            continue
        key = f"{item.module.__name__.rsplit('.', 1)[-1]}::{item.originalname or item.name}"
        hit = table.get(key)
        if hit is None:
            continue
        cat, how, reason = hit
        if how == "skip":
            item.add_marker(pytest.mark.skip(reason=f"[{cat}] {reason}"))
        else:
            item.add_marker(pytest.mark.xfail(reason=f"[{cat}] {reason}", strict=True))


# Category "message wording": gavision's messages name the argument in its own words
# ("quat: expected shape (..., 4), got (1, 5)") where scipy's say "Expected `quat` to
# have shape (4,) ...". Inside the ported tests ``pytest.raises(E, match=...)`` still
# requires the exception type E (gavision's typed errors subclass the builtins) but does
# not compare the text; each relaxed comparison is counted for the closing summary.
RELAXED: list[str] = []
_raises = pytest.raises


class _TypeOnly:
    def __init__(self, cm, pattern, where):
        self._cm, self._pattern, self._where = cm, pattern, where

    def __enter__(self):
        return self._cm.__enter__()

    def __exit__(self, *exc):
        out = self._cm.__exit__(*exc)
        if exc[1] is not None and self._pattern is not None:
            if not re.search(self._pattern, str(exc[1])):
                RELAXED.append(self._where)
        return out


@pytest.fixture(autouse=True)
def _message_wording(request, monkeypatch):
    if not str(request.node.fspath).startswith(HERE):
        yield
        return

    def raises(expected, *args, match=None, **kwargs):
        if args:  # the callable form; the ported files never combine it with match=
            return _raises(expected, *args, **kwargs)
        return _TypeOnly(_raises(expected, **kwargs), match, request.node.nodeid)

    monkeypatch.setattr(pytest, "raises", raises)
    yield


def pytest_terminal_summary(terminalreporter):
    if RELAXED:
        terminalreporter.write_line(
            f"scipy conformance: {len(RELAXED)} error-message comparisons relaxed to the "
            f"exception type in {len(set(RELAXED))} tests (category: message wording)"
        )
