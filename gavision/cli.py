"""The ``gavision`` command line.  Subcommands: ``solve`` (poses from a correspondence file)
and ``bench`` (run the benchmarks).

``gavision solve FILE`` reads correspondences and writes one pose per problem:

* 2D-3D (absolute pose, cam_from_world): pixels ``points2d`` (N, 2), world points
  ``points3d`` (N, 3) and intrinsics ``K`` (3, 3) with optional OpenCV ``dist``;
* 3D-3D (``dst ~ s R src + t``): ``src`` (N, 3) and ``dst`` (N, 3).

Formats (chosen by the file's extension):

* ``.npz``: arrays with those names; ``data_synth``'s files load as they are. With
  ``--batch`` the leading axis of every point array indexes problems (P, N, k).
* ``.json``: an object with those keys (nested lists), or, with ``--batch``, a list of such
  objects (their N may differ) or an object whose arrays have a leading problem axis;
  ``camera`` (a PoseLib camera dict) may replace ``K`` / ``dist``.
* ``.csv``: a header line and one correspondence a line; columns ``u, v, x, y, z`` (2D-3D)
  or ``src_x, src_y, src_z, dst_x, dst_y, dst_z`` (3D-3D), optional ``problem`` (an integer
  id; needed with ``--batch``) and ``weight``. Intrinsics come from ``--K fx fy cx cy`` and
  ``--dist``.

``--K`` / ``--dist`` override the file's intrinsics. ``--ransac`` with ``--threshold``
(pixels, or dst units) estimates robustly; the output (``--output``, default stdout; JSON
or CSV by ``--format`` or the output's extension) holds, per problem, status, success,
the rotor (s, b23, b31, b12), the Hamilton quaternion (w, x, y, z), the rotation vector,
translation, scale (3D-3D), RMS error, inlier count and inlier mask. A malformed file
gives a one-line error naming the file, line and column (or the array) and exit status 2,
as does an ``--output`` whose directory does not exist. A NaN or infinite value is data,
not a malformed file: without ``--ransac`` that problem alone fails (status
``NON_FINITE``, an ``error`` naming file, line and column for CSV, also printed on
stderr) and the others are solved; with ``--ransac`` the row is an outlier. A single
problem's NPZ / JSON arrays may use OpenCV's (N, 1, k) or (1, N, k) layouts.
A progress bar appears on stderr only when it is a terminal and there are many problems.

``gavision bench`` runs the benchmark harness: the repository's ``benchmarks/`` folder,
which a wheel ships as ``gavision._extras.benchmarks``; the peers come with the ``bench``
extra. It is imported only when the subcommand runs, so ``gavision`` itself stays light.
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np

import gavision as gv

from ._extras import load_extra
from .camera import Camera, as_camera
from ._version import __version__
from .dask import solve_shards
from .errors import GavisionError

__all__ = ["main", "build_parser", "InputError", "load_problems", "solve_problems"]

_PNP_COLUMNS = ("u", "v", "x", "y", "z")
_RIGID_COLUMNS = ("src_x", "src_y", "src_z", "dst_x", "dst_y", "dst_z")
_CHUNK = 2048  # problems per batched call (progress granularity, bounded memory)


class InputError(GavisionError, ValueError):
    """A correspondence file that cannot be read; the message names file, line, column."""


@dataclass
class Problems:
    """Correspondences read from a file: ``kind`` "pnp" or "3d3d"; per problem arrays."""

    kind: str
    first: list[np.ndarray]  # points2d (pnp) or src (3d3d), each (N_i, k)
    second: list[np.ndarray]  # points3d or dst, each (N_i, 3)
    weights: list[np.ndarray | None]
    ids: list[Any]
    K: np.ndarray | None = None
    dist: np.ndarray | None = None
    camera: Any = None
    extra: dict = field(default_factory=dict)


# --------------------------------------------------------------------------------------------
# reading
# --------------------------------------------------------------------------------------------
def _array(value: Any, where: str, ndim: tuple[int, ...], last: int | None) -> np.ndarray:
    try:
        a = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InputError(f"{where}: not a numeric array ({exc})") from None
    if a.ndim not in ndim or (last is not None and a.shape[-1] != last):
        want = " or ".join(f"{d}-D" for d in ndim)
        raise InputError(
            f"{where}: expected a {want} array" + (f" with last dimension {last}" if last else "")
            + f", got shape {a.shape}"
        )
    return a


def _opencv_layout(a: np.ndarray) -> np.ndarray:
    """(N, k) from OpenCV's (N, 1, k) / (1, N, k) point layouts of a single problem."""
    if a.ndim == 3 and 1 in a.shape[:2]:
        return a.reshape(-1, a.shape[-1])
    return a


def _from_mapping(d: Any, where: str, batch: bool) -> Problems:
    """Problems from NPZ arrays / a JSON object."""
    keys = set(d.keys()) if hasattr(d, "keys") else set()
    if {"points2d", "points3d"} <= keys:
        kind, names = "pnp", ("points2d", "points3d")
    elif {"src", "dst"} <= keys:
        kind, names = "3d3d", ("src", "dst")
    else:
        raise InputError(
            f"{where}: expected arrays 'points2d' and 'points3d' (2D-3D) or 'src' and 'dst' "
            f"(3D-3D), found {sorted(keys)}"
        )
    lasts = (2, 3) if kind == "pnp" else (3, 3)
    nd = (3,) if batch else (2,)
    a = _array(d[names[0]], f"{where}: '{names[0]}'", (2, 3), lasts[0])
    b = _array(d[names[1]], f"{where}: '{names[1]}'", (2, 3), lasts[1])
    if not batch:  # OpenCV's layouts of one problem: (N, 1, k) and (1, N, k)
        a, b = _opencv_layout(a), _opencv_layout(b)
    for arr, name in ((a, names[0]), (b, names[1])):
        if arr.ndim not in nd:
            hint = ("several problems (P, N, k) with P, N > 1: pass --batch" if arr.ndim == 3
                    else "one problem (N, k): drop --batch, or give a leading problem axis")
            raise InputError(f"{where}: '{name}' has shape {arr.shape}: {hint}")
    if a.shape[:-1] != b.shape[:-1]:
        raise InputError(
            f"{where}: '{names[0]}' {a.shape} and '{names[1]}' {b.shape} have different numbers "
            "of problems / points"
        )
    w = None
    if "weights" in keys:
        w = _array(d["weights"], f"{where}: 'weights'", (a.ndim - 1,), None)
        if w.shape != a.shape[:-1]:
            raise InputError(f"{where}: 'weights' {w.shape} does not match {a.shape[:-1]}")
    if not batch:
        a, b, w = a[None], b[None], (None if w is None else w[None])
    p = Problems(kind, list(a), list(b), [None] * len(a) if w is None else list(w),
                 list(range(len(a))))
    if kind == "pnp":
        if "camera" in keys:
            p.camera = d["camera"].item() if isinstance(d["camera"], np.ndarray) else d["camera"]
        if "K" in keys:
            p.K = _array(d["K"], f"{where}: 'K'", (2,), 3)
        if "dist" in keys:
            p.dist = _array(d["dist"], f"{where}: 'dist'", (1, 2), None).reshape(-1)
    return p


def _read_npz(path: Path, batch: bool) -> Problems:
    try:
        with np.load(path, allow_pickle=False) as z:
            d = {k: z[k] for k in z.files}
    except (OSError, ValueError) as exc:
        raise InputError(f"{path}: not a readable .npz file ({exc})") from None
    return _from_mapping(d, str(path), batch)


def _read_json(path: Path, batch: bool) -> Problems:
    text = path.read_text()
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as exc:
        raise InputError(f"{path}: line {exc.lineno}, column {exc.colno}: {exc.msg}") from None
    if isinstance(doc, list):
        if not batch:
            raise InputError(f"{path}: a list of {len(doc)} problems: pass --batch")
        if not doc:
            raise InputError(f"{path}: empty list of problems")
        parts = []
        for i, item in enumerate(doc):
            if not isinstance(item, dict):
                raise InputError(
                    f"{path}: problem {i}: expected an object, got {type(item).__name__}"
                )
            parts.append(_from_mapping(item, f"{path}: problem {i}", False))
        kinds = {p.kind for p in parts}
        if len(kinds) > 1:
            raise InputError(f"{path}: problems mix 2D-3D and 3D-3D")
        out = Problems(parts[0].kind, [p.first[0] for p in parts], [p.second[0] for p in parts],
                       [p.weights[0] for p in parts], list(range(len(parts))))
        for p in parts:
            for name in ("K", "dist", "camera"):
                if getattr(p, name) is not None:
                    out.extra.setdefault(name, []).append(getattr(p, name))
        if out.kind == "pnp":
            for name in ("K", "dist", "camera"):
                vals = out.extra.get(name, [])
                if vals:
                    first = np.asarray(vals[0], dtype=object)
                    same = all(np.array_equal(np.asarray(v, dtype=object), first) for v in vals)
                    if len(vals) != len(parts) or not same:
                        raise InputError(f"{path}: problems with different '{name}': one camera "
                                         "per file (split the file)")
                    setattr(out, name, np.asarray(vals[0], dtype=np.float64)
                            if name != "camera" else vals[0])
        return out
    if not isinstance(doc, dict):
        raise InputError(f"{path}: expected a JSON object or list, got {type(doc).__name__}")
    return _from_mapping(doc, str(path), batch)


def _read_csv(path: Path, batch: bool) -> Problems:
    with path.open(newline="") as fh:
        reader = csv.reader(fh)
        try:
            header = [h.strip().lower() for h in next(reader)]
        except StopIteration:
            raise InputError(f"{path}: empty file") from None
        if set(_PNP_COLUMNS) <= set(header):
            kind, cols = "pnp", _PNP_COLUMNS
        elif set(_RIGID_COLUMNS) <= set(header):
            kind, cols = "3d3d", _RIGID_COLUMNS
        else:
            raise InputError(
                f"{path}: line 1: header needs columns {', '.join(_PNP_COLUMNS)} (2D-3D) or "
                f"{', '.join(_RIGID_COLUMNS)} (3D-3D), got {', '.join(header)}"
            )
        idx = [header.index(c) for c in cols]
        wcol = header.index("weight") if "weight" in header else None
        pcol = header.index("problem") if "problem" in header else None
        if batch and pcol is None:
            raise InputError(f"{path}: line 1: --batch needs a 'problem' column")
        groups: dict[Any, list[list[float]]] = {}
        bad: dict[Any, str] = {}  # problem id -> where its first non-finite value is
        for line_no, row in enumerate(reader, start=2):
            if not row or all(not c.strip() for c in row):
                continue
            if len(row) != len(header):
                raise InputError(
                    f"{path}: line {line_no}: expected {len(header)} columns, got {len(row)}"
                )
            vals = []
            for c in idx + ([wcol] if wcol is not None else []):
                try:
                    vals.append(float(row[c]))
                except ValueError:
                    raise InputError(
                        f"{path}: line {line_no}, column {c + 1} ('{header[c]}'): cannot read "
                        f"{row[c]!r} as a number"
                    ) from None
            key: Any = 0
            if pcol is not None:
                try:
                    key = int(row[pcol])
                except ValueError:
                    raise InputError(
                        f"{path}: line {line_no}, column {pcol + 1} ('problem'): expected an "
                        f"integer id, got {row[pcol]!r}"
                    ) from None
            groups.setdefault(key, []).append(vals)
            cols_read = idx + ([wcol] if wcol is not None else [])
            for c, v in zip(cols_read, vals):
                if not np.isfinite(v) and key not in bad:
                    bad[key] = (f"{path}: line {line_no}, column {c + 1} ('{header[c]}'): "
                                f"{row[c].strip()!r} is not finite")
    if not groups:
        raise InputError(f"{path}: no correspondences after the header")
    if not batch and len(groups) > 1:
        raise InputError(f"{path}: {len(groups)} problem ids in column 'problem': pass --batch")
    firsts, seconds, ws, ids = [], [], [], []
    k = 2 if kind == "pnp" else 3
    for key, rows in groups.items():
        a = np.asarray(rows)
        firsts.append(a[:, :k])
        seconds.append(a[:, k : k + 3])
        ws.append(a[:, k + 3] if wcol is not None else None)
        ids.append(key)
    return Problems(kind, firsts, seconds, ws, ids, extra={"where_non_finite": bad})


def load_problems(path: str | Path, *, batch: bool = False) -> Problems:
    """Read a correspondence file (see the module docstring); raises :class:`InputError`."""
    path = Path(path)
    if not path.exists():
        raise InputError(f"{path}: no such file")
    readers = {".npz": _read_npz, ".json": _read_json, ".csv": _read_csv}
    reader = readers.get(path.suffix.lower())
    if reader is None:
        raise InputError(f"{path}: unknown format {path.suffix!r}; expected .npz, .json or .csv")
    out = reader(path, batch)
    out.extra["source"] = str(path)
    return out


# --------------------------------------------------------------------------------------------
# solving
# --------------------------------------------------------------------------------------------
class _Bar:
    """A minimal progress bar on stderr, drawn only when stderr is a terminal."""

    def __init__(self, total: int, enabled: bool):
        self.total, self.done = total, 0
        self.enabled = enabled and sys.stderr.isatty() and total > _CHUNK

    def update(self, n: int) -> None:
        self.done += n
        if self.enabled:
            width = 30
            k = int(width * self.done / max(self.total, 1))
            sys.stderr.write(f"\rsolve [{'#' * k}{'.' * (width - k)}] {self.done}/{self.total}")
            sys.stderr.flush()

    def close(self) -> None:
        if self.enabled:
            sys.stderr.write("\n")


def _groups(p: Problems) -> list[list[int]]:
    """Indices of problems with the same N and weights presence (solved in one batch)."""
    by: dict[tuple, list[int]] = {}
    for i, (a, w) in enumerate(zip(p.first, p.weights)):
        by.setdefault((len(a), w is None), []).append(i)
    out = []
    for idx in by.values():
        out.extend(idx[j : j + _CHUNK] for j in range(0, len(idx), _CHUNK))
    return out


def solve_problems(p: Problems, *, camera: Any = None, ransac: Any = None, scale: bool = False,
                   progress: bool = True) -> list[dict]:
    """Solve every problem; returns one record (dict of plain Python values) per problem."""
    records: list[dict | None] = [None] * len(p.first)
    keeps: list[np.ndarray | None] = [None] * len(p.first)
    if ransac is None:
        # without RANSAC nothing may be dropped silently: a problem holding NaN / inf fails
        # alone (status NON_FINITE, an "error" naming where), the others are solved
        p, failed = _split_non_finite(p)
        for i, rec in failed.items():
            records[i] = rec
    if ransac is not None:
        # under RANSAC a non-finite correspondence (e.g. a missing depth) is an outlier
        p = Problems(p.kind, list(p.first), list(p.second), list(p.weights), p.ids)
        for i, (a, b) in enumerate(zip(p.first, p.second)):
            keep = np.isfinite(a).all(axis=1) & np.isfinite(b).all(axis=1)
            if not keep.all():
                keeps[i] = keep
                p.first[i], p.second[i] = a[keep], b[keep]
                if p.weights[i] is not None:
                    p.weights[i] = p.weights[i][keep]
    bar = _Bar(len(p.first), progress)
    try:
        for idx in _groups(p):
            idx = [i for i in idx if records[i] is None]
            if not idx:
                continue
            a = np.stack([p.first[i] for i in idx])
            b = np.stack([p.second[i] for i in idx])
            w = None if p.weights[idx[0]] is None else np.stack([p.weights[i] for i in idx])
            if p.kind == "pnp":
                est = gv.estimate_absolute_pose(a, b, camera, ransac=ransac, weights=w)
                err = np.asarray(est.reprojection_rmse)
                sc = None
            else:
                est = gv.estimate_rigid(a, b, w, scale=scale, ransac=ransac)
                err, sc = np.asarray(est.rmse), np.asarray(est.scale)
            comps = np.asarray(est.rotor.components, dtype=np.float64)
            R = gv.Rotor(comps)
            quat = np.asarray(R.as_quat(scalar_first=True))
            rvec = np.asarray(R.as_rotvec())
            status = np.asarray(est.status)
            inliers = np.asarray(est.inliers, dtype=bool)
            for j, i in enumerate(idx):
                mask = inliers[j]
                if keeps[i] is not None:
                    mask = np.zeros(len(keeps[i]), dtype=bool)
                    mask[keeps[i]] = inliers[j]
                rec = {
                    "problem": p.ids[i],
                    "success": bool(np.asarray(est.success)[j]),
                    "status": gv.Status(int(status[j])).name,
                    "rotor": comps[j].tolist(),
                    "quaternion_wxyz": quat[j].tolist(),
                    "rotvec": rvec[j].tolist(),
                    "translation": np.asarray(est.translation, dtype=np.float64)[j].tolist(),
                    "scale": None if sc is None else float(sc[j]),
                    "rmse": float(err[j]),
                    "num_inliers": int(np.asarray(est.num_inliers)[j]),
                    "inliers": mask.tolist(),
                }
                records[i] = rec
            bar.update(len(idx))
    finally:
        bar.close()
    return [r for r in records if r is not None]


def _where_non_finite(p: Problems, i: int, a: np.ndarray, b: np.ndarray,
                      w: np.ndarray | None) -> str:
    names = ("points2d", "points3d") if p.kind == "pnp" else ("src", "dst")
    src = p.extra.get("source", "input")
    for name, arr in zip(names + ("weights",), (a, b, w)):
        if arr is None:
            continue
        bad = ~np.isfinite(arr.reshape(len(arr), -1)).all(axis=1)
        if bad.any():
            r = int(np.flatnonzero(bad)[0])
            return (f"{src}: problem {p.ids[i]}: '{name}' row {r} is not finite "
                    f"({np.asarray(arr[r]).tolist()})")
    return f"{src}: problem {p.ids[i]}: contains NaN or infinity"  # pragma: no cover


def _split_non_finite(p: Problems) -> tuple[Problems, dict[int, dict]]:
    """Failed records for the problems whose arrays hold NaN / inf (and their place kept
    by a finite stand-in, never solved)."""
    where = p.extra.get("where_non_finite", {})
    failed: dict[int, dict] = {}
    q = Problems(p.kind, list(p.first), list(p.second), list(p.weights), p.ids, p.K, p.dist,
                 p.camera, p.extra)
    for i, (a, b, w) in enumerate(zip(p.first, p.second, p.weights)):
        finite = np.isfinite(a).all() and np.isfinite(b).all() and (w is None or np.isfinite(w).all())
        if finite:
            continue
        msg = where.get(p.ids[i]) or _where_non_finite(p, i, a, b, w)
        n = len(a)
        failed[i] = {
            "problem": p.ids[i], "success": False, "status": gv.Status.NON_FINITE.name,
            "error": msg, "rotor": [1.0, 0.0, 0.0, 0.0], "quaternion_wxyz": [1.0, 0.0, 0.0, 0.0],
            "rotvec": [0.0, 0.0, 0.0], "translation": [0.0, 0.0, 0.0],
            "scale": None if p.kind == "pnp" else 1.0, "rmse": 0.0, "num_inliers": 0,
            "inliers": [False] * n,
        }
    return q, failed


def _camera_for(p: Problems, args: argparse.Namespace) -> Any:

    if p.kind != "pnp":
        return None
    dist = np.asarray(args.dist, dtype=np.float64) if args.dist is not None else p.dist
    if args.K is not None:
        fx, fy, cx, cy = args.K
        return Camera.from_matrix([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]], dist)
    if p.K is not None:
        return Camera.from_matrix(p.K, dist)
    if p.camera is not None:
        return as_camera(p.camera)
    raise InputError("intrinsics missing: give --K fx fy cx cy (and --dist), or put 'K' "
                     "(and 'dist') or a 'camera' dict in the file")


# --------------------------------------------------------------------------------------------
# writing
# --------------------------------------------------------------------------------------------
def _fmt(x: Any) -> str:
    return "" if x is None else repr(float(x)) if isinstance(x, float) else str(x)


def _write(records: list[dict], kind: str, fmt: str, out: Any) -> None:
    if fmt == "json":  # one problem a line: readable, and diffable line by line
        out.write(f'{{"kind": "{kind}", "num_problems": {len(records)}, "problems": [\n')
        out.write(",\n".join(json.dumps(r) for r in records))
        out.write("\n]}\n")
        return
    cols = ["problem", "success", "status", "qw", "qx", "qy", "qz", "rx", "ry", "rz",
            "tx", "ty", "tz", "scale", "rmse", "num_inliers", "inliers"]
    w = csv.writer(out, lineterminator="\n")
    w.writerow(cols)
    for r in records:
        w.writerow([r["problem"], int(r["success"]), r["status"],
                    *(_fmt(v) for v in r["quaternion_wxyz"]), *(_fmt(v) for v in r["rotvec"]),
                    *(_fmt(v) for v in r["translation"]), _fmt(r["scale"]), _fmt(r["rmse"]),
                    r["num_inliers"], "".join("1" if b else "0" for b in r["inliers"])])


# --------------------------------------------------------------------------------------------
# the command line
# --------------------------------------------------------------------------------------------
def _add_solve(sub: Any) -> None:
    s = sub.add_parser(
        "solve", help="estimate poses from a correspondence file (CSV, NPZ or JSON)",
        description="Estimate one pose per problem from 2D-3D (absolute pose, cam_from_world) "
        "or 3D-3D (dst ~ s R src + t) correspondences; writes poses, statuses and inlier "
        "masks as JSON or CSV. See `python -c 'import gavision.cli; help(gavision.cli)'`.")
    s.add_argument("input", help="a .npz, .json or .csv correspondence file")
    s.add_argument("-o", "--output", default="-", help="output file (default: stdout)")
    s.add_argument("--format", choices=("json", "csv"), default=None,
                   help="output format (default: from --output's extension, else json)")
    s.add_argument("--batch", action="store_true",
                   help="the file holds many problems (a leading axis, a list, or a 'problem' "
                   "column)")
    s.add_argument("--ransac", action="store_true", help="robust estimation (RANSAC)")
    s.add_argument("--threshold", type=float, default=None,
                   help="RANSAC inlier threshold: pixels (2D-3D, default 12) or dst units "
                   "(3D-3D, required)")
    s.add_argument("--seed", type=int, default=0, help="RANSAC seed (default 0)")
    s.add_argument("--scale", action="store_true", help="3D-3D: estimate a similarity")
    s.add_argument("--K", nargs=4, type=float, metavar=("FX", "FY", "CX", "CY"), default=None,
                   help="pinhole intrinsics (override the file's)")
    s.add_argument("--dist", nargs="+", type=float, default=None, metavar="C",
                   help="OpenCV distortion coefficients (4, 5, 8, 12 or 14)")
    s.add_argument("--no-progress", action="store_true", help="never draw a progress bar")
    s.add_argument("--dask", metavar="SCHEDULER", default=None,
                   help="INPUT is a directory of NPZ/Parquet shards solved on Dask: 'local' or "
                   "tcp://host:8786; --output is then the results directory (docs/dask.md)")
    s.add_argument("--workers", type=int, default=None, help="--dask local: worker processes")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="gavision", description="gavision command line")
    p.add_argument("--version", action="version", version=f"gavision {__version__}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND")
    _add_solve(sub)
    b = sub.add_parser("bench", help="run the benchmarks against scipy, OpenCV, pycolmap, "
                       "PoseLib, roma and kornia",
                       description="Benchmark gavision against its peers; writes "
                       "results.json, report.md and PNG plots to --out.")
    try:
        runner = load_extra("benchmarks.runner")
    except ImportError:
        b.set_defaults(_missing=True)
    else:
        runner.add_arguments(b)
    return p


def _solve_dask(args: argparse.Namespace) -> int:
    """``gavision solve SHARDS --dask ...``: every shard solved on a Dask cluster."""
    kw: dict[str, Any] = {
        "ransac": gv.RansacOptions(threshold=args.threshold, seed=args.seed) if args.ransac
        else None}
    if args.K is not None:
        fx, fy, cx, cy = args.K
        kw["camera"] = Camera.from_matrix(np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]]),
                                          args.dist)
    if args.scale:
        kw["scale"] = True
    s = solve_shards("auto", args.input, args.output, scheduler=args.dask,
                     n_workers=args.workers, **kw)
    print(f"{s.succeeded} of {s.problems} problems succeeded; {len(s.shards)} shards",
          file=sys.stderr)
    return 0


def _check_output(output: str) -> None:
    if output == "-":
        return
    parent = Path(output).resolve().parent
    if not parent.is_dir():
        raise InputError(f"--output: {output}: directory {str(parent)!r} does not exist")
    if Path(output).is_dir():
        raise InputError(f"--output: {output} is a directory (give a file name)")


def _solve(args: argparse.Namespace) -> int:
    try:
        if args.dask is not None:
            return _solve_dask(args)
        _check_output(args.output)
        problems = load_problems(args.input, batch=args.batch)
        camera = _camera_for(problems, args)
        ransac = None
        if args.ransac:
            thr = args.threshold
            if thr is None and problems.kind == "3d3d":
                raise InputError("--threshold: 3D-3D RANSAC needs a threshold in dst units")
            ransac = gv.RansacOptions(threshold=thr, seed=args.seed)
        elif args.threshold is not None:
            raise InputError("--threshold: only meaningful with --ransac")
        records = solve_problems(problems, camera=camera, ransac=ransac, scale=args.scale,
                                 progress=not args.no_progress)
    except (GavisionError, ValueError, TypeError) as exc:
        print(f"gavision solve: error: {exc}", file=sys.stderr)
        return 2
    fmt = args.format or ("csv" if str(args.output).lower().endswith(".csv") else "json")
    if args.output == "-":
        _write(records, problems.kind, fmt, sys.stdout)
    else:
        buf = io.StringIO()
        _write(records, problems.kind, fmt, buf)
        try:
            Path(args.output).write_text(buf.getvalue())
        except OSError as exc:
            print(f"gavision solve: error: --output: {args.output}: {exc.strerror or exc}",
                  file=sys.stderr)
            return 2
    for r in records:
        if "error" in r:
            print(f"gavision solve: problem {r['problem']} failed: {r['error']}", file=sys.stderr)
    failed = sum(not r["success"] for r in records)
    if failed:
        print(f"gavision solve: {failed} of {len(records)} problems failed (see 'status')",
              file=sys.stderr)
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``gavision`` console script; returns the exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 0
    if args.command == "solve":
        return _solve(args)
    if args.command == "bench":
        if getattr(args, "_missing", False):
            print("gavision bench: the benchmark harness is not importable; install the "
                  "bench extra (pip install 'gavision[bench]').", file=sys.stderr)
            return 2
        load_extra("benchmarks.runner").run(args)
        return 0
    parser.error(f"unknown command {args.command!r}")  # pragma: no cover
    return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
