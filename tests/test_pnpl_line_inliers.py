"""PnPL's line inliers (``AbsolutePoseEstimate.line_inliers``) on the native and the
reference path: the planted outlier lines are flagged, the others kept, the two paths agree,
batches keep the (..., M) shape, and point-only estimates leave the field None."""

from __future__ import annotations

import numpy as np
import pytest

import gavision as gv
from gavision import Camera, RansacOptions, Rotor, Status
from gavision.pnpl import estimate_absolute_pose_pnpl

from conftest import both_paths

CAM = Camera(fx=800.0, fy=800.0, cx=320.0, cy=240.0)


def _scene(rng, N, M, n_out_points, n_out_lines, noise=0.5):
    R, t = Rotor.from_rotvec(rng.normal(size=3) * 0.4), np.r_[rng.normal(size=2) * 0.3, 6.0]
    X = rng.uniform(-2, 2, (N, 3))
    L = rng.uniform(-2, 2, (M, 2, 3))
    u = np.asarray(CAM.project(R.apply(X) + t)) + noise * rng.normal(size=(N, 2))
    pe = np.asarray(CAM.project(R.apply(L) + t))
    s = rng.uniform(-0.3, 0.3, (M, 2, 1))  # other pixels of the same image line
    ul = pe + s * (pe[:, 1:] - pe[:, :1]) * np.array([1, -1])[None, :, None]
    ul = ul + noise * rng.normal(size=(M, 2, 2))
    u[:n_out_points] = rng.uniform([0, 0], [640, 480], (n_out_points, 2))
    ul[:n_out_lines] = rng.uniform([0, 0], [640, 480], (n_out_lines, 2, 2))
    return u, X, ul, L


def _both(*args, fn=gv.estimate_absolute_pose, **kw):
    return both_paths(fn, *args, **kw)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_planted_outlier_lines_are_flagged_on_both_paths(seed):
    rng = np.random.default_rng(100 + seed)
    M, k = 16, 4
    u, X, ul, L = _scene(rng, 60, M, 15, k)
    fast, ref = _both(u, X, CAM, lines2d=ul, lines3d=L, ransac=RansacOptions(threshold=4.0, seed=seed))
    for est in (fast, ref):
        assert int(est.status) == int(Status.OK)
        li = np.asarray(est.line_inliers)
        assert li.dtype == bool and li.shape == (M,)
        assert not np.any(li[:k]) and np.all(li[k:])
    np.testing.assert_array_equal(fast.line_inliers, ref.line_inliers)


def test_line_inliers_follow_the_threshold():
    """A line is an inlier exactly when its residual (the mean squared distance of its
    projected 3D endpoints from the observed image line) is within the threshold."""
    rng = np.random.default_rng(7)
    u, X, ul, L = _scene(rng, 40, 12, 8, 3, noise=1.0)
    tau = 2.0
    est = gv.estimate_absolute_pose(u, X, CAM, lines2d=ul, lines3d=L,
                                    ransac=RansacOptions(threshold=tau, seed=1))
    assert bool(est.success)
    pe = np.asarray(CAM.project(est.rotor.apply(L) + np.asarray(est.translation)))  # (M, 2, 2)
    p = np.concatenate([ul, np.ones((12, 2, 1))], axis=-1)
    h = np.cross(p[:, 0], p[:, 1])
    h = h / np.linalg.norm(h[:, :2], axis=-1, keepdims=True)
    d = np.einsum("mj,mkj->mk", h[:, :2], pe) + h[:, 2:]
    r2 = np.mean(d**2, axis=-1)
    clear = np.abs(r2 - tau**2) > 1e-6 * tau**2  # not on the boundary
    np.testing.assert_array_equal(np.asarray(est.line_inliers)[clear], (r2 <= tau**2)[clear])


def test_without_ransac_every_weighted_line_is_an_inlier():
    rng = np.random.default_rng(3)
    u, X, ul, L = _scene(rng, 20, 6, 0, 0)
    wl = np.array([1.0, 0.0, 2.0, 1.0, 0.0, 1.0])
    fast, ref = _both(u, X, CAM, ul, L, line_weights=wl, fn=estimate_absolute_pose_pnpl)
    for est in (fast, ref):
        assert bool(est.success)
        np.testing.assert_array_equal(est.line_inliers, wl > 0)


def test_batch_shape_and_indexing():
    rng = np.random.default_rng(5)
    scenes = [_scene(rng, 30, 8, 5, 2) for _ in range(3)]
    u, X, ul, L = (np.stack(a) for a in zip(*scenes))
    est = gv.estimate_absolute_pose(u, X, CAM, lines2d=ul, lines3d=L, ransac=RansacOptions(threshold=4.0))
    assert np.asarray(est.line_inliers).shape == (3, 8)
    assert np.asarray(est[1].line_inliers).shape == (8,)
    assert not np.any(np.asarray(est.line_inliers)[:, :2]) and np.all(np.asarray(est.line_inliers)[:, 2:])
    assert "line_inliers" in est.to_dict()


def test_points_only_estimates_have_no_line_inliers():
    rng = np.random.default_rng(6)
    u, X, _, _ = _scene(rng, 30, 1, 0, 0)
    assert gv.estimate_absolute_pose(u, X, CAM).line_inliers is None
    assert gv.estimate_absolute_pose(u, X, CAM, ransac=RansacOptions(threshold=4.0)).line_inliers is None
