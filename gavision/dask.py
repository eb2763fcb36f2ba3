"""Batch solving on Dask: gavision's batched estimators over ``dask.array`` inputs.

Every public batched estimator has a lazy twin here, with the same name and
arguments: :func:`estimate_rotation`, :func:`estimate_rigid`, :func:`refine_rigid`,
:func:`estimate_absolute_pose`, :func:`refine_absolute_pose` (and their RANSAC
variants through ``ransac=RansacOptions(...)``). The per-problem arrays (``src``,
``dst``, ``points2d``, ``points3d``, ``weights``; ``init`` results) may be
``dask.array`` s chunked along the first batch axis. The result is the estimator's
own frozen result dataclass (``RigidEstimate``, ``AbsolutePoseEstimate``, ...) whose
array fields (and the components of its ``Rotor``) are lazy ``dask.array`` s, one
task per chunk (``dask.array.blockwise``), so ``result.rotor.components.compute()``
or :func:`compute` runs the job on whatever scheduler is active (threads, processes,
or a ``dask.distributed`` cluster).

Contract (per problem b of the flat batch, batch shape ``(B, ...)``):

* the same arguments reach the estimator as in the in-process call, and a chunk
  whose first row is ``k`` solves its problems as flat problems ``k * M .. (k + n) *
  M - 1`` (M the product of the other batch dims): with ``ransac=``, the
  counter-based sampler hashes ``(seed, problem_offset + b, hypothesis, draw)``,
  so each problem draws exactly the samples of the single-process call, whatever the
  chunking and whichever worker (or retry) runs it. This needs the core's
  ``RansacOptions.problem_offset``; without it RANSAC on more than one chunk raises
  :class:`~gavision.errors.OptionError` rather than silently changing the samples.
* Only the batch axis may be chunked: other batch axes and the point axes are
  rechunked to one chunk with a :class:`ChunkingWarning` (the problems are then
  unchanged; only the transfer grows).
* A problem with non-finite input (NaN / inf anywhere in its arrays) fails alone:
  ``success=False``, ``status=Status.NON_FINITE``, identity rotor, zero
  translation, zero weights and inliers, and finite zeros elsewhere (``scale`` 1),
  while the in-process call raises :class:`~gavision.errors.NonFiniteError` for the
  whole batch. Before solving, such a problem is replaced by a copy of a finite
  problem of its chunk (the chunk's shape, hence its problem numbering, is kept).
  A chunk the estimator still rejects with ``NonFiniteError`` (values whose squares
  overflow) is solved problem by problem, each with its own problem number, and the
  rejected problems fail in the same way.
* Bit-for-bit equality with the in-process call holds when the core computes each
  problem independently of the other problems of its batch (the per-problem native
  kernels do). The numpy reference path still has batch-level branches (see
  ``docs/dask.md``), which can change the last bits for chunks that do not align
  with them.

Results are packed per chunk as raw bytes (one ``uint8`` row per problem holding
every field), so every dtype (bool, int64, float32, float64) round-trips exactly.

Adding an estimator is one entry of ``_SPECS``: its public name in ``gavision``
and which arguments are per-problem arrays (with their per-problem trailing ndim)
or per-problem results (``init``); everything else is passed unchanged to every
chunk (cameras, options). The result layout is read off the estimator's own result
dataclass, so new result fields need nothing here.

Needs ``dask[array]`` (and ``distributed`` for clusters): ``pip install gavision[dask]``.
"""

from __future__ import annotations

import dataclasses
import functools
import inspect
import math
import os
import time
import warnings
import weakref
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

import gavision

from . import io
from .errors import DTypeError, NonFiniteError, OptionError, ShapeError
from .status import Status

__all__ = [
    "ChunkingWarning",
    "ShardSummary",
    "compute",
    "estimate_absolute_pose",
    "estimate_rigid",
    "estimate_rotation",
    "estimators",
    "local_client",
    "map_estimator",
    "refine_absolute_pose",
    "refine_rigid",
    "solve_shards",
]


class ChunkingWarning(UserWarning):
    """A non-batch axis of an input was chunked and has been rechunked to one chunk."""


@dataclass(frozen=True)
class _Spec:
    """How an estimator's arguments map onto chunks.

    ``arrays``: (argument, per-problem trailing ndim), e.g. ``("src", 2)`` for
    ``(..., N, 3)``; ``results``: arguments taking a batch of results (``init``).
    """

    arrays: tuple[tuple[str, int], ...]
    results: tuple[str, ...] = ()


_PAIRS = (("src", 2), ("dst", 2), ("weights", 1))
_PNP = (("points2d", 2), ("points3d", 2), ("weights", 1))

# public name in gavision -> argument spec; a new batched estimator is one line here, e.g.
# the two-view estimators: "estimate_relative_pose": _Spec((("points1", 2), ("points2", 2)))
_SPECS: dict[str, _Spec] = {
    "estimate_rotation": _Spec(_PAIRS),
    "estimate_rigid": _Spec(_PAIRS),
    "refine_rigid": _Spec(_PAIRS, results=("init",)),
    "estimate_absolute_pose": _Spec(_PNP),
    "refine_absolute_pose": _Spec(_PNP, results=("init",)),
}

# neutral values of a failed problem's fields (by leaf name), beyond zeros / False
_FILL = {"status": int(Status.NON_FINITE), "scale": 1.0}


def estimators() -> tuple[str, ...]:
    """Names of the estimators that have a Dask twin (``gavision.dask.<name>``)."""
    return tuple(_SPECS)


def _dask():
    try:
        import dask
        import dask.array as da
    except ImportError as exc:  # pragma: no cover - the extra is missing
        raise ImportError(
            "gavision.dask needs dask: pip install 'gavision[dask]' (dask[array], distributed)"
        ) from exc
    return dask, da


def _function(name: str) -> Callable[..., Any]:
    return getattr(gavision, name)


# --------------------------------------------------------------------------
# result trees: a dataclass of arrays, possibly nested (Rotor), possibly None fields
# --------------------------------------------------------------------------
@dataclass(frozen=True)
class _Leaf:
    path: tuple[str, ...]
    trailing: tuple[int, ...]
    dtype: np.dtype
    offset: int  # bytes into the packed row
    nbytes: int

    @property
    def name(self) -> str:
        return ".".join(self.path)


def _tree(obj: Any) -> Any:
    """Structure of a result: ("leaf",), ("none",) or (cls, ((field, subtree), ...))."""
    if obj is None:
        return ("none",)
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return (type(obj), tuple((f.name, _tree(getattr(obj, f.name)))
                                 for f in dataclasses.fields(obj)))
    return ("leaf",)


def _leaves(obj: Any, tree: Any, path: tuple[str, ...] = ()) -> list[tuple[tuple[str, ...], Any]]:
    if tree[0] == "leaf":
        return [(path, obj)]
    if tree[0] == "none":
        return []
    out: list[tuple[tuple[str, ...], Any]] = []
    for name, sub in tree[1]:
        out.extend(_leaves(getattr(obj, name), sub, path + (name,)))
    return out


def _build(tree: Any, values: Mapping[tuple[str, ...], Any], path: tuple[str, ...] = (),
           lazy: bool = False) -> Any:
    """Rebuild a result from its leaves. ``lazy``: the leaves are dask arrays, so the
    value objects are assembled without their constructors (a Rotor's unit check would
    compute its components), as ``Rotor._unit`` does for components known to be unit."""
    if tree[0] == "leaf":
        return values[path]
    if tree[0] == "none":
        return None
    cls, fields = tree
    kwargs = {name: _build(sub, values, path + (name,), lazy) for name, sub in fields}
    if not lazy:
        return cls(**kwargs)
    obj = object.__new__(cls)
    for name, v in kwargs.items():
        object.__setattr__(obj, name, v)
    return obj


def _short_name(path: tuple[str, ...]) -> str:
    """File column of a leaf: ``rotor`` for ``rotor.components`` (single-field values)."""
    return path[0] if len(path) == 2 and path[1] == "components" else ".".join(path)


def _fill_value(path: tuple[str, ...], trailing: tuple[int, ...], dtype: np.dtype) -> np.ndarray:
    """Per-problem value of a failed problem's leaf, shape ``trailing``."""
    v = np.zeros(trailing, dtype)
    if path[-1] == "components" and trailing == (4,):  # a rotor: identity, not zero
        v[0] = 1
    elif path[-1] in _FILL and trailing == ():
        v[()] = _FILL[path[-1]]
    return v


@dataclass(frozen=True)
class _Layout:
    tree: Any
    leaves: tuple[_Leaf, ...]
    row_bytes: int

    @staticmethod
    def of(result: Any, nb: int) -> _Layout:
        tree = _tree(result)
        leaves, off = [], 0
        for path, a in _leaves(result, tree):
            a = np.asarray(a)
            trailing = tuple(a.shape[nb:])
            nbytes = int(math.prod(trailing)) * a.dtype.itemsize
            leaves.append(_Leaf(path, trailing, a.dtype, off, nbytes))
            off += nbytes
        return _Layout(tree, tuple(leaves), off)

    def pack(self, result: Any, batch: tuple[int, ...]) -> np.ndarray:
        if _tree(result) != self.tree:
            raise ShapeError(
                f"result: the estimator returned a {type(result).__name__} whose fields differ "
                "from those probed on one problem"
            )
        parts = []
        for leaf, (path, a) in zip(self.leaves, _leaves(result, self.tree)):
            a = np.asarray(a)
            if tuple(a.shape) != batch + leaf.trailing or a.dtype != leaf.dtype:
                raise ShapeError(
                    f"{leaf.name}: the estimator returned {a.dtype}{tuple(a.shape)} for a chunk, "
                    f"expected {leaf.dtype}{batch + leaf.trailing} (layout probed on one problem)"
                )
            parts.append(np.ascontiguousarray(a).reshape(batch + (-1,)).view(np.uint8))
        return np.concatenate(parts, axis=-1) if parts else np.zeros(batch + (0,), np.uint8)

    def fill_row(self) -> np.ndarray:
        parts = [np.ascontiguousarray(_fill_value(lf.path, lf.trailing, lf.dtype)).reshape(-1)
                 .view(np.uint8) for lf in self.leaves]
        return np.concatenate(parts) if parts else np.zeros(0, np.uint8)

    def unpack(self, packed: np.ndarray) -> Any:
        """The result (numpy fields) of packed rows (..., row_bytes)."""
        return _build(self.tree, {lf.path: _leaf_from_bytes(packed, lf.offset, lf.nbytes,
                                                            lf.dtype, lf.trailing)
                                  for lf in self.leaves})


def _leaf_from_bytes(block: np.ndarray, offset: int, nbytes: int, dtype: Any,
                     trailing: tuple[int, ...]) -> np.ndarray:
    raw = np.ascontiguousarray(block[..., offset : offset + nbytes])
    return raw.view(np.dtype(dtype)).reshape(tuple(block.shape[:-1]) + tuple(trailing))


# --------------------------------------------------------------------------
# one chunk
# --------------------------------------------------------------------------
def _ransac_options(value: Any) -> Any:
    """``ransac=`` as options or None (estimators that also take a mapping or a bool)."""
    if value is None or value is False:
        return None
    if value is True:
        return gavision.RansacOptions()
    if isinstance(value, Mapping):
        return gavision.RansacOptions.from_dict(value)
    if not (dataclasses.is_dataclass(value) and not isinstance(value, type)):
        raise OptionError(f"ransac: expected RansacOptions, a mapping, a bool or None, got "
                          f"{type(value).__name__}")
    return value


def _offset_options(options: Any, offset: int) -> Any:
    """The RANSAC options of a chunk whose first flat problem is ``offset``."""
    if options is None or offset == 0:
        return options
    if not any(f.name == "problem_offset" for f in dataclasses.fields(options)):
        raise OptionError(
            "ransac: RANSAC over more than one chunk needs RansacOptions.problem_offset "
            "(the counter-based sampler's problem index of the chunk's first problem), which "
            "this gavision core lacks; use one chunk along the batch axis"
        )
    return options.replace(problem_offset=options.problem_offset + int(offset))


def _solve_flat(name: str, kwargs: dict[str, Any], offset: int) -> Any:
    call = dict(kwargs)
    if "ransac" in call:
        call["ransac"] = _offset_options(call["ransac"], offset)
    return _function(name)(**call)


def _solve_block(rows: np.ndarray, *blocks: np.ndarray, name: str, slots: tuple,
                 static: dict[str, Any], layout: _Layout, stride: int) -> np.ndarray:
    """Solve the problems of one chunk; returns their packed results (b, ..., row_bytes).

    ``rows`` are the chunk's global indices along the batch axis; ``slots`` say which
    argument each block belongs to: (name, "array") takes one block, (name, "result",
    tree, paths) takes one block per leaf of a result it rebuilds.
    """
    # every block is (b, rest..., trailing...); the first belongs to an array argument
    batch = tuple(blocks[0].shape[: blocks[0].ndim - slots[0][2]])
    nb = len(batch)
    count = int(math.prod(batch))
    flat = [b.reshape((count,) + tuple(b.shape[nb:])) for b in blocks]
    bad = np.zeros(count, bool)
    for b in flat:
        if np.issubdtype(b.dtype, np.inexact):
            bad |= ~np.isfinite(b.reshape(count, -1)).all(axis=1)
    out = np.empty((count, layout.row_bytes), np.uint8)
    fill = layout.fill_row()
    if bad.all():
        out[:] = fill
        return out.reshape(batch + (layout.row_bytes,))
    if bad.any():
        good = int(np.flatnonzero(~bad)[0])
        flat = [np.where(bad.reshape((count,) + (1,) * (b.ndim - 1)), b[good], b) for b in flat]
    offset = int(rows.reshape(-1)[0]) * stride
    kwargs = dict(static)
    it = iter(flat)
    for slot in slots:
        if slot[1] == "array":
            kwargs[slot[0]] = next(it)
        else:
            _, _, tree, paths = slot
            kwargs[slot[0]] = _build(tree, {p: next(it) for p in paths})
    try:
        out[:] = layout.pack(_solve_flat(name, kwargs, offset), (count,))
    except NonFiniteError:
        # the core rejects the whole batch for one problem (e.g. squares that overflow):
        # solve problem by problem, each under its own problem number
        for j in range(count):
            one = {k: _take(v, j, slots, k) for k, v in kwargs.items()}
            try:
                out[j] = layout.pack(_solve_flat(name, one, offset + j), (1,))[0]
            except NonFiniteError:
                bad[j] = True
    out[bad] = fill
    return out.reshape(batch + (layout.row_bytes,))


def _take(value: Any, j: int, slots: tuple, key: str) -> Any:
    """Problem j (kept as a batch of one) of a per-problem argument; others unchanged."""
    for slot in slots:
        if slot[0] == key:
            if slot[1] == "array":
                return value[j : j + 1]
            tree = slot[2]
            return _build(tree, {p: a[j : j + 1] for p, a in _leaves(value, tree)})
    return value


# --------------------------------------------------------------------------
# graph construction
# --------------------------------------------------------------------------
def _as_dask(da: Any, x: Any, name: str) -> Any:
    if isinstance(x, da.Array):
        return x
    try:
        arr = np.asarray(x)
    except Exception as exc:  # noqa: BLE001 - anything not array-like
        raise DTypeError(f"{name}: expected an array, got {type(x).__name__}") from exc
    if arr.dtype == object:
        raise DTypeError(f"{name}: expected a numeric array, got {type(x).__name__}")
    return da.from_array(arr, chunks=arr.shape or ())


def _inputs(da: Any, spec: _Spec, bound: dict[str, Any]) -> tuple[list, list, tuple, tuple]:
    """(slots, dask arrays, batch shape, batch-axis chunks) of the per-problem arguments."""
    entries: list[tuple[Any, str, int]] = []  # (dask array, label, trailing ndim)
    slots: list[tuple] = []
    for name, t in spec.arrays:
        v = bound.get(name)
        if v is None:
            continue
        x = _as_dask(da, v, name)
        if x.ndim < t + 1:
            raise ShapeError(
                f"{name}: gavision.dask needs a batch axis: expected ndim >= {t + 1}, got shape "
                f"{tuple(x.shape)}"
            )
        entries.append((x, name, t))
        slots.append((name, "array", t))
    for name in spec.results:
        v = bound.get(name)
        if v is None:
            continue
        if not (dataclasses.is_dataclass(v) and not isinstance(v, type)):
            raise DTypeError(
                f"{name}: gavision.dask takes a result dataclass (e.g. from gavision.dask or the "
                f"in-process call), got {type(v).__name__}"
            )
        tree = _tree(v)
        paths = []
        for path, a in _leaves(v, tree):
            paths.append(path)
            entries.append((_as_dask(da, a, f"{name}.{'.'.join(path)}"),
                            f"{name}.{'.'.join(path)}", -1))
        slots.append((name, "result", tree, tuple(paths)))
    if not entries or entries[0][2] < 0:
        raise ShapeError("gavision.dask: no per-problem array argument was given")
    lead, lead_name, lt = entries[0]
    batch = tuple(lead.shape[: lead.ndim - lt])
    nb = len(batch)
    # the batch axis chunks: from the first input that is chunked along it
    chunks0 = next((x.chunks[0] for x, _, _ in entries if len(x.chunks[0]) > 1), lead.chunks[0])
    arrays = []
    for x, label, t in entries:
        t = x.ndim - nb if t < 0 else t
        if x.ndim != nb + t or tuple(x.shape[:nb]) != batch:
            if x.ndim > nb + t or x.ndim < t:
                raise ShapeError(
                    f"{label}: expected leading batch shape {batch} (from {lead_name}), got "
                    f"shape {tuple(x.shape)}"
                )
            try:
                x = da.broadcast_to(x, batch + tuple(x.shape[x.ndim - t:]))
            except ValueError:
                raise ShapeError(
                    f"{label}: expected leading batch shape {batch} (from {lead_name}), got "
                    f"shape {tuple(x.shape)}"
                ) from None
        chunked = [i for i in range(1, x.ndim) if len(x.chunks[i]) > 1]
        if chunked:
            warnings.warn(
                f"{label}: axis {chunked} is chunked; gavision.dask chunks only the batch axis "
                f"(axis 0), so it is rechunked to one chunk (same results, more transfer)",
                ChunkingWarning, stacklevel=4,
            )
        x = x.rechunk((chunks0,) + tuple((s,) for s in x.shape[1:]))
        arrays.append(x)
    return slots, arrays, batch, chunks0


def _probe_value(x: Any, leaf_path: tuple[str, ...] | None, rng: np.random.Generator) -> np.ndarray:
    """One problem's worth of well-posed dummy data like x (for the layout probe)."""
    shape = (1,) + tuple(x.shape[1:])
    if leaf_path is not None:
        v = _fill_value(leaf_path, tuple(x.shape[1:]), x.dtype)
        return np.broadcast_to(v, shape).copy()
    if np.issubdtype(x.dtype, np.inexact):
        return rng.uniform(0.5, 1.5, shape).astype(x.dtype)
    return np.ones(shape, x.dtype)


def _layout(name: str, slots: list, arrays: list, static: dict[str, Any], nb: int) -> _Layout:
    """Result layout from one dummy problem. RANSAC runs one hypothesis there: robust
    results may carry more fields (a report), whose shapes do not depend on the count."""
    rng = np.random.default_rng(0)
    kwargs = dict(static)
    if kwargs.get("ransac") is not None:
        kwargs["ransac"] = dataclasses.replace(kwargs["ransac"], min_iterations=1,
                                               max_iterations=1)
    it = iter(arrays)
    for slot in slots:
        if slot[1] == "array":
            x = next(it)
            kwargs[slot[0]] = _probe_value(x[(slice(None),) + (0,) * (nb - 1)], None, rng)
        else:
            _, _, tree, paths = slot
            vals = {}
            for p in paths:
                x = next(it)
                vals[p] = _probe_value(x[(slice(None),) + (0,) * (nb - 1)], p, rng)
            kwargs[slot[0]] = _build(tree, vals)
    return _Layout.of(_function(name)(**kwargs), 1)


def map_estimator(name: str, *args: Any, **kwargs: Any) -> Any:
    """Run the gavision estimator ``name`` lazily over dask inputs (see the module doc).

    ``gavision.dask.estimate_rigid(src, dst, ...)`` is ``map_estimator("estimate_rigid",
    src, dst, ...)``. Returns the estimator's result dataclass with ``dask.array`` fields
    of the batch shape (chunks of the batch axis as the inputs').

    Raises:
        OptionError: ``name`` has no Dask twin, or RANSAC over several chunks on a core
            without ``RansacOptions.problem_offset``. ShapeError: an input without a batch
            axis, or batch shapes that do not broadcast. Errors of the estimator itself
            on structural misuse (probed on one problem when the graph is built).

    Examples
    --------
    >>> import dask.array as da
    >>> import numpy as np
    >>> import gavision.dask as gd
    >>> a = da.from_array(np.random.default_rng(1).normal(size=(6, 10, 3)), chunks=(3, 10, 3))
    >>> est = gd.map_estimator("estimate_rotation", a, a)
    >>> est.rotor.shape, bool(est.success.all().compute(scheduler="synchronous"))
    ((6,), True)
    >>> "estimate_rigid" in gd.estimators()
    True
    """
    if name not in _SPECS:
        raise OptionError(f"name: no Dask twin for {name!r}; known: {', '.join(_SPECS)}")
    _, da = _dask()
    from dask.base import tokenize

    spec = _SPECS[name]
    fn = _function(name)
    bound = inspect.signature(fn).bind(*args, **kwargs)
    given = dict(bound.arguments)
    per_problem = {n for n, _ in spec.arrays} | set(spec.results)
    static = {k: v for k, v in given.items() if k not in per_problem}
    slots, arrays, batch, chunks0 = _inputs(da, spec, given)
    nb = len(batch)
    stride = int(math.prod(batch[1:]))
    if "ransac" in static:
        static["ransac"] = _ransac_options(static["ransac"])
    opts = static.get("ransac")
    if opts is not None and len(chunks0) > 1:
        _offset_options(opts, 1)  # raises at graph construction when the core lacks the hook
    layout = _layout(name, slots, arrays, static, nb)
    rows = da.arange(batch[0], chunks=(chunks0,))
    letters = iter("abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ")
    bidx = "".join(next(letters) for _ in range(nb))
    args_bw: list[Any] = [rows, bidx[0]]
    for x in arrays:
        args_bw += [x, bidx + "".join(next(letters) for _ in range(x.ndim - nb))]
    out_ind = bidx + next(letters)
    solve = functools.partial(_solve_block, name=name, slots=tuple(slots), static=static,
                              layout=layout, stride=stride)
    token = tokenize(name, args_bw, static, layout.row_bytes, stride)
    packed = da.blockwise(
        solve, out_ind, *args_bw, new_axes={out_ind[-1]: layout.row_bytes}, concatenate=True,
        dtype=np.uint8, meta=np.empty((0,) * len(out_ind), np.uint8),
        name=f"gavision-{name}-{token}",
    )
    return _lazy_result(da, packed, layout, nb)


# lazy result -> (packed bytes array, layout): computing the packed chunks (one task each)
# and unpacking on the client is far cheaper than one task per field and chunk
_PACKED: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def _lazy_result(da: Any, packed: Any, layout: _Layout, nb: int) -> Any:
    values = {}
    bchunks = packed.chunks[:nb]
    for lf in layout.leaves:
        t = lf.trailing
        if t == ():
            kw: dict[str, Any] = dict(drop_axis=[nb])
        elif len(t) == 1:
            kw = {}
        else:
            kw = dict(new_axis=list(range(nb + 1, nb + len(t))))
        values[lf.path] = packed.map_blocks(
            _leaf_from_bytes, lf.offset, lf.nbytes, lf.dtype.str, t,
            chunks=bchunks + tuple((d,) for d in t), dtype=lf.dtype, **kw,
        )
    result = _build(layout.tree, values, lazy=True)
    _PACKED[result] = (packed, layout)
    return result


def compute(result: Any, **kwargs: Any) -> Any:
    """The result with every lazy field computed together (one ``dask.compute``).

    ``kwargs`` go to ``dask.compute`` (e.g. ``scheduler=``); with a
    ``distributed.Client`` active it runs on that cluster.

    Examples
    --------
    >>> import dask.array as da
    >>> import numpy as np
    >>> import gavision as gv
    >>> import gavision.dask as gd
    >>> src = np.random.default_rng(0).normal(size=(8, 20, 3))
    >>> dst = gv.Rotor.from_rotvec([0.1, 0.2, 0.3]).apply(src) + 1.0     # t = (1, 1, 1)
    >>> est = gd.estimate_rigid(da.from_array(src, chunks=(4, 20, 3)),
    ...                         da.from_array(dst, chunks=(4, 20, 3)))
    >>> type(est).__name__, type(est.success).__name__                   # lazy fields
    ('RigidEstimate', 'Array')
    >>> res = gd.compute(est, scheduler="synchronous")
    >>> bool(res.success.all()), np.round(res.translation[0], 6) + 0.0
    (True, array([1., 1., 1.]))
    """
    dask, _ = _dask()
    if result in _PACKED:
        packed, layout = _PACKED[result]
        return layout.unpack(dask.compute(packed, **kwargs)[0])
    tree = _tree(result)
    leaves = _leaves(result, tree)
    done = dask.compute(*[a for _, a in leaves], **kwargs)
    return _build(tree, {p: v for (p, _), v in zip(leaves, done)})


def _twin(name: str) -> Callable[..., Any]:
    def twin(*args: Any, **kwargs: Any) -> Any:
        return map_estimator(name, *args, **kwargs)

    twin.__name__ = twin.__qualname__ = name
    twin.__doc__ = (
        f"Lazy :func:`gavision.{name}` over ``dask.array`` inputs chunked along the batch "
        f"axis; same arguments, result fields are ``dask.array`` s. See :mod:`gavision.dask` "
        f"for the contract (problem numbering, non-finite problems, chunking)."
    )
    return twin


estimate_rotation = _twin("estimate_rotation")
estimate_rigid = _twin("estimate_rigid")
refine_rigid = _twin("refine_rigid")
estimate_absolute_pose = _twin("estimate_absolute_pose")
refine_absolute_pose = _twin("refine_absolute_pose")


def __getattr__(name: str) -> Any:
    # estimators added to _SPECS later (e.g. two-view) get their twin without more code
    if name in _SPECS:
        return _twin(name)
    raise AttributeError(f"module 'gavision.dask' has no attribute {name!r}")


# --------------------------------------------------------------------------
# clusters and shard jobs
# --------------------------------------------------------------------------
def local_client(n_workers: int | None = None, threads_per_worker: int = 1, **kwargs: Any) -> Any:
    """A ``distributed.Client`` on a new ``LocalCluster`` of worker processes.

    The workers get this gavision on their ``PYTHONPATH`` (so a source checkout that is
    not pip-installed works too). ``kwargs`` go to ``LocalCluster``. Close the client
    and its cluster with ``client.close(); client.cluster.close()`` (or use it as a
    context manager and close the cluster after).
    """
    from distributed import Client, LocalCluster

    root = str(Path(__file__).resolve().parent.parent)
    path = os.environ.get("PYTHONPATH", "")
    env = dict(kwargs.pop("env", {}))
    env.setdefault("PYTHONPATH", root + (os.pathsep + path if path else ""))
    kwargs.setdefault("dashboard_address", ":0")  # several clusters may share a machine
    cluster = LocalCluster(n_workers=n_workers, threads_per_worker=threads_per_worker,
                           processes=True, env=env, **kwargs)
    return Client(cluster)


@dataclass(frozen=True)
class ShardSummary:
    """What :func:`solve_shards` did.

    Attributes:
        estimator: the estimator's name. problems: problems solved.
        succeeded: problems with ``success`` True. shards: output files, in input order.
        seconds: wall time of the job (graph build, solve and writes).
        scheduler: where it ran (``"local"``, a scheduler address, or dask's default).
    """

    estimator: str
    problems: int
    succeeded: int
    shards: tuple[str, ...]
    seconds: float
    scheduler: str


# estimator="auto": the first whose arguments are all in the shards
_AUTO = (({"points2d", "points3d"}, "estimate_absolute_pose"), ({"src", "dst"}, "estimate_rigid"))


def solve_shards(estimator: str, input_dir: str | Path, output_dir: str | Path, *,
                 scheduler: Any = None, format: str | None = None,
                 output_format: str | None = None, n_workers: int | None = None,
                 **options: Any) -> ShardSummary:
    """Solve every problem of a shard directory and write the results as shards.

    Reads ``input_dir`` (see :mod:`gavision.io`: one file per batch, arrays named as
    the estimator's arguments, e.g. ``src``/``dst``/``weights`` or
    ``points2d``/``points3d``/``weights``), runs ``gavision.dask.<estimator>`` (``"auto"``:
    ``estimate_absolute_pose`` for ``points2d``/``points3d``, ``estimate_rigid`` for
    ``src``/``dst``) with
    ``options`` (``ransac=RansacOptions(...)``, ``camera=Camera(...)``, ``scale=True``,
    ...), and writes one result file per input file, same name, into ``output_dir``:
    one array per result field (``rotor`` (B, 4) components, ``translation``,
    ``success``, ``status``, ...).

    Args:
        scheduler: ``None`` (dask's current scheduler: an active ``distributed.Client``
            if there is one, else threads), ``"local"`` (a new local cluster of
            ``n_workers`` processes, closed at the end), a scheduler address such as
            ``"tcp://10.0.0.5:8786"`` (a ``distributed.Client`` is opened on it), or a
            ``distributed.Client``.
        format / output_format: shard formats (default: inferred from the files; the
            output defaults to the input's).

    Returns:
        :class:`ShardSummary`. ``gavision solve --dask ADDRESS`` calls this.
    """
    t0 = time.perf_counter()
    arrays, paths = io.read_shards(input_dir, format)
    if estimator == "auto":
        estimator = next((e for names, e in _AUTO if names <= set(arrays)), estimator)
    if estimator not in _SPECS:
        raise OptionError(f"estimator: no Dask twin for {estimator!r} (arrays "
                          f"{sorted(arrays)}); known: auto, {', '.join(_SPECS)}")
    fmt = output_format or io._format_of(paths[0])
    spec = _SPECS[estimator]
    known = {n for n, _ in spec.arrays}
    kwargs = {k: v for k, v in arrays.items() if k in known}
    unknown = sorted(set(arrays) - known)
    if unknown:
        warnings.warn(f"input_dir: arrays {unknown} are not arguments of {estimator}; ignored",
                      stacklevel=2)
    client, owned, where = None, False, "default"
    if isinstance(scheduler, str):
        from distributed import Client

        if scheduler == "local":
            client, owned, where = local_client(n_workers), True, "local"
        else:
            client, owned, where = Client(scheduler), True, scheduler
    elif scheduler is not None:
        client, where = scheduler, str(getattr(scheduler, "scheduler", scheduler))
    try:
        dask, _ = _dask()
        result = map_estimator(estimator, **kwargs, **options)
        packed, layout = _PACKED[result]
        out = Path(output_dir)
        out.mkdir(parents=True, exist_ok=True)
        targets = [str(out / (p.name.rsplit(".", 1)[0] + io._EXT[fmt])) for p in paths]
        blocks = packed.to_delayed().reshape(-1)
        writes = [dask.delayed(_write_packed, pure=True)(t, fmt, layout, b)
                  for t, b in zip(targets, blocks)]
        done = client.compute(writes, sync=True) if client is not None else dask.compute(*writes)
        rows = sum(r for r, _ in done)
        ok = sum(k for _, k in done)
    finally:
        if owned:
            cluster = getattr(client, "cluster", None)
            client.close()
            if cluster is not None:
                cluster.close()
    return ShardSummary(estimator, rows, ok, tuple(targets), time.perf_counter() - t0, where)


def _write_packed(path: str, fmt: str, layout: _Layout, block: np.ndarray) -> tuple[int, int]:
    """Write one chunk's results as a shard; returns (problems, successes)."""
    result = layout.unpack(block)
    fields = {_short_name(p): a for p, a in _leaves(result, layout.tree)}
    io.write_shard(path, fields, fmt)
    ok = int(np.count_nonzero(fields["success"])) if "success" in fields else 0
    return int(block.shape[0]), ok
