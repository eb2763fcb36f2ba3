"""PnPL quick comparison: gavision (native PnPL RANSAC, and the numpy reference path) vs
PoseLib's estimate_absolute_pose_pnpl on the same problems, three regimes (the issue's
N = 100 points + 20 lines with 30 % outliers; 3 points + 30 lines; 20 lines only; 1 px
noise, 4 px threshold, a fifth of the lines replaced by random segments in the last two).

Prints per regime the speed ratio (PoseLib time / gavision time, best of --reps, both timed
in this run after one warm-up) and the median rotation (deg) / translation errors.
Usage: PYTHONPATH=$PWD python benchmarks/pnpl_quick.py [--problems 10] [--reps 3]
"""

from __future__ import annotations

import argparse
import time

import numpy as np


def _scene(rng, cam, R, t, N, M, out_pts, out_lines):
    X = rng.uniform(-2, 2, (N, 3))
    L = rng.uniform(-2, 2, (M, 2, 3))
    u = np.asarray(cam.project(R.apply(X) + t)) + rng.normal(size=(N, 2))
    pe = np.asarray(cam.project(R.apply(L) + t))
    s = rng.uniform(-0.3, 0.3, (M, 2, 1))
    ul = pe + s * (pe[:, 1:] - pe[:, :1]) * np.array([1, -1])[None, :, None] + rng.normal(size=(M, 2, 2))
    u[:out_pts] = rng.uniform([0, 0], [640, 480], (out_pts, 2))
    ul[:out_lines] = rng.uniform([0, 0], [640, 480], (out_lines, 2, 2))
    return u, X, ul, L


def main() -> None:
    import poselib

    import gavision as gv
    from gavision import Camera, RansacOptions, Rotor
    from gavision.kernels import dispatch

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--problems", type=int, default=10)
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--reference", action="store_true", help="also time the numpy reference path")
    a = ap.parse_args()
    cam = Camera(fx=800.0, fy=800.0, cx=320.0, cy=240.0)
    cd = {"model": "PINHOLE", "width": 640, "height": 480, "params": [800.0, 800.0, 320.0, 240.0]}

    def err(q, tt, R, t):
        return float(np.degrees((Rotor(q) * R.inv()).magnitude())), float(np.linalg.norm(tt - t))

    def best(f):
        f()  # warm-up
        ts = []
        for _ in range(a.reps):
            t0 = time.perf_counter()
            out = f()
            ts.append(time.perf_counter() - t0)
        return min(ts), out

    for name, N, M, op_, ol in (("100 points + 20 lines, 30 % outliers", 100, 20, 30, 6),
                                ("3 points + 30 lines", 3, 30, 0, 6), ("20 lines only", 0, 20, 0, 4)):
        rng = np.random.default_rng(2)
        probs = []
        for _ in range(a.problems):
            R, t = Rotor.from_rotvec(rng.normal(size=3) * 0.5), np.r_[rng.normal(size=2) * 0.5, 6.0]
            probs.append((R, t) + _scene(rng, cam, R, t, N, M, op_, ol))

        def run_gv():
            return [gv.estimate_absolute_pose(u, X, cam, lines2d=ul, lines3d=L, ransac=RansacOptions(threshold=4.0, seed=k))
                    for k, (R, t, u, X, ul, L) in enumerate(probs)]

        def run_pl():
            return [poselib.estimate_absolute_pose_pnpl(u, X, ul[:, 0], ul[:, 1], L[:, 0], L[:, 1], cd,
                                                        {"max_reproj_error": 4.0}, {})[0]
                    for (R, t, u, X, ul, L) in probs]

        tg, og = best(run_gv)
        tp, opl = best(run_pl)
        eg = np.median([err(o.rotor.components, o.translation, p[0], p[1]) for o, p in zip(og, probs)], 0)
        ep = np.median([err(np.r_[np.asarray(o.q)[0], -np.asarray(o.q)[1:]], np.asarray(o.t), p[0], p[1])
                        for o, p in zip(opl, probs)], 0)
        line = (f"{name}: speed vs PoseLib {tp / tg:.2f}x; median rot deg / t: gavision {eg[0]:.4f} / {eg[1]:.2e} "
                f"(success {np.mean([bool(o.success) for o in og]):.0%}), PoseLib {ep[0]:.4f} / {ep[1]:.2e}")
        if a.reference and N >= 3:
            dispatch.set_native_enabled(False)
            try:
                tr, orf = best(run_gv)
            finally:
                dispatch.set_native_enabled(True)
            er = np.median([err(o.rotor.components, o.translation, p[0], p[1]) for o, p in zip(orf, probs)], 0)
            line += f"; reference path {tp / tr:.2f}x, rot {er[0]:.4f}"
        print(line, flush=True)


if __name__ == "__main__":
    main()
