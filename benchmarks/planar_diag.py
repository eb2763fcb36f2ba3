"""Relative pose on planar scenes: why problems fail (benchmarks.suites.two_view.make_pair
with planar=True: a tilted plane, 0.5 px noise, 1 px threshold).

Per problem: gavision's status and rotation error, PoseLib's / pycolmap's rotation errors,
and the planar ambiguity of the ground truth: the visible decompositions (n^T x1 > 0 and
(R n)^T x2 > 0 on every true inlier) of the homography of the clean points, and the
rotation error of the other visible one. Two visible decompositions = the two-fold planar
ambiguity (Longuet-Higgins 1986): no data term can choose, DEGENERATE is the honest answer.

    PYTHONPATH=$PWD python benchmarks/planar_diag.py [--P 40] [--N 200] [--outliers 0.25]
"""
from __future__ import annotations

import argparse

import numpy as np

import gavision as gv
from gavision import two_view as tvm
from gavision.solvers.homography import decompose_homography, visible_solutions
from benchmarks.suites import two_view as bt


def _truth_ambiguity(prob: dict, cam) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(visible count (P,), error of the other visible solution in degrees (P,) or nan,
    min |n^T x1| / |(Rn)^T x2| margin of the other solution (P,))."""
    c1, _ = tvm._normalised(prob["c1"], cam, "c1")
    c2, _ = tvm._normalised(prob["c2"], cam, "c2")
    H = np.asarray(gv.estimate_homography(c1[..., :2], c2[..., :2], refine=False).matrix)
    Rs, ts, ns, _ = decompose_homography(H)
    w = prob["inliers"].astype(float)
    vis = visible_solutions(Rs, ns, c1, c2, w)
    P = len(H)
    nv = vis.sum(-1)
    other = np.full(P, np.nan)
    for i in range(P):
        e = bt._rot_deg(Rs[i], prob["R"][i][None])
        ks = [k for k in range(4) if vis[i, k] and e[k] > 1e-3]
        if ks:
            other[i] = e[ks[0]]
    return nv, other


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--P", type=int, default=40)
    ap.add_argument("--N", type=int, default=200)
    ap.add_argument("--outliers", type=float, default=0.25)
    ap.add_argument("--seed", type=int, default=4321)
    ap.add_argument("--peers", action="store_true", help="also PoseLib and pycolmap")
    a = ap.parse_args()
    K = bt.K
    cam = tvm._camera(K, "camera")
    prob = bt.make_pair(a.P, a.N, a.seed, noise=0.5, outliers=a.outliers, planar=True)
    opts = gv.RansacOptions(threshold=1.0, max_iterations=5000, seed=0)
    est = gv.estimate_relative_pose(prob["u1"], prob["u2"], K, ransac=opts)
    Rg = np.asarray(est.rotor.as_matrix())
    eg = bt._rot_deg(Rg, prob["R"])
    st = np.asarray(est.status)
    ok = np.asarray(est.success)
    nv, other = _truth_ambiguity(prob, cam)
    ep = np.full(a.P, np.nan)
    if a.peers:
        from benchmarks.relpose_diag import _poselib

        ep = np.array([bt._rot_deg(_poselib(prob["u1"][i], prob["u2"][i], 1.0, 5000)[0], prob["R"][i])
                       for i in range(a.P)])
    print(f"P = {a.P}, N = {a.N}, outliers {a.outliers:g}: success {ok.mean():.3f}, false successes "
          f"{(ok & (eg > 5)).sum()}, median error of successes {np.median(eg[ok]):.3f} deg")
    amb = nv >= 2
    print(f"truth: {amb.sum()} / {a.P} problems with two visible decompositions (the two-fold ambiguity)")
    print(f"unique interpretation: {np.sum(ok & ~amb & (eg < 2))} / {np.sum(~amb)} solved (OK, < 2 deg); "
          f"ambiguous: {np.sum(~ok & amb)} / {amb.sum()} reported, the pose given right (< 2 deg) on "
          f"{np.sum(amb & (eg < 2))} (a coin flip: both fit every point)")
    for i in range(a.P):
        print(f"  {i:3d} status {gv.Status(int(st[i])).name:14s} err {eg[i]:8.3f}  truth visible {nv[i]} "
              f"other {other[i]:7.2f}  poselib {ep[i]:7.3f}")


if __name__ == "__main__":
    main()
