"""The relative-pose call as one native call vs the search alone, the previous layout
(native search + the numpy finish) and PoseLib / pycolmap, on the same problems, interleaved
round by round (not a test; compare the ratios of one run).

    python benchmarks/relpose_native.py [--repeats R] [--n N]

Rows, per call (best of R rounds, each round timing every contender once on each of 3
problems, N = 1000 pixels at 50 % outliers, 1 px threshold, default RansacOptions):
public ``estimate_relative_pose`` (one native call, relpose_finish.h), the native search
alone (``tv_relpose_ransac``: RANSAC, LO and the final LM, no finish), the previous
layout (numpy ``_normalised``, the same native search, the numpy reference finish
``two_view._finish``), PoseLib ``estimate_relative_pose`` and pycolmap
``estimate_relative_pose`` at the same threshold.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

import gavision as gv  # noqa: E402
from gavision import _native  # noqa: E402
from gavision import two_view as tvm  # noqa: E402
from test_two_view import K, make_pair  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--n", type=int, default=1000)
    a = ap.parse_args()
    nat = _native.get()
    u1s, u2s, *_ = make_pair(3, a.n, 7, noise=0.5, outliers=0.5)
    opts = gv.RansacOptions(threshold=1.0)
    f = 0.25 * (2 * K[0, 0] + 2 * K[1, 1])
    args = tvm._native_ransac_args(opts, 1.0)

    def public(u1, u2):
        return gv.estimate_relative_pose(u1, u2, K, ransac=opts)

    cam = tvm._camera(K, "K")
    pre = [tuple(np.ascontiguousarray(tvm._normalised(u[k][None], cam, "p")[0]) for u in (u1s, u2s)) for k in range(3)]

    def search_only(k):
        x1, x2 = pre[k]
        return nat.tv_relpose_ransac(x1, x2, None, f, *args, True, tvm.REFINE_SUPPORT, 4)

    def previous(u1, u2):
        x1, ok1 = tvm._normalised(u1[None], cam, "points1")
        x2, ok2 = tvm._normalised(u2[None], cam, "points2")
        R, t, have, st, inl, n_it, *_ = nat.tv_relpose_ransac(np.ascontiguousarray(x1), np.ascontiguousarray(x2), None,
                                                               f, *args, True, tvm.REFINE_SUPPORT, 4)
        return tvm._finish(tvm._Out(u1), (), x1, x2, inl, R, t, have, st, n_it, 1.0 / f, f, nat)

    rows = {"public (one native call)": lambda k: public(u1s[k], u2s[k]),
            "native search alone": search_only,
            "previous: numpy unprojection + native search + numpy finish": lambda k: previous(u1s[k], u2s[k])}
    try:
        import poselib

        pl = {"model": "PINHOLE", "width": 640, "height": 480, "params": [K[0, 0], K[1, 1], K[0, 2], K[1, 2]]}
        rows["poselib estimate_relative_pose"] = lambda k: poselib.estimate_relative_pose(
            u1s[k], u2s[k], pl, pl, {"max_epipolar_error": 1.0}, {})
    except ImportError:
        pass
    try:
        import pycolmap

        pc = pycolmap.Camera(model="PINHOLE", width=640, height=480, params=[K[0, 0], K[1, 1], K[0, 2], K[1, 2]])
        o = pycolmap.RANSACOptions()
        o.max_error = 1.0
        rows["pycolmap estimate_relative_pose"] = lambda k: pycolmap.estimate_relative_pose(pc, u1s[k], pc, u2s[k], o)
    except (ImportError, AttributeError, TypeError):
        pass
    for fn in rows.values():  # warm
        fn(0)
    best = {name: np.inf for name in rows}
    for _ in range(a.repeats):
        for name, fn in rows.items():
            t0 = time.perf_counter()
            for k in range(3):
                fn(k)
            best[name] = min(best[name], (time.perf_counter() - t0) / 3)
    ref = best["public (one native call)"]
    print(f"relative pose, N = {a.n}, 50 % outliers, best of {a.repeats} interleaved rounds (per call)")
    for name, v in best.items():
        print(f"  {name:62s} {v * 1e3:8.2f} ms   {v / ref:5.2f}x the public call")


if __name__ == "__main__":
    main()
