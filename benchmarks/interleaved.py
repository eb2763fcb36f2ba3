"""Interleaved best-of timings of the rows the main harness measures noisily.

The suite times each library's row in its own block; on a shared machine one block can
land in a slow stretch (single rigid problems of 4 us), and allocator state carries over
between blocks. Here every repeat times gavision and the peer back to back and keeps the
best of each:

* rotor ops at B = 10^6 against scipy ``Rotation`` (as_matrix, as_quat, inv, from_rotvec,
  apply, compose), once per allocator policy (``harness.set_malloc_policy``), each in a
  fresh process so no earlier block's heap state decides where outputs land: ``fresh``
  (every output a new mapping, first-touched on write: the cost when results are kept) and
  ``warm`` (freed outputs' pages serve the next call: a loop that drops its results).
  scipy's ``as_matrix`` output is a Cython array without huge-page advice, so its time
  differs by ~8x between the two (with glibc's defaults, 6 ms in the suite's block, where
  a hole left by earlier frees happened to hold it, and 57 ms back to back here before).
  as_matrix, as_quat and inv (single streaming writes of the output) also print a numpy
  copy of their output's size (the bound of one streaming write: scipy's scalar-last
  as_quat is such a copy) and the minor page faults a call of each (first calls included);
* public ``estimate_rigid`` / ``estimate_rotation`` on one (N, 3) problem, N = 10 / 100 /
  1000, against pycolmap's ``estimate_rigid3d`` (pycolmap optional).

Usage: ``PYTHONPATH=. python benchmarks/interleaved.py [--repeats R] [--only rotor|rigid]
[--alloc fresh|warm|both]``. Speed-up = peer time / gavision time (> 1: gavision faster).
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


def _minor_faults() -> int:
    try:
        import resource
    except ImportError:  # pragma: no cover - not POSIX
        return 0
    return resource.getrusage(resource.RUSAGE_SELF).ru_minflt


def _best_faults(fs: dict[str, Callable[[], Any]], repeats: int) -> dict[str, tuple[float, float]]:
    """Best time and mean minor page faults a call of each, the calls back to back per repeat
    (each result dropped before the next call, as in _best_pair)."""
    best = {k: float("inf") for k in fs}
    faults = dict.fromkeys(fs, 0)
    for _ in range(repeats):
        for k, f in fs.items():
            f0 = _minor_faults()
            t0 = time.perf_counter()
            out = f()
            best[k] = min(best[k], time.perf_counter() - t0)
            faults[k] += _minor_faults() - f0
            del out
    return {k: (best[k], faults[k] / repeats) for k in fs}


def rotor_ops(repeats: int, policy: str) -> None:
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(0)
    q = rng.normal(size=(10**6, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q2 = rng.normal(size=(10**6, 4))
    q2 /= np.linalg.norm(q2, axis=1, keepdims=True)
    r, s = gv.Rotor(q), Rotation.from_quat(q[:, [1, 2, 3, 0]])
    r2, s2 = gv.Rotor(q2), Rotation.from_quat(q2[:, [1, 2, 3, 0]])
    v = rng.normal(size=(10**6, 3))
    print(f"rotor ops, B = 10^6, vs scipy Rotation, {policy} output pages")
    # the streaming-write ops also against a numpy copy of their output's size (a memcpy into a
    # new array: the bound of a single streaming write), with minor page faults per call
    m72, m32 = np.ones(9 * 10**6), np.ones(4 * 10**6)
    for name, f, g, c in (("as_matrix", r.as_matrix, s.as_matrix, m72.copy), ("as_quat", r.as_quat, s.as_quat, m32.copy),
                          ("inv", r.inv, s.inv, m32.copy)):
        t = _best_faults({"gv": f, "scipy": g, "copy": c}, repeats)
        (a, fa), (b, fb), (cc, fc) = t["gv"], t["scipy"], t["copy"]
        print(f"  {name:12s} gavision {a * 1e3:7.2f} ms  scipy {b * 1e3:7.2f} ms  speed-up {b / a:5.2f}x"
              f"   (np copy of the output's size {cc * 1e3:6.2f} ms: gavision at {cc / a:4.2f}x a copy;"
              f" faults a call gv {fa:.0f} scipy {fb:.0f} copy {fc:.0f})")
    for name, f, g in (("from_rotvec", lambda: gv.Rotor.from_rotvec(v), lambda: Rotation.from_rotvec(v)),
                       ("apply", lambda: r.apply(v), lambda: s.apply(v)),
                       ("compose", lambda: r2 * r, lambda: s2 * s)):
        a, b = _best_pair(f, g, repeats)
        print(f"  {name:12s} gavision {a * 1e3:7.2f} ms  scipy {b * 1e3:7.2f} ms  speed-up {b / a:5.2f}x")


def _rotor_ops_per_policy(policies: list[str], repeats: int) -> None:
    """Each policy in its own process: the policy must hold from the first large allocation."""
    import subprocess
    import sys

    for p in policies:
        subprocess.run([sys.executable, __file__, "--only", "rotor", "--alloc", p, "--repeats", str(repeats),
                        "--child"], check=True)


def rigid_single(repeats: int) -> None:
    try:
        import pycolmap
    except ImportError:
        print("rigid: pycolmap not installed, skipped")
        return
    rng = np.random.default_rng(0)
    R = gv.Rotor.from_rotvec([0.1, 0.2, 0.3])
    print("estimate_rigid / estimate_rotation, one problem, vs pycolmap estimate_rigid3d")
    for n in (10, 100, 1000):
        a = rng.normal(size=(n, 3))
        b = np.asarray(R.apply(a)) + 1.0 + 0.01 * rng.normal(size=(n, 3))
        x, y = _best_pair(lambda: gv.estimate_rigid(a, b), lambda: pycolmap.estimate_rigid3d(a, b), repeats, 2000)
        z, _ = _best_pair(lambda: gv.estimate_rotation(a, b), lambda: None, repeats, 2000)
        print(f"  N = {n:5d}  gavision {x * 1e6:6.2f} us  pycolmap {y * 1e6:6.2f} us  speed-up {y / x:5.2f}x"
              f"   (estimate_rotation {z * 1e6:6.2f} us)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--only", choices=("rotor", "rigid"), default=None)
    ap.add_argument("--alloc", choices=("fresh", "warm", "both"), default="both",
                    help="output pages of the rotor ops (harness.set_malloc_policy); default both")
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.only in (None, "rotor"):
        if args.child:
            from benchmarks import harness

            applied = harness.set_malloc_policy(args.alloc)
            rotor_ops(args.repeats, args.alloc if applied["policy"] else "glibc default (mallopt unavailable)")
        else:
            _rotor_ops_per_policy(["fresh", "warm"] if args.alloc == "both" else [args.alloc], args.repeats)
    if args.only in (None, "rigid"):
        rigid_single(args.repeats)


if __name__ == "__main__":
    main()
