"""PnP RANSAC on one small problem (N = 54, a chessboard's corner count): the public call
against the bare binding and PoseLib, one run, one thread.

    PYTHONPATH=$PWD python benchmarks/pnp_ransac_single.py [--rounds R]

``estimate_absolute_pose(u, X, K, ransac=RansacOptions(threshold=4.0))`` at 50 % and 75 %
outliers, timed as: the public call (the one-problem fast path, ``pnp_ransac1``), the
general path it replaces (``absolute_pose._ransac_single`` disabled: correspondences,
option checks, ``native_ransac_call``), the bare bindings ``pnp_ransac_call`` (batched, the
general path's) and ``pnp_ransac1`` on prepared arrays, and ``poselib.estimate_absolute_pose``
with the same threshold and iteration bounds (optional). CPU time per call
(``time.process_time``), the minimum over interleaved rounds (each round times every
variant back to back: the machine may be shared). Also the Python layer alone: both public
paths with the binding replaced by a stub returning its outputs, as a share of the bare
kernel call. Ratios only: each time over the bare ``pnp_ransac_call``'s.
"""

from __future__ import annotations

import argparse
import time
from typing import Any, Callable

import numpy as np

import gavision as gv
from gavision import absolute_pose
from gavision.camera import param_block
from gavision.kernels.dispatch import native_for
from gavision.robust import RansacOptions, estimators


def _times(fs: dict[str, Callable[[], Any]], rounds: int, n: int = 10) -> dict[str, float]:
    for f in fs.values():
        f()
    best = {k: float("inf") for k in fs}
    for _ in range(rounds):
        for k, f in fs.items():
            t = time.process_time()
            for _ in range(n):
                f()
            best[k] = min(best[k], (time.process_time() - t) / n)
    return best


def _problem(rng: np.random.Generator, frac: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    X = rng.uniform(-1, 1, (54, 3)) + [0, 0, 5]
    K = np.array([[800.0, 0, 320], [0, 800.0, 240], [0, 0, 1]])
    u = X[:, :2] / X[:, 2:] * 800 + [320, 240] + 0.5 * rng.normal(size=(54, 2))
    k = int(54 * frac)
    u[:k] = rng.uniform(0, 640, (k, 2))
    return u, X, K


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--rounds", type=int, default=40)
    rounds = ap.parse_args().rounds
    try:
        import poselib
    except ImportError:
        poselib = None
    rng = np.random.default_rng(0)
    fast = absolute_pose._ransac_single

    def general(u, X, K, o):
        absolute_pose._ransac_single = lambda *a: None
        try:
            return gv.estimate_absolute_pose(u, X, K, ransac=o)
        finally:
            absolute_pose._ransac_single = fast

    print("PnP RANSAC N = 54, threshold 4 px; CPU time / bare pnp_ransac_call's (lower is faster)")
    for frac in (0.5, 0.75):
        u, X, K = _problem(rng, frac)
        o = RansacOptions(threshold=4.0, seed=1)
        nat, P = native_for(u), param_block(K)
        args = estimators.ransac1_args(o, True)
        u1, X1 = u[None].copy(), X[None].copy()
        # the general path's binding call (robust_estimate_absolute_pose -> native_ransac_call)
        call_args = args[:8] + (False,) + args[8:]
        blocks = (np.empty(10 + 54), np.empty(4, np.int64), np.empty(2 + 54, bool))
        fs = {
            "public": lambda: gv.estimate_absolute_pose(u, X, K, ransac=o),
            "general": lambda: general(u, X, K, o),
            "bare_call": lambda: nat.pnp_ransac_call(u1, X1, None, None, P, *call_args, [1]),
            "bare_1": lambda: nat.pnp_ransac1(u, X, P, *args, *blocks),
        }
        if poselib is not None:
            cam = {"model": "PINHOLE", "width": 640, "height": 480, "params": [800.0, 800.0, 320.0, 240.0]}
            ro = {"max_reproj_error": 4.0, "success_prob": o.confidence, "max_iterations": o.max_iterations,
                  "min_iterations": o.min_iterations, "seed": 0}
            fs["poselib"] = lambda: poselib.estimate_absolute_pose(u, X, cam, ro, {})
        t = _times(fs, rounds)
        # the Python layers alone: the binding replaced by a stub returning its outputs
        out = nat.pnp_ransac_call(u1, X1, None, None, P, *call_args, [1])

        class _Stub:
            def pnp_ransac1(self, *a):
                return 0

            def pnp_ransac_call(self, *a):
                return out

        saved = absolute_pose.native_for, estimators.native_for
        absolute_pose.native_for = estimators.native_for = lambda *a: _Stub()
        try:
            s = _times({"public": fs["public"], "general": fs["general"]}, rounds, 50)
        finally:
            absolute_pose.native_for, estimators.native_for = saved
        b = t["bare_call"]
        e = gv.estimate_absolute_pose(u, X, K, ransac=o)
        row = "  ".join(f"{k} {v / b:.3f}" for k, v in t.items())
        pl = f"; public / poselib {t['public'] / t['poselib']:.3f}, general / poselib " \
             f"{t['general'] / t['poselib']:.3f}" if "poselib" in t else ""
        print(f"outliers {frac:.0%}: {row}{pl}")
        print(f"  Python layer / bare kernel call: fast path {s['public'] / t['bare_1']:.3f}, general path "
              f"{s['general'] / b:.3f} (iterations {int(e.num_iterations)}, inliers {int(e.num_inliers)})")


if __name__ == "__main__":
    main()
