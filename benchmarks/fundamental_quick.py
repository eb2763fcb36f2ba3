"""Fundamental-matrix RANSAC at N = 1000, 25 / 50 % outliers: gavision (native) vs
cv2.findFundamentalMat (USAC_MAGSAC, FM_RANSAC) and PoseLib estimate_fundamental, one
thread, one run (median time of `reps` calls per case over `seeds` scenes). Sampson error of
the returned F on the true inliers (pixels, median) and inlier recall.

    PYTHONPATH=$PWD python benchmarks/fundamental_quick.py [--reps 3] [--seeds 3]
"""
from __future__ import annotations

import argparse
import time

import numpy as np
from scipy.spatial.transform import Rotation

import gavision as gv
from gavision import _native
from gavision import two_view as tvm

K = np.array([[800.0, 0, 320], [0, 800, 240], [0, 0, 1]])


def scene(seed, N=1000, frac=0.5, noise=0.5):
    rng = np.random.default_rng(seed)
    R = Rotation.from_rotvec(rng.normal(size=3) * 0.1).as_matrix()
    t = np.array([1.0, 0.0, 0.0]) + rng.normal(size=3) * 0.2
    X = rng.uniform(-2, 2, (N, 3)) + [0, 0, 8]
    X2 = X @ R.T + t
    u1, u2 = X @ K.T, X2 @ K.T
    u1 = u1[:, :2] / u1[:, 2:] + rng.normal(scale=noise, size=(N, 2))
    u2 = u2[:, :2] / u2[:, 2:] + rng.normal(scale=noise, size=(N, 2))
    bad = rng.permutation(N) < int(frac * N)
    u2[bad] = rng.uniform(0, 640, (int(bad.sum()), 2))
    u1c = X @ K.T
    u2c = X2 @ K.T
    return u1, u2, ~bad, u1c[:, :2] / u1c[:, 2:], u2c[:, :2] / u2c[:, 2:]


def sampson(F, a, b):
    x1 = np.c_[a, np.ones(len(a))]
    x2 = np.c_[b, np.ones(len(b))]
    l2, l1 = x1 @ F.T, x2 @ F
    r = np.sum(x2 * l2, 1)
    return np.abs(r) / np.sqrt(l2[:, 0] ** 2 + l2[:, 1] ** 2 + l1[:, 0] ** 2 + l1[:, 1] ** 2)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--seeds", type=int, default=3)
    args = ap.parse_args()
    import cv2
    import poselib

    cv2.setNumThreads(1)
    _native.set_num_threads(1)
    tau, max_it, conf = 1.0, 10000, 0.9999

    def gvf(a, b, s):
        r = tvm.estimate_fundamental(a, b, ransac=gv.RansacOptions(threshold=tau, max_iterations=max_it,
                                                                    confidence=conf, seed=s))
        return (np.asarray(r.matrix) if bool(r.success) else None), np.asarray(r.inliers)

    def cvf(flag):
        def f(a, b, s):
            cv2.setRNGSeed(s)
            F, m = cv2.findFundamentalMat(a, b, flag, tau, conf, max_it)
            return (None if F is None else F[:3]), (None if m is None else m.ravel() > 0)
        return f

    def plf(a, b, s):
        F, info = poselib.estimate_fundamental(a, b, {"max_epipolar_error": tau, "max_iterations": max_it,
                                                     "success_prob": conf, "seed": s})
        return np.asarray(F), np.asarray(info["inliers"], bool)

    libs = [("gavision estimate_fundamental (native)", gvf), ("cv2 USAC_MAGSAC", cvf(cv2.USAC_MAGSAC)),
            ("cv2 FM_RANSAC", cvf(cv2.FM_RANSAC)), ("poselib estimate_fundamental", plf)]
    print(f"native module: {_native.get().__name__ if _native.get() else None}")
    for frac in (0.25, 0.5):
        scenes = [scene(100 + s, frac=frac) for s in range(args.seeds)]
        rows = []
        for name, fn in libs:
            ts, errs, rec = [], [], []
            for s, (a, b, good, ac, bc) in enumerate(scenes):
                for r in range(args.reps):
                    t0 = time.perf_counter()
                    F, inl = fn(a, b, s)
                    ts.append(time.perf_counter() - t0)
                if F is None:
                    errs.append(np.inf)
                    rec.append(0.0)
                    continue
                errs.append(float(np.median(sampson(F / np.linalg.norm(F), ac[good], bc[good]))))
                rec.append(float(np.mean(inl[good])) if inl is not None else float("nan"))
            rows.append((name, np.median(ts) * 1e3, np.median(errs), np.mean(rec)))
        base = rows[0][1]
        print(f"\nN = 1000, {int(frac * 100)} % outliers, 0.5 px noise, tau = 1 px, {args.seeds} scenes x {args.reps}")
        print(f"{'library':42s} {'ms/call':>9s} {'x gv':>7s} {'sampson px (true F pts)':>24s} {'recall':>7s}")
        for name, ms, e, rc in rows:
            print(f"{name:42s} {ms:9.2f} {ms / base:7.2f} {e:24.3f} {rc:7.3f}")


if __name__ == "__main__":
    main()
