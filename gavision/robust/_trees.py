"""Model trees (an array, or a tuple of arrays, with the problem axes leading) for RANSAC."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from .._backend import to_numpy

Array = Any
Model = Any


def _tmap(fn: Callable[..., Array], *trees: Model) -> Model:
    if isinstance(trees[0], tuple):
        return tuple(_tmap(fn, *parts) for parts in zip(*trees))
    return fn(*trees)


def _leaves(tree: Model) -> list[Array]:
    if isinstance(tree, tuple):
        out: list[Array] = []
        for t in tree:
            out.extend(_leaves(t))
        return out
    return [tree]


def _twhere(mask: Array, a: Model, b: Model, xp: Any) -> Model:
    """where(mask, a, b) with mask (A,) broadcast over the model dims."""

    def f(x: Array, y: Array) -> Array:
        m = xp.reshape(mask, tuple(mask.shape) + (1,) * (x.ndim - mask.ndim))
        return xp.where(m, x, y)

    return _tmap(f, a, b)


def _np(x: Array) -> np.ndarray:
    return np.asarray(to_numpy(x))
