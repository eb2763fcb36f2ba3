"""gv.colmap's ``estimate_focal_length`` / ``refine_focal_length`` options of the absolute
pose front end, against analytic ground truth and pycolmap on the same data."""

from __future__ import annotations

import numpy as np
import pytest

import gavision as gv
from gavision import colmap as gc
from gavision.errors import OptionError

from test_generalized import _focal_scene

pycolmap = pytest.importorskip("pycolmap")


def _rot_err_deg(Ra, Rb):
    return float(np.degrees(np.arccos(np.clip((np.trace(Ra.T @ Rb) - 1) / 2, -1, 1))))


def _opts(estimate=True, refine=True, max_error=4.0):
    eo = pycolmap.AbsolutePoseEstimationOptions()
    eo.estimate_focal_length = estimate
    eo.ransac.max_error = max_error
    ro = pycolmap.AbsolutePoseRefinementOptions()
    ro.refine_focal_length = refine
    return eo, ro


def test_estimate_focal_length_exact_data_writes_the_camera():
    rng = np.random.default_rng(0)
    u, X, R, t = _focal_scene(rng, 60, f=900.0)
    cam = pycolmap.Camera(model="SIMPLE_PINHOLE", width=640, height=480, params=[500.0, 320, 240])
    eo, ro = _opts()
    out = gc.estimate_and_refine_absolute_pose(u, X, cam, eo, ro)
    assert out is not None
    assert abs(out["focal_length"] - 900.0) < 1e-6
    assert abs(cam.params[0] - 900.0) < 1e-6  # written back, as pycolmap does
    assert np.abs(out["cam_from_world"].rotation.matrix() - R).max() < 1e-8
    assert np.abs(out["cam_from_world"].translation - t).max() < 1e-7
    assert out["num_inliers"] == 60 and out["inlier_mask"].all()


@pytest.mark.parametrize("refine_focal", [False, True])
def test_estimate_focal_length_noise_and_outliers_against_pycolmap(refine_focal):
    ge, pe, gr, pr = [], [], [], []
    for seed in range(4):
        rng = np.random.default_rng(300 + seed)
        u, X, R, t = _focal_scene(rng, 100, f=900.0, noise=1.0, outliers=0.3)
        eo, ro = _opts(refine=refine_focal)
        cam = gv.Camera(fx=500.0, fy=500.0, cx=320.0, cy=240.0)
        out = gc.estimate_and_refine_absolute_pose(u, X, cam, eo, ro)
        assert out is not None
        ge.append(abs(out["focal_length"] - 900) / 900)
        gr.append(_rot_err_deg(out["cam_from_world"].rotation.matrix(), R))
        assert out["inlier_mask"][:30].sum() <= 3  # the outliers are out
        pc = pycolmap.Camera(model="SIMPLE_PINHOLE", width=640, height=480, params=[500.0, 320, 240])
        ref = pycolmap.estimate_and_refine_absolute_pose(u, X, pc, eo, ro)
        assert ref is not None
        pe.append(abs(pc.params[0] - 900) / 900)
        pr.append(_rot_err_deg(ref["cam_from_world"].rotation.matrix(), R))
    assert np.median(ge) < 0.02 and np.median(gr) < 0.5
    assert np.median(ge) <= 2.0 * np.median(pe) + 1e-3
    assert np.median(gr) <= 2.0 * np.median(pr) + 0.05


def test_estimate_absolute_pose_with_focal_and_covariance():
    rng = np.random.default_rng(4)
    u, X, R, t = _focal_scene(rng, 80, f=700.0, noise=0.5)
    eo, _ = _opts()
    cam = np.array([[400.0, 0, 320], [0, 400.0, 240], [0, 0, 1]])
    out = gc.estimate_absolute_pose(u, X, cam, eo)
    assert out is not None and abs(out["focal_length"] - 700) < 10
    eo, ro = _opts(refine=True)
    out = gc.estimate_and_refine_absolute_pose(u, X, cam, eo, ro, return_covariance=True)
    C = out["covariance"]
    assert C.shape == (6, 6) and np.all(np.linalg.eigvalsh(C) > 0)


def test_focal_options_misuse_raises():
    rng = np.random.default_rng(1)
    u, X, R, t = _focal_scene(rng, 30)
    eo, ro = _opts(estimate=False, refine=True)
    with pytest.raises(OptionError, match="refine_focal_length"):
        gc.estimate_and_refine_absolute_pose(u, X, gv.Camera(fx=500.0, fy=500.0, cx=320.0, cy=240.0), eo, ro)
    eo, ro = _opts()
    with pytest.raises(OptionError, match="undistorted"):
        gc.estimate_and_refine_absolute_pose(u, X, gv.Camera(fx=500.0, fy=500.0, cx=320.0, cy=240.0, k1=0.1), eo, ro)
    # the generalized front end still refuses the flag
    with pytest.raises(OptionError):
        gc._estimation_options({"estimate_focal_length": True})
