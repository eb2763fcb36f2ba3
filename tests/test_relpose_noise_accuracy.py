"""Relative-pose accuracy at high pixel noise (issue 20's 2 px regime): the native RANSAC +
final refinement (cpp/include/gavision/two_view_ransac.h relpose_ransac: Cauchy LM at the
threshold on the points within REFINE_SUPPORT x tau, twice) against an independent
maximum-likelihood oracle, scipy's least_squares on the Sampson error of every point started
from the ground truth (no outliers in these problems, so the oracle's estimate is the
efficient one), and against PoseLib on the same problems.

benchmarks.suites.two_view.make_pair problems, N = 200, the benchmark's threshold
max(1, 2 sigma). Measured (benchmarks/relpose_diag.py --P 60 --noise 2,1 --outliers 0
--peers): median rotation error 2 px gavision 0.389 deg, oracle 0.338, PoseLib 0.448,
pycolmap 0.522, kornia 0.526; 1 px 0.183 / 0.168 / 0.188 / 0.261 / 0.219."""

from __future__ import annotations

import numpy as np
import pytest

import gavision as gv
from gavision import _native
from gavision import two_view as tvm
from gavision.kernels.dispatch import set_native_enabled

nat = _native.get()
pytestmark = pytest.mark.skipif(nat is None or not hasattr(nat, "tv_relpose_estimate"),
                                reason="native module not built")


def _rot_deg(Ra, Rb):
    c = (np.trace(Ra @ np.swapaxes(Rb, -1, -2), axis1=-2, axis2=-1) - 1.0) / 2.0
    return np.degrees(np.arccos(np.clip(c, -1.0, 1.0)))


def _oracle(R0, t0, x1, x2):
    """argmin over (R, t in S^2) of sum r_i^2, r the Sampson errors (scipy least_squares
    from the ground truth; rotation vector and an unnormalised t, t / |t| in the model)."""
    from scipy.optimize import least_squares
    from scipy.spatial.transform import Rotation

    def res(p):
        R = Rotation.from_rotvec(p[:3]).as_matrix() @ R0
        t = p[3:] / np.linalg.norm(p[3:])
        E = tvm.skew(t) @ R
        Ex1, Etx2 = x1 @ E.T, x2 @ E
        c = np.sum(x2 * Ex1, -1)
        return c / np.sqrt(Ex1[:, 0] ** 2 + Ex1[:, 1] ** 2 + Etx2[:, 0] ** 2 + Etx2[:, 1] ** 2)

    p = least_squares(res, np.concatenate([np.zeros(3), t0]), xtol=1e-14, ftol=1e-14, gtol=1e-14).x
    return Rotation.from_rotvec(p[:3]).as_matrix() @ R0


@pytest.mark.parametrize("noise", [2.0, 1.0])
def test_high_noise_close_to_the_ml_oracle(noise):
    # at 2 px the threshold 4 px is 2 sigma: a final refinement on the points within tau only
    # (4.6 % of the true inliers dropped, the tails cut symmetrically but each problem's
    # model-dependent selection kept) or with a loss scale well below sigma loses efficiency:
    # measured on these problems, least squares on r <= tau from gavision's model is at
    # 1.11x / 1.15x the oracle's mean error (2 / 1 px), gavision's refinement (Cauchy at tau
    # on r <= 2 tau) at 1.03x / 1.05x; on 40 other problems Cauchy at 1 px on the inliers
    # (PoseLib's bundle default) is at 1.43x the oracle's median
    from benchmarks.suites import two_view as bt

    P = 16
    prob = bt.make_pair(P, 200, 4100 + int(10 * noise), noise=noise)
    tau = max(1.0, 2.0 * noise)
    est = gv.estimate_relative_pose(prob["u1"], prob["u2"], bt.K,
                                    ransac=gv.RansacOptions(threshold=tau, max_iterations=2000, seed=0))
    cam = tvm._camera(bt.K, "camera")
    x1, _ = tvm._normalised(prob["u1"], cam, "points1")
    x2, _ = tvm._normalised(prob["u2"], cam, "points2")
    Ro = np.stack([_oracle(prob["R"][i], prob["t"][i], x1[i], x2[i]) for i in range(P)])
    eg = _rot_deg(np.asarray(est.rotor.as_matrix()), prob["R"])
    eo = _rot_deg(Ro, prob["R"])
    # the final inliers hold the noise's tails within tau (about 95.4 % of N at 2 sigma)
    assert np.mean(est.num_inliers) >= 0.93 * 200
    assert np.all(eg < 2.5), eg
    assert np.mean(eg) <= 1.08 * np.mean(eo), (np.mean(eg), np.mean(eo))
    assert np.median(eg / np.maximum(eo, 1e-9)) <= 1.12, np.median(eg / np.maximum(eo, 1e-9))


def test_two_px_noise_against_poselib():
    # the quick benchmark's 8 problems put PoseLib below gavision at 2 px (0.356 vs 0.452 deg)
    # while the oracle itself is at 0.411 there: on 16 other problems gavision is not behind
    poselib = pytest.importorskip("poselib")
    from benchmarks.suites import two_view as bt

    P = 16
    prob = bt.make_pair(P, 200, 4321, noise=2.0)
    est = gv.estimate_relative_pose(prob["u1"], prob["u2"], bt.K,
                                    ransac=gv.RansacOptions(threshold=4.0, max_iterations=2000, seed=0))
    K = bt.K
    cam = {"model": "PINHOLE", "width": 640, "height": 480, "params": [K[0, 0], K[1, 1], K[0, 2], K[1, 2]]}
    Rp = []
    for i in range(P):
        pose, _ = poselib.estimate_relative_pose(prob["u1"][i], prob["u2"][i], cam, cam,
                                                 {"max_epipolar_error": 4.0, "max_iterations": 2000,
                                                  "min_iterations": 1000})
        Rp.append(np.asarray(pose.R))
    eg = _rot_deg(np.asarray(est.rotor.as_matrix()), prob["R"])
    ep = _rot_deg(np.stack(Rp), prob["R"])
    assert np.mean(eg) <= 1.05 * np.mean(ep), (np.mean(eg), np.mean(ep))


def test_final_refinement_leaves_a_flat_valley_minimum():
    # the quick benchmark's 2 px set (seed of benchmarks.suites.two_view "noise" 2.0):
    # problem 4 (t along the optical axis) left the search in a local minimum of the final
    # Cauchy cost (41.44 against 40.86 in the truth's basin; rotation 0.99 deg,
    # translation direction 5.1 deg, a false success); the refinement's second start
    # (least squares on the support, then Cauchy, kept on a lower Cauchy cost) leaves it.
    # The native call and the reference path (GAVISION_NATIVE=off) agree.
    from benchmarks.suites import two_view as bt

    prob = bt.make_pair(8, 200, 323580701, noise=2.0)
    opts = gv.RansacOptions(threshold=4.0, max_iterations=5000, seed=0)
    est = gv.estimate_relative_pose(prob["u1"], prob["u2"], bt.K, ransac=opts)
    R = np.asarray(est.rotor.as_matrix())
    e = _rot_deg(R, prob["R"])
    t = np.asarray(est.translation)
    td = np.degrees(np.arccos(np.clip(np.sum(t * prob["t"], -1) / np.linalg.norm(t, axis=-1), -1, 1)))
    assert e[4] < 0.5 and td[4] < 2.5, (e[4], td[4])
    assert np.all(td < 5.0), td
    set_native_enabled(False)
    try:
        ref = gv.estimate_relative_pose(prob["u1"], prob["u2"], bt.K, ransac=opts)
    finally:
        set_native_enabled(True)
    np.testing.assert_allclose(np.asarray(ref.rotor.as_matrix()), R, atol=1e-6)
    np.testing.assert_allclose(np.asarray(ref.translation), t, atol=1e-6)
    np.testing.assert_array_equal(np.asarray(ref.inliers), np.asarray(est.inliers))


def test_restart_margin_is_the_tuning_value():
    from pathlib import Path

    from gavision.kernels import tuning

    assert 0.0 <= tuning.RELPOSE_FINAL_RESTART_MARGIN < 1e-3
    src = Path(__file__).resolve().parents[1] / "cpp" / "include" / "gavision" / "two_view_ransac.h"
    if not src.exists():
        pytest.skip("C++ sources not in this tree")
    assert f"const double restart_margin = {tuning.RELPOSE_FINAL_RESTART_MARGIN!r};" in src.read_text()


def test_chessboard_pair_ambiguity_is_real(monkeypatch):
    # the real chessboard stereo benchmark (13 pairs, benchmarks.suites.two_view
    # _chessboard_case): one pair (left07 / right07) reports DEGENERATE although its
    # rotation is right. The board is a plane and both visible decompositions of its
    # homography are physical; each refined by Sampson least squares over all 54 corners
    # fits to within 1 % of the other's RMS (0.094 vs 0.093 px) while they stay about 13 deg
    # apart, so no data term chooses and the status is honest (the right pose is a coin flip)
    from benchmarks.suites import two_view as bt

    if not (bt.OPENCV_DATA / "left07.jpg").exists():
        pytest.skip("opencv-doc sample data not installed")
    cv2 = pytest.importorskip("cv2")
    got = {}
    monkeypatch.setattr(bt, "_relpose_case", lambda ctx, case, prob, *a, **k: got.update(prob=prob))
    bt._chessboard_case(None, 2000)
    prob = got["prob"]
    est = gv.estimate_relative_pose(prob["u1"], prob["u2"], bt.K,
                                    ransac=gv.RansacOptions(threshold=1.0, max_iterations=2000, seed=0))
    status = np.asarray(est.status)
    bad = np.nonzero(status == int(gv.Status.DEGENERATE))[0]
    assert len(bad) <= 1
    e = _rot_deg(np.asarray(est.rotor.as_matrix()), prob["R"])
    assert np.all(e < 1.0), e
    cam = tvm._camera(bt.K, "camera")
    x1, _ = tvm._normalised(prob["u1"], cam, "points1")
    x2, _ = tvm._normalised(prob["u2"], cam, "points2")
    for i in bad:
        H, _ = cv2.findHomography(x1[i, :, :2], x2[i, :, :2], 0)
        Rs, ts, ns, _ = tvm._decompose_h(H[None])
        vis = np.asarray(tvm.visible_solutions(Rs, ns, x1[i:i + 1], x2[i:i + 1], np.ones((1, x1.shape[1]))))[0]
        assert vis.sum() == 2
        fits = []
        for k in np.nonzero(vis)[0]:
            t0 = ts[0, k] / np.linalg.norm(ts[0, k])
            R2, t2, _ = tvm._lm_relpose(Rs[0, k][None].copy(), t0[None].copy(), x1[i:i + 1], x2[i:i + 1],
                                        np.ones((1, x1.shape[1])), "l2", 1.0, 100)
            r = tvm.sampson_errors(tvm.skew(t2[0]) @ R2[0], x1[i], x2[i])
            fits.append((R2[0], np.sqrt(np.mean(r * r))))
        (Ra, ca), (Rb, cb) = fits
        assert abs(ca - cb) <= 0.02 * max(ca, cb), (ca, cb)
        assert _rot_deg(Ra, Rb) > 5.0
