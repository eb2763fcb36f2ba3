"""Fixtures and the documented exclusions for SciPy's ported Rotation tests.

``xp`` is numpy only (array_api_compat's numpy namespace, what scipy's own fixture yields
without SCIPY_ARRAY_API). Every excluded test is listed in ``EXCLUDED`` under one
category (see README.md for the counts); a category marked ``xfail`` runs with
``strict=True`` so that a test that starts passing is noticed, ``skip`` categories do not
apply to gavision at all.
"""

from __future__ import annotations

import array_api_compat.numpy as np_compat
import pytest

# category -> (how, reason, [test function names])
EXCLUDED: dict[str, tuple[str, str, list[str]]] = {}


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
    here = __file__.rsplit("/", 1)[0]
    for item in items:
        if not str(item.fspath).startswith(here):
            continue
        name = item.originalname or item.name
        key = f"{item.module.__name__.rsplit('.', 1)[-1]}::{name}"
        hit = table.get(key) or table.get(key + f"[{item.callspec.id}]" if hasattr(item, "callspec") else "")
        if hit is None and hasattr(item, "callspec"):
            hit = table.get(f"{key}[{item.callspec.id}]")
        if hit is None:
            continue
        cat, how, reason = hit
        if how == "skip":
            item.add_marker(pytest.mark.skip(reason=f"[{cat}] {reason}"))
        else:
            item.add_marker(pytest.mark.xfail(reason=f"[{cat}] {reason}", strict=True))
