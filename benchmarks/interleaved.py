"""Interleaved best-of timings of the rows the main harness measures noisily.

The suite times each library's row in its own block; on a shared machine one block can
land in a slow stretch (single rigid problems of 4 us), and allocator state carries over
between blocks (scipy's ``as_matrix`` output landing in warm pages). Here every repeat
times gavision and the peer back to back and keeps the best of each:

* rotor ops at B = 10^6 against scipy ``Rotation`` (as_matrix, as_quat, from_rotvec, apply);
* public ``estimate_rigid`` on one (N, 3) problem, N = 10 / 100 / 1000, against pycolmap's
  ``estimate_rigid3d`` (pycolmap optional).

Usage: ``PYTHONPATH=. python benchmarks/interleaved.py [--repeats R]``. Speed-up = peer
time / gavision time (> 1: gavision faster).
"""
from __future__ import annotations

import argparse
import time
from typing import Any, Callable

import numpy as np

import gavision as gv


def _best_pair(f: Callable[[], Any], g: Callable[[], Any], repeats: int, inner: int = 1) -> tuple[float, float]:
    bf = bg = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(inner):
            f()
        bf = min(bf, (time.perf_counter() - t0) / inner)
        t0 = time.perf_counter()
        for _ in range(inner):
            g()
        bg = min(bg, (time.perf_counter() - t0) / inner)
    return bf, bg


def rotor_ops(repeats: int) -> None:
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(0)
    q = rng.normal(size=(10**6, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    r, s = gv.Rotor(q), Rotation.from_quat(q[:, [1, 2, 3, 0]])
    v = rng.normal(size=(10**6, 3))
    print("rotor ops, B = 10^6, vs scipy Rotation")
    for name, f, g in (("as_matrix", r.as_matrix, s.as_matrix), ("as_quat", r.as_quat, s.as_quat),
                       ("from_rotvec", lambda: gv.Rotor.from_rotvec(v), lambda: Rotation.from_rotvec(v)),
                       ("apply", lambda: r.apply(v), lambda: s.apply(v))):
        a, b = _best_pair(f, g, repeats)
        print(f"  {name:12s} gavision {a * 1e3:7.2f} ms  scipy {b * 1e3:7.2f} ms  speed-up {b / a:5.2f}x")


def rigid_single(repeats: int) -> None:
    try:
        import pycolmap
    except ImportError:
        print("rigid: pycolmap not installed, skipped")
        return
    rng = np.random.default_rng(0)
    R = gv.Rotor.from_rotvec([0.1, 0.2, 0.3])
    print("estimate_rigid, one problem, vs pycolmap estimate_rigid3d")
    for n in (10, 100, 1000):
        a = rng.normal(size=(n, 3))
        b = np.asarray(R.apply(a)) + 1.0 + 0.01 * rng.normal(size=(n, 3))
        x, y = _best_pair(lambda: gv.estimate_rigid(a, b), lambda: pycolmap.estimate_rigid3d(a, b), repeats, 2000)
        print(f"  N = {n:5d}  gavision {x * 1e6:6.2f} us  pycolmap {y * 1e6:6.2f} us  speed-up {y / x:5.2f}x")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=7)
    args = ap.parse_args()
    rotor_ops(args.repeats)
    rigid_single(args.repeats)


if __name__ == "__main__":
    main()
