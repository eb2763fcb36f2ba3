"""The two_view benchmark suite's cases run end to end and score every library the same way."""

from __future__ import annotations

import numpy as np

from benchmarks import harness
from benchmarks.suites import two_view as suite


def test_relpose_and_homography_cases_record_every_library():
    ctx = harness.Context(harness.Config.for_mode("tiny"), quiet=True)
    prob = suite.make_pair(2, 40, 1, noise=0.5, outliers=0.2)
    assert (prob["inliers"].sum(-1) == 32).all()
    suite._relpose_case(ctx, "relpose t", prob, 1.0, 100, {"P": 2}, kornia=True)
    hp = suite.make_pair(2, 40, 2, noise=0.5, planar=True)
    import gavision as gv

    Hgt = np.asarray(gv.estimate_homography(hp["c1"], hp["c2"]).matrix)
    suite._homography_case(ctx, "homography t", hp["u1"], hp["u2"], Hgt, hp["c1"], 2.0, 100, {"P": 2},
                           kornia=True)
    libs = {(r["case"], r["library"]) for r in ctx.records}
    assert ("relpose t", "gavision") in libs and ("homography t", "gavision") in libs
    assert not [s for s in ctx.skipped if "gavision" in s], ctx.skipped
    g = next(r for r in ctx.records if r["case"] == "relpose t" and r["library"] == "gavision")
    assert g["accuracy"]["rot_err_deg_median"] < 1.0 and g["problems_per_call"] == 2
    h = next(r for r in ctx.records if r["case"] == "homography t" and r["library"] == "gavision")
    assert h["accuracy"]["transfer_err_px_median"] < 1.0
    # a wrong answer scores as wrong: the identity against a real motion
    acc = suite._relpose_accuracy(np.broadcast_to(np.eye(3), (2, 3, 3)), prob["t"] * -1, np.ones(2, bool),
                                  np.zeros(2), prob)
    assert acc["success_rate"] == 0.0 and acc["false_success_rate"] == 1.0


def test_fundamental_case_records_every_library():
    ctx = harness.Context(harness.Config.for_mode("tiny"), quiet=True)
    prob = suite.make_pair(2, 80, 3, noise=0.5, outliers=0.2)
    suite._fundamental_case(ctx, "fundamental t", prob, 1.0, 500, {"P": 2})
    assert not [s for s in ctx.skipped if "gavision" in s], ctx.skipped
    g = next(r for r in ctx.records if r["case"] == "fundamental t" and r["library"] == "gavision")
    assert g["accuracy"]["sampson_err_px_median"] < 0.5 and g["problems_per_call"] == 2
    # a wrong answer scores as wrong: F of another scene
    import gavision as gv

    other = suite.make_pair(2, 80, 4)
    F = np.asarray(gv.estimate_fundamental(other["c1"], other["c2"]).matrix)
    acc = suite._f_accuracy(F, np.ones(2, bool), np.zeros(2), prob)
    assert acc["success_rate"] == 0.0 and acc["false_success_rate"] == 1.0


def test_chessboard_stereo_case_against_stereo_calibrate():
    import pytest

    pytest.importorskip("cv2")
    if not (suite.OPENCV_DATA / "left01.jpg").exists():
        pytest.skip("opencv-doc sample data not installed")
    ctx = harness.Context(harness.Config.for_mode("tiny"), quiet=True)
    suite._chessboard_case(ctx, 200)
    g = [r for r in ctx.records if r["library"] == "gavision" and "chessboard" in r["case"]]
    assert g and g[0]["accuracy"]["rot_err_deg_median"] < 0.5
    assert g[0]["problems_per_call"] >= 10


def test_motorcycle_case_against_the_rectified_ground_truth():
    """Middlebury Motorcycle (scikit-image): R = I, t = -x; every library in the same run,
    gavision's OpenCV drop-ins included; the matches follow the ground-truth disparities."""
    import pytest

    pytest.importorskip("cv2")
    pytest.importorskip("skimage")
    got = suite.motorcycle_matches()
    assert got is not None and 900 <= len(got["u1"]) <= 1200
    assert got["agrees"].mean() > 0.7  # SIFT + ratio test: most matches on the true disparity
    again = suite.motorcycle_matches()  # deterministic
    np.testing.assert_array_equal(got["u1"], again["u1"])
    # the shift by doffs is the right view's own camera: K2 = K1 with cx + doffs on the
    # unshifted pixels gives the same pose
    import gavision as gv

    K2 = suite.MOTORCYCLE_K.copy()
    K2[0, 2] += suite.MOTORCYCLE_DOFFS
    opts = gv.RansacOptions(threshold=1.0, seed=0)
    one = gv.estimate_relative_pose(got["u1"], got["u2"], suite.MOTORCYCLE_K, ransac=opts)
    two = gv.estimate_relative_pose(got["u1"], got["u2"] + [suite.MOTORCYCLE_DOFFS, 0.0], suite.MOTORCYCLE_K, K2,
                                    ransac=opts)
    np.testing.assert_allclose(np.asarray(two.translation), np.asarray(one.translation), atol=1e-8)
    assert float(np.asarray(one.translation)[0]) < -0.99  # t along -x
    ctx = harness.Context(harness.Config.for_mode("tiny"), quiet=True)
    suite._motorcycle_case(ctx, 200)
    rows = {(r["library"], r["method"]): r for r in ctx.records}
    g = rows[next(k for k in rows if k[0] == "gavision" and k[1].startswith("estimate_relative_pose"))]
    assert g["accuracy"]["rot_err_deg_median"] < 0.5 and g["accuracy"]["trans_dir_err_deg_median"] < 2.0
    assert any(k[1].startswith("cv.findEssentialMat") for k in rows)
    assert g["accuracy"]["inliers_mean"] > 0.7 * len(got["u1"])
    # the truth's sign is checked: the opposite baseline scores as wrong
    acc = suite._relpose_accuracy(np.eye(3)[None], np.array([[1.0, 0.0, 0.0]]), np.ones(1, bool), np.zeros(1),
                                  {"R": np.eye(3)[None], "t": np.array([[-1.0, 0.0, 0.0]])})
    assert acc["success_rate"] == 0.0


def test_motorcycle_is_skipped_with_a_note_without_skimage(monkeypatch):
    import builtins

    real_import = builtins.__import__

    def no_skimage(name, *a, **k):
        if name == "skimage" or name.startswith("skimage."):
            raise ImportError("no skimage")
        return real_import(name, *a, **k)

    monkeypatch.setattr(builtins, "__import__", no_skimage)
    ctx = harness.Context(harness.Config.for_mode("tiny"), quiet=True)
    suite._motorcycle_case(ctx, 10)
    assert not ctx.records and any("scikit-image" in s for s in ctx.skipped)
