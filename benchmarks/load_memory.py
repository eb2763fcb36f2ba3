"""Big-batch load: memory added above the input, against the outputs' size (issue 23).

    python -m benchmarks.load_memory            # 10^5 x 10 least squares, 10^4 RANSAC
    python -m benchmarks.load_memory --full     # 10^6 x 10 least squares, 10^5 RANSAC

One call of :func:`gavision.estimate_rigid` on B problems of 10 points (float64). Reported:
input bytes (src + dst), output bytes (every array field of the result, ransac_report
included), the peak of Python-visible allocations during the call (``tracemalloc``: numpy
and torch CPU buffers; the native kernels' own scratch is per thread and O(N), not per
batch) as a multiple of the outputs, the growth of the process's peak RSS, and the wall
time. Chunking rule (README "Big batches"): one call holds its inputs, its outputs and
temporaries of at most ~1x the outputs; for inputs beyond memory, call on slices of the
batch axis (each slice's results are independent of the others) or use gavision.dask.
"""

from __future__ import annotations

import argparse
import dataclasses
import resource
import time
import tracemalloc

import numpy as np

import gavision as gv
from gavision.robust import RansacOptions


def _nbytes(res) -> int:
    tot = 0
    for f in dataclasses.fields(res):
        v = getattr(res, f.name)
        if isinstance(v, gv.Rotor):
            v = v.components
        if isinstance(v, (np.ndarray, np.generic)):
            tot += v.nbytes
        elif dataclasses.is_dataclass(v):
            tot += _nbytes(v)
    return tot


def problems(batch: int, n: int = 10, seed: int = 0):
    rng = np.random.default_rng(seed)
    src = rng.normal(size=(batch, n, 3))
    dst = src + rng.normal(size=(batch, 1, 3)) + 0.01 * rng.normal(size=(batch, n, 3))
    return src, dst


def measure(batch: int, ransac: bool, n: int = 10) -> dict:
    """One call; returns the figures above (bytes and seconds)."""
    src, dst = problems(batch, n)
    opts = RansacOptions(threshold=0.05, seed=1) if ransac else None
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    tracemalloc.start()
    t0 = time.perf_counter()
    est = gv.estimate_rigid(src, dst, ransac=opts)
    wall = time.perf_counter() - t0
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    rss1 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    out = _nbytes(est)
    return {"batch": batch, "points": n, "ransac": ransac, "input_bytes": src.nbytes + dst.nbytes,
            "output_bytes": out, "peak_added_bytes": peak, "peak_over_outputs": peak / out,
            "rss_growth_bytes": rss1 - rss0, "seconds": wall,
            "all_success": bool(np.all(est.success))}


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--full", action="store_true")
    args = ap.parse_args(argv)
    sizes = ((10**6, False), (10**5, True)) if args.full else ((10**5, False), (10**4, True))
    print("| call | input MB | outputs MB | peak added MB (x outputs) | RSS growth MB | s |")
    print("|---|---:|---:|---:|---:|---:|")
    for b, r in sizes:
        m = measure(b, r)
        name = f"estimate_rigid {'RANSAC ' if r else ''}{b:.0e} x {m['points']}"
        print(f"| {name} | {m['input_bytes'] / 1e6:.0f} | {m['output_bytes'] / 1e6:.1f} | "
              f"{m['peak_added_bytes'] / 1e6:.1f} ({m['peak_over_outputs']:.2f}x) | "
              f"{m['rss_growth_bytes'] / 1e6:.0f} | {m['seconds']:.2f} |")


if __name__ == "__main__":
    main()
