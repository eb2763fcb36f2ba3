"""Relative-pose accuracy diagnosis at high outlier rates: gavision (native) vs PoseLib
estimate_relative_pose vs an oracle (Sampson LM from the ground truth on the true inliers),
on the same problems (benchmarks.suites.two_view.make_pair: N points, --noise px noise
(0.5 by default), the benchmark's threshold max(1, 2 x noise) unless --threshold, 5000
iterations). Per rate: median / mean / max rotation error (degrees), the
median ratio to the oracle, and, for the worst gavision problems, the MSAC cost
sum min(r^2, tau^2) (Sampson, pixels, at the threshold tau) of gavision's and PoseLib's final models under the same
scoring: a gavision cost above PoseLib's is a search / LO failure, not a scoring one.

With --detail, per rate: the hypotheses drawn (gavision, PoseLib) and PoseLib's LO calls, the
MSAC costs of both final models and of the truth over every problem (how many times gavision's
is above PoseLib's / the truth's), and the Jaccard index of each inlier set with the true one.
With --peers, pycolmap too (and kornia's eight-point on all points when there are no
outliers). Every row also gives the fraction of problems where that estimate's rotation
error is below gavision's.

    PYTHONPATH=$PWD python benchmarks/relpose_diag.py [--P 30] [--N 200] [--outliers 0.5,0.75] [--noise 0.5,2] [--detail]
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


def _poselib(u1, u2, tau, max_it):
    """benchmarks.suites.two_view._poselib_relpose (the same options) plus PoseLib's info."""
    import poselib

    K = bt.K
    cam = {"model": "PINHOLE", "width": 640, "height": 480, "params": [K[0, 0], K[1, 1], K[0, 2], K[1, 2]]}
    pose, info = poselib.estimate_relative_pose(u1, u2, cam, cam,
                                                {"max_epipolar_error": tau, "max_iterations": max_it,
                                                 "min_iterations": min(1000, max_it)})
    return np.asarray(pose.R), np.asarray(pose.t), info.get("num_inliers", 0) > 0, int(info.get("num_inliers", 0)), info


def _msac(r: np.ndarray, tau: float = 1.0) -> float:
    return float(np.minimum(r ** 2, tau * tau).sum())


def _detail(est, pl, prob, x1, x2, f, Rg, tg, tau: float = 1.0) -> None:
    """Search diagnosis on every problem: hypotheses drawn (gavision, PoseLib) and LO calls
    (PoseLib), the MSAC cost (Sampson, 1 px) of both final models and of the truth, the
    problems where gavision's cost is above PoseLib's (a search / LO loss) or below it, and
    the Jaccard index of each inlier set (within 1 px) with the true inliers."""
    P = len(pl)
    cg, cp, ct, jg, jp = (np.empty(P) for _ in range(5))
    it_p = np.array([p[4]["iterations"] for p in pl]) if len(pl[0]) > 4 else np.zeros(P)
    lo_p = np.array([p[4]["refinements"] for p in pl]) if len(pl[0]) > 4 else np.zeros(P)
    for i in range(P):
        rg = _sampson_px(Rg[i], tg[i], x1[i], x2[i], f)
        rp = _sampson_px(pl[i][0], pl[i][1], x1[i], x2[i], f)
        rt = _sampson_px(prob["R"][i], prob["t"][i], x1[i], x2[i], f)
        cg[i], cp[i], ct[i] = _msac(rg, tau), _msac(rp, tau), _msac(rt, tau)
        tr = prob["inliers"][i]
        jg[i] = ((rg < tau) & tr).sum() / max(((rg < tau) | tr).sum(), 1)
        jp[i] = ((rp < tau) & tr).sum() / max(((rp < tau) | tr).sum(), 1)
    it_g = np.asarray(est.num_iterations)
    worse = cg > cp * (1 + 1e-3) + 1e-9
    better = cp > cg * (1 + 1e-3) + 1e-9
    print(f"  iterations: gavision median {np.median(it_g):.0f} (min {it_g.min()}), poselib median "
          f"{np.median(it_p):.0f} (LO calls median {np.median(lo_p):.0f})")
    print(f"  MSAC cost ({tau:g} px): gavision median {np.median(cg):.2f}, poselib {np.median(cp):.2f}, "
          f"truth {np.median(ct):.2f}; gavision above poselib on {worse.sum()} / {P}, below on "
          f"{better.sum()} / {P}; gavision above the truth on {(cg > ct * (1 + 1e-3)).sum()} / {P}")
    big_g, big_p = cg > cp * 1.02, cp > cg * 1.02
    eg = bt._rot_deg(Rg, prob["R"])
    ep = bt._rot_deg(np.array([p[0] for p in pl]), prob["R"])
    near = ~(big_g | big_p)
    print(f"  cost gap > 2 %: gavision above poselib on {big_g.sum()} / {P} (search misses; median rotation "
          f"error there gavision {np.median(eg[big_g]) if big_g.any() else np.nan:.3f}, poselib "
          f"{np.median(ep[big_g]) if big_g.any() else np.nan:.3f}), poselib above gavision on {big_p.sum()} / {P}; "
          f"within 2 % on {near.sum()}: gavision's error below poselib's on {np.mean(eg[near] < ep[near]):.2f} "
          f"of them (medians {np.median(eg[near]):.3f} / {np.median(ep[near]):.3f})")
    print(f"  inlier-set (within {tau:g} px) Jaccard with the truth: gavision median {np.median(jg):.3f} mean {jg.mean():.3f}, "
          f"poselib median {np.median(jp):.3f} mean {jp.mean():.3f}")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--P", type=int, default=30)
    ap.add_argument("--N", type=int, default=200)
    ap.add_argument("--outliers", default="0.5,0.75")
    ap.add_argument("--noise", default="0.5",
                    help="comma-separated pixel noise levels (each crossed with --outliers)")
    ap.add_argument("--threshold", type=float, default=None,
                    help="inlier threshold (px); default the benchmark's max(1, 2 x noise)")
    ap.add_argument("--seed", type=int, default=1234, help="problem-set seed offset")
    ap.add_argument("--peers", action="store_true",
                    help="also pycolmap, and kornia's eight-point on all points where there are no outliers")
    ap.add_argument("--worst", type=int, default=5)
    ap.add_argument("--detail", action="store_true",
                    help="iteration counts, MSAC cost and inlier sets against PoseLib on every problem")
    a = ap.parse_args()
    K, f = bt.K, bt.K[0, 0]
    cam = tvm._camera(K, "camera")
    cases = [(float(s), float(o)) for s in a.noise.split(",") for o in a.outliers.split(",")]
    for s, o in cases:
        tau = a.threshold if a.threshold is not None else max(1.0, 2.0 * s)
        seed = a.seed + int(100 * o) + (0 if s == 0.5 else int(1000 * s))
        prob = bt.make_pair(a.P, a.N, seed, noise=s, outliers=o)
        opts = gv.RansacOptions(threshold=tau, max_iterations=5000, seed=0)
        est = gv.estimate_relative_pose(prob["u1"], prob["u2"], K, ransac=opts)
        Rg, tg = np.asarray(est.rotor.as_matrix()), np.asarray(est.translation)
        pl = [_poselib(prob["u1"][i], prob["u2"][i], tau, 5000) for i in range(a.P)]
        Rp = np.array([p[0] for p in pl])
        x1, _ = tvm._normalised(prob["u1"], cam, "points1")
        x2, _ = tvm._normalised(prob["u2"], cam, "points2")
        Ro, _, _ = tvm._lm_relpose(prob["R"].copy(), prob["t"].copy(), x1, x2,
                                   prob["inliers"].astype(float), "l2", 1.0, 100)
        eo = bt._rot_deg(Ro, prob["R"])
        print(f"noise {s:g} px, outliers {o:g}: P = {a.P}, N = {a.N}, threshold {tau:g} px, "
              f"reported success gavision {np.mean(est.success):.3f}")
        rows = [("gavision", Rg), ("poselib", Rp)]
        if a.peers:
            rows.append(("pycolmap", np.array([bt._pycolmap_relpose(prob["u1"][i], prob["u2"][i], tau, 5000)[0]
                                               for i in range(a.P)])))
            if o == 0.0:
                rows.append(("kornia", np.array([bt._kornia_relpose(prob["u1"][i], prob["u2"][i], tau, 5000)[0]
                                                 for i in range(a.P)])))
        eg = bt._rot_deg(Rg, prob["R"])
        for name, R in rows + [("oracle", Ro)]:
            e = bt._rot_deg(R, prob["R"])
            print(f"  {name:9s} median {np.median(e):.4f}  mean {e.mean():.4f}  max {e.max():.3f}  "
                  f"median / oracle {np.median(e / np.maximum(eo, 1e-12)):.2f}  "
                  f"below gavision's error on {np.mean(e < eg):.2f}")
        if a.detail:
            _detail(est, pl, prob, x1, x2, f, Rg, tg, tau)
        for i in np.argsort(-eg)[:a.worst]:
            rg = _sampson_px(Rg[i], tg[i], x1[i], x2[i], f)
            rp = _sampson_px(pl[i][0], pl[i][1], x1[i], x2[i], f)
            rt = _sampson_px(prob["R"][i], prob["t"][i], x1[i], x2[i], f)
            msac = lambda r: _msac(r, tau)  # noqa: E731
            print(f"    problem {i}: err gv {eg[i]:.3f} | MSAC gv {msac(rg):.1f} poselib {msac(rp):.1f} "
                  f"truth {msac(rt):.1f} | within tau gv {(rg < tau).sum()} poselib {(rp < tau).sum()} truth {(rt < tau).sum()}")


if __name__ == "__main__":
    main()
