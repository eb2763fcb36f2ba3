"""gavision.colmap's two-view estimators against pycolmap 4.2 on exact data where a
generous max_error also lets a rotation alone fit every match (pycolmap returns the pose;
gavision used to report PURE_ROTATION), and their return types."""

from __future__ import annotations

import numpy as np
import pytest

pycolmap = pytest.importorskip("pycolmap")

import gavision.colmap as gc  # noqa: E402


def _sideways(n=50, seed=0, baseline=0.5):
    rng = np.random.default_rng(seed)
    X = rng.uniform(-1, 1, (n, 3)) + [0, 0, 6]
    Y = X + [baseline, 0, 0]
    K = lambda P: (P[:, :2] / P[:, 2:]) * 500 + [320, 240]  # noqa: E731
    cam = pycolmap.Camera(model="PINHOLE", width=640, height=480, params=[500, 500, 320, 240])
    return K(X), K(Y), cam


def test_relative_pose_not_refused_at_a_generous_threshold():
    p1, p2, cam = _sideways()
    o = pycolmap.RANSACOptions()
    o.max_error = 4.0
    ref = pycolmap.estimate_relative_pose(cam, p1, cam, p2, o)
    out = gc.estimate_relative_pose(cam, p1, cam, p2, o)
    assert ref is not None and out is not None
    assert sorted(out) == sorted(ref)
    assert type(out["cam2_from_cam1"]) is type(ref["cam2_from_cam1"])
    assert out["num_inliers"] == ref["num_inliers"] == 50 and out["inlier_mask"].all()
    t, tr = np.asarray(out["cam2_from_cam1"].translation), np.asarray(ref["cam2_from_cam1"].translation)
    assert np.abs(t - tr).max() < 1e-6
    Rg = np.asarray(out["cam2_from_cam1"].rotation.matrix())
    assert np.abs(Rg - np.asarray(ref["cam2_from_cam1"].rotation.matrix())).max() < 1e-6
    e = gc.estimate_essential_matrix(p1, p2, cam, cam, o)
    er = pycolmap.estimate_essential_matrix(p1, p2, cam, cam, o)
    assert e is not None and sorted(e) == sorted(er) and e["num_inliers"] == 50


def test_pure_rotation_still_fails_honestly():
    """A true pure rotation (t = 0) with 0.3 px noise stays PURE_ROTATION at every tighter
    threshold, so gavision still reports it as pycolmap reports failure (None)."""
    rng = np.random.default_rng(3)
    X = rng.uniform(-1, 1, (60, 3)) + [0, 0, 6]
    R = np.array([[np.cos(0.1), 0, np.sin(0.1)], [0, 1, 0], [-np.sin(0.1), 0, np.cos(0.1)]])
    Y = X @ R.T
    p1 = (X[:, :2] / X[:, 2:]) * 500 + [320, 240] + rng.normal(0, 0.3, (60, 2))
    p2 = (Y[:, :2] / Y[:, 2:]) * 500 + [320, 240] + rng.normal(0, 0.3, (60, 2))
    cam = pycolmap.Camera(model="PINHOLE", width=640, height=480, params=[500, 500, 320, 240])
    o = pycolmap.RANSACOptions()
    o.max_error = 4.0
    assert gc.estimate_relative_pose(cam, p1, cam, p2, o) is None
