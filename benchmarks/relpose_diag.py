"""Relative-pose accuracy diagnosis at high outlier rates: gavision (native) vs PoseLib
estimate_relative_pose vs an oracle (Sampson LM from the ground truth on the true inliers),
on the same problems (benchmarks.suites.two_view.make_pair: N points, 0.5 px noise, 1 px
threshold, 5000 iterations). Per rate: median / mean / max rotation error (degrees), the
median ratio to the oracle, and, for the worst gavision problems, the MSAC cost
sum min(r^2, tau^2) (Sampson, pixels) of gavision's and PoseLib's final models under the same
scoring: a gavision cost above PoseLib's is a search / LO failure, not a scoring one.

    PYTHONPATH=$PWD python benchmarks/relpose_diag.py [--P 30] [--N 200] [--outliers 0.5,0.75]
"""
from __future__ import annotations

import argparse

import numpy as np

import gavision as gv
from gavision import two_view as tvm
from benchmarks.suites import two_view as bt


def _sampson_px(R, t, x1, x2, f):
    tx = np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]])
    E = tx @ R
    Ea, Etb = x1 @ E.T, x2 @ E
    c = np.sum(x2 * Ea, -1)
    d = Ea[:, 0] ** 2 + Ea[:, 1] ** 2 + Etb[:, 0] ** 2 + Etb[:, 1] ** 2
    return np.abs(c) / np.sqrt(d) * f


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--P", type=int, default=30)
    ap.add_argument("--N", type=int, default=200)
    ap.add_argument("--outliers", default="0.5,0.75")
    ap.add_argument("--worst", type=int, default=5)
    a = ap.parse_args()
    K, f = bt.K, bt.K[0, 0]
    cam = tvm._camera(K, "camera")
    for o in (float(s) for s in a.outliers.split(",")):
        prob = bt.make_pair(a.P, a.N, 1234 + int(100 * o), noise=0.5, outliers=o)
        opts = gv.RansacOptions(threshold=1.0, max_iterations=5000, seed=0)
        est = gv.estimate_relative_pose(prob["u1"], prob["u2"], K, ransac=opts)
        Rg, tg = np.asarray(est.rotor.as_matrix()), np.asarray(est.translation)
        pl = [bt._poselib_relpose(prob["u1"][i], prob["u2"][i], 1.0, 5000) for i in range(a.P)]
        Rp = np.array([p[0] for p in pl])
        x1, _ = tvm._normalised(prob["u1"], cam, "points1")
        x2, _ = tvm._normalised(prob["u2"], cam, "points2")
        Ro, _, _ = tvm._lm_relpose(prob["R"].copy(), prob["t"].copy(), x1, x2,
                                   prob["inliers"].astype(float), "l2", 1.0, 100)
        eo = bt._rot_deg(Ro, prob["R"])
        print(f"outliers {o:g}: P = {a.P}, N = {a.N}")
        for name, R in (("gavision", Rg), ("poselib", Rp), ("oracle", Ro)):
            e = bt._rot_deg(R, prob["R"])
            print(f"  {name:9s} median {np.median(e):.4f}  mean {e.mean():.4f}  max {e.max():.3f}  "
                  f"median / oracle {np.median(e / np.maximum(eo, 1e-12)):.2f}")
        eg = bt._rot_deg(Rg, prob["R"])
        for i in np.argsort(-eg)[:a.worst]:
            rg = _sampson_px(Rg[i], tg[i], x1[i], x2[i], f)
            rp = _sampson_px(pl[i][0], pl[i][1], x1[i], x2[i], f)
            rt = _sampson_px(prob["R"][i], prob["t"][i], x1[i], x2[i], f)
            msac = lambda r: float(np.minimum(r ** 2, 1.0).sum())  # noqa: E731
            print(f"    problem {i}: err gv {eg[i]:.3f} | MSAC gv {msac(rg):.1f} poselib {msac(rp):.1f} "
                  f"truth {msac(rt):.1f} | within 1 px gv {(rg < 1).sum()} poselib {(rp < 1).sum()} truth {(rt < 1).sum()}")


if __name__ == "__main__":
    main()
