"""The native relative-pose search at high outlier rates (cpp/include/gavision/two_view_ransac.h
relpose_ransac: PoseLib's truncated-loss LO and the multistart LO over the lowest raw
candidates, RelPoseSearch) against the ground truth and against PoseLib on the same problems
(benchmarks.suites.two_view.make_pair: N = 200, 0.5 px noise, 1 px threshold)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import gavision as gv
from gavision import _native
from gavision import two_view as tvm
from gavision.kernels import tuning

from conftest import run_reference

nat = _native.get()
pytestmark = pytest.mark.skipif(nat is None or not hasattr(nat, "tv_relpose_ransac"),
                                reason="native module not built")


def _msac_px(R, t, x1, x2, f, tau=1.0):
    """sum min(r^2, tau^2) of the Sampson errors r (pixels) of E = [t]x R, per problem."""
    E = tvm.skew(t) @ R
    r = np.abs(tvm.sampson_errors(E, x1, x2)) * f
    return np.minimum(r * r, tau * tau).sum(-1)


@pytest.mark.parametrize("seed", [1309, 777])
def test_three_quarters_outliers_reach_the_true_basin(seed):
    # 75 % outliers: about 4 all-inlier five-point samples in 5000 and each noisy; the search
    # LOs only raw-cost records, and before the multistart the final MSAC cost was above the
    # truth's on 7 / 30 problems (benchmarks/relpose_diag.py), 39 degrees off on one
    from benchmarks.suites import two_view as bt

    P = 10
    prob = bt.make_pair(P, 200, seed, noise=0.5, outliers=0.75)
    opts = gv.RansacOptions(threshold=1.0, max_iterations=5000, seed=0)
    est = gv.estimate_relative_pose(prob["u1"], prob["u2"], bt.K, ransac=opts)
    R = np.asarray(est.rotor.as_matrix())
    t = np.asarray(est.translation)
    err = bt._rot_deg(R, prob["R"])
    cam = tvm._camera(bt.K, "camera")
    x1, _ = tvm._normalised(prob["u1"], cam, "points1")
    x2, _ = tvm._normalised(prob["u2"], cam, "points2")
    f = bt.K[0, 0]
    c_est = _msac_px(R, t, x1, x2, f)
    c_true = _msac_px(prob["R"], prob["t"], x1, x2, f)
    assert np.asarray(est.success).all()
    # the model explains the data at least as well as the truth (to 1 %) on 9 problems of 10
    assert np.mean(c_est <= c_true * 1.01) >= 0.9
    assert np.median(err) < 0.5 and np.mean(err < 2.0) >= 0.9
    inl = np.asarray(est.inliers)
    assert (inl & prob["inliers"]).sum() >= 0.85 * inl.sum()


def test_three_quarters_outliers_against_poselib():
    # the same problems through PoseLib (the best peer at 75 % in the table): the
    # search is no worse at the MSAC cost it minimises, problem by problem in the median
    poselib = pytest.importorskip("poselib")
    from benchmarks.suites import two_view as bt

    P = 8
    prob = bt.make_pair(P, 200, 1309 + 1, noise=0.5, outliers=0.75)
    opts = gv.RansacOptions(threshold=1.0, max_iterations=5000, seed=0)
    est = gv.estimate_relative_pose(prob["u1"], prob["u2"], bt.K, ransac=opts)
    K = bt.K
    cam = {"model": "PINHOLE", "width": 640, "height": 480, "params": [K[0, 0], K[1, 1], K[0, 2], K[1, 2]]}
    Rp, tp = [], []
    for i in range(P):
        pose, _ = poselib.estimate_relative_pose(prob["u1"][i], prob["u2"][i], cam, cam,
                                                 {"max_epipolar_error": 1.0, "max_iterations": 5000,
                                                  "min_iterations": 1000})
        Rp.append(np.asarray(pose.R))
        tp.append(np.asarray(pose.t))
    Rp, tp = np.array(Rp), np.array(tp)
    c = tvm._camera(K, "camera")
    x1, _ = tvm._normalised(prob["u1"], c, "points1")
    x2, _ = tvm._normalised(prob["u2"], c, "points2")
    f = K[0, 0]
    c_gv = _msac_px(np.asarray(est.rotor.as_matrix()), np.asarray(est.translation), x1, x2, f)
    c_pl = _msac_px(Rp, tp / np.linalg.norm(tp, axis=-1, keepdims=True), x1, x2, f)
    assert np.median(c_gv - c_pl) <= 0.5
    assert np.max(c_gv - c_pl) < 10.0  # no lost basin (a lost one costs ~20 here)


def test_search_constants_are_the_tuning_values():
    # the native defaults (RelPoseSearch) are documented in tuning.py: keep them sane
    assert tuning.RELPOSE_LO_WIDEN >= 1.0
    assert tuning.RELPOSE_LO_STEPS >= 1
    assert tuning.RELPOSE_MULTISTART_TOP >= 0
    src = Path(__file__).resolve().parents[1] / "cpp" / "include" / "gavision" / "two_view_ransac.h"
    if not src.exists():
        pytest.skip("C++ sources not in this tree")
    text = src.read_text()
    assert f"double lo_widen = {tuning.RELPOSE_LO_WIDEN!r};" in text
    assert f"int lo_steps = {tuning.RELPOSE_LO_STEPS};" in text
    assert f"int multistart_top = {tuning.RELPOSE_MULTISTART_TOP};" in text


def test_search_model_has_the_inliers_in_front():
    # A problem where the search's winner carried E's reversed-t decomposition (refits keep
    # the decomposition a candidate was chosen with on its own five points): native reported
    # BEHIND_CAMERA where the reference succeeds. The search now takes the decomposition
    # with most inliers in front (two_view_ransac.h front_most).
    from benchmarks.suites.two_view import K as K_BENCH
    from benchmarks.suites.two_view import make_pair

    prob = make_pair(8, 200, 323546384, noise=0.5)  # the bench case "relpose noise 0.5px"
    u1, u2 = prob["u1"][5:6], prob["u2"][5:6]
    opts = gv.RansacOptions(threshold=1.0, max_iterations=5000, seed=0, problem_offset=5)
    nat = gv.estimate_relative_pose(u1, u2, K_BENCH, ransac=opts)
    ref = run_reference(lambda: gv.estimate_relative_pose(u1, u2, K_BENCH, ransac=opts))
    assert int(nat.status[0]) == int(ref.status[0]) == int(gv.Status.OK)
    front = (nat.depths[..., 0] > 0) & (nat.depths[..., 1] > 0)
    assert front[nat.inliers].mean() > 0.9
    np.testing.assert_allclose(nat.translation, ref.translation, atol=1e-6)
