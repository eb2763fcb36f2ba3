"""Problem and result shards: a directory of files, each a batch of problems.

A *shard directory* holds files of one format, read in name order; every file is a
batch along its leading axis, holding one array per argument (``src``, ``dst``,
``weights``; ``points2d``, ``points3d``) or per result field (``rotor``,
``translation``, ``success``, ...), with the same trailing shape in every file.

Formats:

* ``"npz"``: ``numpy.savez`` archives (``*.npz``), one member per array.
* ``"parquet"`` (needs ``pyarrow``): one row per problem, one column per array
  holding the problem's flattened values (fixed-size lists), the trailing shapes in
  the schema metadata under ``gavision.shapes`` (JSON). Readable from Spark, DuckDB,
  pandas; ``pyarrow.parquet.read_table`` gives the columns.

Reading is lazy (:func:`read_shards` gives ``dask.array`` s with one chunk per file,
from file headers only); :func:`write_shard` writes one file, and
:func:`gavision.dask.solve_shards` one result file per input file.
"""

from __future__ import annotations

import json
import math
import zipfile
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from .errors import OptionError, ShapeError

__all__ = ["FORMATS", "list_shards", "read_shard", "read_shards", "shard_info", "write_shard"]

FORMATS = ("npz", "parquet")
_EXT = {"npz": ".npz", "parquet": ".parquet"}
_META = b"gavision.shapes"


def _format_of(path: Path) -> str:
    for fmt, ext in _EXT.items():
        if path.name.endswith(ext):
            return fmt
    raise OptionError(f"path: {str(path)!r} is not a shard (expected one of {list(_EXT.values())})")


def _check_format(fmt: str) -> str:
    if fmt not in FORMATS:
        raise OptionError(f"format: expected one of {FORMATS}, got {fmt!r}")
    return fmt


def list_shards(directory: str | Path, format: str | None = None) -> list[Path]:
    """The shard files of ``directory`` in name order (all of one format).

    Raises:
        OptionError: no shard there, or files of several formats without ``format``.
    """
    d = Path(directory)
    if not d.is_dir():
        raise OptionError(f"directory: {str(d)!r} is not a directory")
    fmts = [format] if format is not None else list(FORMATS)
    found = {f: sorted(d.glob("*" + _EXT[_check_format(f)])) for f in fmts}
    present = [f for f in fmts if found[f]]
    if not present:
        raise OptionError(f"directory: no {'/'.join(fmts)} shards in {str(d)!r}")
    if len(present) > 1:
        raise OptionError(
            f"format: {str(d)!r} holds shards of several formats ({', '.join(present)}); choose one"
        )
    return found[present[0]]


def shard_info(path: str | Path) -> dict[str, tuple[tuple[int, ...], np.dtype]]:
    """{name: (shape, dtype)} of a shard's arrays, read from its headers only."""
    p = Path(path)
    fmt = _format_of(p)
    out: dict[str, tuple[tuple[int, ...], np.dtype]] = {}
    if fmt == "npz":
        with zipfile.ZipFile(p) as z:
            for member in z.namelist():
                if not member.endswith(".npy"):
                    continue
                with z.open(member) as f:
                    version = np.lib.format.read_magic(f)
                    read = (np.lib.format.read_array_header_1_0 if version == (1, 0)
                            else np.lib.format.read_array_header_2_0)
                    shape, _, dtype = read(f)
                out[member[:-4]] = (tuple(shape), np.dtype(dtype))
        return out
    import pyarrow.parquet as pq

    meta = pq.read_metadata(p)
    schema = meta.schema.to_arrow_schema()
    shapes = json.loads((schema.metadata or {}).get(_META, b"{}"))
    for field in schema:
        trailing = tuple(shapes.get(field.name, ()))
        typ = field.type
        value_type = typ.value_type if hasattr(typ, "value_type") else typ
        out[field.name] = ((meta.num_rows,) + trailing, np.dtype(value_type.to_pandas_dtype()))
    return out


def read_shard(path: str | Path, names: Sequence[str] | None = None) -> dict[str, np.ndarray]:
    """All arrays (or ``names``) of one shard as numpy arrays."""
    p = Path(path)
    if _format_of(p) == "npz":
        with np.load(p, allow_pickle=False) as z:
            keys = list(z.files) if names is None else list(names)
            return {k: z[k] for k in keys}
    import pyarrow.parquet as pq

    table = pq.read_table(p, columns=None if names is None else list(names))
    info = shard_info(p)
    out = {}
    for name in table.column_names:
        shape, dtype = info[name]
        col = table.column(name).combine_chunks()
        if math.prod(shape[1:]) != 1 or hasattr(col.type, "value_type"):
            col = col.flatten()
        out[name] = np.asarray(col.to_numpy(zero_copy_only=False), dtype).reshape(shape)
    return out


def write_shard(path: str | Path, arrays: Mapping[str, Any], format: str | None = None) -> Path:
    """Write one shard (all arrays share the leading axis); returns its path."""
    p = Path(path)
    fmt = _check_format(format) if format is not None else _format_of(p)
    arrs = {k: np.ascontiguousarray(v) for k, v in arrays.items()}
    lens = {a.shape[0] if a.ndim else None for a in arrs.values()}
    if len(lens) > 1 or None in lens:
        shapes = {k: tuple(a.shape) for k, a in arrs.items()}
        raise ShapeError(f"arrays: expected one leading (problem) axis shared by all, got {shapes}")
    if fmt == "npz":
        tmp = p.with_name(p.name + ".tmp.npz")
        np.savez(tmp, **arrs)
        tmp.replace(p)
        return p
    import pyarrow as pa
    import pyarrow.parquet as pq

    cols, shapes = {}, {}
    for k, a in arrs.items():
        n, trailing = a.shape[0], a.shape[1:]
        shapes[k] = list(trailing)
        flat = pa.array(a.reshape(-1))
        size = int(math.prod(trailing))
        cols[k] = flat if trailing == () else pa.FixedSizeListArray.from_arrays(flat, size)
    table = pa.table(cols).replace_schema_metadata({_META: json.dumps(shapes).encode()})
    tmp = p.with_name(p.name + ".tmp")
    pq.write_table(table, tmp)
    tmp.replace(p)
    return p


def read_shards(directory: str | Path, format: str | None = None,
                names: Sequence[str] | None = None) -> tuple[dict[str, Any], list[Path]]:
    """Lazy arrays of a shard directory: ({name: dask.array}, shard paths).

    Each array is the concatenation of the shards along the leading axis, one chunk per
    shard; only the headers are read here, each chunk's file when it is computed.

    Raises:
        ShapeError: shards whose arrays differ in name, trailing shape or dtype.
    """
    import dask
    import dask.array as da

    paths = list_shards(directory, format)
    infos = [shard_info(p) for p in paths]
    keys = list(infos[0]) if names is None else list(names)
    for p, info in zip(paths, infos):
        missing = [k for k in keys if k not in info]
        if missing:
            raise ShapeError(f"{p.name}: no array named {', '.join(missing)}")
        for k in keys:
            if info[k][0][1:] != infos[0][k][0][1:] or info[k][1] != infos[0][k][1]:
                raise ShapeError(
                    f"{p.name}: {k} is {info[k][1]}{info[k][0]}, but {paths[0].name} has "
                    f"{infos[0][k][1]}{infos[0][k][0]} (every shard needs the same trailing shape)"
                )
    reads = [dask.delayed(read_shard, pure=True)(str(p), keys) for p in paths]
    out = {}
    for k in keys:
        parts = [da.from_delayed(r[k], shape=info[k][0], dtype=info[k][1])
                 for r, info in zip(reads, infos)]
        out[k] = da.concatenate(parts, axis=0) if len(parts) > 1 else parts[0]
    return out, paths
