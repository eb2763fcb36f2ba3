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
